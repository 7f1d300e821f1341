"""gimwarp.deploy (numpy + onnxruntime, the robot side) against the env and the trained actor: on
the same states it builds the same observation, GIM state and history, and the same actions,
across resets."""

import numpy as np
import pytest
import torch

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
            np.testing.assert_allclose(q_target, ctrl.default_q + cfg.env.control.action_scale * ctrl.action)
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
