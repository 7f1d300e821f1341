"""DeviceLogger keeps the same episode statistics as a direct computation, without per-step syncs."""

import torch

from gimwarp.logger import DeviceLogger


def test_finished_episode_means_match_a_direct_computation():
    cfg = {"algorithm": {}, "num_steps_per_env": 4}
    log = DeviceLogger(
        log_dir=None,
        cfg=cfg,
        env_cfg={},
        num_envs=3,
        is_distributed=False,
        gpu_world_size=1,
        gpu_global_rank=0,
        device="cpu",
    )
    log.writer = object()  # as if the writer were open; log() is not called here
    rewards = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    dones = torch.tensor([[0, 1, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]])
    for r, d in zip(rewards, dones, strict=True):
        log.process_env_step(r, d, {})
    # env 0 finished once (2 steps, return 2), env 1 twice (1 step, 2; 2 steps, 4), env 2 never
    ret, length, count = log._finished.tolist()
    assert count == 3 and ret == 2 + 2 + 4 and length == 2 + 1 + 2
    torch.testing.assert_close(log.cur_reward_sum, torch.tensor([2.0, 2.0, 12.0]))
    torch.testing.assert_close(log.cur_episode_length, torch.tensor([2.0, 1.0, 4.0]))
