"""Reward kernel against an independent float64 numpy reference, hand-computed cases, episode sums."""

import numpy as np
import pytest
import warp as wp

from kernels.rewards import NUM_TERMS, REWARD_TERMS, compute_rewards, reward_scales

N = 64
NJ = 12
DT = 0.02
PARAMS = {
    "tracking_sigma": 0.25,
    "dt": DT,
    "base_height_target": 0.30,
    "clearance_target": -0.20,
    "only_positive": False,
}
# Go2-like soft limits (hip, thigh, calf per leg), narrowed as legged_gym's soft_dof_pos_limit does.
SOFT_LOWER = np.tile([-0.95, -1.4, -2.6], 4).astype(np.float32)
SOFT_UPPER = np.tile([0.95, 3.3, -0.9], 4).astype(np.float32)
# The published HIMloco weights plus the two Go2 additions; several left at 0 below on purpose.
WEIGHTS = {
    "tracking_lin_vel": 1.0,
    "tracking_ang_vel": 0.5,
    "lin_vel_z": -2.0,
    "ang_vel_xy": -0.05,
    "orientation": -0.2,
    "dof_acc": -2.5e-7,
    "joint_power": -2e-5,
    "base_height": -1.0,
    "foot_clearance": -0.01,
    "action_rate": -0.01,
    "smoothness": -0.01,
    "collision": -1.0,
    "dof_pos_limits": -10.0,
}
INPUTS = (
    "command",
    "base_pos",
    "base_quat",
    "base_lin_vel",
    "base_ang_vel",
    "projected_gravity",
    "terrain_height",
    "joint_pos",
    "joint_vel",
    "joint_vel_prev",
    "joint_torque",
    "foot_pos",
    "foot_vel",
    "leg_contact",
    "action",
    "action_prev",
    "action_prev2",
    "diverged",
)


