"""PD torque kernel against a numpy reference."""

import numpy as np
import warp as wp

from kernels.control import pd_torque


def _reference(substep, action, action_prev, delay, kp, kd, strength, q, qd, q0, scale, limit):
    a = np.where((substep < delay)[:, None], action_prev, action)
    tau = strength * (kp * (q0 + scale * a - q) - kd * qd)
    return np.clip(tau, -limit, limit)


def test_pd_torque_matches_numpy(device):
    rng = np.random.default_rng(0)
    n, nj = 7, 12
    f = np.float32
    q0 = rng.uniform(-1, 1, nj).astype(f)
    limit = np.array([23.7, 23.7, 45.43] * 4, dtype=f)
    action = rng.uniform(-8, 8, (n, nj)).astype(f)  # large enough that some torques clip
    action_prev = rng.uniform(-1, 1, (n, nj)).astype(f)
    delay = rng.integers(0, 4, n).astype(np.int32)
    kp = (20 * rng.uniform(0.9, 1.1, (n, nj))).astype(f)
    kd = (0.5 * rng.uniform(0.9, 1.1, (n, nj))).astype(f)
    strength = rng.uniform(0.9, 1.1, (n, nj)).astype(f)
    qpos = rng.uniform(-1, 1, (n, 19)).astype(f)
    qvel = rng.uniform(-10, 10, (n, 18)).astype(f)
    with wp.ScopedDevice(device):
        arrs = [wp.array(x) for x in (q0, limit, action, action_prev, delay, kp, kd, strength, qpos, qvel)]
        ctrl = wp.zeros((n, nj), dtype=float)
        clipped_any = False
        for substep in range(4):
            pd_torque(substep, 7, 6, 0.25, *arrs, ctrl)
            ref = _reference(
                substep,
                action,
                action_prev,
                delay,
                kp,
                kd,
                strength,
                qpos[:, 7:],
                qvel[:, 6:],
                q0,
                f(0.25),
                limit,
            )
            np.testing.assert_allclose(ctrl.numpy(), ref, rtol=1e-5, atol=1e-4)
            clipped_any |= bool(np.any(np.abs(ref) == limit))
        assert clipped_any, "test inputs should exercise the torque clipping"
