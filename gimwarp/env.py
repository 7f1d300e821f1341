"""The Go2 locomotion environment on MuJoCo Warp, as an rsl-rl VecEnv.

One env step (captured in a CUDA graph on GPU, plain launches on CPU; no host synchronisation):

    actions -> decimation x (PD torque kernel -> mujoco_warp.step)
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
import time

import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from assets import go2
from gimwarp.config import EnvConfig, validate
from gimwarp.scene import Scene, build_scene
from kernels import commands, control, curriculum, observations, randomisation, resets, rewards, state
from kernels.gim import GIMObserver

OBS_GROUPS = ("policy", "critic", "gim", "history", "estimator_target")
"""Observation groups of the TensorDict: actor one-step obs (45), privileged critic obs (238), GIM
state (450), stacked history (270, newest first) and the estimator's next-step target (45)."""

# Overflow bits after which a world's step is unusable (truncated constraints or hfield contacts)
# and bits MuJoCo Warp raises in every world when the shared contact buffer fills.
_FATAL_OVERFLOW = int(
    mjw.OverflowType.NEFC | mjw.OverflowType.NJMAX_NNZ | mjw.OverflowType.HFIELD | mjw.OverflowType.CCD
)
_GLOBAL_OVERFLOW = int(mjw.OverflowType.BROADPHASE | mjw.OverflowType.NARROWPHASE)


