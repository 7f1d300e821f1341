"""Terminations, episode bookkeeping and in-place resets of the envs that are done.

Only done envs are touched by the reset kernels; everything else is bit-identical afterwards.
A reset writes MuJoCo Warp's qpos/qvel (and clears its warm-start, controls and applied forces), so
the observation kernels, which read qpos/qvel, see the new episode's first state at once.
"""

import numpy as np
import warp as wp

from kernels.heightfield import hfield_height
from kernels.observations import HeightField
from kernels.random import STREAM_RESET_STATE, env_rng, scale_unit

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py


@wp.struct
class InitParams:
    """How a reset places the robot (gimwarp.config.InitConfig)."""

    xy_range: float
    random_yaw: int
    vel_range: float
    spawn_height: float
    joint_scale_low: float
    joint_scale_high: float
    foot_radius: float
    foot_clearance: float


@wp.struct
class LegChains:
    """Each leg's kinematic chain from the base to its foot sphere (legs_from_model), for placing
    the drawn pose above the terrain at a reset."""

    offset: wp.array2d(dtype=wp.vec3)
    """(legs, 4): hinge bodies' positions in their parents, then the foot centre in the last one."""
    axis: wp.array2d(dtype=wp.vec3)
    """(legs, 3): hinge axes, in their bodies."""
    joint: wp.array2d(dtype=int)
    """(legs, 3): index of each hinge among the 12 actuated joints (qpos[7 + index])."""


def legs_from_model(mjm, foot_geoms) -> tuple[dict[str, np.ndarray], float]:
    """The chain arrays of LegChains (numpy) and the foot radius, read from the MuJoCo model: for
    each foot geom, the three hinge bodies between the floating base and the foot. Raises
    ValueError for a model outside what the reset kernel's forward kinematics covers (rotated
    bodies, offset joints, other than three hinges per leg, different foot radii)."""
    import mujoco

    offsets, axes, joints, radii = [], [], [], []
    for name in foot_geoms:
        g = mjm.geom(name).id
        body, tail = int(mjm.geom_bodyid[g]), np.array(mjm.geom_pos[g], np.float64)
        chain = []
        while mjm.body_parentid[body] != 0:  # up to the floating base (a child of the world)
            chain.append(body)
            body = int(mjm.body_parentid[body])
        hinges = []
        for b in chain:  # foot first
            if not np.allclose(mjm.body_quat[b], (1, 0, 0, 0)):
                raise ValueError(
                    f"legs_from_model: body {mjm.body(b).name!r} is rotated; leg bodies must be unrotated"
                )
            nj = int(mjm.body_jntnum[b])
            if nj == 0 and not hinges:
                tail = tail + mjm.body_pos[b]  # a fixed foot body: part of the foot offset
                continue
            j = int(mjm.body_jntadr[b])
            if (
                nj != 1
                or mjm.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE
                or not np.allclose(mjm.jnt_pos[j], 0)
            ):
                raise ValueError(f"legs_from_model: body {mjm.body(b).name!r} needs one hinge at its origin")
            hinges.append((mjm.body_pos[b], mjm.jnt_axis[j], int(mjm.jnt_qposadr[j]) - 7))
        if len(hinges) != 3:
            raise ValueError(
                f"legs_from_model: foot {name!r} has {len(hinges)} hinges to the base, the kernel takes 3"
            )
        hinges.reverse()  # base to foot
        offsets.append([h[0] for h in hinges] + [tail])
        axes.append([h[1] for h in hinges])
        joints.append([h[2] for h in hinges])
        radii.append(float(mjm.geom_size[g][0]))
    if max(radii) - min(radii) > 1e-9:
        raise ValueError(f"legs_from_model: foot radii differ ({radii}); the kernel takes one")
    f32 = np.float32
    arrays = {
        "offset": np.array(offsets, f32),
        "axis": np.array(axes, f32),
        "joint": np.array(joints, np.int32),
    }
    return arrays, radii[0]


