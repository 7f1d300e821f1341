"""gimwarp.deploy (numpy + onnxruntime, the robot side) against the env and the trained actor: on
the same states it builds the same observation, GIM state and history, and the same actions,
across resets."""

import numpy as np
import pytest
import torch

from assets import go2
from gimwarp import deploy
from tests.tiny_training import tiny_checkpoint


@pytest.fixture(scope="module", params=["gimloco", "himloco"])
def exported(request, tmp_path_factory):
    from gimwarp.export import export_checkpoint

    checkpoint = tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt")), request.param)
    out = tmp_path_factory.mktemp("export")
    export_checkpoint(checkpoint, str(out))
    return checkpoint, str(out)


def test_controller_matches_the_env_and_the_actor(exported):
    import warp as wp

    from gimwarp.config import replace
    from gimwarp.env import Go2Env
    from gimwarp.export import load_actor

    checkpoint, folder = exported
    actor, cfg, rcfg = load_actor(checkpoint)
    n = 6
    # 0.3 s episodes: every env times out (and some fall) within the 40 steps, so the reset path
    # of the observers is exercised
    env_cfg = replace(cfg.env, num_envs=n, episode_length_s=0.3, **{"observations.add_noise": False})
    env = Go2Env(env_cfg, device="cpu")
    ctrl = deploy.Go2Controller(folder, num_robots=n)
    groups_used = rcfg["obs_groups"]["actor"]
    obs = env.get_observations()
    resets = 0
    with wp.ScopedDevice("cpu"):
        for _ in range(40):
            groups = ctrl.inputs(
                env.command.numpy(),
                env.base_ang_vel.numpy(),
                env.projected_gravity.numpy(),
                env.joint_pos.numpy(),
                env.joint_vel.numpy(),
            )
            for name in ("policy", *[g for g in groups_used if g != "policy"]):
                np.testing.assert_allclose(
                    groups[name], obs[name].numpy(), atol=2e-5, rtol=1e-5, err_msg=name
                )
            q_target = ctrl.act(groups)
            with torch.no_grad():
                actions = actor(obs)
            np.testing.assert_allclose(ctrl.action, actions.numpy(), atol=1e-4, rtol=1e-4)
            target = ctrl.default_q + cfg.env.control.action_scale * ctrl.action
            np.testing.assert_allclose(q_target, np.clip(target, *go2.JOINT_RANGES.T))
            obs, _, done, _ = env.step(actions)
            done = done.numpy().astype(bool)
            resets += int(done.sum())
            ctrl.reset(done)
    assert resets >= n


