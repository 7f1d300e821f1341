"""Domain randomisation: per-env model rows at start-up, actuation at each reset, disturbances.

Physical parameters (friction, payload, centre of mass) are drawn once per env at start-up, as
legged_gym and HIMloco do, into MuJoCo Warp's batched model arrays (one row per world); the caller
then runs mujoco_warp.set_const once so derived constants follow. Actuation (Kp, Kd factors, motor
strength, action delay) is cheap to change and is redrawn at every reset. Pushes and the
continuous base force are applied per env on its own episode clock.
"""

import warp as wp

from kernels.random import STREAM_FORCE, STREAM_PUSH, STREAM_RESET_GAINS, STREAM_STARTUP, env_rng, scale_unit
from kernels.state import base_quat

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py


@wp.struct
class ActuationRanges:
    """Ranges of the per-reset actuation draws."""

    kp: float
    kd: float
    kp_low: float
    kp_high: float
    kd_low: float
    kd_high: float
    strength_low: float
    strength_high: float
    max_delay: int


@wp.kernel
def _randomise_model(
    # in
    seed: int,
    base_body: int,
    robot_geom: wp.array(dtype=int),
    friction_low: float,
    friction_high: float,
    payload_low: float,
    payload_high: float,
    com_low: float,
    com_high: float,
    body_mass_nominal: float,
    body_ipos_nominal: wp.vec3,
    # out
    geom_friction_out: wp.array2d(dtype=wp.vec3),
    body_mass_out: wp.array2d(dtype=float),
    body_ipos_out: wp.array2d(dtype=wp.vec3),
):
    worldid = wp.tid()
    rng = env_rng(seed, STREAM_STARTUP, 0, worldid)
    mu = scale_unit(wp.randf(rng), friction_low, friction_high)
    for i in range(robot_geom.shape[0]):
        g = robot_geom[i]
        f = geom_friction_out[worldid, g]
        geom_friction_out[worldid, g] = wp.vec3(mu, f[1], f[2])
    body_mass_out[worldid, base_body] = body_mass_nominal + scale_unit(
        wp.randf(rng), payload_low, payload_high
    )
    offset = wp.vec3(
        scale_unit(wp.randf(rng), com_low, com_high),
        scale_unit(wp.randf(rng), com_low, com_high),
        scale_unit(wp.randf(rng), com_low, com_high),
    )
    body_ipos_out[worldid, base_body] = body_ipos_nominal + offset


