"""Terminations, episode logs, resets and end-of-step bookkeeping against numpy references."""

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import warp as wp

from assets import go2
from kernels.observations import HeightField
from kernels.resets import (
    InitParams,
    advance_step,
    check_terminations,
    leg_chains,
    legs_from_model,
    log_finished_episodes,
    record_capacity_use,
    reset_robots,
)
from terrains.grid import GridConfig, build_grid
from terrains.mujoco_scene import add_terrain

F32 = np.float32
MAX_STEPS = 1000
MAX_TILT = 1.0  # rad
MIN_HEIGHT = 0.12
# The env's split of MuJoCo Warp's overflow bits (gimwarp/env.py)
FATAL = int(
    mjw.OverflowType.NEFC | mjw.OverflowType.NJMAX_NNZ | mjw.OverflowType.HFIELD | mjw.OverflowType.CCD
)
GLOBAL = int(mjw.OverflowType.BROADPHASE | mjw.OverflowType.NARROWPHASE)

# One env per case: (name, field overrides). Every other env is upright, 0.3 m above its terrain.
CASES = [
    ("nominal", {}),
    ("tilt_below_limit", {"tilt": 0.95 * MAX_TILT}),
    ("tilt_beyond_limit", {"tilt": 1.05 * MAX_TILT}),
    ("upside_down", {"tilt": np.pi}),
    ("base_contact", {"base_contact": 1}),
    ("low_base", {"clearance": 0.9 * MIN_HEIGHT}),
    ("base_just_high_enough", {"clearance": 1.1 * MIN_HEIGHT}),
    ("below_terrain", {"clearance": -0.05}),
    # at the foot of a flight: the scan's mean raised by the treads ahead, the point under the base right
    ("stair_foot", {"mean_offset": 0.25}),
    # over a riser: the point under the base on the upper tread, the mean right
    ("over_riser", {"clearance": 0.05, "mean_offset": -0.25}),
    ("low_on_both", {"clearance": 0.9 * MIN_HEIGHT, "mean_offset": 0.01}),
    ("diverged", {"diverged": 1}),
    ("fatal_overflow", {"overflow": int(mjw.OverflowType.NEFC)}),
    ("fatal_overflow_hfield", {"overflow": int(mjw.OverflowType.HFIELD)}),
    ("other_overflow", {"overflow": int(mjw.OverflowType.ITERATIONS)}),
    ("time_out", {"episode_step": MAX_STEPS - 1}),
    ("past_time_out", {"episode_step": MAX_STEPS + 3}),
    ("one_before_time_out", {"episode_step": MAX_STEPS - 2}),
    ("time_out_and_fell", {"episode_step": MAX_STEPS - 1, "tilt": 2.0}),
    ("time_out_and_diverged", {"episode_step": MAX_STEPS - 1, "diverged": 1}),
]
TERMINATED = {
    "tilt_beyond_limit",
    "upside_down",
    "base_contact",
    "low_base",
    "below_terrain",
    "low_on_both",
    "diverged",
    "fatal_overflow",
    "fatal_overflow_hfield",
    "time_out_and_fell",
    "time_out_and_diverged",
}
TIMED_OUT = {"time_out", "past_time_out"}