def _rotation_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """(n, 3, 3) body-to-world rotations of unit (x, y, z, w) quaternions."""
    x, y, z, w = (quat_xyzw[:, i].astype(np.float64) for i in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _random_state(rng: np.random.Generator, n: int = N) -> dict[str, np.ndarray]:
    f = np.float32
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    rot = _rotation_matrix(quat)
    base_pos = np.concatenate([rng.uniform(-5, 5, (n, 2)), rng.uniform(0.1, 0.6, (n, 1))], 1)
    nominal_feet = np.array(
        [[0.19, -0.14, -0.27], [0.19, 0.14, -0.27], [-0.19, -0.14, -0.27], [-0.19, 0.14, -0.27]]
    )
    feet_body = nominal_feet + rng.uniform(-0.08, 0.08, (n, 4, 3))
    # Joint angles straddle the soft limits so both the lower and the upper excess are exercised.
    span = SOFT_UPPER - SOFT_LOWER
    return {
        "command": rng.uniform([-1.0, -1.0, -2.0], [1.0, 1.0, 2.0], (n, 3)).astype(f),
        "base_pos": base_pos.astype(f),
        "base_quat": quat.astype(f),
        "base_lin_vel": rng.uniform(-1.5, 1.5, (n, 3)).astype(f),
        "base_ang_vel": rng.uniform(-2.5, 2.5, (n, 3)).astype(f),
        "projected_gravity": (rot.transpose(0, 2, 1) @ np.array([0.0, 0.0, -1.0])).astype(f),
        "terrain_height": rng.uniform(-0.2, 0.2, n).astype(f),
        "joint_pos": rng.uniform(SOFT_LOWER - 0.3 * span, SOFT_UPPER + 0.3 * span, (n, NJ)).astype(f),
        "joint_vel": rng.uniform(-15, 15, (n, NJ)).astype(f),
        "joint_vel_prev": rng.uniform(-15, 15, (n, NJ)).astype(f),
        "joint_torque": rng.uniform(-45, 45, (n, NJ)).astype(f),
        "foot_pos": (base_pos[:, None, :] + np.einsum("nij,nfj->nfi", rot, feet_body)).astype(f),
        "foot_vel": rng.uniform(-2, 2, (n, 4, 3)).astype(f),
        "leg_contact": (rng.integers(0, 256, n) * (rng.random(n) < 0.7)).astype(np.int32),  # 8-geom bitmask
        "action": rng.uniform(-3, 3, (n, NJ)).astype(f),
        "action_prev": rng.uniform(-3, 3, (n, NJ)).astype(f),
        "action_prev2": rng.uniform(-3, 3, (n, NJ)).astype(f),
        "diverged": np.zeros(n, dtype=np.int32),
    }


def _static_state(n: int = 1) -> dict[str, np.ndarray]:
    """Upright, still robot at the target height on flat ground with zero command and actions."""
    st = {k: np.zeros_like(v[:n]) for k, v in _random_state(np.random.default_rng(0), n).items()}
    st["base_quat"][:, 3] = 1.0
    st["projected_gravity"][:, 2] = -1.0
    st["base_pos"][:, 2] = PARAMS["base_height_target"]
    st["joint_pos"][:] = 0.5 * (SOFT_LOWER + SOFT_UPPER)
    return st


def _reference_terms(st: dict[str, np.ndarray]) -> np.ndarray:
    """(n, NUM_TERMS) raw terms in float64, written from the definitions (not from the kernel)."""
    d = {k: v.astype(np.float64) for k, v in st.items()}
    sigma, dt = PARAMS["tracking_sigma"], PARAMS["dt"]
    cmd, v, w, g = d["command"], d["base_lin_vel"], d["base_ang_vel"], d["projected_gravity"]
    rot_t = _rotation_matrix(d["base_quat"]).transpose(0, 2, 1)
    foot_b = np.einsum("nij,nfj->nfi", rot_t, d["foot_pos"] - d["base_pos"][:, None, :])
    # relative to the base's linear velocity (HIMloco): R^T v_foot - v_base (v_base already R^T v)
    foot_vel_b = np.einsum("nij,nfj->nfi", rot_t, d["foot_vel"]) - v[:, None, :]
    foot_speed_xy = np.linalg.norm(foot_vel_b[..., :2], axis=-1)
    q = d["joint_pos"]
    terms = {
        "tracking_lin_vel": np.exp(-np.sum((cmd[:, :2] - v[:, :2]) ** 2, 1) / sigma),
        "tracking_ang_vel": np.exp(-((cmd[:, 2] - w[:, 2]) ** 2) / sigma),
        "lin_vel_z": v[:, 2] ** 2,
        "ang_vel_xy": np.sum(w[:, :2] ** 2, 1),
        "orientation": np.sum(g[:, :2] ** 2, 1),
        "dof_acc": np.sum(((d["joint_vel"] - d["joint_vel_prev"]) / dt) ** 2, 1),
        "joint_power": np.sum(np.abs(d["joint_vel"]) * np.abs(d["joint_torque"]), 1),
        "base_height": (d["base_pos"][:, 2] - d["terrain_height"] - PARAMS["base_height_target"]) ** 2,
        "foot_clearance": np.sum((foot_b[..., 2] - PARAMS["clearance_target"]) ** 2 * foot_speed_xy, 1),
        "action_rate": np.sum((d["action"] - d["action_prev"]) ** 2, 1),
        "smoothness": np.sum((d["action"] - 2 * d["action_prev"] + d["action_prev2"]) ** 2, 1),
        "collision": np.array([bin(int(b)).count("1") for b in d["leg_contact"]], dtype=np.float64),
        "dof_pos_limits": np.sum(np.clip(SOFT_LOWER - q, 0, None) + np.clip(q - SOFT_UPPER, 0, None), 1),
    }
    assert tuple(terms) == REWARD_TERMS
    return np.stack(list(terms.values()), 1)


def _to_warp(name: str, x: np.ndarray) -> wp.array:
    if name == "base_quat":
        return wp.array(x, dtype=wp.quat)
    if x.ndim >= 2 and x.shape[-1] == 3:
        return wp.array(x, dtype=wp.vec3)
    return wp.array(x)


class _Rewards:
    """Device arrays for one batch of states; `step` launches the kernel on a new state."""

    def __init__(self, device: str, scales: np.ndarray, n: int, only_positive: bool = False):
        self.device = device
        self.params = {**PARAMS, "only_positive": only_positive}
        with wp.ScopedDevice(device):
            self.scales = wp.array(np.asarray(scales, dtype=np.float32))
            self.lower = wp.array(SOFT_LOWER)
            self.upper = wp.array(SOFT_UPPER)
            self.reward = wp.array(np.full(n, 123.0, dtype=np.float32))  # must be overwritten
            self.episode_sums = wp.zeros((n, NUM_TERMS), dtype=float)

    def step(self, st: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        with wp.ScopedDevice(self.device):
            compute_rewards(
                self.scales,
                *self.params.values(),
                self.lower,
                self.upper,
                *(_to_warp(k, st[k]) for k in INPUTS),
                self.reward,
                self.episode_sums,
            )
        return self.reward.numpy(), self.episode_sums.numpy()


def _one_hot(name: str) -> np.ndarray:
    scales = np.zeros(NUM_TERMS, dtype=np.float32)
    scales[REWARD_TERMS.index(name)] = 1.0
    return scales


def test_diverged_env_gets_zero_reward_and_keeps_its_episode_sums(device):
    """An env whose state went NaN (flagged by kernels.state) must not poison the logs: reward 0,
    episode sums untouched; the other envs are unaffected."""
    st = _random_state(np.random.default_rng(7))
    bad = np.zeros(N, dtype=bool)
    bad[::5] = True
    st["diverged"] = bad.astype(np.int32)
    for k in ("base_lin_vel", "joint_vel", "foot_pos"):
        st[k][bad] = np.nan
    scales = np.ones(NUM_TERMS, dtype=np.float32)
    r = _Rewards(device, scales, N)
    r.episode_sums.assign(np.full((N, NUM_TERMS), 2.0, dtype=np.float32))
    reward, sums = r.step(st)
    assert np.all(reward[bad] == 0.0)
    assert np.all(sums[bad] == 2.0)
    ref = _reference_terms(st)[~bad]
    np.testing.assert_allclose(reward[~bad], ref.sum(1), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(sums[~bad], 2.0 + ref, rtol=1e-4, atol=1e-4)


def test_random_state_exercises_every_branch():
    st = _random_state(np.random.default_rng(1))
    assert np.any(st["joint_pos"] < SOFT_LOWER) and np.any(st["joint_pos"] > SOFT_UPPER)
    assert np.any(st["leg_contact"] == 0) and np.any(st["leg_contact"] > 0)
    assert np.all(_reference_terms(st) >= 0)


@pytest.mark.parametrize("name", REWARD_TERMS)
def test_each_term_matches_numpy(device, name):
    st = _random_state(np.random.default_rng(2))
    ref = _reference_terms(st)[:, REWARD_TERMS.index(name)]
    reward, sums = _Rewards(device, _one_hot(name), N).step(st)
    np.testing.assert_allclose(reward, ref, rtol=1e-5, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(sums[:, REWARD_TERMS.index(name)], ref, rtol=1e-5, atol=1e-6, err_msg=name)
    others = np.delete(sums, REWARD_TERMS.index(name), axis=1)
    assert np.all(others == 0.0), f"{name}: only its own episode-sum column may change"


def test_total_with_some_zero_scales_matches_numpy(device):
    rng = np.random.default_rng(3)
    disabled = ("dof_acc", "foot_clearance", "collision")
    scales = reward_scales({k: w for k, w in WEIGHTS.items() if k not in disabled}, DT)
    st = _random_state(rng)
    terms = _reference_terms(st)
    reward, sums = _Rewards(device, scales, N).step(st)
    np.testing.assert_allclose(sums, terms * scales, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(reward, (terms * scales).sum(1), rtol=1e-5, atol=1e-6)
    for name in disabled:
        assert np.all(sums[:, REWARD_TERMS.index(name)] == 0.0), name


def test_episode_sums_accumulate_and_reward_is_overwritten(device):
    rng = np.random.default_rng(4)
    scales = reward_scales(WEIGHTS, DT)
    first, second = _random_state(rng), _random_state(rng)
    rewards = _Rewards(device, scales, N)
    rewards.step(first)
    reward, sums = rewards.step(second)
    np.testing.assert_allclose(reward, (_reference_terms(second) * scales).sum(1), rtol=1e-5, atol=1e-6)
    expected = (_reference_terms(first) + _reference_terms(second)) * scales
    np.testing.assert_allclose(sums, expected, rtol=1e-5, atol=1e-8)


def test_zero_scale_term_is_not_computed(device):
    # A NaN that only a disabled term reads must not reach the total: the term is skipped, not x0.
    st = _random_state(np.random.default_rng(5))
    st["joint_torque"][:] = np.nan
    st["foot_vel"][:] = np.nan
    enabled = {k: w for k, w in WEIGHTS.items() if k not in ("joint_power", "foot_clearance")}
    scales = reward_scales(enabled, DT)
    reward, sums = _Rewards(device, scales, N).step(st)
    assert np.all(np.isfinite(reward)) and np.all(np.isfinite(sums))
    st["joint_torque"][:] = 0.0
    st["foot_vel"][:] = 0.0
    np.testing.assert_allclose(reward, (_reference_terms(st) * scales).sum(1), rtol=1e-5, atol=1e-6)


def test_static_robot_hand_values(device):
    # Upright, still, on target, zero command: tracking terms are exactly 1 and every penalty is 0.
    st = _static_state()
    for name in REWARD_TERMS:
        reward, _ = _Rewards(device, 0.5 * _one_hot(name), 1).step(st)
        expected = 0.5 if name.startswith("tracking") else 0.0
        assert reward[0] == expected, name


def test_perfect_tracking_gives_exactly_the_scale(device):
    st = _static_state(2)
    st["command"][:] = [[0.7, -0.3, 1.1], [-1.0, 0.5, -0.4]]
    st["base_lin_vel"][:] = st["command"] * [1.0, 1.0, 0.0] + [0.0, 0.0, 0.2]  # v_z is not tracked
    st["base_ang_vel"][:, 2] = st["command"][:, 2]
    st["base_ang_vel"][:, :2] = [0.3, -0.2]  # nor are w_x, w_y
    scales = np.zeros(NUM_TERMS, dtype=np.float32)
    scales[:2] = [0.02, 0.01]
    reward, _ = _Rewards(device, scales, 2).step(st)
    np.testing.assert_array_equal(reward, np.float32(0.02) + np.float32(0.01))


def test_tracking_error_hand_value(device):
    st = _static_state()
    st["command"][0] = [0.5, 0.0, 0.0]  # |error|^2 = 0.25 = sigma: exp(-1)
    reward, _ = _Rewards(device, _one_hot("tracking_lin_vel"), 1).step(st)
    np.testing.assert_allclose(reward[0], np.exp(-1.0), rtol=1e-6)


def test_orientation_hand_value(device):
    st = _static_state()
    st["projected_gravity"][0] = [np.sin(0.3), 0.0, -np.cos(0.3)]  # pitched 0.3 rad
    reward, _ = _Rewards(device, _one_hot("orientation"), 1).step(st)
    np.testing.assert_allclose(reward[0], np.sin(0.3) ** 2, rtol=1e-6)


@pytest.mark.parametrize(("offset", "expected"), [(0.0, 0.0), (0.1, 0.01), (-0.1, 0.01)])
@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_foot_clearance_hand_values(device, offset, expected, yaw):
    # One foot swings sideways at 1 m/s, `offset` above the clearance target in the base frame; the
    # other three stand still, so they add nothing whatever their height. Yaw changes neither.
    st = _static_state()
    half = 0.5 * yaw
    st["base_quat"][0] = [0.0, 0.0, np.sin(half), np.cos(half)]
    base = np.array([1.0, -2.0, 0.3], dtype=np.float32)
    st["base_pos"][0] = base
    lateral = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    st["foot_pos"][0] = base + 0.2 * forward + [0.0, 0.0, PARAMS["clearance_target"] + offset]
    st["foot_pos"][0, 1:] += [0.0, 0.0, 0.05]
    st["foot_vel"][0, 0] = lateral
    reward, _ = _Rewards(device, _one_hot("foot_clearance"), 1).step(st)
    np.testing.assert_allclose(reward[0], expected, rtol=1e-5, atol=1e-7)


def test_foot_clearance_measured_in_base_frame(device):
    # Base rolled 90 degrees: the world-vertical foot offset lies along the base y axis, so the
    # foot's base-frame z is 0 and its error is 0.2; its world-z velocity is base-frame lateral.
    st = _static_state()
    st["base_quat"][0] = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]
    st["foot_pos"][0, 0] = st["base_pos"][0] + [0.0, 0.0, -0.2]
    st["foot_vel"][0, 0] = [0.0, 0.0, 2.0]
    reward, _ = _Rewards(device, _one_hot("foot_clearance"), 1).step(st)
    np.testing.assert_allclose(reward[0], 0.2**2 * 2.0, rtol=1e-5)


def test_foot_clearance_uses_the_velocity_relative_to_the_base(device):
    # The base walks forward at 1 m/s with a foot planted (world velocity 0), 0.1 m off the
    # clearance target: relative to the base the foot moves at 1 m/s, so it counts 0.1^2 * 1; a
    # foot moving with the base counts nothing.
    st = _static_state()
    st["base_lin_vel"][0] = [1.0, 0.0, 0.0]
    st["foot_pos"][0] = st["base_pos"][0] + [0.2, 0.0, PARAMS["clearance_target"] + 0.1]
    st["foot_vel"][0] = 0.0
    st["foot_vel"][0, 1:] = [1.0, 0.0, 0.0]  # feet 1-3 swing along with the base
    reward, _ = _Rewards(device, _one_hot("foot_clearance"), 1).step(st)
    np.testing.assert_allclose(reward[0], 0.1**2 * 1.0, rtol=1e-5)


def test_limits_collision_height_hand_values(device):
    st = _static_state()
    st["joint_pos"][0, 2] = SOFT_UPPER[2] + 0.1
    st["joint_pos"][0, 7] = SOFT_LOWER[7] - 0.2
    st["leg_contact"][0] = 0b10010001  # three leg geoms touching
    st["terrain_height"][0] = 0.1
    st["base_pos"][0, 2] = 0.3  # 0.1 below the target above this terrain
    scales = reward_scales({"dof_pos_limits": 1.0, "collision": 1.0, "base_height": 1.0}, 1.0)
    _, sums = _Rewards(device, scales, 1).step(st)
    got = {k: sums[0, REWARD_TERMS.index(k)] for k in ("dof_pos_limits", "collision", "base_height")}
    np.testing.assert_allclose(list(got.values()), [0.3, 3.0, 0.01], rtol=1e-5)


def test_reward_scales():
    scales = reward_scales({"tracking_lin_vel": 1.0, "dof_acc": -2.5e-7}, 0.02)
    assert scales.dtype == np.float32 and scales.shape == (NUM_TERMS,)
    expected = np.zeros(NUM_TERMS, dtype=np.float32)
    expected[[0, 5]] = [0.02, -5e-9]
    np.testing.assert_array_equal(scales, expected)
    assert not np.any(reward_scales({}, 0.02))


def test_reward_scales_rejects_unknown_names():
    with pytest.raises(ValueError, match="feet_air_time") as info:
        reward_scales({"tracking_lin_vel": 1.0, "feet_air_time": 1.0}, 0.02)
    assert all(name in str(info.value) for name in REWARD_TERMS)
    with pytest.raises(ValueError, match="dt"):
        reward_scales({}, 0.0)


def test_compute_rewards_rejects_wrong_scale_count(device):
    rewards = _Rewards(device, np.zeros(NUM_TERMS - 1, dtype=np.float32), N)
    with pytest.raises(ValueError, match="scales"):
        rewards.step(_random_state(np.random.default_rng(6)))


def test_only_positive_clips_the_total_but_not_the_episode_sums(device):
    # Random states have negative totals; every other env is a calm robot that tracks its command
    # (tracking rewards, almost no penalties), so both signs of the total meet the clip.
    st = _random_state(np.random.default_rng(3))
    calm = _static_state(N)
    calm["command"] = st["command"]
    calm["base_lin_vel"][:, :2] = st["command"][:, :2]
    calm["base_ang_vel"][:, 2] = st["command"][:, 2]
    for k in st:
        st[k][::2] = calm[k][::2]
    scales = reward_scales(WEIGHTS, DT)
    plain, sums = _Rewards(device, scales, len(st["command"])).step(st)
    assert np.any(plain < 0) and np.any(plain > 0)
    clipped, sums_clipped = _Rewards(device, scales, len(st["command"]), only_positive=True).step(st)
    np.testing.assert_array_equal(clipped[plain > 0], plain[plain > 0])  # kept as computed
    np.testing.assert_array_equal(clipped[plain <= 0], 0.0)
    np.testing.assert_array_equal(sums_clipped, sums)
