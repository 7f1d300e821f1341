"""DeviceLogger keeps the same episode statistics as a direct computation, without per-step syncs."""

import torch

from gimwarp.logger import DeviceLogger


def _logger() -> DeviceLogger:
    """A DeviceLogger of 3 CPU envs and 4-step rollouts, not distributed, without a log folder."""
    cfg = {"algorithm": {}, "num_steps_per_env": 4}
    return DeviceLogger(
        log_dir=None,
        cfg=cfg,
        env_cfg={},
        num_envs=3,
        is_distributed=False,
        gpu_world_size=1,
        gpu_global_rank=0,
        device="cpu",
    )


def test_finished_episode_means_match_a_direct_computation():
    log = _logger()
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


class _RecordingWriter:
    """The add_scalar calls rsl-rl's Logger.log makes."""

    def __init__(self):
        self.scalars: dict[str, list[tuple[float, int]]] = {}

    def add_scalar(self, tag, value, step):
        self.scalars.setdefault(tag, []).append((float(value), step))


def test_totals_restored_from_a_checkpoint_go_on_and_the_eta_counts_their_iterations(capsys):
    log = _logger()
    log.writer = _RecordingWriter()
    # a checkpoint after iterations 0..9: 200 s of training, 10 x 12 env steps
    log.load_totals_state({"tot_time": 200.0, "tot_timesteps": 120, "iterations": 10})
    for _ in range(4):  # one rollout in which every env ends an episode at its last step
        log.process_env_step(torch.ones(3), torch.tensor([0, 0, 0]), {})
    log.process_env_step(torch.ones(3), torch.tensor([1, 1, 1]), {})
    log.log(
        it=10,
        start_it=10,  # the resumed process's first iteration, as rsl-rl's runner passes it
        total_it=20,
        collect_time=6.0,
        learn_time=4.0,
        loss_dict={},
        learning_rate=1e-3,
        action_std=torch.ones(12),
        rnd_weight=None,
    )
    out = capsys.readouterr().out
    assert "Total steps: 132" in " ".join(out.split())  # 120 + 4 steps x 3 envs
    assert log.totals_state() == {"tot_time": 210.0, "tot_timesteps": 132, "iterations": 11}
    # "Time elapsed" and the time-axis curves go on from the checkpoint's 200 s
    assert "Time elapsed: 0:03:30" in " ".join(out.split())
    assert log.writer.scalars["Train/mean_reward/time"] == [(5.0, 210)]
    # ETA over the 11 timed iterations: 210 / 11 s x 9 left = 171.8 s (rsl-rl's own count from
    # this process's first iteration would say 210 x 9 s)
    assert "ETA: 0:02:51" in " ".join(out.split())