def _termination_inputs(rng):
    n = len(CASES)
    x = {
        "base_contact": np.zeros(n, np.int32),
        "projected_gravity": np.zeros((n, 3), F32),
        "base_pos": np.zeros((n, 3), F32),
        "terrain_height": rng.uniform(-1, 2, n).astype(F32),
        "terrain_mean": np.zeros(n, F32),
        "diverged": np.zeros(n, np.int32),
        "episode_step": rng.integers(0, MAX_STEPS // 2, n).astype(np.int32),
        "overflow": np.zeros(n, np.int32),
    }
    for w, (_, c) in enumerate(CASES):
        tilt = c.get("tilt", 0.0)
        yaw = rng.uniform(-np.pi, np.pi)
        x["projected_gravity"][w] = [np.sin(tilt) * np.cos(yaw), np.sin(tilt) * np.sin(yaw), -np.cos(tilt)]
        x["base_pos"][w] = [*rng.uniform(-5, 5, 2), x["terrain_height"][w] + c.get("clearance", 0.3)]
        x["terrain_mean"][w] = x["terrain_height"][w] + c.get("mean_offset", 0.0)
        for k in ("base_contact", "diverged", "overflow", "episode_step"):
            if k in c:
                x[k][w] = c[k]
    return x


def _check(x, counters, terminate_on_base_contact=True):
    n = len(CASES)
    a = {
        k: wp.array(v, dtype=wp.vec3 if v.ndim == 2 else int if v.dtype == np.int32 else float)
        for k, v in x.items()
    }
    done, time_out, terminated = (wp.full(n, 7, dtype=int) for _ in range(3))
    counters = wp.array(counters, dtype=int)
    check_terminations(
        MAX_STEPS,
        terminate_on_base_contact,
        float(np.cos(MAX_TILT)),
        MIN_HEIGHT,
        FATAL,
        GLOBAL,
        a["base_contact"],
        a["projected_gravity"],
        a["base_pos"],
        a["terrain_height"],
        a["terrain_mean"],
        a["diverged"],
        a["episode_step"],
        a["overflow"],
        done,
        time_out,
        terminated,
        counters,
    )
    return {
        "done": done.numpy(),
        "time_out": time_out.numpy(),
        "terminated": terminated.numpy(),
        "counters": counters.numpy(),
        "episode_step": a["episode_step"].numpy(),
        "overflow": a["overflow"].numpy(),
    }


def test_check_terminations_each_cause(device):
    rng = np.random.default_rng(0)
    x = _termination_inputs(rng)
    with wp.ScopedDevice(device):
        out = _check(x, [5, 6, 7])
    names = [name for name, _ in CASES]
    expect_term = np.array([name in TERMINATED for name in names], np.int32)
    expect_to = np.array([name in TIMED_OUT for name in names], np.int32)
    for w, name in enumerate(names):
        assert out["terminated"][w] == expect_term[w], name
        assert out["time_out"][w] == expect_to[w], name
        assert out["done"][w] == (expect_term[w] | expect_to[w]), name
    np.testing.assert_array_equal(out["episode_step"], x["episode_step"] + 1)
    np.testing.assert_array_equal(out["overflow"], 0)  # read and cleared, fatal or not
    # [diverged-state resets, overflow resets, contact-buffer-full events] on top of the old values
    np.testing.assert_array_equal(out["counters"], [5 + 2, 6 + 2, 7])


def test_base_contact_termination_switch(device):
    x = _termination_inputs(np.random.default_rng(1))
    w = [name for name, _ in CASES].index("base_contact")
    with wp.ScopedDevice(device):
        off = _check(x, [0, 0, 0], terminate_on_base_contact=False)
        on = _check(x, [0, 0, 0])
    assert on["terminated"][w] == 1 and on["done"][w] == 1
    assert off["terminated"][w] == 0 and off["done"][w] == 0 and off["time_out"][w] == 0
    others = np.arange(len(CASES)) != w
    for k in ("done", "time_out", "terminated"):
        np.testing.assert_array_equal(off[k][others], on[k][others])


def test_global_overflow_counted_once_and_not_reset(device):
    """nacon > naconmax raises BROADPHASE/NARROWPHASE in every world: one count, no resets."""
    rng = np.random.default_rng(2)
    plain = _termination_inputs(rng)
    everywhere = {k: v.copy() for k, v in plain.items()}
    everywhere["overflow"] |= int(mjw.OverflowType.NARROWPHASE)
    with wp.ScopedDevice(device):
        a = _check(plain, [0, 0, 0])
        b = _check(everywhere, [0, 0, 0])
        c = _check(everywhere, b["counters"])
    for k in ("done", "time_out", "terminated"):
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(b["overflow"], 0)
    np.testing.assert_array_equal(b["counters"], a["counters"] + [0, 0, 1])
    np.testing.assert_array_equal(c["counters"], a["counters"] * 2 + [0, 0, 2])


def test_record_capacity_use_keeps_the_peaks(device):
    rng = np.random.default_rng(5)
    peaks = np.zeros(2, dtype=np.int32)
    with wp.ScopedDevice(device):
        peak = wp.zeros(2, dtype=int)
        for _ in range(4):
            nefc = rng.integers(0, 120, size=37).astype(np.int32)
            nacon = rng.integers(0, 500, size=1).astype(np.int32)
            record_capacity_use(wp.array(nefc, dtype=int), wp.array(nacon, dtype=int), peak)
            peaks = np.maximum(peaks, [nefc.max(), nacon[0]])
            np.testing.assert_array_equal(peak.numpy(), peaks)


def test_log_finished_episodes(device):
    rng = np.random.default_rng(3)
    n, nterm = 40, 13
    sums = rng.normal(size=(n, nterm)).astype(F32)
    done = (rng.random(n) < 0.4).astype(np.int32)
    steps = rng.integers(1, 1000, n).astype(np.int32)
    log_sums0 = rng.normal(size=nterm).astype(F32)
    with wp.ScopedDevice(device):
        episode_sums = wp.array(sums)
        log_sums = wp.array(log_sums0)
        log_counts = wp.array([3, 500], dtype=int)
        log_finished_episodes(wp.array(done), wp.array(steps), episode_sums, log_sums, log_counts)
        after = episode_sums.numpy()
        np.testing.assert_allclose(
            log_sums.numpy(), log_sums0 + sums[done == 1].astype(np.float64).sum(0), rtol=1e-5, atol=1e-5
        )
        np.testing.assert_array_equal(log_counts.numpy(), [3 + done.sum(), 500 + steps[done == 1].sum()])
    np.testing.assert_array_equal(after[done == 1], 0.0)
    np.testing.assert_array_equal(after[done == 0], sums[done == 0])
    assert 0 < done.sum() < n


# ------------------------------------------------------------------------------------------------
# Resets


@pytest.fixture(scope="module")
def terrain(device):
    cfg = GridConfig(
        rows=2, cols=2, border=1.0, resolution=0.1, seed=4, proportions={"rough_slope": 0.5, "discrete": 0.5}
    )
    grid = build_grid(cfg)
    spec = mujoco.MjSpec()
    add_terrain(spec, grid)
    m = spec.compile()
    h = HeightField()
    h.data = wp.array(m.hfield_data, dtype=float, device=device)
    h.adr, h.nrow, h.ncol = int(m.hfield_adr[0]), int(m.hfield_nrow[0]), int(m.hfield_ncol[0])
    h.size = wp.vec4(*m.hfield_size[0])
    h.pos = wp.vec3(*m.geom_pos[0])
    return grid, m, h


@pytest.fixture(scope="module")
def go2_model():
    return mujoco.MjModel.from_xml_path(str(go2.GO2_XML))


N = 24
INIT = {
    "xy_range": 1.5,
    "random_yaw": 1,
    "vel_range": 0.5,
    "spawn_height": 0.35,
    "joint_scale_low": 0.5,
    "joint_scale_high": 2.0,  # wide enough that calf angles clip at both limits
    "foot_radius": 0.022,
    "foot_clearance": 0.02,
}
BUFFERS = (
    "qpos",
    "qvel",
    "qacc_warmstart",
    "ctrl",
    "xfrc_applied",
    "action",
    "action_prev",
    "action_prev2",
    "joint_vel_prev",
    "force",
    "episode_step",
    "just_reset",
)


def _init(**overrides) -> InitParams:
    p = InitParams()
    for k, v in {**INIT, **overrides}.items():
        setattr(p, k, v)
    return p


def _garbage(rng, mjm) -> dict[str, np.ndarray]:
    """Every output buffer filled with non-zero values, so writes and non-writes both show."""
    return {
        "qpos": rng.normal(size=(N, mjm.nq)).astype(F32),
        "qvel": rng.normal(size=(N, mjm.nv)).astype(F32),
        "qacc_warmstart": rng.normal(size=(N, mjm.nv)).astype(F32),
        "ctrl": rng.normal(size=(N, mjm.nu)).astype(F32),
        "xfrc_applied": rng.normal(size=(N, mjm.nbody, 6)).astype(F32),
        "action": rng.normal(size=(N, 12)).astype(F32),
        "action_prev": rng.normal(size=(N, 12)).astype(F32),
        "action_prev2": rng.normal(size=(N, 12)).astype(F32),
        "joint_vel_prev": rng.normal(size=(N, 12)).astype(F32),
        "force": rng.normal(size=(N, 3)).astype(F32),
        "episode_step": rng.integers(1, 500, N).astype(np.int32),
        "just_reset": np.zeros(N, np.int32),
    }


def _reset(terrain_hf, go2m, origins, done, buffers, init, seed=11, step=42):
    dtypes = {"xfrc_applied": wp.spatial_vector, "force": wp.vec3, "episode_step": int, "just_reset": int}
    out = {k: wp.array(buffers[k], dtype=dtypes.get(k, float)) for k in BUFFERS}
    lo, hi = go2m.jnt_range[1:, 0].astype(F32), go2m.jnt_range[1:, 1].astype(F32)
    chains, _ = legs_from_model(go2m, go2.FOOT_GEOMS)
    reset_robots(
        seed,
        wp.array([step], dtype=int),
        wp.array(done),
        init,
        leg_chains(chains),
        terrain_hf,
        wp.array(origins, dtype=wp.vec3),
        wp.array(go2.DEFAULT_JOINT_POS.astype(F32)),
        wp.array(lo),
        wp.array(hi),
        *out.values(),
    )
    return {k: v.numpy().copy() for k, v in out.items()}


def _origins(grid, rng) -> np.ndarray:
    """Tile origins, with a few raised above the terrain (a platform) and sunk below it."""
    tiles = grid.origins.reshape(-1, 3)
    o = tiles[rng.integers(0, len(tiles), N)].astype(F32)
    o[0:3, 2] = 2.0
    o[3:6, 2] = -3.0
    return o


def _height_for_feet(go2m, grid, qpos) -> np.ndarray:
    """C MuJoCo's forward kinematics of each drawn pose with the base at z = 0: the base height at
    which the lowest foot sphere is foot_clearance above the terrain under its centre."""
    data = mujoco.MjData(go2m)
    feet = [go2m.geom(name).id for name in go2.FOOT_GEOMS]
    out = []
    for q in qpos:
        data.qpos[:] = q
        data.qpos[2] = 0.0
        mujoco.mj_kinematics(go2m, data)
        p = data.geom_xpos[feet]
        under = grid.height_at(p[:, 0], p[:, 1])
        out.append(np.max(under + INIT["foot_radius"] + INIT["foot_clearance"] - p[:, 2]))
    return np.array(out)


def test_legs_from_model_reads_the_go2_chains(go2_model):
    chains, radius = legs_from_model(go2_model, go2.FOOT_GEOMS)
    assert radius == pytest.approx(0.022)
    assert chains["offset"].shape == (4, 4, 3) and chains["axis"].shape == (4, 3, 3)
    # every leg: hip about x, thigh and calf about y; joints in the policy order
    np.testing.assert_array_equal(chains["axis"][:, 0], np.tile([1, 0, 0], (4, 1)))
    np.testing.assert_array_equal(chains["axis"][:, 1:], np.tile([0, 1, 0], (4, 2, 1)))
    assert sorted(chains["joint"].ravel().tolist()) == list(range(12))
    rotated = mujoco.MjModel.from_xml_path(str(go2.GO2_XML))
    rotated.body_quat[rotated.body("FL_calf").id] = (0.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="FL_calf"):
        legs_from_model(rotated, go2.FOOT_GEOMS)


def test_reset_robots_only_done_envs(terrain, go2_model, device):
    grid, _, hf = terrain
    rng = np.random.default_rng(5)
    origins = _origins(grid, rng)
    done = (rng.random(N) < 0.5).astype(np.int32)
    done[[0, 3]] = 1  # a raised and a sunk origin among the resets
    before = _garbage(rng, go2_model)
    init = _init()
    with wp.ScopedDevice(device):
        after = _reset(hf, go2_model, origins, done, before, init)
    keep, new = done == 0, done == 1
    for k in BUFFERS:
        np.testing.assert_array_equal(after[k][keep], before[k][keep], err_msg=k)  # bit-identical
    q, v = after["qpos"][new].astype(np.float64), after["qvel"][new]
    o = origins[new].astype(np.float64)
    r = INIT["xy_range"]
    assert np.all(np.abs(q[:, :2] - o[:, :2]) <= r * (1 + 1e-6))
    assert np.abs(q[:, :2] - o[:, :2]).max() > 0.5 * r
    ground = grid.height_at(q[:, 0], q[:, 1])
    by_base = np.maximum(ground, o[:, 2]) + INIT["spawn_height"]
    by_feet = _height_for_feet(go2_model, grid, q)
    np.testing.assert_allclose(q[:, 2], np.maximum(by_base, by_feet), atol=1e-5)
    raised = np.maximum(ground, o[:, 2]) == o[:, 2]
    assert raised.any() and not raised.all()  # both sides of the max are exercised
    lifted = by_feet > by_base
    assert lifted.any() and not lifted.all()
    # orientation: a unit quaternion (w, x, y, z) about z only; yaws spread over (-pi, pi)
    quat = q[:, 3:7]
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(quat[:, 1:3], 0.0)
    yaw = 2 * np.arctan2(quat[:, 3], quat[:, 0])
    assert np.ptp(np.angle(np.exp(1j * yaw))) > np.pi
    # joints: q0 x U(low, high), clipped to the joint range
    q0 = go2.DEFAULT_JOINT_POS
    lo, hi = go2_model.jnt_range[1:, 0].astype(F32), go2_model.jnt_range[1:, 1].astype(F32)
    joints = after["qpos"][new][:, 7:]
    assert np.all(joints >= lo) and np.all(joints <= hi)
    clipped = (joints == lo) | (joints == hi)
    ratio = joints / q0
    free = ~clipped
    assert np.all(ratio[free] >= INIT["joint_scale_low"] - 1e-6)
    assert np.all(ratio[free] <= INIT["joint_scale_high"] + 1e-6)
    assert np.any(joints == lo) and np.any(joints == hi) and free.sum() > clipped.sum()
    # velocities: base U(-v, v), joints at rest
    assert np.all(np.abs(v[:, :6]) <= INIT["vel_range"]) and np.abs(v[:, :6]).max() > 0.3
    np.testing.assert_array_equal(v[:, 6:], 0.0)
    for k in ("qacc_warmstart", "ctrl", "xfrc_applied", "action", "action_prev", "action_prev2"):
        np.testing.assert_array_equal(after[k][new], 0.0, err_msg=k)
    for k in ("joint_vel_prev", "force", "episode_step"):
        np.testing.assert_array_equal(after[k][new], 0, err_msg=k)
    np.testing.assert_array_equal(after["just_reset"][new], 1)
    # different envs draw differently
    assert len(np.unique(q[:, 0] - o[:, 0])) == new.sum()


def test_reset_robots_deterministic_and_without_yaw(terrain, go2_model, device):
    grid, _, hf = terrain
    rng = np.random.default_rng(6)
    origins = _origins(grid, rng)
    done = np.ones(N, np.int32)
    before = _garbage(rng, go2_model)
    with wp.ScopedDevice(device):
        a = _reset(hf, go2_model, origins, done, before, _init(), step=7)
        b = _reset(hf, go2_model, origins, done, before, _init(), step=7)
        c = _reset(hf, go2_model, origins, done, before, _init(), step=8)
        d = _reset(hf, go2_model, origins, done, before, _init(), step=7, seed=12)
        flat = _reset(hf, go2_model, origins, done, before, _init(random_yaw=0), step=7)
    for k in BUFFERS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for other in (c, d):
        assert np.all(a["qpos"][:, 0] != other["qpos"][:, 0])
        assert np.all(a["qvel"][:, :6] != other["qvel"][:, :6])
    np.testing.assert_array_equal(flat["qpos"][:, 3:7], np.tile([1.0, 0, 0, 0], (N, 1)))


def test_advance_step(device):
    rng = np.random.default_rng(7)
    n = 9
    x = {k: rng.normal(size=(n, 12)).astype(F32) for k in ("action", "joint_vel", "prev", "prev2", "jv_prev")}
    with wp.ScopedDevice(device):
        prev, prev2, jv_prev = wp.array(x["prev"]), wp.array(x["prev2"]), wp.array(x["jv_prev"])
        just_reset = wp.array(rng.integers(0, 2, n).astype(np.int32))
        step = wp.array([41], dtype=int)
        advance_step(wp.array(x["action"]), wp.array(x["joint_vel"]), prev, prev2, jv_prev, just_reset, step)
        np.testing.assert_array_equal(prev2.numpy(), x["prev"])
        np.testing.assert_array_equal(prev.numpy(), x["action"])
        np.testing.assert_array_equal(jv_prev.numpy(), x["joint_vel"])
        np.testing.assert_array_equal(just_reset.numpy(), 0)
        assert step.numpy()[0] == 42
        advance_step(wp.array(x["prev2"]), wp.array(x["joint_vel"]), prev, prev2, jv_prev, just_reset, step)
        np.testing.assert_array_equal(prev2.numpy(), x["action"])
        np.testing.assert_array_equal(prev.numpy(), x["prev2"])
        assert step.numpy()[0] == 43