class Go2Env(VecEnv):
    """Batched Go2s on the terrain grid; every per-step stage is a Warp kernel on device buffers."""

    def __init__(self, cfg: EnvConfig, device: str | None = None):
        validate(cfg)
        t0 = time.perf_counter()
        self.cfg = cfg
        self.wp_device = wp.get_device(device)
        self.device = wp.device_to_torch(self.wp_device)
        if self.wp_device.is_cuda:
            # One stream for Warp and torch, so the policy's torch ops and the env's captured graph
            # are ordered without events (graph capture needs Warp's non-default stream).
            torch.cuda.set_stream(wp.stream_to_torch(self.wp_device.stream))
        self.num_envs = cfg.num_envs
        self.num_actions = 12
        self.log_interval = 24
        """Env steps between two extras["log"] entries (train.py sets it to the rollout length)."""
        self.scene: Scene = build_scene(cfg)
        self.mjm = self.scene.mjm
        self.dt = cfg.sim.decimation * float(self.mjm.opt.timestep)
        self.max_episode_length = int(round(cfg.episode_length_s / self.dt))
        self.startup_seconds = {"terrain": self.scene.terrain_seconds}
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
        self.extras: dict = {}
        self._first_reset()
        self.startup_seconds["total"] = time.perf_counter() - t0

    # ----------------------------------------------------------------------------------------------
    # Construction

    def _build_model(self):
        cfg, mjm, n = self.cfg, self.mjm, self.num_envs
        batch = {"geom_friction": n, "body_mass": n, "body_ipos": n}
        self.m = mjw.put_model(mjm, batch_sizes=batch)
        # Printing stays on only for the shared contact buffer running full (a sizing problem of the
        # whole run). A few Newton iterations are a deliberate budget (go2.xml), and per-world
        # overflows are detected, reset and counted by the termination kernel instead.
        self.m.opt.warn_overflow = int(mjw.OverflowType.BROADPHASE | mjw.OverflowType.NARROWPHASE)
        self.d = mjw.make_data(mjm, nworld=n, nconmax=cfg.sim.nconmax, njmax=cfg.sim.njmax)
        sc = self.scene
        self.base_body = mjm.body(go2.BASE_BODY).id
        robot_geoms = np.array([g for g in range(mjm.ngeom) if mjm.geom_bodyid[g] != 0], dtype=np.int32)
        dr = cfg.domain_rand
        randomisation.randomise_model(
            cfg.seed,
            self.base_body,
            wp.array(robot_geoms, dtype=int),
            dr.friction,
            dr.payload,
            dr.com_offset,
            float(mjm.body_mass[self.base_body]),
            wp.vec3(*mjm.body_ipos[self.base_body]),
            self.m.geom_friction,
            self.m.body_mass,
            self.m.body_ipos,
        )
        mjw.set_const(self.m, self.d)  # subtree masses and inverse weights follow the new rows
        self.hfield = observations.HeightField()
        self.hfield.data = self.m.hfield_data
        self.hfield.adr = int(mjm.hfield_adr[sc.hfield_id])
        self.hfield.nrow = int(mjm.hfield_nrow[sc.hfield_id])
        self.hfield.ncol = int(mjm.hfield_ncol[sc.hfield_id])
        self.hfield.size = wp.vec4(*mjm.hfield_size[sc.hfield_id])
        self.hfield.pos = wp.vec3(*mjm.geom_pos[sc.terrain_geom])
        self.foot_body = wp.array([mjm.body(b).id for b in go2.FOOT_BODIES], dtype=int)
        role = np.full(mjm.ngeom, -1, dtype=np.int32)
        for i, g in enumerate(go2.FOOT_GEOMS):
            role[mjm.geom(g).id] = i
        role[mjm.geom(go2.BASE_GEOM).id] = int(state.GEOM_ROLE_BASE)
        for k, g in enumerate(go2.LEG_COLLISION_GEOMS):
            role[mjm.geom(g).id] = int(state.GEOM_ROLE_LEG) + k
        self.geom_role = wp.array(role, dtype=int)

    def _allocate_buffers(self):
        cfg, n, nj = self.cfg, self.num_envs, 12
        mjm = self.mjm
        f32 = np.float32
        z = wp.zeros
        self.default_qpos = wp.array(go2.DEFAULT_JOINT_POS.astype(f32))
        self.torque_limit = wp.array(mjm.actuator_ctrlrange[:, 1].astype(f32))
        lower, upper = mjm.jnt_range[1:, 0], mjm.jnt_range[1:, 1]
        self.joint_lower, self.joint_upper = wp.array(lower.astype(f32)), wp.array(upper.astype(f32))
        mid, half = 0.5 * (lower + upper), 0.5 * (upper - lower) * cfg.rewards.soft_dof_pos_limit
        self.soft_lower, self.soft_upper = (
            wp.array((mid - half).astype(f32)),
            wp.array((mid + half).astype(f32)),
        )
        # actions and actuation
        self.action = z((n, nj), dtype=float)
        self.action_prev = z((n, nj), dtype=float)
        self.action_prev2 = z((n, nj), dtype=float)
        self.kp = wp.full((n, nj), cfg.control.kp, dtype=float)
        self.kd = wp.full((n, nj), cfg.control.kd, dtype=float)
        self.strength = wp.ones((n, nj), dtype=float)
        self.delay = z(n, dtype=int)
        # robot state
        self.base_pos = z(n, dtype=wp.vec3)
        self.base_quat = z(n, dtype=wp.quat)
        self.base_lin_vel = z(n, dtype=wp.vec3)
        self.base_ang_vel = z(n, dtype=wp.vec3)
        self.projected_gravity = z(n, dtype=wp.vec3)
        self.heading = z(n, dtype=float)
        self.joint_pos = z((n, nj), dtype=float)
        self.joint_vel = z((n, nj), dtype=float)
        self.joint_vel_prev = z((n, nj), dtype=float)
        self.foot_pos = z((n, 4), dtype=wp.vec3)
        self.foot_vel = z((n, 4), dtype=wp.vec3)
        self.foot_contact = z((n, 4), dtype=int)
        self.base_contact = z(n, dtype=int)
        self.leg_contact = z(n, dtype=int)
        self.nonfinite = z(n, dtype=int)
        self.terrain_height = z(n, dtype=float)
        # commands, disturbances, episode
        self.command = z(n, dtype=wp.vec3)
        self.heading_target = z(n, dtype=float)
        self.resample = z(n, dtype=int)
        c = cfg.commands
        self.lin_x_range = wp.array(np.array(c.lin_vel_x, dtype=f32))
        self.force = z(n, dtype=wp.vec3)
        self.episode_step = z(n, dtype=int)
        self.just_reset = z(n, dtype=int)
        self.step_count = z(1, dtype=int)
        self.done = z(n, dtype=int)
        self.time_out = z(n, dtype=int)
        self.terminated = z(n, dtype=int)
        self.counters = z(3, dtype=int)
        # curriculum
        sc = self.scene
        rows, cols = sc.tile_origins.shape[:2]
        self.num_levels = rows
        self.tile_origins = wp.array(sc.tile_origins.astype(f32), dtype=wp.vec3)
        # legged_gym's column assignment: consecutive env blocks per terrain column.
        types = np.floor(np.arange(n) / (n / cols)).astype(np.int32)
        self.terrain_type = wp.array(np.minimum(types, cols - 1), dtype=int)
        self.terrain_level = z(n, dtype=int)
        self.env_origin = z(n, dtype=wp.vec3)
        self.mean_terrain_level = z(1, dtype=float)
        self.iteration = z(1, dtype=int)
        self.last_increase = wp.array([0], dtype=int)
        self.mean_tracking = z(1, dtype=float)
        self.tracking_accum = z(2, dtype=float)
        # rewards and logs
        self.reward_scales_np = rewards.reward_scales(cfg.rewards.weights, self.dt)
        self.reward_scales = wp.array(self.reward_scales_np)
        self.reward = z(n, dtype=float)
        self.episode_sums = z((n, rewards.NUM_TERMS), dtype=float)
        self.log_sums = z(rewards.NUM_TERMS, dtype=float)
        self.log_counts = z(2, dtype=int)
        # observations
        o = cfg.observations
        self.scan_offsets = wp.array(observations.scan_offsets(), dtype=wp.vec2)
        self.scan_heights = z((n, observations.NUM_SCAN_POINTS), dtype=float)
        self.no_offsets = z(0, dtype=wp.vec2)
        self.no_heights = z((n, 0), dtype=float)
        self.actor_obs = z((n, observations.NUM_ACTOR_OBS), dtype=float)
        self.critic_obs = z((n, observations.NUM_CRITIC_OBS), dtype=float)
        self.estimator_target = z((n, observations.NUM_ESTIMATOR_TARGET), dtype=float)
        self.history = z((n, o.history_length * observations.NUM_ACTOR_OBS), dtype=float)
        self.gim = GIMObserver(
            n,
            observations.NUM_ACTOR_OBS,
            dim=o.gim_dim,
            eigenvalue=o.gim_eigenvalue,
            window=o.gim_window,
            device=self.wp_device,
            reset_mode=o.gim_reset_mode,
        )
        s = observations.ObsScales()
        s.command = wp.vec3(*o.command_scale)
        s.ang_vel, s.dof_pos, s.dof_vel = o.ang_vel_scale, o.dof_pos_scale, o.dof_vel_scale
        s.lin_vel, s.force, s.height = o.lin_vel_scale, o.force_scale, o.height_scale
        s.noise_ang_vel = o.noise_level * o.noise_ang_vel
        s.noise_gravity = o.noise_level * o.noise_gravity
        s.noise_dof_pos = o.noise_level * o.noise_dof_pos
        s.noise_dof_vel = o.noise_level * o.noise_dof_vel
        s.clip = o.clip
        self.obs_scales = s
        init = resets.InitParams()
        i = cfg.init
        init.xy_range, init.random_yaw, init.vel_range = i.xy_range, int(i.random_yaw), i.vel_range
        init.spawn_height = go2.SPAWN_HEIGHT + i.spawn_clearance
        init.joint_scale_low, init.joint_scale_high = i.joint_pos_scale
        self.init_params = init
        dr = cfg.domain_rand
        act = randomisation.ActuationRanges()
        act.kp, act.kd = cfg.control.kp, cfg.control.kd
        act.kp_low, act.kp_high = dr.kp_factor
        act.kd_low, act.kd_high = dr.kd_factor
        act.strength_low, act.strength_high = dr.motor_strength
        act.max_delay = dr.max_delay_substeps
        self.actuation_ranges = act
        # torch views (zero-copy)
        t = wp.to_torch
        self._actions_t = t(self.action)
        self._reward_t = t(self.reward)
        self._done_t = t(self.done)
        self._time_out_t = t(self.time_out)
        self._episode_step_t = t(self.episode_step)
        self.obs = TensorDict(
            {
                "policy": t(self.actor_obs),
                "critic": t(self.critic_obs),
                "gim": self.gim.state,
                "history": t(self.history),
                "estimator_target": t(self.estimator_target),
            },
            batch_size=[n],
            device=self.device,
        )

    def _first_reset(self):
        cfg, n = self.cfg, self.num_envs
        with wp.ScopedDevice(self.wp_device):
            rows = self.num_levels
            if cfg.terrain.curriculum and not cfg.eval_mode:
                top = min(cfg.terrain.max_init_level, rows - 1)
            else:
                top = rows - 1
            curriculum.initial_terrain_levels(cfg.seed, top, self.terrain_level)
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
            self.done.zero_()
            self._observe()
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
            self.nonfinite,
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
        observations.terrain_heights(
            self.hfield, self.no_offsets, self.base_pos, self.heading, self.no_heights, self.terrain_height
        )
        r = cfg.rewards
        rewards.compute_rewards(
            self.reward_scales,
            r.tracking_sigma,
            self.dt,
            r.base_height_target,
            r.clearance_target,
            self.soft_lower,
            self.soft_upper,
            self.command,
            self.base_pos,
            self.base_quat,
            self.base_lin_vel,
            self.base_ang_vel,
            self.projected_gravity,
            self.terrain_height,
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
            self.nonfinite,
            self.episode_step,
            d.overflow,
            self.done,
            self.time_out,
            self.terminated,
            self.counters,
        )
        observations.estimator_target(
            self.obs_scales,
            self.default_qpos,
            self.base_lin_vel,
            self.base_ang_vel,
            self.projected_gravity,
            self.joint_pos,
            self.joint_vel,
            self.action,
            self.estimator_target,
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
                self.base_pos,
                self.env_origin,
                self.command,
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
        observations.terrain_heights(
            self.hfield,
            self.scan_offsets,
            self.base_pos,
            self.heading,
            self.scan_heights,
            self.terrain_height,
        )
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
        """Compile every kernel (and capture the step graph on CUDA) without advancing the envs' clocks
        meaningfully: one step with zero actions. Used to measure start-up separately from stepping."""
        self.step(torch.zeros((self.num_envs, self.num_actions), device=self.device))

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
        return out

    def load_state_dict(self, state: dict) -> None:
        """Restore state_dict() output into the existing device buffers (graphs stay valid)."""
        arrays = self._state_arrays()
        missing = set(arrays) - set(state)
        if missing:
            raise ValueError(f"env state is missing {sorted(missing)} (saved by another version or config?)")
        for k, arr in arrays.items():
            if tuple(state[k].shape) != tuple(arr.numpy().shape):
                raise ValueError(f"env state {k!r} has shape {state[k].shape}, this env {arr.shape}")
            arr.assign(state[k])
        self._steps_since_log = int(state["_steps_since_log"])

    # ----------------------------------------------------------------------------------------------
    # Logging (device reductions; the host reads them once per log interval)

    def episode_log(self) -> dict[str, torch.Tensor]:
        """Means over the episodes that finished since the last call, then the accumulators restart.

        Reward terms are per second of episode (legged_gym); NLTS / NATS are the per-step linear and
        angular tracking scores exp(-err^2 / sigma) (the paper's Fig. 4), from the same sums.
        """
        with wp.ScopedDevice(self.wp_device):
            curriculum.mean_terrain_level(self.terrain_level, self.mean_terrain_level)
            sums = wp.to_torch(self.log_sums)
            counts = wp.to_torch(self.log_counts).to(torch.float32)
            episodes = counts[0].clamp(min=1.0)
            steps = counts[1].clamp(min=1.0)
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
                log["Metrics/NLTS"] = sums[lin] / float(scales[lin]) / steps
            if scales[ang] != 0.0:
                log["Metrics/NATS"] = sums[ang] / float(scales[ang]) / steps
            log["Curriculum/terrain_level"] = wp.to_torch(self.mean_terrain_level)[0].clone()
            log["Curriculum/max_command_x"] = wp.to_torch(self.lin_x_range)[1].clone()
            counters = wp.to_torch(self.counters).to(torch.float32)
            log["Robustness/nonfinite_resets"] = counters[0].clone()
            log["Robustness/overflow_resets"] = counters[1].clone()
            log["Robustness/contact_buffer_full"] = counters[2].clone()
            log["Episode/finished"] = counts[0].clone()
            out = {k: v.clone() for k, v in log.items()}
            if self.cfg.commands.curriculum and not self.cfg.eval_mode and scales[lin] != 0.0:
                self._command_curriculum(
                    sums[lin] / float(scales[lin]) / self.max_episode_length / episodes, counts[0] > 0
                )
            self.log_sums.zero_()
            self.log_counts.zero_()
            self.counters.zero_()
        return out
