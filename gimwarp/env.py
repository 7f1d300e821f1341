"""The Go2 locomotion environment on MuJoCo Warp, as an rsl-rl VecEnv.

One env step (captured in a CUDA graph on GPU, plain launches on CPU; no host synchronisation):

    actions -> decimation x (PD torque kernel -> mujoco_warp.step, whose collision stage ends with
      the project's heightfield contact guard, kernels/hfield_contacts.py)
      -> robot state + contact flags -> terrain height under the base -> rewards
      -> terminations (falls, time-outs, NaN/inf, MuJoCo Warp overflow) -> estimator targets
      -> episode log -> terrain curriculum -> resets of done envs (state, actuation draws)
      -> command resampling -> disturbances -> robot state again -> height scan
      -> actor / critic observations -> stacked history -> GIM update -> bookkeeping

Observations come back as a TensorDict of zero-copy torch views of the Warp buffers. They are
overwritten by the next step: a consumer that keeps them across a step must copy them (the
project's PPO does; rsl-rl's stock PPO keeps a reference, see gimwarp/ppo.py).
"""

from __future__ import annotations

import math
import os
import time
import warnings

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from gimwarp import precompile
from gimwarp.cli import resolve_device
from gimwarp.config import EnvConfig, validate
from gimwarp.env_log import EnvLogMixin
from gimwarp.env_setup import EnvSetupMixin
from gimwarp.scene import Scene, build_scene
from kernels import commands, control, curriculum, observations, randomisation, resets, rewards, state

OBS_GROUPS = ("policy", "critic", "gim", "history", "estimator_target")
"""Observation groups of the TensorDict: actor one-step obs (45), privileged critic obs (238), GIM
state (450), stacked history (270, newest first) and the estimator's next-step target (45)."""

# Overflow bits after which a world's step is unusable (truncated constraints or hfield contacts)
# and bits MuJoCo Warp raises in every world when the shared contact buffer fills.
_FATAL_OVERFLOW = int(
    mjw.OverflowType.NEFC | mjw.OverflowType.NJMAX_NNZ | mjw.OverflowType.HFIELD | mjw.OverflowType.CCD
)
_GLOBAL_OVERFLOW = int(mjw.OverflowType.BROADPHASE | mjw.OverflowType.NARROWPHASE)