@wp.kernel
def _resample_actuation(
    # in
    seed: int,
    step: wp.array(dtype=int),
    done: wp.array(dtype=int),
    ranges: ActuationRanges,
    # out
    kp_out: wp.array2d(dtype=float),
    kd_out: wp.array2d(dtype=float),
    strength_out: wp.array2d(dtype=float),
    delay_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    if done[worldid] == 0:
        return
    rng = env_rng(seed, STREAM_RESET_GAINS, step[0], worldid)
    for j in range(kp_out.shape[1]):
        kp_out[worldid, j] = ranges.kp * scale_unit(wp.randf(rng), ranges.kp_low, ranges.kp_high)
        kd_out[worldid, j] = ranges.kd * scale_unit(wp.randf(rng), ranges.kd_low, ranges.kd_high)
        strength_out[worldid, j] = scale_unit(wp.randf(rng), ranges.strength_low, ranges.strength_high)
    delay_out[worldid] = wp.randi(rng, 0, ranges.max_delay + 1)


@wp.kernel
def _apply_disturbances(
    # in
    seed: int,
    step: wp.array(dtype=int),
    episode_step: wp.array(dtype=int),
    base_body: int,
    push_interval: int,
    push_max_vel: float,
    force_interval: int,
    force_max: float,
    qpos: wp.array2d(dtype=float),
    # out
    qvel_out: wp.array2d(dtype=float),
    force_out: wp.array(dtype=wp.vec3),
    xfrc_applied_out: wp.array2d(dtype=wp.spatial_vector),
):
    worldid = wp.tid()
    t = episode_step[worldid]
    if push_interval > 0 and t > 0 and t % push_interval == 0:
        rng = env_rng(seed, STREAM_PUSH, step[0], worldid)
        qvel_out[worldid, 0] = scale_unit(wp.randf(rng), -push_max_vel, push_max_vel)
        qvel_out[worldid, 1] = scale_unit(wp.randf(rng), -push_max_vel, push_max_vel)
    if force_max > 0.0:
        if t % force_interval == 0:
            rng = env_rng(seed, STREAM_FORCE, step[0], worldid)
            force_out[worldid] = wp.vec3(
                scale_unit(wp.randf(rng), -force_max, force_max),
                scale_unit(wp.randf(rng), -force_max, force_max),
                scale_unit(wp.randf(rng), -force_max, force_max),
            )
        # The force is held in the base frame (HIMloco's LOCAL_SPACE), so the critic reads it in
        # the frame of its other inputs. xfrc_applied is (force; torque) in the world frame at the
        # body's centre of mass: rotated by the base's current orientation every policy step.
        f = wp.quat_rotate(base_quat(qpos, worldid), force_out[worldid])
        xfrc_applied_out[worldid, base_body] = wp.spatial_vector(f, wp.vec3(0.0))


def randomise_model(
    seed: int,
    base_body: int,
    robot_geom: wp.array,
    friction: tuple[float, float],
    payload: tuple[float, float],
    com_offset: tuple[float, float],
    body_mass_nominal: float,
    body_ipos_nominal: wp.vec3,
    geom_friction_out: wp.array,
    body_mass_out: wp.array,
    body_ipos_out: wp.array,
):
    """Draw each world's friction, base payload and base COM offset into batched model rows.

    Args:
      seed: run seed. base_body: body id of the base.
      robot_geom: (k,) ids of the robot geoms whose sliding friction is randomised (one draw per env).
      friction, payload, com_offset: (low, high) ranges; payload in kg, offset in m per axis.
      body_mass_nominal, body_ipos_nominal: the base's nominal mass and local COM.
      geom_friction_out: (nworld, ngeom) vec3; body_mass_out: (nworld, nbody);
      body_ipos_out: (nworld, nbody) vec3 -- MuJoCo Warp's batched model arrays.
    """
    wp.launch(
        _randomise_model,
        dim=geom_friction_out.shape[0],
        inputs=[
            seed,
            base_body,
            robot_geom,
            friction[0],
            friction[1],
            payload[0],
            payload[1],
            com_offset[0],
            com_offset[1],
            body_mass_nominal,
            body_ipos_nominal,
        ],
        outputs=[geom_friction_out, body_mass_out, body_ipos_out],
    )


def resample_actuation(
    seed: int,
    step: wp.array,
    done: wp.array,
    ranges: ActuationRanges,
    kp_out: wp.array,
    kd_out: wp.array,
    strength_out: wp.array,
    delay_out: wp.array,
):
    """Redraw Kp, Kd (nominal x factor), motor strength (nworld, 12) and delay (nworld,) for done envs."""
    wp.launch(
        _resample_actuation,
        dim=done.shape[0],
        inputs=[seed, step, done, ranges],
        outputs=[kp_out, kd_out, strength_out, delay_out],
    )


def apply_disturbances(
    seed: int,
    step: wp.array,
    episode_step: wp.array,
    base_body: int,
    push_interval: int,
    push_max_vel: float,
    force_interval: int,
    force_max: float,
    qpos: wp.array,
    qvel_out: wp.array,
    force_out: wp.array,
    xfrc_applied_out: wp.array,
):
    """Pushes and the continuous base force, on each env's episode clock.

    Every `push_interval` policy steps (0 = off) the base xy velocity (world frame, as legged_gym's
    push) is set to U(-max, max); every `force_interval` steps the base force is redrawn from
    U(-force_max, force_max)^3 in the base frame (0 = off) and held there until the next draw, its
    world-frame value R(q) f written to xfrc_applied on every call (the base turns under it).

    Args:
      seed, step: run seed and (1,) env-step counter. episode_step: (nworld,).
      base_body: body id of the base.
      qpos: (nworld, nq), a free-joint base first (its quaternion w, x, y, z at 3..6).
      qvel_out: (nworld, nv). force_out: (nworld,) vec3, base frame (the critic observes it).
      xfrc_applied_out: (nworld, nbody) MuJoCo Warp applied forces (world frame).
    """
    wp.launch(
        _apply_disturbances,
        dim=episode_step.shape[0],
        inputs=[
            seed,
            step,
            episode_step,
            base_body,
            push_interval,
            push_max_vel,
            force_interval,
            force_max,
            qpos,
        ],
        outputs=[qvel_out, force_out, xfrc_applied_out],
    )
