"""Checkpointing and logging of the env (a mixin of gimwarp.env.Go2Env): the device state that a
resumed run needs, and the per-iteration log built from device accumulators."""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from kernels import curriculum, rewards


class EnvLogMixin:
    """state_dict / load_state_dict, episode_log and the command curriculum step of Go2Env."""

    def _command_curriculum(self, mean_tracking: torch.Tensor, any_finished: torch.Tensor) -> None:
        """Once per learning iteration: widen the forward command range when tracking is good (the
        score is the linear tracking reward over its maximum, averaged over the full episode length,
        so falls count against it) and 200 iterations passed since the last increase."""
        c = self.cfg.commands
        score = wp.to_torch(self.mean_tracking)
        score.copy_(torch.where(any_finished, mean_tracking, torch.zeros_like(mean_tracking)).reshape(1))
        wp.to_torch(self.iteration).add_(1)
        curriculum.update_command_curriculum(
            c.curriculum_step,
            c.max_lin_vel_x,
            c.curriculum_threshold,
            c.curriculum_min_iterations,
            self.mean_tracking,
            self.iteration,
            self.last_increase,
            self.lin_x_range,
        )

    # ----------------------------------------------------------------------------------------------
    # Checkpointing

    # MuJoCo Warp data that persists from one step to the next (everything else is recomputed from
    # these by the next mujoco_warp.step); the env's own buffers are saved whole.
    _PERSISTENT_DATA = (
        "qpos",
        "qvel",
        "act",
        "ctrl",
        "qacc_warmstart",
        "qfrc_applied",
        "xfrc_applied",
        "time",
        "overflow",
        "xpos",
        "subtree_com",
        "cvel",
        "nacon",
    )

    def _state_arrays(self) -> dict[str, wp.array]:
        arrays = {f"d.{k}": getattr(self.d, k) for k in self._PERSISTENT_DATA}
        arrays.update({f"gim.{k}": v for k, v in vars(self.gim).items() if isinstance(v, wp.array)})
        arrays.update({k: v for k, v in vars(self).items() if isinstance(v, wp.array)})
        return arrays

    def state_dict(self) -> dict:
        """Everything the next step depends on, as host numpy arrays (plus the log counter)."""
        out = {k: v.numpy().copy() for k, v in self._state_arrays().items()}
        out["_steps_since_log"] = self._steps_since_log
        out["_running_at_last_log"] = self._running_at_last_log.cpu().numpy().copy()
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore state_dict() output into the existing device buffers (graphs stay valid)."""
        arrays = self._state_arrays()
        state = dict(state)
        if "episode_given_s" not in state:  # checkpoints from before it existed: full episodes
            state["episode_given_s"] = np.full(self.num_envs, self.cfg.episode_length_s, np.float32)
        state.setdefault("hfield_faults", np.zeros(1, np.int32))  # before the heightfield guard
        state.setdefault("reset_step_sample", np.zeros(2, np.float32))  # a log accumulator, added later
        missing = set(arrays) - set(state)
        if missing:
            raise ValueError(f"env state is missing {sorted(missing)} (saved by another version or config?)")
        for k, arr in arrays.items():
            if tuple(state[k].shape) != tuple(arr.numpy().shape):
                raise ValueError(f"env state {k!r} has shape {state[k].shape}, this env {arr.shape}")
            arr.assign(state[k])
        self._steps_since_log = int(state["_steps_since_log"])
        # The reward already counted by the last log: without it the first log after a resume would
        # count every running episode's reward again (NLTS far above 1). Checkpoints written before
        # it was saved were all taken right after a log, when it equals the running sums.
        running = state.get("_running_at_last_log")
        if running is None:
            running = wp.to_torch(self.episode_sums).sum(dim=0).cpu().numpy()
        self._running_at_last_log = torch.as_tensor(running, device=self.device).clone()

    # The curricula: what a small checkpoint (no env state) keeps, a few bytes per env.
    _CURRICULUM_STATE = ("terrain_level", "lin_x_range", "iteration", "last_increase")
    _OPTIONAL_STATE = ("step_count",)
    """Also restored when present (checkpoints since it was added): the env-step counter that keys
    every random draw (kernels/random.py), so that a resumed chunk does not replay the draws of the
    chunk before it."""

    def curriculum_state_dict(self) -> dict:
        """Terrain levels and command-curriculum state, as host numpy arrays."""
        return {k: getattr(self, k).numpy().copy() for k in self._CURRICULUM_STATE + self._OPTIONAL_STATE}

    def load_curriculum_state_dict(self, state: dict) -> None:
        """Continue the curricula of a checkpoint with fresh robots: every env restarts its episode
        at the saved terrain level, and the command range, iteration count and last widening are
        the saved ones. Without it a resume from a small checkpoint would send the trained policy
        back to the start levels and the base command range."""
        keys = self._CURRICULUM_STATE + tuple(k for k in self._OPTIONAL_STATE if k in state)
        for k in keys:
            if k not in state:
                raise ValueError(f"curriculum state is missing {k!r} (saved by another version?)")
            arr = getattr(self, k)
            if tuple(state[k].shape) != tuple(arr.shape):
                raise ValueError(
                    f"curriculum state {k!r} has shape {tuple(state[k].shape)}, this env {tuple(arr.shape)}"
                    " (a different num_envs?)"
                )
        levels = state["terrain_level"]
        if levels.min(initial=0) < 0 or levels.max(initial=0) >= self.num_levels:
            raise ValueError(
                f"curriculum state 'terrain_level' spans {levels.min()}..{levels.max()}, this grid has "
                f"levels 0..{self.num_levels - 1}"
            )
        for k in keys:
            getattr(self, k).assign(state[k])
        self._start_all_episodes()
        self._clear_log_accumulators()  # the restart is not part of any logged interval
        self._steps_since_log = 0
        self._running_at_last_log = wp.to_torch(self.episode_sums).sum(dim=0).clone()

    # ----------------------------------------------------------------------------------------------
    # Logging (device reductions; the host reads them once per log interval)

    def episode_log(self) -> dict[str, torch.Tensor]:
        """The log of the interval since the last call; then the accumulators restart.

        Episode_Reward/*: per second of episode, over the episodes that finished (legged_gym).
        Metrics/NLTS, NATS: the per-step tracking scores exp(-err^2 / sigma) of the paper's Fig. 4,
        averaged over every env and step of the interval (finished or not), so they are defined
        even when no episode ended: the reward sums grown in place since the last call plus those
        that finished episodes moved into the log accumulators.
        Curriculum/command_score: what the command curriculum compares with its threshold (the
        interval's finished episodes); Curriculum/command_score_reset_step: the same score over the
        episodes that ended at a multiple of the episode length, the sample legged_gym's and
        HIMloco's rule reads (logged only; NaN in the intervals without one).
        """
        with wp.ScopedDevice(self.wp_device):
            curriculum.mean_terrain_level(self.terrain_level, self.mean_terrain_level)
            sums = wp.to_torch(self.log_sums)
            counts = wp.to_torch(self.log_counts).to(torch.float32)
            episodes = counts[0].clamp(min=1.0)
            running = wp.to_torch(self.episode_sums).sum(dim=0)
            interval = running - self._running_at_last_log + sums  # all reward of the interval, per term
            self._running_at_last_log = running
            env_steps = float(max(self._steps_since_log, 1) * self.num_envs)
            log = {}
            for i, name in enumerate(rewards.REWARD_TERMS):
                if self.reward_scales_np[i] != 0.0:
                    log[f"Episode_Reward/{name}"] = sums[i] / self.cfg.episode_length_s / episodes
            scales = self.reward_scales_np
            lin, ang = (
                rewards.REWARD_TERMS.index("tracking_lin_vel"),
                rewards.REWARD_TERMS.index("tracking_ang_vel"),
            )
            if scales[lin] != 0.0:
                log["Metrics/NLTS"] = interval[lin] / float(scales[lin]) / env_steps
            if scales[ang] != 0.0:
                log["Metrics/NATS"] = interval[ang] / float(scales[ang]) / env_steps
            log["Curriculum/terrain_level"] = wp.to_torch(self.mean_terrain_level)[0].clone()
            log["Curriculum/max_command_x"] = wp.to_torch(self.lin_x_range)[1].clone()
            counters = wp.to_torch(self.counters).to(torch.float32)
            log["Robustness/diverged_resets"] = counters[0].clone()
            log["Robustness/overflow_resets"] = counters[1].clone()
            log["Robustness/contact_buffer_full"] = counters[2].clone()
            log["Robustness/hfield_contacts_rebuilt"] = wp.to_torch(self.hfield_faults)[0].to(torch.float32)
            # Peak use of MuJoCo Warp's capacities over the interval (after each step's last
            # substep), beside sim.njmax rows per world and sim.nconmax contacts per env (pooled).
            peak = wp.to_torch(self.capacity_peak).to(torch.float32)
            log["Capacity/peak_constraint_rows_per_world"] = peak[0].clone()
            log["Capacity/peak_contacts_per_env"] = peak[1] / self.num_envs
            log["Episode/finished"] = counts[0].clone()
            if self.command_curriculum_on:
                finished = counts[0] > 0
                score = sums[lin] * self.command_score_scale / episodes
                # the number the command curriculum compares with commands.curriculum_threshold (NaN
                # when no episode ended: the curriculum then reads 0 and does not widen)
                nan = torch.full_like(score, float("nan"))
                log["Curriculum/command_score"] = torch.where(finished, score, nan)
                # what legged_gym's rule would have read: the episodes that ended at the interval's
                # multiple of the episode length, if it held one and any ended there (else NaN; one
                # multiple at most while the rollout is shorter than an episode)
                sample = wp.to_torch(self.reset_step_sample)
                one_step = sample[0] / sample[1].clamp(min=1.0)
                log["Curriculum/command_score_reset_step"] = torch.where(sample[1] > 0, one_step, nan)
            out = {k: v.clone() for k, v in log.items()}
            if self.command_curriculum_on:
                self._command_curriculum(score, finished)
            self._clear_log_accumulators()
        return out

    def _clear_log_accumulators(self) -> None:
        """Start a new log interval: the finished-episode sums, counters and capacity peaks."""
        self.log_sums.zero_()
        self.log_counts.zero_()
        self.reset_step_sample.zero_()
        self.counters.zero_()
        self.hfield_faults.zero_()
        self.capacity_peak.zero_()
