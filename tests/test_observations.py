"""Observation kernels against numpy references: layouts and scales, noise, clipping, the history,
the estimator target, and the height scan against the terrain's numpy surface and MuJoCo's rays."""

import mujoco
import numpy as np
import pytest
import warp as wp

from assets import go2
from kernels.observations import (
    NUM_ACTOR_OBS,
    NUM_CRITIC_OBS,
    NUM_ESTIMATOR_TARGET,
    NUM_SCAN_POINTS,
    HeightField,
    ObsScales,
    estimator_target,
    observations,
    scan_offsets,
    terrain_heights,
    update_history,
)
from terrains.grid import GridConfig, build_grid
from terrains.mujoco_scene import add_terrain

N = 32
F32 = np.float32
# Deliberately not the recipe's numbers: every scale distinct, so a swapped scale shows.
SCALES = {
    "command": (2.0, 1.5, 0.25),
    "ang_vel": 0.3,
    "dof_pos": 1.2,
    "dof_vel": 0.07,
    "lin_vel": 2.5,
    "force": 0.01,
    "height": 4.0,
}
NOISE = {"ang_vel": 0.05, "gravity": 0.04, "dof_pos": 0.01, "dof_vel": 0.075}
SLICES = {
    "command": slice(0, 3),
    "ang_vel": slice(3, 6),
    "gravity": slice(6, 9),
    "dof_pos": slice(9, 21),
    "dof_vel": slice(21, 33),
    "action": slice(33, 45),
}


def _scales(clip: float = 100.0, noise: bool = True) -> ObsScales:
    s = ObsScales()
    s.command = wp.vec3(*SCALES["command"])
    s.ang_vel, s.dof_pos, s.dof_vel = SCALES["ang_vel"], SCALES["dof_pos"], SCALES["dof_vel"]
    s.lin_vel, s.force, s.height = SCALES["lin_vel"], SCALES["force"], SCALES["height"]
    k = 1.0 if noise else 0.0
    s.noise_ang_vel, s.noise_gravity = k * NOISE["ang_vel"], k * NOISE["gravity"]
    s.noise_dof_pos, s.noise_dof_vel = k * NOISE["dof_pos"], k * NOISE["dof_vel"]
    s.clip = clip
    return s


def _inputs(rng: np.random.Generator, big: float = 1.0) -> dict[str, np.ndarray]:
    g = rng.normal(size=(N, 3))
    return {
        "default_qpos": go2.DEFAULT_JOINT_POS.astype(F32),
        "command": (big * rng.uniform(-2, 2, (N, 3))).astype(F32),
        "base_pos": np.c_[rng.uniform(-5, 5, (N, 2)), rng.uniform(0.1, 0.6, N)].astype(F32),
        "base_lin_vel": (big * rng.uniform(-2, 2, (N, 3))).astype(F32),
        "base_ang_vel": (big * rng.uniform(-4, 4, (N, 3))).astype(F32),
        "projected_gravity": (big * g / np.linalg.norm(g, axis=1, keepdims=True)).astype(F32),
        "joint_pos": (go2.DEFAULT_JOINT_POS + big * rng.uniform(-0.5, 0.5, (N, 12))).astype(F32),
        "joint_vel": (big * rng.uniform(-20, 20, (N, 12))).astype(F32),
        "action": (big * rng.uniform(-3, 3, (N, 12))).astype(F32),
        "force": (big * rng.uniform(-30, 30, (N, 3))).astype(F32),
        # terrain from 0.5 m below to 1 m above the base's scan plane: both height clips are hit
        "heights": rng.uniform(-1.5, 1.5, (N, NUM_SCAN_POINTS)).astype(F32),
    }


