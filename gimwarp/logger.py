"""rsl-rl's Logger without a host synchronisation per env step.

rsl-rl's Logger.process_env_step finds finished episodes with `dones.nonzero().cpu()` on every
step, which makes the host wait for the device each step and stalls the launch queue. Here the
episode returns and lengths of finished episodes are accumulated on the device and read once per
iteration, in `log`. "Mean reward" / "Mean episode length" are then the means over the episodes
that finished during the iteration (rsl-rl's are over the last 100 episodes; with thousands of
envs an iteration ends far more than 100); not logged in an iteration where none finished.

With no sync in the rollout, rsl-rl's collection clock would stop when the host has queued the last
step's kernels, and the device's remaining work would count as learning time. The last step of
each rollout therefore waits for the device: one sync per iteration, and Perf/collection_time and
Perf/learning_time split where the device's work does.

rsl-rl's running totals (training time and env steps: "Time elapsed", "Total steps" and the
Train/*/time curves) start at 0 in every process; a run trained in resumed chunks would restart
them with each chunk. Checkpoints carry them (`totals_state`), and the ETA is taken over all the
iterations they cover (chunks run on another card included). A checkpoint written before they were
carried resumes them from 0, as before.
"""

from __future__ import annotations

import torch
from rsl_rl.utils.logger import Logger


class DeviceLogger(Logger):
    """Logger whose per-step bookkeeping stays on the device (no sync until `log`)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.after_log = None
        """Called with the iteration number after each iteration's log (the runner's time limit)."""
        # finished episodes this iteration: (return sum, length sum, count)
        self._finished = torch.zeros(3, dtype=torch.float64, device=self.device)
        self._rollout_steps = 0
        self.defer_abort = False
        """The runner is stopping after a completed iteration and closes the writer itself, after
        its last checkpoint: rsl-rl's abort on the way out is skipped."""
        self.timed_iterations = 0
        """Iterations whose time tot_time holds (this process's and those of the checkpoint it
        resumed from)."""

    def totals_state(self) -> dict:
        """The running totals, for a checkpoint."""
        return {
            "tot_time": self.tot_time,
            "tot_timesteps": self.tot_timesteps,
            "iterations": self.timed_iterations,
        }

    def load_totals_state(self, state: dict) -> None:
        """Go on from a checkpoint's totals (`totals_state`)."""
        self.tot_time = float(state["tot_time"])
        self.tot_timesteps = int(state["tot_timesteps"])
        self.timed_iterations = int(state["iterations"])

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
        if self.writer is None:
            return
        if intrinsic_rewards is not None:  # RND's split returns are rsl-rl's own path
            return super().process_env_step(rewards, dones, extras, intrinsic_rewards)
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = (dones > 0).to(self.cur_reward_sum.dtype)
        self._finished[0] += (self.cur_reward_sum * done).sum()
        self._finished[1] += (self.cur_episode_length * done).sum()
        self._finished[2] += done.sum()
        keep = 1.0 - done
        self.cur_reward_sum *= keep
        self.cur_episode_length *= keep
        self._rollout_steps += 1
        if self._rollout_steps == self.cfg["num_steps_per_env"]:  # the rollout's last step
            self._rollout_steps = 0
            if self.cur_reward_sum.is_cuda:
                torch.cuda.synchronize(self.cur_reward_sum.device)

    def log(self, *args, **kwargs) -> None:
        if self.writer is not None:
            total_return, total_length, count = self._finished.tolist()  # the one read per iteration
            self.rewbuffer.clear()
            self.lenbuffer.clear()
            if count > 0:
                self.rewbuffer.append(total_return / count)
                self.lenbuffer.append(total_length / count)
            self._finished.zero_()
            # rsl-rl's ETA is tot_time / (it + 1 - start_it) per iteration: count from the first
            # iteration tot_time holds, not from this process's first.
            kwargs["start_it"] = kwargs["it"] - self.timed_iterations
            self.timed_iterations += 1
        super().log(*args, **kwargs)
        if self.after_log is not None:
            self.after_log(kwargs["it"])

    def abort_logging_writer(self) -> None:
        """rsl-rl's abort, unless the runner closes the writer itself after a planned stop."""
        if not self.defer_abort:
            super().abort_logging_writer()