def leg_chains(arrays: dict[str, np.ndarray]) -> LegChains:
    """LegChains on the current device from legs_from_model's arrays."""
    chains = LegChains()
    chains.offset = wp.array(arrays["offset"], dtype=wp.vec3)
    chains.axis = wp.array(arrays["axis"], dtype=wp.vec3)
    chains.joint = wp.array(arrays["joint"], dtype=int)
    return chains


@wp.func
def _foot_in_base(legs: LegChains, leg: int, qpos: wp.array2d(dtype=float), worldid: int) -> wp.vec3:
    p = legs.offset[leg, 3]
    for k in range(3):
        i = 2 - k  # from the last hinge back to the base
        angle = qpos[worldid, 7 + legs.joint[leg, i]]
        p = legs.offset[leg, i] + wp.quat_rotate(wp.quat_from_axis_angle(legs.axis[leg, i], angle), p)
    return p


@wp.kernel
def _check_terminations(
    # in
    max_episode_steps: int,
    terminate_on_base_contact: int,
    cos_max_tilt: float,
    min_base_height: float,
    fatal_overflow: int,
    global_overflow: int,
    base_contact: wp.array(dtype=int),
    projected_gravity: wp.array(dtype=wp.vec3),
    base_pos: wp.array(dtype=wp.vec3),
    terrain_height: wp.array(dtype=float),
    terrain_mean: wp.array(dtype=float),
    diverged: wp.array(dtype=int),
    # out
    episode_step_out: wp.array(dtype=int),
    overflow_out: wp.array(dtype=int),
    done_out: wp.array(dtype=int),
    time_out_out: wp.array(dtype=int),
    terminated_out: wp.array(dtype=int),
    counters_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    steps = episode_step_out[worldid] + 1
    episode_step_out[worldid] = steps
    bad = diverged[worldid] != 0
    flags = overflow_out[worldid]
    lost = (flags & fatal_overflow) != 0
    if bad:
        wp.atomic_add(counters_out, 0, 1)
    if lost:
        wp.atomic_add(counters_out, 1, 1)
    if (flags & global_overflow) != 0 and worldid == 0:
        # nacon > naconmax is flagged in every world: count it once and do not reset everyone.
        wp.atomic_add(counters_out, 2, 1)
    overflow_out[worldid] = 0
    fell = projected_gravity[worldid][2] > -cos_max_tilt
    if terminate_on_base_contact and base_contact[worldid] != 0:
        fell = True
    # The lower of the two grounds: the point under the base reads the upper tread as the base
    # passes a riser; the scan's mean, at the foot of a flight, is raised by the treads ahead.
    ground = wp.min(terrain_height[worldid], terrain_mean[worldid])
    if base_pos[worldid][2] - ground < min_base_height:
        fell = True  # sunk into the ground or walked off the edge of the heightfield
    terminated = fell or bad or lost
    timed_out = (steps >= max_episode_steps) and not terminated
    done_out[worldid] = int(terminated or timed_out)
    time_out_out[worldid] = int(timed_out)
    terminated_out[worldid] = int(terminated)


@wp.kernel
def _log_finished_episodes(
    # in
    done: wp.array(dtype=int),
    episode_step: wp.array(dtype=int),
    # out
    episode_sums_out: wp.array2d(dtype=float),
    log_sums_out: wp.array(dtype=float),
    log_counts_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    if done[worldid] == 0:
        return
    for t in range(episode_sums_out.shape[1]):
        wp.atomic_add(log_sums_out, t, episode_sums_out[worldid, t])
        episode_sums_out[worldid, t] = 0.0
    wp.atomic_add(log_counts_out, 0, 1)
    wp.atomic_add(log_counts_out, 1, episode_step[worldid])


@wp.kernel
def _reset_robots(
    # in
    seed: int,
    step: wp.array(dtype=int),
    done: wp.array(dtype=int),
    init: InitParams,
    legs: LegChains,
    hfield: HeightField,
    env_origin: wp.array(dtype=wp.vec3),
    default_qpos: wp.array(dtype=float),
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    # out
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
    qacc_warmstart_out: wp.array2d(dtype=float),
    ctrl_out: wp.array2d(dtype=float),
    xfrc_applied_out: wp.array2d(dtype=wp.spatial_vector),
    action_out: wp.array2d(dtype=float),
    action_prev_out: wp.array2d(dtype=float),
    action_prev2_out: wp.array2d(dtype=float),
    joint_vel_prev_out: wp.array2d(dtype=float),
    force_out: wp.array(dtype=wp.vec3),
    episode_step_out: wp.array(dtype=int),
    just_reset_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    if done[worldid] == 0:
        return
    rng = env_rng(seed, STREAM_RESET_STATE, step[0], worldid)
    o = env_origin[worldid]
    x = o[0] + scale_unit(wp.randf(rng), -init.xy_range, init.xy_range)
    y = o[1] + scale_unit(wp.randf(rng), -init.xy_range, init.xy_range)
    ground = hfield_height(hfield.data, hfield.adr, hfield.nrow, hfield.ncol, hfield.size, hfield.pos, x, y)
    yaw = float(0.0)
    if init.random_yaw:
        yaw = scale_unit(wp.randf(rng), -wp.pi, wp.pi)
    qpos_out[worldid, 0] = x
    qpos_out[worldid, 1] = y
    qpos_out[worldid, 3] = wp.cos(0.5 * yaw)  # (w, x, y, z): a rotation about z
    qpos_out[worldid, 4] = 0.0
    qpos_out[worldid, 5] = 0.0
    qpos_out[worldid, 6] = wp.sin(0.5 * yaw)
    for k in range(6):
        qvel_out[worldid, k] = scale_unit(wp.randf(rng), -init.vel_range, init.vel_range)
    for j in range(default_qpos.shape[0]):
        q = default_qpos[j] * scale_unit(wp.randf(rng), init.joint_scale_low, init.joint_scale_high)
        qpos_out[worldid, 7 + j] = wp.clamp(q, joint_lower[j], joint_upper[j])
        qvel_out[worldid, 6 + j] = 0.0
        action_out[worldid, j] = 0.0
        action_prev_out[worldid, j] = 0.0
        action_prev2_out[worldid, j] = 0.0
        joint_vel_prev_out[worldid, j] = 0.0
    # Height: spawn_height above the terrain under the base (or the origin's platform), and high
    # enough that every foot of the drawn pose clears the terrain under it. Without the feet,
    # scaled joints and slopes, steps or blocks under a foot left it up to 3.5 cm inside the
    # ground, where MuJoCo Warp's heightfield collision can return contacts metres deep once the
    # foot sphere's centre is below the surface (scripts/probe_hfield_contacts.py).
    z = wp.max(ground, o[2]) + init.spawn_height
    heading = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    for leg in range(legs.offset.shape[0]):
        f = wp.quat_rotate(heading, _foot_in_base(legs, leg, qpos_out, worldid))
        under = hfield_height(
            hfield.data, hfield.adr, hfield.nrow, hfield.ncol, hfield.size, hfield.pos, x + f[0], y + f[1]
        )
        z = wp.max(z, under + init.foot_radius + init.foot_clearance - f[2])
    qpos_out[worldid, 2] = z
    for k in range(qacc_warmstart_out.shape[1]):
        qacc_warmstart_out[worldid, k] = 0.0
    for k in range(ctrl_out.shape[1]):
        ctrl_out[worldid, k] = 0.0
    for b in range(xfrc_applied_out.shape[1]):
        xfrc_applied_out[worldid, b] = wp.spatial_vector()
    force_out[worldid] = wp.vec3(0.0)
    episode_step_out[worldid] = 0
    just_reset_out[worldid] = 1


@wp.kernel
def _advance_step(
    # in
    action: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
    # out
    action_prev_out: wp.array2d(dtype=float),
    action_prev2_out: wp.array2d(dtype=float),
    joint_vel_prev_out: wp.array2d(dtype=float),
    just_reset_out: wp.array(dtype=int),
    step_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    for j in range(action.shape[1]):
        action_prev2_out[worldid, j] = action_prev_out[worldid, j]
        action_prev_out[worldid, j] = action[worldid, j]
        joint_vel_prev_out[worldid, j] = joint_vel[worldid, j]
    just_reset_out[worldid] = 0
    if worldid == 0:
        step_out[0] = step_out[0] + 1  # no thread of this launch reads it


def check_terminations(
    max_episode_steps: int,
    terminate_on_base_contact: bool,
    cos_max_tilt: float,
    min_base_height: float,
    fatal_overflow: int,
    global_overflow: int,
    base_contact: wp.array,
    projected_gravity: wp.array,
    base_pos: wp.array,
    terrain_height: wp.array,
    terrain_mean: wp.array,
    diverged: wp.array,
    episode_step_out: wp.array,
    overflow_out: wp.array,
    done_out: wp.array,
    time_out_out: wp.array,
    terminated_out: wp.array,
    counters_out: wp.array,
):
    """Advance episode counters and decide which envs end this step.

    Args:
      max_episode_steps: episode limit in policy steps (a time-out, bootstrapped by PPO).
      terminate_on_base_contact: end the episode when the base touches the terrain.
      cos_max_tilt: cos of the tilt limit; the episode ends when gravity_z > -cos_max_tilt.
      min_base_height: the episode ends when the base is lower than this above the terrain.
      fatal_overflow: MuJoCo Warp overflow bits after which a world's step is unusable (its
        contacts or constraints were truncated): the env is reset and counted.
      global_overflow: overflow bits that MuJoCo Warp sets in every world at once (the shared
        contact buffer ran full): counted once, not reset.
      base_contact, diverged: (nworld,) int flags from kernels.state.
      projected_gravity: (nworld,) vec3. base_pos: (nworld,) vec3.
      terrain_height, terrain_mean: (nworld,) world z of the terrain at the point under the base
        and the mean of the height scan (observations.terrain_heights); the base height is
        measured from the lower of the two.
      episode_step_out: (nworld,) int, incremented.
      overflow_out: (nworld,) MuJoCo Warp's sticky overflow bitmask, cleared after reading.
      done_out, time_out_out, terminated_out: (nworld,) int.
      counters_out: (3,) int, accumulated: [diverged-state resets, overflow resets, global overflows].
    """
    wp.launch(
        _check_terminations,
        dim=done_out.shape[0],
        inputs=[
            max_episode_steps,
            int(terminate_on_base_contact),
            cos_max_tilt,
            min_base_height,
            fatal_overflow,
            global_overflow,
            base_contact,
            projected_gravity,
            base_pos,
            terrain_height,
            terrain_mean,
            diverged,
        ],
        outputs=[episode_step_out, overflow_out, done_out, time_out_out, terminated_out, counters_out],
    )


@wp.kernel
def _record_capacity_use(
    # in
    nefc: wp.array(dtype=int),
    nacon: wp.array(dtype=int),
    # out
    peak_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    wp.atomic_max(peak_out, 0, nefc[worldid])
    if worldid == 0:
        wp.atomic_max(peak_out, 1, nacon[0])


def record_capacity_use(nefc: wp.array, nacon: wp.array, peak_out: wp.array):
    """Keep the peak use of MuJoCo Warp's capacities since peak_out was last zeroed, so that
    njmax / nconmax can be sized from measured use (the logs show it per iteration).

    Args:
      nefc: (nworld,) constraint rows of each world (capacity: njmax per world).
      nacon: (1,) contacts of all worlds (capacity: nconmax x nworld, pooled).
      peak_out: (2,) int, accumulated: [max rows of one world, max contacts of all worlds].
    """
    wp.launch(_record_capacity_use, dim=nefc.shape[0], inputs=[nefc, nacon], outputs=[peak_out])


def log_finished_episodes(
    done: wp.array,
    episode_step: wp.array,
    episode_sums_out: wp.array,
    log_sums_out: wp.array,
    log_counts_out: wp.array,
):
    """Move the reward sums of finished episodes into the log accumulators and clear them.

    Args:
      done: (nworld,) int.
      episode_step: (nworld,) length of the episode that just ended (before the reset zeroes it).
      episode_sums_out: (nworld, nterm) per-term episode sums, zeroed for done envs.
      log_sums_out: (nterm,) accumulated sums over finished episodes.
      log_counts_out: (2,) accumulated [finished episodes, their total steps].
    """
    wp.launch(
        _log_finished_episodes,
        dim=done.shape[0],
        inputs=[done, episode_step],
        outputs=[episode_sums_out, log_sums_out, log_counts_out],
    )


def reset_robots(
    seed: int,
    step: wp.array,
    done: wp.array,
    init: InitParams,
    legs: LegChains,
    hfield: HeightField,
    env_origin: wp.array,
    default_qpos: wp.array,
    joint_lower: wp.array,
    joint_upper: wp.array,
    qpos_out: wp.array,
    qvel_out: wp.array,
    qacc_warmstart_out: wp.array,
    ctrl_out: wp.array,
    xfrc_applied_out: wp.array,
    action_out: wp.array,
    action_prev_out: wp.array,
    action_prev2_out: wp.array,
    joint_vel_prev_out: wp.array,
    force_out: wp.array,
    episode_step_out: wp.array,
    just_reset_out: wp.array,
):
    """Start a new episode in every done env, in place.

    The base goes to its origin + U(-xy, xy), `spawn_height` above the higher of the terrain there
    and the origin's platform, or higher where a foot of the drawn pose would come closer than
    `foot_clearance` to the terrain under it; level, with a random yaw (optional) and base
    velocities U(-v, v); joints at q0 x U(low, high) clipped to their limits, at rest. Actions,
    previous actions and velocities, controls, applied forces and the solver warm-start are
    cleared; episode_step = 0; just_reset = 1
    (the history and GIM kernels read it; _advance_step clears it).

    Args:
      seed, step: run seed and (1,) env-step counter.
      done: (nworld,) int mask.
      init: InitParams. legs: LegChains of the model. hfield: the terrain. env_origin: (nworld,) vec3.
      default_qpos, joint_lower, joint_upper: (12,).
      qpos_out (nworld, nq), qvel_out (nworld, nv), qacc_warmstart_out (nworld, nv),
      ctrl_out (nworld, nu), xfrc_applied_out (nworld, nbody): MuJoCo Warp data.
      action_out, action_prev_out, action_prev2_out, joint_vel_prev_out: (nworld, 12).
      force_out: (nworld,) vec3 disturbance force. episode_step_out, just_reset_out: (nworld,) int.
    """
    wp.launch(
        _reset_robots,
        dim=done.shape[0],
        inputs=[seed, step, done, init, legs, hfield, env_origin, default_qpos, joint_lower, joint_upper],
        outputs=[
            qpos_out,
            qvel_out,
            qacc_warmstart_out,
            ctrl_out,
            xfrc_applied_out,
            action_out,
            action_prev_out,
            action_prev2_out,
            joint_vel_prev_out,
            force_out,
            episode_step_out,
            just_reset_out,
        ],
    )


def advance_step(
    action: wp.array,
    joint_vel: wp.array,
    action_prev_out: wp.array,
    action_prev2_out: wp.array,
    joint_vel_prev_out: wp.array,
    just_reset_out: wp.array,
    step_out: wp.array,
):
    """End-of-step bookkeeping: shift action and joint-velocity histories, clear just_reset,
    increment the (1,) env-step counter. Arrays (nworld, 12) and (nworld,)."""
    wp.launch(
        _advance_step,
        dim=action.shape[0],
        inputs=[action, joint_vel],
        outputs=[action_prev_out, action_prev2_out, joint_vel_prev_out, just_reset_out, step_out],
    )