class Go2Env(EnvSetupMixin, EnvLogMixin, VecEnv):
    """Batched Go2s on the terrain grid; every per-step stage is a Warp kernel on device buffers."""

    def __init__(self, cfg: EnvConfig, device: str | None = None):
        validate(cfg)
        t0 = time.perf_counter()
        self.cfg = cfg
        self.wp_device = resolve_device(device, "Go2Env device")
        self.device = wp.device_to_torch(self.wp_device)
        if self.wp_device.is_cuda:
            # One stream for Warp and torch, so the policy's torch ops and the env's captured graph
            # are ordered without events (graph capture needs Warp's non-default stream).
            torch.cuda.set_stream(wp.stream_to_torch(self.wp_device.stream))
        self.num_envs = cfg.num_envs
        self.num_actions = 12
        self.log_interval = 24
        """Env steps between two extras["log"] entries (train.py sets it to the rollout length)."""
        self.startup_seconds = {"device": time.perf_counter() - t0}
        """Seconds of each start-up phase (gimwarp.bench prints them): the device and stream, terrain,
        scene (MJCF and compile), model, precompile (with precompile_modules), first_reset, total."""
        t1 = time.perf_counter()
        self.scene: Scene = build_scene(cfg)
        self.startup_seconds["terrain"] = self.scene.terrain_seconds
        self.startup_seconds["scene"] = time.perf_counter() - t1 - self.scene.terrain_seconds
        self.mjm = self.scene.mjm
        self.dt = cfg.sim.decimation * float(self.mjm.opt.timestep)
        self.max_episode_length = int(round(cfg.episode_length_s / self.dt))
        with wp.ScopedDevice(self.wp_device):
            t1 = time.perf_counter()
            self._build_model()
            self._allocate_buffers()
            self.startup_seconds["model"] = time.perf_counter() - t1
        self.graphs = None
        self.stage_timer = None
        """Optional StageTimer: records CUDA events around the physics and post-physics graphs."""
        self.use_graph = True
        """Replay the step as a CUDA graph (on CUDA); False launches every kernel each step."""
        self._steps_eager = 0
        self._steps_since_log = 0
        self._running_at_last_log = torch.zeros(rewards.NUM_TERMS, device=self.device)
        self.extras: dict = {}
        self.compile_seconds: dict[str, float] = {}
        """Each module's load in the parallel precompile, s (empty without it)."""
        self._precompile()
        with wp.ScopedDevice(self.wp_device):
            t1 = time.perf_counter()
            self._run_model_kernels()
            self.startup_seconds["model"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        self._first_reset()
        self.startup_seconds["first_reset"] = time.perf_counter() - t1
        self.startup_seconds["total"] = time.perf_counter() - t0

    def _precompile(self):
        """Compile every Warp module the model's kernels, the first reset and the step launch, in
        parallel (gimwarp.precompile): a cold kernel cache otherwise compiles them one at a time at
        their first launches."""
        workers = self.cfg.sim.compile_workers
        if workers is None:
            workers = (os.cpu_count() or 1) if self.wp_device.is_cuda else 1
        if workers == 1:
            return
        t0 = time.perf_counter()
        snapshot = self.state_dict()
        try:
            with wp.ScopedDevice(self.wp_device):
                entries = precompile.launched_modules(
                    lambda: (self._run_model_kernels(), self._first_reset(), self._step_device())
                )
        except Exception as err:
            # An optimisation only: say so, and let each module compile at its first launch.
            warnings.warn(f"parallel precompile skipped ({err!r})", stacklevel=3)
            return
        finally:
            # The recording pass ran the host code and memcpy/memset calls on unchanged data.
            self.load_state_dict(snapshot)
        self.startup_seconds["precompile_modules"] = len(entries)
        self.compile_seconds = precompile.compile_modules(entries, workers)
        self.startup_seconds["precompile"] = time.perf_counter() - t0

    def _first_reset(self):
        cfg = self.cfg
        with wp.ScopedDevice(self.wp_device):
            rows = self.num_levels
            if cfg.terrain.fixed_level is not None:
                self.terrain_level.fill_(cfg.terrain.fixed_level)
            else:
                if cfg.terrain.curriculum and not cfg.eval_mode:
                    top = min(cfg.terrain.max_init_level, rows - 1)
                else:
                    top = rows - 1
                curriculum.initial_terrain_levels(cfg.seed, top, self.terrain_level)
        self._start_all_episodes()

    def _start_all_episodes(self):
        """Reset every env at its current terrain level and draw its first command."""
        cfg, n = self.cfg, self.num_envs
        with wp.ScopedDevice(self.wp_device):
            curriculum.update_env_origins(
                self.terrain_level, self.terrain_type, self.tile_origins, self.env_origin
            )
            self.done.fill_(1)
            self._reset_done()
            if cfg.init.random_episode_start and not cfg.eval_mode:
                # Spread the first time-outs over an episode (legged_gym / rsl-rl's init_at_random_ep_len).
                rng = np.random.default_rng(cfg.seed)
                start = rng.integers(0, self.max_episode_length, n).astype(np.int32)
                self.episode_step.assign(start)
                # these first episodes were given only the rest of an episode: they move no
                # terrain level (kernels.curriculum)
                self.episode_given_s.assign(((self.max_episode_length - start) * self.dt).astype(np.float32))
            else:
                self.episode_given_s.fill_(cfg.episode_length_s)
            # done stays set through the first observation so every env draws its first command
            self._observe()
            self.done.zero_()
            self._advance()

    # ----------------------------------------------------------------------------------------------
    # The step's stages (each a handful of launches; all on device)

    def _physics(self):
        cfg, d = self.cfg, self.d
        for substep in range(cfg.sim.decimation):
            control.pd_torque(
                substep,
                7,
                6,
                cfg.control.action_scale,
                self.default_qpos,
                self.torque_limit,
                self.action,
                self.action_prev,
                self.delay,
                self.kp,
                self.kd,
                self.strength,
                d.qpos,
                d.qvel,
                d.ctrl,
            )
            mjw.step(self.m, d)

    def _robot_state(self):
        d = self.d
        state.robot_state(
            self.foot_body,
            self.cfg.termination.diverged_speed,
            self.cfg.termination.diverged_lin_speed,
            d.qpos,
            d.qvel,
            d.xpos,
            d.subtree_com,
            d.cvel,
            self.base_pos,
            self.base_quat,
            self.base_lin_vel,
            self.base_ang_vel,
            self.projected_gravity,
            self.heading,
            self.joint_pos,
            self.joint_vel,
            self.foot_pos,
            self.foot_vel,
            self.foot_contact,
            self.base_contact,
            self.leg_contact,
            self.diverged,
        )

    def _sample_terrain(self):
        """The height scan, the point under each base and the scan's mean, at the bases as they are:
        after physics for the rewards and terminations, after the resets for the observations
        (where only the reset robots moved; the mean is then kept in step with the scan)."""
        observations.terrain_heights(
            self.hfield,
            self.scan_offsets,
            self.base_pos,
            self.heading,
            self.scan_heights,
            self.terrain_height,
            self.terrain_mean,
        )

    def _rewards_and_terminations(self):
        cfg, d = self.cfg, self.d
        self._robot_state()
        state.contact_flags(
            self.geom_role,
            d.nacon,
            d.contact.dist,
            d.contact.geom,
            d.contact.worldid,
            self.foot_contact,
            self.base_contact,
            self.leg_contact,
        )
        self._sample_terrain()
        r = cfg.rewards
        rewards.compute_rewards(
            self.reward_scales,
            r.tracking_sigma,
            self.dt,
            r.base_height_target,
            r.clearance_target,
            r.only_positive_rewards,
            self.soft_lower,
            self.soft_upper,
            self.command,
            self.base_pos,
            self.base_quat,
            self.base_lin_vel,
            self.base_ang_vel,
            self.projected_gravity,
            self.terrain_mean,
            self.joint_pos,
            self.joint_vel,
            self.joint_vel_prev,
            d.ctrl,
            self.foot_pos,
            self.foot_vel,
            self.leg_contact,
            self.action,
            self.action_prev,
            self.action_prev2,
            self.diverged,
            self.reward,
            self.episode_sums,
        )
        t = cfg.termination
        resets.check_terminations(
            self.max_episode_length,
            t.base_contact,
            math.cos(t.max_tilt),
            t.min_base_height,
            _FATAL_OVERFLOW,
            _GLOBAL_OVERFLOW,
            self.base_contact,
            self.projected_gravity,
            self.base_pos,
            self.terrain_height,
            self.terrain_mean,
            self.diverged,
            self.episode_step,
            d.overflow,
            self.done,
            self.time_out,
            self.terminated,
            self.counters,
        )
        resets.record_capacity_use(d.nefc, d.nacon, self.capacity_peak)
        observations.estimator_target(
            self.obs_scales,
            self.default_qpos,
            self.base_lin_vel,
            self.base_ang_vel,
            self.projected_gravity,
            self.joint_pos,
            self.joint_vel,
            self.action,
            self.diverged,
            self.estimator_target,
        )
        if self.command_curriculum_on:  # before the finished episodes' sums are cleared
            curriculum.sample_reset_step_score(
                self.max_episode_length,
                rewards.REWARD_TERMS.index("tracking_lin_vel"),
                self.command_score_scale,
                self.step_count,
                self.done,
                self.episode_sums,
                self.reset_step_sample,
            )
        resets.log_finished_episodes(
            self.done, self.episode_step, self.episode_sums, self.log_sums, self.log_counts
        )
        if cfg.terrain.curriculum and not cfg.eval_mode:
            curriculum.update_terrain_levels(
                cfg.seed,
                cfg.episode_length_s,
                float(cfg.terrain.grid.tile_size[0]),
                self.num_levels,
                self.step_count,
                self.done,
                self.diverged,
                self.base_pos,
                self.env_origin,
                self.command,
                self.episode_given_s,
                self.terrain_level,
            )
            curriculum.update_env_origins(
                self.terrain_level, self.terrain_type, self.tile_origins, self.env_origin
            )

    def _reset_done(self):
        cfg, d = self.cfg, self.d
        resets.reset_robots(
            cfg.seed,
            self.step_count,
            self.done,
            self.init_params,
            self.leg_chains,
            self.hfield,
            self.env_origin,
            self.default_qpos,
            self.joint_lower,
            self.joint_upper,
            d.qpos,
            d.qvel,
            d.qacc_warmstart,
            d.ctrl,
            d.xfrc_applied,
            self.action,
            self.action_prev,
            self.action_prev2,
            self.joint_vel_prev,
            self.force,
            self.episode_step,
            self.just_reset,
        )
        randomisation.resample_actuation(
            cfg.seed,
            self.step_count,
            self.done,
            self.actuation_ranges,
            self.kp,
            self.kd,
            self.strength,
            self.delay,
        )
        self.gim.reset(self.done)

    def _commands_and_disturbances(self):
        cfg, c = self.cfg, self.cfg.commands
        if cfg.eval_mode:
            interval, heading_mode = cfg.eval_command_interval, False
        else:
            interval, heading_mode = max(int(round(c.resampling_time_s / self.dt)), 1), c.heading_command
        commands.command_timer(interval, self.episode_step, self.done, self.resample)
        wide = c.wide_fraction if (c.curriculum and not cfg.eval_mode) else 0.0
        commands.resample_commands(
            cfg.seed,
            int(heading_mode),
            wide,
            c.small_command_threshold,
            c.lin_vel_x,
            c.lin_vel_y,
            c.ang_vel_z,
            self.step_count,
            self.resample,
            self.lin_x_range,
            self.command,
            self.heading_target,
        )
        dr = cfg.domain_rand
        push_interval = int(round(dr.push_interval_s / self.dt)) if dr.push_interval_s > 0 else 0
        randomisation.apply_disturbances(
            cfg.seed,
            self.step_count,
            self.episode_step,
            self.base_body,
            push_interval,
            dr.push_max_vel,
            dr.force_interval_steps,
            dr.force_max,
            self.d.qpos,
            self.d.qvel,
            self.force,
            self.d.xfrc_applied,
        )
        self._robot_state()
        if heading_mode:
            commands.heading_command(
                c.heading_stiffness, c.wz_limit, self.heading, self.heading_target, self.command
            )

    def _observe(self):
        cfg = self.cfg
        self._commands_and_disturbances()
        self._sample_terrain()
        observations.observations(
            cfg.seed,
            self.step_count,
            cfg.observations.add_noise,
            self.obs_scales,
            self.default_qpos,
            self.command,
            self.base_pos,
            self.base_lin_vel,
            self.base_ang_vel,
            self.projected_gravity,
            self.joint_pos,
            self.joint_vel,
            self.action,
            self.force,
            self.scan_heights,
            self.actor_obs,
            self.critic_obs,
        )
        observations.update_history(self.actor_obs, self.just_reset, self.history)
        self.gim.update(self.actor_obs)

    def _advance(self):
        resets.advance_step(
            self.action,
            self.joint_vel,
            self.action_prev,
            self.action_prev2,
            self.joint_vel_prev,
            self.just_reset,
            self.step_count,
        )

    def _post_physics(self):
        self._rewards_and_terminations()
        self._reset_done()
        self._observe()
        self._advance()

    def _step_device(self):
        self._physics()
        self._post_physics()

    # ----------------------------------------------------------------------------------------------
    # VecEnv

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """(num_envs,) int32 view of the policy steps elapsed in each episode."""
        return self._episode_step_t

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl's runner assigns a new tensor (random start lengths): copy it into the device buffer.
        self._episode_step_t.copy_(value.to(self._episode_step_t.dtype))

    def get_observations(self) -> TensorDict:
        return self.obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        clip = self.cfg.control.clip_actions
        torch.clamp(actions.detach(), -clip, clip, out=self._actions_t)
        with wp.ScopedDevice(self.wp_device):
            if self.graphs is not None:
                timer = self.stage_timer
                if timer is not None:
                    timer.record(0)
                wp.capture_launch(self.graphs[0])
                if timer is not None:
                    timer.record(1)
                wp.capture_launch(self.graphs[1])
                if timer is not None:
                    timer.record(2)
            elif self.wp_device.is_cuda and self.use_graph and self._steps_eager > 0:
                # Every kernel (MuJoCo Warp's generated ones too) was loaded by the eager first step,
                # so the captures only record launches. Two graphs, physics and the rest, so that a
                # benchmark can time the stages in place; replaying both costs one extra launch.
                with wp.ScopedCapture() as physics:
                    self._physics()
                with wp.ScopedCapture() as rest:
                    self._post_physics()
                self.graphs = (physics.graph, rest.graph)
                wp.capture_launch(self.graphs[0])
                wp.capture_launch(self.graphs[1])
            else:
                self._step_device()
                self._steps_eager += 1
        self.extras = {"time_outs": self._time_out_t}
        self._steps_since_log += 1
        if self._steps_since_log >= self.log_interval:
            self.extras["log"] = self.episode_log()
            self._steps_since_log = 0
        return self.obs, self._reward_t, self._done_t, self.extras

    def compile(self) -> None:
        """Compile every kernel, and on CUDA capture the step graphs, without advancing the envs'
        clocks meaningfully: zero-action steps, one eager step (which loads every module) and on
        CUDA with graphs a second one (the capture). Used to measure start-up apart from stepping."""
        zero = torch.zeros((self.num_envs, self.num_actions), device=self.device)
        self.step(zero)
        if self.wp_device.is_cuda and self.use_graph and self.graphs is None:
            self.step(zero)
