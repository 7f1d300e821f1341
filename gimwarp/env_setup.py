"""Construction of the env's model and device buffers (a mixin of gimwarp.env.Go2Env).

Builds the batched MuJoCo Warp model (per-world friction, base mass and COM rows, randomised once
with kernels.randomisation then propagated by mujoco_warp.set_const), the geom role table for the
contact flags, and every Warp buffer the step's kernels read and write, with their torch views.
"""

from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import numpy as np
import warp as wp
from tensordict import TensorDict

from assets import go2
from kernels import hfield_collision, hfield_contacts, observations, randomisation, resets, rewards, state
from kernels.gim import GIMObserver


class EnvSetupMixin:
    """_build_model and _allocate_buffers of Go2Env."""

    def _build_model(self):
        cfg, mjm, n = self.cfg, self.mjm, self.num_envs
        self.d = mjw.make_data(mjm, nworld=n, nconmax=cfg.sim.nconmax, njmax=cfg.sim.njmax)
        sc = self.scene
        self.base_body = mjm.body(go2.BASE_BODY).id
        # the feet and legs that collide with the terrain (contype / conaffinity: not the legs
        # without sim.leg_collisions); with sim.project_hfield_collision the project collides them
        terrain = sc.terrain_geom
        colliding = [
            mjm.geom(name).id
            for name in (*go2.FOOT_GEOMS, *go2.LEG_COLLISION_GEOMS)
            if (mjm.geom_contype[mjm.geom(name).id] & mjm.geom_conaffinity[terrain])
            or (mjm.geom_contype[terrain] & mjm.geom_conaffinity[mjm.geom(name).id])
        ]
        self.project_collided = colliding if cfg.sim.project_hfield_collision else []
        self.m = self._put_model()
        self._static_fills: list = []
        """Launches filling static arrays the step reads (callbacks' inputs): run with the model's
        kernels by _run_model_kernels."""
        self.hfield = observations.HeightField()
        self.hfield.data = self.m.hfield_data
        self.hfield.adr = int(mjm.hfield_adr[sc.hfield_id])
        self.hfield.nrow = int(mjm.hfield_nrow[sc.hfield_id])
        self.hfield.ncol = int(mjm.hfield_ncol[sc.hfield_id])
        self.hfield.size = wp.vec4(*mjm.hfield_size[sc.hfield_id])
        self.hfield.pos = wp.vec3(*mjm.geom_pos[sc.terrain_geom])
        self.hfield_faults = wp.zeros(1, dtype=int)
        """Faulty foot-terrain contacts rebuilt or switched off since the last log (the guard's count)."""
        self.foot_body = wp.array([mjm.body(b).id for b in go2.FOOT_BODIES], dtype=int)
        role = np.full(mjm.ngeom, -1, dtype=np.int32)
        for i, g in enumerate(go2.FOOT_GEOMS):
            role[mjm.geom(g).id] = i
        role[mjm.geom(go2.BASE_GEOM).id] = int(state.GEOM_ROLE_BASE)
        for k, g in enumerate(go2.LEG_COLLISION_GEOMS):
            role[mjm.geom(g).id] = int(state.GEOM_ROLE_LEG) + k
        self.geom_role = wp.array(role, dtype=int)
        if cfg.sim.project_hfield_collision:
            self._install_hfield_collision()
        elif cfg.sim.guard_hfield_contacts:
            self._install_hfield_guard()

    def put_physics_model(self, mujoco_warp_collision: bool = False):
        """The env's MuJoCo Warp model: put_model with the batched fields, the domain randomisation
        of cfg.seed (the same every call) and set_const. The geoms in self.project_collided are
        left out of MuJoCo Warp's collision (zero contype / conaffinity while put_model builds its
        pair filter), unless ``mujoco_warp_collision`` (all of MuJoCo Warp's collision: the raw
        ceiling of gimwarp.bench)."""
        m = self._put_model(mujoco_warp_collision)
        self._randomise_model(m)
        return m

    def _put_model(self, mujoco_warp_collision: bool = False):
        """put_physics_model's host part: the model's arrays, no kernel run yet."""
        mjm, n = self.mjm, self.num_envs
        out = [] if mujoco_warp_collision else self.project_collided
        saved = mjm.geom_contype[out].copy(), mjm.geom_conaffinity[out].copy()
        mjm.geom_contype[out], mjm.geom_conaffinity[out] = 0, 0
        try:
            m = mjw.put_model(mjm, batch_sizes={"geom_friction": n, "body_mass": n, "body_ipos": n})
        finally:
            mjm.geom_contype[out], mjm.geom_conaffinity[out] = saved
        # Printing stays on only for the shared contact buffer running full (a sizing problem of the
        # whole run). A few Newton iterations are a deliberate budget (go2.xml), and per-world
        # overflows are detected, reset and counted by the termination kernel instead.
        m.opt.warn_overflow = int(mjw.OverflowType.BROADPHASE | mjw.OverflowType.NARROWPHASE)
        return m

    def _randomise_model(self, m):
        """put_physics_model's kernels: the domain randomisation of cfg.seed, then set_const."""
        mjm = self.mjm
        robot_geoms = np.array([g for g in range(mjm.ngeom) if mjm.geom_bodyid[g] != 0], dtype=np.int32)
        dr = self.cfg.domain_rand
        randomisation.randomise_model(
            self.cfg.seed,
            self.base_body,
            wp.array(robot_geoms, dtype=int),
            dr.friction,
            dr.payload,
            dr.com_offset,
            float(mjm.body_mass[self.base_body]),
            wp.vec3(*mjm.body_ipos[self.base_body]),
            m.geom_friction,
            m.body_mass,
            m.body_ipos,
        )
        mjw.set_const(m, self.d)  # subtree masses and inverse weights follow the new rows

    def _run_model_kernels(self):
        """The kernels that finish self.m and the static arrays (_randomise_model, _static_fills).
        Go2Env runs them after its parallel precompile, whose pool then compiles their modules
        beside the step's: built one at a time before it, they took 28.7 s of a cold H100's start-up."""
        self._randomise_model(self.m)
        for fill in self._static_fills:
            fill()

    def _hfield_geom_sizes(self, geoms) -> wp.array:
        """(ngeom,) (radius, half-length) of the named sphere / capsule geoms, 0 for the others;
        a clear error for another type, or for a non-zero margin or gap (the exact prism contacts
        assume none), or a rotated terrain."""
        mjm, terrain = self.mjm, self.scene.terrain_geom
        size = np.zeros((mjm.ngeom, 2), dtype=np.float32)
        sphere, capsule = int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        for g in geoms:
            name = mjm.geom(g).name
            if mjm.geom_type[g] not in (sphere, capsule):
                raise ValueError(
                    f"sim.guard_hfield_contacts / sim.project_hfield_collision: geom {name!r} is neither "
                    "a sphere nor a capsule"
                )
            size[g] = mjm.geom_size[g, 0], mjm.geom_size[g, 1] if mjm.geom_type[g] == capsule else 0.0
        for g in [terrain, *np.flatnonzero(size[:, 0])]:
            if mjm.geom_margin[g] != 0.0 or mjm.geom_gap[g] != 0.0:
                raise ValueError(
                    f"sim.guard_hfield_contacts / sim.project_hfield_collision need geom_margin and "
                    f"geom_gap 0 on geom {mjm.geom(g).name!r} (has {mjm.geom_margin[g]}, "
                    f"{mjm.geom_gap[g]}); set both False"
                )
        if not np.allclose(mjm.geom_quat[terrain], [1.0, 0.0, 0.0, 0.0]):
            raise ValueError(
                "sim.guard_hfield_contacts / sim.project_hfield_collision need an unrotated terrain geom"
            )
        return wp.array(size, dtype=wp.vec2)

    def _install_hfield_collision(self):
        """MuJoCo Warp's contactfilter callback (end of collision) adds the feet's and legs'
        contacts with the terrain, computed by kernels/hfield_collision.py."""
        # The callbacks hold what they use, not self: on self.m, a closure over self would make a
        # reference cycle that keeps the env's device buffers alive after its last reference is
        # dropped, until the garbage collector's next full pass (gimwarp.evaluate builds an env per
        # Table I cell).
        terrain, hfield = self.scene.terrain_geom, self.hfield
        self.hfield_guard_size = size = self._hfield_geom_sizes(self.project_collided)
        """(ngeom,) (radius, half-length) of the project-collided geoms, 0 for the others."""
        half = size.numpy()[:, 1]
        spheres = wp.array([g for g in self.project_collided if half[g] == 0.0], dtype=int)
        capsules = wp.array([g for g in self.project_collided if half[g] > 0.0], dtype=int)
        block_max = wp.empty(hfield_collision.block_max_shape(hfield), dtype=float)
        self._static_fills.append(lambda: hfield_collision.block_max_heights(hfield, out=block_max))

        def collide(m, d):
            hfield_collision.collide_hfield(m, d, hfield, block_max, terrain, spheres, capsules, size)

        self.m.callback.contactfilter = collide

    def _install_hfield_guard(self):
        """MuJoCo Warp's contactfilter callback (end of collision, before the constraints) rebuilds
        the faulty foot and leg contacts with the terrain: kernels/hfield_contacts.py."""
        # not self, for the reason _install_hfield_collision gives
        terrain, hfield, faults = self.scene.terrain_geom, self.hfield, self.hfield_faults
        names = (*go2.FOOT_GEOMS, *go2.LEG_COLLISION_GEOMS)
        self.hfield_guard_size = guard_size = self._hfield_geom_sizes([self.mjm.geom(g).id for g in names])
        """(ngeom,) (radius, half-length) of the guarded geoms, 0 for the others."""

        # scratch: the queue of contacts for the full prism search and its length (not env state:
        # the closure holds them, so checkpoints neither save nor expect them)
        suspects = wp.zeros(self.d.contact.dist.shape[0], dtype=int)
        nsuspect = wp.zeros(1, dtype=int)

        def guard(m, d):
            c = d.contact
            hfield_contacts.correct_hfield_contacts(
                hfield,
                terrain,
                guard_size,
                hfield_contacts.TOLERANCE,
                d.geom_xpos,
                d.geom_xmat,
                d.nacon,
                c.geom,
                c.worldid,
                c.geomcollisionid,
                c.dist,
                c.pos,
                c.frame,
                c.type,
                suspects,
                nsuspect,
                faults,
            )

        self.m.callback.contactfilter = guard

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
        self.diverged = z(n, dtype=int)
        self.terrain_height = z(n, dtype=float)
        """World z of the terrain at the point under the base."""
        self.terrain_mean = z(n, dtype=float)
        """Mean world z of the height scan: the ground of the base-height reward and termination."""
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
        self.capacity_peak = z(2, dtype=int)
        # curriculum
        sc = self.scene
        rows, cols = sc.tile_origins.shape[:2]
        self.num_levels = rows
        self.tile_origins = wp.array(sc.tile_origins.astype(f32), dtype=wp.vec3)
        # legged_gym's column assignment: consecutive env blocks per terrain column.
        types = np.floor(np.arange(n) / (n / cols)).astype(np.int32)
        self.terrain_type = wp.array(np.minimum(types, cols - 1), dtype=int)
        self.terrain_level = z(n, dtype=int)
        self.episode_given_s = z(n, dtype=float)
        """Seconds each env's current episode was given (the terrain curriculum's ask)."""
        self.env_origin = z(n, dtype=wp.vec3)
        self.mean_terrain_level = z(1, dtype=float)
        self.iteration = z(1, dtype=int)
        self.last_increase = wp.array([0], dtype=int)
        self.mean_tracking = z(1, dtype=float)
        self.tracking_accum = z(2, dtype=float)
        self.reset_step_sample = z(2, dtype=float)  # legged_gym's curriculum sample, logged only
        # rewards and logs
        self.reward_scales_np = rewards.reward_scales(cfg.rewards.weights, self.dt)
        self.reward_scales = wp.array(self.reward_scales_np)
        lin = rewards.REWARD_TERMS.index("tracking_lin_vel")
        self.command_curriculum_on = bool(
            cfg.commands.curriculum and not cfg.eval_mode and self.reward_scales_np[lin] != 0.0
        )
        """The command curriculum runs (its score is the linear tracking reward's: none without it)."""
        self.command_score_scale = (
            1.0 / (float(self.reward_scales_np[lin]) * self.max_episode_length)
            if self.command_curriculum_on
            else 0.0
        )
        """An episode's linear tracking sum to the command curriculum's score: over its maximum for
        the full episode length (so that falling early counts against it)."""
        self.reward = z(n, dtype=float)
        self.episode_sums = z((n, rewards.NUM_TERMS), dtype=float)
        self.log_sums = z(rewards.NUM_TERMS, dtype=float)
        self.log_counts = z(2, dtype=int)
        # observations
        o = cfg.observations
        self.scan_offsets = wp.array(observations.scan_offsets(), dtype=wp.vec2)
        self.scan_heights = z((n, observations.NUM_SCAN_POINTS), dtype=float)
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
            dt=o.gim_dt,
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
        chains, init.foot_radius = resets.legs_from_model(self.mjm, go2.FOOT_GEOMS)
        init.foot_clearance = i.spawn_clearance
        self.init_params = init
        self.leg_chains = resets.leg_chains(chains)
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
