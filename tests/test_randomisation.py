"""Domain randomisation kernels: start-up model rows, per-reset actuation draws, disturbances."""

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import warp as wp

from assets import go2
from kernels.randomisation import ActuationRanges, apply_disturbances, randomise_model, resample_actuation

F32 = np.float32
FRICTION = (0.2, 1.25)
PAYLOAD = (-1.0, 3.0)
COM = (-0.05, 0.05)


@pytest.fixture(scope="module")
def mjm() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(go2.GO2_XML))


def _randomised_model(mjm, n, seed):
    """A MuJoCo Warp model batched as the env batches it, randomised; (friction, mass, ipos) rows."""
    m = mjw.put_model(mjm, batch_sizes={"geom_friction": n, "body_mass": n, "body_ipos": n})
    base = mjm.body(go2.BASE_BODY).id
    robot = np.array([g for g in range(mjm.ngeom) if mjm.geom_bodyid[g] != 0], dtype=np.int32)
    randomise_model(
        seed,
        base,
        wp.array(robot, dtype=int),
        FRICTION,
        PAYLOAD,
        COM,
        float(mjm.body_mass[base]),
        wp.vec3(*mjm.body_ipos[base]),
        m.geom_friction,
        m.body_mass,
        m.body_ipos,
    )
    return m.geom_friction.numpy(), m.body_mass.numpy(), m.body_ipos.numpy(), robot