def test_projected_gravity_of_known_orientations():
    level = deploy.projected_gravity([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(level, [[0.0, 0.0, -1.0]], atol=1e-12)
    angle = 0.3
    quat = [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]  # roll by `angle` about x
    R = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    np.testing.assert_allclose(deploy.projected_gravity(quat)[0], R.T @ [0.0, 0.0, -1.0], atol=1e-12)


def test_projected_gravity_matches_mujoco_on_random_orientations():
    import mujoco

    rng = np.random.default_rng(3)
    quats = rng.standard_normal((20, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    got = deploy.projected_gravity(quats)
    for q, g in zip(quats, got, strict=True):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        np.testing.assert_allclose(g, R.reshape(3, 3).T @ [0.0, 0.0, -1.0], atol=1e-12)
    with pytest.raises(ValueError, match="quat_wxyz"):
        deploy.projected_gravity([2.0, 0.0, 0.0, 0.0])


def test_sdk_motor_order_round_trip():
    # unitree_sdk2's go2 JointIndex: FR 0-2, FL 3-5, RR 6-8, RL 9-11 (hip, thigh, calf); q0 of
    # docs/GO2.md written out in that order by hand
    sdk_q0 = [-0.1, 0.8, -1.5, 0.1, 0.8, -1.5, -0.1, 1.0, -1.5, 0.1, 1.0, -1.5]
    np.testing.assert_array_equal(deploy.to_sdk(go2.DEFAULT_JOINT_POS), sdk_q0)
    np.testing.assert_array_equal(deploy.from_sdk(sdk_q0), go2.DEFAULT_JOINT_POS)
    x = np.random.default_rng(0).standard_normal((3, 12))
    np.testing.assert_array_equal(deploy.from_sdk(deploy.to_sdk(x)), x)
    assert deploy.from_sdk(np.arange(12))[3] == 0  # the SDK's motor 0 (FR hip) is the policy's joint 3


def _sensors(n, rng):
    return [
        rng.uniform(-1, 1, (n, 3)),
        rng.uniform(-1, 1, (n, 3)),
        np.tile([0.0, 0.0, -1.0], (n, 1)),
        go2.DEFAULT_JOINT_POS + rng.uniform(-0.2, 0.2, (n, 12)),
        rng.uniform(-2, 2, (n, 12)),
    ]


def _controller_state(ctrl):
    return [x.copy() for x in (ctrl.action, ctrl._ring, ctrl._eta, ctrl._history, ctrl._pending_reset)] + [
        ctrl._head
    ]


def test_bad_sensor_values_are_refused_and_change_nothing(exported):
    _, folder = exported
    n = 2
    ctrl = deploy.Go2Controller(folder, num_robots=n)
    clean = deploy.Go2Controller(folder, num_robots=n)
    rng = np.random.default_rng(1)
    for _ in range(3):
        s = _sensors(n, rng)
        ctrl.step(*s)
        clean.step(*s)
    before = _controller_state(ctrl)
    cases = [
        (1, np.array([np.nan, 0.0, 0.0]), r"ang_vel: non-finite value for robot\(s\) \[1\]"),
        (3, np.full(12, np.inf), r"q: non-finite"),
        (2, np.array([0.0, 0.0, -9.81]), r"gravity: norms"),  # the accelerometer, not the unit vector
        (0, np.zeros(2), r"command: shape \(2, 2\), expected \(2, 3\)"),
        (4, np.zeros(11), r"qd: shape"),
    ]
    for arg, value, message in cases:
        s = _sensors(n, rng)
        s[arg] = np.array(s[arg])
        if value.shape[0] == s[arg].shape[1]:
            s[arg][1] = value
        else:
            s[arg] = np.tile(value, (n, 1))
        with pytest.raises(ValueError, match=message):
            ctrl.step(*s)
        for a, b in zip(_controller_state(ctrl), before, strict=True):
            np.testing.assert_array_equal(a, b)
    # afterwards it goes on exactly as one that never saw the bad readings
    s = _sensors(n, rng)
    np.testing.assert_array_equal(ctrl.step(*s), clean.step(*s))


class _FixedPolicy:
    """Stands in for the ONNX session: returns the given actions."""

    def __init__(self, actions):
        self.actions = actions

    def run(self, _outputs, _feed):
        return [self.actions.astype(np.float32)]


def test_targets_stay_inside_the_joint_ranges_and_a_bad_action_is_refused(exported):
    _, folder = exported
    ctrl = deploy.Go2Controller(folder, num_robots=2)
    big = np.array([np.full(12, 1000.0), np.full(12, -1000.0)])
    ctrl.session = _FixedPolicy(big)
    target = ctrl.step(*_sensors(2, np.random.default_rng(2)))
    np.testing.assert_array_equal(ctrl.action, np.clip(big, -ctrl.action_clip, ctrl.action_clip))
    np.testing.assert_allclose(target[0], go2.JOINT_RANGES[:, 1])
    np.testing.assert_allclose(target[1], go2.JOINT_RANGES[:, 0])
    kept = ctrl.action.copy()
    ctrl.session = _FixedPolicy(np.array([np.zeros(12), np.full(12, np.nan)]))
    with pytest.raises(ValueError, match=r"policy: non-finite action for robot\(s\) \[1\]"):
        ctrl.step(*_sensors(2, np.random.default_rng(3)))
    np.testing.assert_array_equal(ctrl.action, kept)


def test_export_records_the_robot_facts_the_controller_needs(exported):
    import json
    import os

    _, folder = exported
    with open(os.path.join(folder, "gim.json")) as f:
        info = json.load(f)
    assert info["sdk_motor_order"][:3] == ["FR_hip_joint", "FR_thigh_joint", "FR_calf_joint"]
    np.testing.assert_allclose(info["joint_range"], go2.JOINT_RANGES)
    np.testing.assert_allclose(info["torque_limit"], go2.TORQUE_LIMITS)


def test_a_folder_without_the_export_fails_clearly(tmp_path):
    with pytest.raises(ValueError, match=r"policy\.onnx|gim\.json"):
        deploy.Go2Controller(str(tmp_path))


@pytest.mark.parametrize("window", [None, 6, 1])
@pytest.mark.parametrize("mode", ["hold", "zero"])
def test_gim_update_matches_the_kernel_observer(exported, window, mode):
    # Every window form and reset mode of the robot-side update against kernels.gim on random
    # observation streams with resets of random robots.
    from kernels.gim import GIMObserver, gim_matrices, window_weights

    _, folder = exported
    n, steps = 5, 30
    ctrl = deploy.Go2Controller(folder, num_robots=n)
    _, _, A, B = gim_matrices(ctrl.gim_dim, -0.3, 1.0)
    ctrl.A, ctrl.B, ctrl.gim_window, ctrl.gim_reset = A, B, window, mode
    ctrl.W = window_weights(A, B, window) if window is not None else None
    ctrl._ring = np.zeros((n, window or 1, deploy.NUM_OBS))
    ref = GIMObserver(n, deploy.NUM_OBS, dim=ctrl.gim_dim, window=window, device="cpu", reset_mode=mode)
    rng = np.random.default_rng(0)
    fresh = np.ones(n, dtype=bool)
    for t in range(steps):
        obs = rng.standard_normal((n, deploy.NUM_OBS))
        got = ctrl._update_gim(obs, fresh)
        expected = ref.update(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        np.testing.assert_allclose(got, expected, atol=1e-4, rtol=1e-4, err_msg=f"step {t}")
        fresh = rng.random(n) < 0.2
        ref.reset(torch.as_tensor(fresh.astype(np.int32)))