def _reference(x: dict[str, np.ndarray], clip: float) -> tuple[np.ndarray, np.ndarray]:
    """(noiseless actor (N, 45), critic (N, 238)) in float64 from the documented layout."""
    s = SCALES
    d = {k: v.astype(np.float64) for k, v in x.items()}
    one_step = np.concatenate(
        [
            d["command"] * np.array(s["command"]),
            d["base_ang_vel"] * s["ang_vel"],
            d["projected_gravity"],
            (d["joint_pos"] - d["default_qpos"]) * s["dof_pos"],
            d["joint_vel"] * s["dof_vel"],
            d["action"],
        ],
        1,
    )
    scan = np.clip(d["base_pos"][:, 2:3] - 0.5 - d["heights"], -1.0, 1.0) * s["height"]
    critic = np.concatenate([one_step, d["base_lin_vel"] * s["lin_vel"], d["force"] * s["force"], scan], 1)
    return np.clip(one_step, -clip, clip), np.clip(critic, -clip, clip)


ORDER = (
    "default_qpos",
    "command",
    "base_pos",
    "base_lin_vel",
    "base_ang_vel",
    "projected_gravity",
    "joint_pos",
    "joint_vel",
    "action",
    "force",
    "heights",
)


def _to_warp(x: dict[str, np.ndarray]) -> dict[str, wp.array]:
    return {k: wp.array(v, dtype=wp.vec3 if v.ndim == 2 and v.shape[1] == 3 else float) for k, v in x.items()}


def _observe(x, scales, add_noise, step=0, seed=5):
    arrs = _to_warp(x)
    actor = wp.zeros((N, NUM_ACTOR_OBS), dtype=float)
    critic = wp.zeros((N, NUM_CRITIC_OBS), dtype=float)
    step_arr = wp.array([step], dtype=int)
    observations(seed, step_arr, add_noise, scales, *(arrs[k] for k in ORDER), actor, critic)
    return actor.numpy(), critic.numpy()


def test_scan_grid():
    o = scan_offsets()
    assert o.shape == (NUM_SCAN_POINTS, 2) and o.dtype == np.float32
    grid = o.reshape(17, 11, 2)  # x-major: x changes slowest
    np.testing.assert_allclose(grid[:, 0, 0], np.arange(-8, 9) / 10, atol=1e-7)
    np.testing.assert_allclose(grid[0, :, 1], np.arange(-5, 6) / 10, atol=1e-7)
    assert np.all(grid[:, :, 0] == grid[:, :1, 0]) and np.all(grid[:, :, 1] == grid[:1, :, 1])
    np.testing.assert_allclose(np.diff(grid[:, 0, 0]), 0.1, atol=1e-6)
    np.testing.assert_allclose(np.diff(grid[0, :, 1]), 0.1, atol=1e-6)
    assert o[:, 0].min() == pytest.approx(-0.8) and o[:, 0].max() == pytest.approx(0.8)
    assert o[:, 1].min() == pytest.approx(-0.5) and o[:, 1].max() == pytest.approx(0.5)