def test_randomise_model(mjm, device):
    n = 64
    with wp.ScopedDevice(device):
        friction, mass, ipos, robot = _randomised_model(mjm, n, seed=3)
        again = _randomised_model(mjm, n, seed=3)
        other = _randomised_model(mjm, n, seed=4)
    base = mjm.body(go2.BASE_BODY).id
    assert friction.shape == (n, mjm.ngeom, 3) and mass.shape == (n, mjm.nbody)
    world_geoms = np.array([g for g in range(mjm.ngeom) if mjm.geom_bodyid[g] == 0])
    assert len(world_geoms) > 0 and len(robot) == 13  # the floor; base box, 4 feet, 8 leg capsules
    nominal_f = mjm.geom_friction.astype(F32)
    # robot geoms: sliding friction in range, one draw per env for all of them; torsional, rolling kept
    mu = friction[:, robot, 0]
    assert np.all(mu >= FRICTION[0]) and np.all(mu <= FRICTION[1])
    np.testing.assert_array_equal(mu, np.broadcast_to(mu[:, :1], mu.shape))
    assert len(np.unique(mu[:, 0])) == n
    assert mu[:, 0].min() < 0.4 and mu[:, 0].max() > 1.05  # spread over the range
    np.testing.assert_array_equal(
        friction[:, robot, 1:], np.broadcast_to(nominal_f[robot, 1:], (n, len(robot), 2))
    )
    np.testing.assert_array_equal(
        friction[:, world_geoms], np.broadcast_to(nominal_f[world_geoms], (n, *nominal_f[world_geoms].shape))
    )
    # base mass = nominal + payload; every other body nominal
    payload = mass[:, base].astype(np.float64) - mjm.body_mass[base]
    assert np.all(payload >= PAYLOAD[0] - 1e-5) and np.all(payload <= PAYLOAD[1] + 1e-5)
    assert payload.min() < -0.5 and payload.max() > 2.5
    others = np.arange(mjm.nbody) != base
    np.testing.assert_array_equal(
        mass[:, others], np.broadcast_to(mjm.body_mass[others].astype(F32), (n, others.sum()))
    )
    # base COM = nominal + U(-offset, offset) per axis; every other body nominal
    offset = ipos[:, base].astype(np.float64) - mjm.body_ipos[base]
    assert np.all(np.abs(offset) <= COM[1] + 1e-6) and np.abs(offset).max() > 0.04
    assert len(np.unique(offset[:, 0])) == n
    np.testing.assert_array_equal(
        ipos[:, others], np.broadcast_to(mjm.body_ipos[others].astype(F32), (n, others.sum(), 3))
    )
    # the three draws are not the same number
    assert not np.allclose(offset[:, 0], offset[:, 1])
    # deterministic for the seed, another seed differs
    for a, b in zip((friction, mass, ipos), again[:3], strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.all(other[0][:, robot[0], 0] != mu[:, 0])


def _ranges() -> ActuationRanges:
    r = ActuationRanges()
    r.kp, r.kd = 20.0, 0.5
    r.kp_low, r.kp_high = 0.9, 1.1
    r.kd_low, r.kd_high = 0.8, 1.25
    r.strength_low, r.strength_high = 0.85, 1.05
    r.max_delay = 3
    return r


def _resample(done, before, step=5, seed=1):
    kp, kd, strength = (wp.array(before[k]) for k in ("kp", "kd", "strength"))
    delay = wp.array(before["delay"])
    resample_actuation(seed, wp.array([step], dtype=int), wp.array(done), _ranges(), kp, kd, strength, delay)
    return {"kp": kp.numpy(), "kd": kd.numpy(), "strength": strength.numpy(), "delay": delay.numpy()}


def test_resample_actuation(device):
    n = 400
    rng = np.random.default_rng(0)
    done = (rng.random(n) < 0.5).astype(np.int32)
    before = {
        "kp": rng.normal(size=(n, 12)).astype(F32),
        "kd": rng.normal(size=(n, 12)).astype(F32),
        "strength": rng.normal(size=(n, 12)).astype(F32),
        "delay": np.full(n, -1, np.int32),
    }
    with wp.ScopedDevice(device):
        out = _resample(done, before)
        again = _resample(done, before)
        later = _resample(done, before, step=6)
    keep, new = done == 0, done == 1
    for k in before:
        np.testing.assert_array_equal(out[k][keep], before[k][keep], err_msg=k)
        np.testing.assert_array_equal(out[k], again[k], err_msg=k)
    r = _ranges()
    for k, (nominal, lo, hi) in {
        "kp": (r.kp, r.kp_low, r.kp_high),
        "kd": (r.kd, r.kd_low, r.kd_high),
        "strength": (1.0, r.strength_low, r.strength_high),
    }.items():
        x = out[k][new].astype(np.float64) / nominal
        assert np.all(x >= lo - 1e-6) and np.all(x <= hi + 1e-6), k
        assert x.min() < lo + 0.02 * (hi - lo) and x.max() > hi - 0.02 * (hi - lo), k
        assert len(np.unique(out[k][new])) > 0.99 * out[k][new].size, k  # per joint and per env
        assert np.all(later[k][new] != out[k][new]), k
    delay = out["delay"][new]
    assert set(np.unique(delay)) == {0, 1, 2, 3}
    counts = np.bincount(delay, minlength=4)
    assert counts.min() > 0.15 * new.sum()  # roughly uniform


def _disturb(
    episode_step, qvel, force, xfrc, push_interval, push_max, force_interval, force_max, step=9, qpos=None
):
    n = len(episode_step)
    if qpos is None:
        qpos = np.zeros((n, NQ), F32)
        qpos[:, 3] = 1.0  # upright: base frame = world frame
    q, f, x = wp.array(qvel), wp.array(force, dtype=wp.vec3), wp.array(xfrc, dtype=wp.spatial_vector)
    apply_disturbances(
        2,
        wp.array([step], dtype=int),
        wp.array(episode_step),
        BASE,
        push_interval,
        push_max,
        force_interval,
        force_max,
        wp.array(qpos),
        q,
        f,
        x,
    )
    return q.numpy(), f.numpy(), x.numpy()


BASE, NBODY, NQ, NV = 1, 17, 19, 18


def _rotate(qpos: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v (n, 3) from the base frame to the world by the free joint's quaternion (w, x, y, z), in
    float64 via the rotation matrix (an independent route from Warp's quat_rotate)."""
    w, x, y, z = (qpos[:, k].astype(np.float64) for k in range(3, 7))
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return np.einsum("nij,nj->ni", R, v)


def test_apply_disturbances(device):
    push, force_every = 50, 8
    # episode steps: 0 (a reset just happened), pushes at 50 and 100, force draws at multiples of 8
    steps = np.array([0, 1, 7, 8, 16, 49, 50, 51, 100, 200, 23, 24] * 4, np.int32)
    n = len(steps)
    rng = np.random.default_rng(1)
    qvel = rng.normal(size=(n, NV)).astype(F32)
    force = rng.normal(size=(n, 3)).astype(F32)
    xfrc = rng.normal(size=(n, NBODY, 6)).astype(F32)
    with wp.ScopedDevice(device):
        q, f, x = _disturb(steps, qvel, force, xfrc, push, 1.0, force_every, 30.0)
        q_later, f_later, _ = _disturb(steps, qvel, force, xfrc, push, 1.0, force_every, 30.0, step=10)
        q_off, f_off, x_off = _disturb(steps, qvel, force, xfrc, 0, 1.0, force_every, 0.0)
    pushed = (steps > 0) & (steps % push == 0)
    drawn = steps % force_every == 0
    assert pushed.sum() == 12 and drawn.sum() == 20
    # pushes: base xy velocity set to U(-max, max), nothing else in qvel
    np.testing.assert_array_equal(q[~pushed], qvel[~pushed])
    np.testing.assert_array_equal(q[pushed][:, 2:], qvel[pushed][:, 2:])
    assert np.all(np.abs(q[pushed][:, :2]) <= 1.0) and np.all(q[pushed][:, :2] != qvel[pushed][:, :2])
    assert len(np.unique(q[pushed][:, 0])) == pushed.sum()
    assert np.all(q_later[pushed][:, :2] != q[pushed][:, :2])  # a new draw at another step
    # force: redrawn at multiples of the interval (from episode step 0), held in between
    np.testing.assert_array_equal(f[~drawn], force[~drawn])
    assert np.all(np.abs(f[drawn]) <= 30.0) and np.abs(f[drawn]).max() > 20.0
    assert len(np.unique(f[drawn][:, 0])) == drawn.sum()
    assert np.all(f_later[drawn] != f[drawn])
    # xfrc_applied of the base = (force; zero torque) in every env (upright: the frames agree),
    # drawn or held; other bodies untouched
    np.testing.assert_array_equal(x[:, BASE, :3], f)
    np.testing.assert_array_equal(x[:, BASE, 3:], 0.0)
    others = np.arange(NBODY) != BASE
    np.testing.assert_array_equal(x[:, others], xfrc[:, others])
    # 0 switches each off
    np.testing.assert_array_equal(q_off, qvel)
    np.testing.assert_array_equal(f_off, force)
    np.testing.assert_array_equal(x_off, xfrc)


def test_apply_disturbances_force_held_over_an_episode(device):
    """Stepping one env's clock through 3 intervals: the force changes exactly at multiples of 8."""
    n, every = 3, 8
    qvel = np.zeros((n, NV), F32)
    force = np.zeros((n, 3), F32)
    xfrc = np.zeros((n, NBODY, 6), F32)
    seen = []
    with wp.ScopedDevice(device):
        for t in range(3 * every + 1):
            qvel, force, xfrc = _disturb(
                np.full(n, t, np.int32), qvel, force, xfrc, 0, 1.0, every, 30.0, step=100 + t
            )
            seen.append(force.copy())
            np.testing.assert_array_equal(xfrc[:, BASE, :3], force)
    seen = np.array(seen)
    assert np.all(seen[0] != 0.0)  # drawn at episode step 0 already
    changed = np.any(seen[1:] != seen[:-1], axis=(1, 2))
    np.testing.assert_array_equal(np.flatnonzero(changed) + 1, [8, 16, 24])


def test_disturbance_force_is_held_in_the_base_frame(device):
    """The force is drawn and held in the base frame (the critic's frame); xfrc_applied gets it in
    the world frame, rotated by each env's current orientation on every call, drawn or held."""
    n, every = 16, 8
    rng = np.random.default_rng(4)
    qpos = rng.normal(size=(n, NQ)).astype(F32)
    quat = rng.normal(size=(n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    force = rng.normal(size=(n, 3)).astype(F32)
    steps = np.array([0, 3] * (n // 2), np.int32)  # half drawn now, half held
    with wp.ScopedDevice(device):
        _, f, x = _disturb(
            steps, np.zeros((n, NV), F32), force, np.zeros((n, NBODY, 6), F32), 0, 1.0, every, 30.0, qpos=qpos
        )
        turned = qpos.copy()
        turned[:, 3:7] = np.roll(qpos[:, 3:7], 1, axis=0)  # the bases turn; the force stays put
        _, f2, x2 = _disturb(
            np.full(n, 3, np.int32), np.zeros((n, NV), F32), f, x, 0, 1.0, every, 30.0, qpos=turned
        )
    np.testing.assert_array_equal(f[1::2], force[1::2])  # held, in the base frame
    np.testing.assert_allclose(x[:, BASE, :3], _rotate(qpos, f), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(f2, f)
    np.testing.assert_allclose(x2[:, BASE, :3], _rotate(turned, f), rtol=1e-5, atol=1e-5)
    assert np.abs(x2[:, BASE, :3] - x[:, BASE, :3]).max() > 1.0