def test_observations_layout_and_scales(device):
    x = _inputs(np.random.default_rng(0))
    ref_actor, ref_critic = _reference(x, 100.0)
    with wp.ScopedDevice(device):
        actor, critic = _observe(x, _scales(noise=True), add_noise=False)
    assert actor.shape == (N, 45) and critic.shape == (N, 238)
    np.testing.assert_allclose(critic, ref_critic, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(actor, critic[:, :45])  # noise amplitudes set, but add_noise off
    np.testing.assert_allclose(actor, ref_actor, rtol=1e-6, atol=1e-6)
    scan = critic[:, 51:]
    assert np.any(scan == SCALES["height"]) and np.any(scan == -SCALES["height"])


def test_observation_noise_bounds_and_steps(device):
    x = _inputs(np.random.default_rng(1))
    with wp.ScopedDevice(device):
        actor, critic = _observe(x, _scales(), add_noise=True, step=3)
        again, critic_again = _observe(x, _scales(), add_noise=True, step=3)
        other, _ = _observe(x, _scales(), add_noise=True, step=4)
        other_seed, _ = _observe(x, _scales(), add_noise=True, step=3, seed=6)
    _, ref_critic = _reference(x, 100.0)
    np.testing.assert_allclose(critic, ref_critic, rtol=1e-6, atol=1e-6)  # the critic stays noiseless
    np.testing.assert_array_equal(critic, critic_again)
    np.testing.assert_array_equal(actor, again)  # deterministic for (seed, step)
    noise = actor.astype(np.float64) - critic[:, :45]
    for name in ("command", "action"):
        np.testing.assert_array_equal(noise[:, SLICES[name]], 0.0)
    for name, amp in NOISE.items():
        n = noise[:, SLICES[name]]
        assert np.all(np.abs(n) <= amp * (1 + 1e-4) + 1e-5), (name, np.abs(n).max())
        # uniform over (-amp, amp): spread over the range, both signs, not constant
        assert np.abs(n).max() > 0.8 * amp and n.min() < 0 < n.max(), name
        assert np.abs(n.mean()) < 0.3 * amp, name
    noisy = np.r_[3:33]
    assert np.all(actor[:, noisy] != other[:, noisy])  # another step, other draws
    assert np.all(actor[:, noisy] != other_seed[:, noisy])
    # different envs draw different noise (same input in two envs would still differ)
    assert len(np.unique(noise[:, 3])) == N


def test_observation_clipping(device):
    clip = 1.5
    x = _inputs(np.random.default_rng(2), big=4.0)
    ref_actor, ref_critic = _reference(x, clip)
    with wp.ScopedDevice(device):
        actor, critic = _observe(x, _scales(clip=clip, noise=False), add_noise=False)
        noisy, _ = _observe(x, _scales(clip=clip), add_noise=True)
    np.testing.assert_allclose(critic, ref_critic, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(actor, ref_actor, rtol=1e-6, atol=1e-6)
    for obs in (actor, critic, noisy):
        assert np.abs(obs).max() == pytest.approx(clip)
    assert np.mean(np.abs(critic) == F32(clip)) > 0.2  # the inputs hit the clip often
    assert np.all(np.abs(noisy) <= F32(clip))  # noise is added before clipping


def _estimator_target(x, scales, diverged=None) -> np.ndarray:
    a = _to_warp(x)
    target = wp.zeros((N, NUM_ESTIMATOR_TARGET), dtype=float)
    keys = ("default_qpos", "base_lin_vel", "base_ang_vel", "projected_gravity", "joint_pos", "joint_vel")
    flags = wp.array(np.zeros(N, dtype=np.int32) if diverged is None else diverged.astype(np.int32))
    estimator_target(scales, *(a[k] for k in keys), a["action"], flags, target)
    return target.numpy()


def test_estimator_target_layout(device):
    x = _inputs(np.random.default_rng(3))
    big = _inputs(np.random.default_rng(3), big=4.0)
    with wp.ScopedDevice(device):
        _, critic = _observe(x, _scales(), add_noise=False)
        target = _estimator_target(x, _scales())
        clipped = _estimator_target(big, _scales(clip=1.5))
    np.testing.assert_array_equal(target, np.concatenate([critic[:, 3:45], critic[:, 45:48]], 1))
    # and it is clipped like the observations
    _, ref_critic = _reference(big, 1.5)
    ref = np.concatenate([ref_critic[:, 3:45], ref_critic[:, 45:48]], 1)
    np.testing.assert_allclose(clipped, ref, rtol=1e-6, atol=1e-6)
    assert np.any(np.abs(clipped) == F32(1.5))


def test_estimator_target_of_a_diverged_state_is_standing(device):
    """A diverged world's target is the nominal standing state (zeros, gravity z -1), whatever
    its exploded velocities; the other worlds keep theirs."""
    x = _inputs(np.random.default_rng(5), big=50.0)
    diverged = np.zeros(N, dtype=bool)
    diverged[::3] = True
    with wp.ScopedDevice(device):
        plain = _estimator_target(x, _scales())
        target = _estimator_target(x, _scales(), diverged)
    standing = np.zeros(NUM_ESTIMATOR_TARGET, dtype=F32)
    standing[5] = -1.0  # projected gravity z: obs index 8, target index 8 - 3
    np.testing.assert_array_equal(target[diverged], np.broadcast_to(standing, target[diverged].shape))
    np.testing.assert_array_equal(target[~diverged], plain[~diverged])


def test_update_history(device):
    n, length, nobs = 6, 6, NUM_ACTOR_OBS
    rng = np.random.default_rng(4)
    frames = rng.normal(size=(9, n, nobs)).astype(F32)
    with wp.ScopedDevice(device):
        history = wp.array(rng.normal(size=(n, length * nobs)).astype(F32))  # garbage before the reset
        just_reset = wp.ones(n, dtype=int)
        update_history(wp.array(frames[0]), just_reset, history)
        h = history.numpy().reshape(n, length, nobs)
        np.testing.assert_array_equal(h, np.broadcast_to(frames[0][:, None], h.shape))
        just_reset.zero_()
        for t in range(1, 8):
            update_history(wp.array(frames[t]), just_reset, history)
            h = history.numpy().reshape(n, length, nobs)
            for i in range(length):  # slot i holds the frame of i calls ago (frame 0 repeated before)
                np.testing.assert_array_equal(h[:, i], frames[max(t - i, 0)], err_msg=f"t={t} slot={i}")
        # envs 1 and 4 reset: all their slots take the new frame, the others shift on
        mask = np.array([0, 1, 0, 0, 1, 0], np.int32)
        before = history.numpy().reshape(n, length, nobs).copy()  # numpy() is a view on CPU
        update_history(wp.array(frames[8]), wp.array(mask), history)
        h = history.numpy().reshape(n, length, nobs)
    for w in range(n):
        if mask[w]:
            np.testing.assert_array_equal(h[w], np.broadcast_to(frames[8][w], (length, nobs)))
        else:
            np.testing.assert_array_equal(h[w, 0], frames[8][w])
            np.testing.assert_array_equal(h[w, 1:], before[w, :-1])


# ------------------------------------------------------------------------------------------------
# Height scan on a real (small) terrain


@pytest.fixture(scope="module")
def terrain():
    cfg = GridConfig(
        rows=2,
        cols=3,
        border=1.0,
        resolution=0.1,
        seed=7,
        proportions={"rough_slope": 1 / 3, "stairs_up": 1 / 3, "discrete": 1 / 3},
    )
    grid = build_grid(cfg)
    spec = mujoco.MjSpec.from_file(str(go2.GO2_XML))
    add_terrain(spec, grid, contype=1, conaffinity=0, remove_geom="floor")
    return grid, spec.compile()


def _hfield(mjm) -> HeightField:
    hid = mjm.hfield("terrain").id
    h = HeightField()
    h.data = wp.array(mjm.hfield_data, dtype=float)
    h.adr = int(mjm.hfield_adr[hid])
    h.nrow, h.ncol = int(mjm.hfield_nrow[hid]), int(mjm.hfield_ncol[hid])
    h.size = wp.vec4(*mjm.hfield_size[hid])
    h.pos = wp.vec3(*mjm.geom_pos[mjm.geom("terrain").id])
    return h


def _ray_heights(mjm, x, y):
    """Terrain z from mj_ray straight down (the robot parked far above the ray's start)."""
    mjd = mujoco.MjData(mjm)
    mjd.qpos[2] = 100.0
    mujoco.mj_forward(mjm, mjd)
    gid = np.zeros(1, np.int32)
    top = 10.0
    out = []
    for a, b in zip(x.ravel(), y.ravel(), strict=True):
        dist = mujoco.mj_ray(mjm, mjd, np.array([a, b, top]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
        assert gid[0] == mjm.geom("terrain").id
        out.append(top - dist)
    return np.array(out).reshape(x.shape)


def test_terrain_heights_match_numpy_and_mj_ray(terrain, device):
    grid, mjm = terrain
    n = 12
    rng = np.random.default_rng(5)
    # bases over the tiles (16 x 24 m), the scan reaching into the flat border at the edges
    base_pos = np.stack(
        [rng.uniform(0.2, 15.8, n), rng.uniform(0.2, 23.8, n), rng.uniform(0.2, 1.0, n)], -1
    ).astype(F32)
    heading = rng.uniform(-np.pi, np.pi, n).astype(F32)
    offsets = scan_offsets()
    with wp.ScopedDevice(device):
        heights = wp.zeros((n, NUM_SCAN_POINTS), dtype=float)
        under = wp.zeros(n, dtype=float)
        mean = wp.zeros(n, dtype=float)
        terrain_heights(
            _hfield(mjm),
            wp.array(offsets, dtype=wp.vec2),
            wp.array(base_pos, dtype=wp.vec3),
            wp.array(heading),
            heights,
            under,
            mean,
        )
        heights, under, mean = heights.numpy(), under.numpy(), mean.numpy()
    # the scan points: offsets turned by the heading, about the base (float64 from the float32 inputs)
    c, s = np.cos(heading.astype(np.float64))[:, None], np.sin(heading.astype(np.float64))[:, None]
    ox, oy = offsets[:, 0].astype(np.float64), offsets[:, 1].astype(np.float64)
    px = base_pos[:, :1] + c * ox - s * oy
    py = base_pos[:, 1:2] + s * ox + c * oy
    ref = grid.height_at(px, py)
    ref_under = grid.height_at(base_pos[:, 0].astype(np.float64), base_pos[:, 1].astype(np.float64))
    ray = _ray_heights(mjm, px, py)
    ray_under = _ray_heights(mjm, base_pos[:, 0].astype(np.float64), base_pos[:, 1].astype(np.float64))
    np.testing.assert_allclose(ray, ref, atol=1e-6)
    np.testing.assert_allclose(ray_under, ref_under, atol=1e-6)
    # float32 rotation and world coordinates up to 24 m move a point by a few ulp; on a stair riser
    # (a one-sample ramp, slope up to ~2) that is ~1e-5 m of height.
    e = 1e-3
    slope = np.hypot(
        grid.height_at(px + e, py) - grid.height_at(px - e, py),
        grid.height_at(px, py + e) - grid.height_at(px, py - e),
    ) / (2 * e)
    ulp = np.spacing(np.float32(24.0)).astype(np.float64)
    err = np.abs(heights - ref)
    assert np.all(err <= 1e-5 + 8 * ulp * np.maximum(slope, 1.0)), err.max()
    assert np.median(err) < 1e-6
    np.testing.assert_allclose(under, ref_under, atol=1e-5)
    # the base-height reward's ground: the scan's mean, float32 sums of 187 terms
    np.testing.assert_allclose(mean, ref.mean(axis=1), atol=2e-5)
    assert np.max(np.abs(ref.mean(axis=1) - ref_under)) > 0.02  # a case where the two grounds differ
    # the scan sees real relief, not a flat field
    assert np.ptp(ref) > 0.5 and np.sum(np.ptp(ref, axis=1) > 0.02) >= n // 2


def test_terrain_heights_base_only(terrain, device):
    """With no offsets only the height under the base is written; a scan mean is then refused."""
    grid, mjm = terrain
    base_pos = np.array([[3.3, 4.1, 0.4], [12.2, 20.7, 0.4], [-0.5, 30.0, 0.4]], F32)  # last: off the field

    def base_only(under, *mean):
        terrain_heights(
            _hfield(mjm),
            wp.zeros(0, dtype=wp.vec2),
            wp.array(base_pos, dtype=wp.vec3),
            wp.zeros(3, dtype=float),
            wp.zeros((3, 0), dtype=float),
            under,
            *mean,
        )

    with wp.ScopedDevice(device):
        under = wp.zeros(3, dtype=float)
        base_only(under)
        ref = grid.height_at(base_pos[:, 0].astype(np.float64), base_pos[:, 1].astype(np.float64))
        np.testing.assert_allclose(under.numpy(), ref, atol=1e-5)
        with pytest.raises(ValueError, match="scan_mean_out"):
            base_only(under, wp.zeros(3, dtype=float))
