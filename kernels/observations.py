"""Observations: the actor's one-step vector, the critic's privileged vector with its height scan,
the stacked history and the estimator's next-step targets.

Actor o_t (45, docs/RECIPE.md):  [cmd * cmd_scale (3), ang_vel * 0.25 (3), gravity (3),
    (q - q0) * 1 (12), qd * 0.05 (12), previous action (12)] + uniform noise, clipped.
Critic (238):  noiseless o_t (45), lin_vel * 2 (3), disturbance force (base frame) * force_scale (3),
    height scan (187) = clip(base_z - 0.5 - h, -1, 1) * 5 at a 17 x 11 grid (x in [-0.8, 0.8],
    y in [-0.5, 0.5], 0.1 m apart) turned by the base yaw only.
Estimator target (45): noiseless o_t without the command (42), lin_vel * 2 (3): the next-step
    vector HIMloco's target encoder and velocity head regress onto.
"""

import numpy as np
import warp as wp

from kernels.heightfield import hfield_height
from kernels.random import STREAM_NOISE, env_rng

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

NUM_ACTOR_OBS = wp.constant(45)
NUM_SCAN_POINTS = 187
NUM_CRITIC_OBS = NUM_ACTOR_OBS + 3 + 3 + NUM_SCAN_POINTS
NUM_ESTIMATOR_TARGET = NUM_ACTOR_OBS


def scan_offsets() -> np.ndarray:
    """(187, 2) base-yaw-frame xy offsets of the height scan, x-major (legged_gym's grid)."""
    xs = np.linspace(-0.8, 0.8, 17)
    ys = np.linspace(-0.5, 0.5, 11)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2).astype(np.float32)


@wp.struct
class ObsScales:
    """Scales and noise amplitudes of the actor observation (noise after scaling)."""

    command: wp.vec3
    ang_vel: float
    dof_pos: float
    dof_vel: float
    lin_vel: float
    force: float
    height: float
    noise_ang_vel: float
    noise_gravity: float
    noise_dof_pos: float
    noise_dof_vel: float
    clip: float


@wp.struct
class HeightField:
    """One MuJoCo heightfield geom, as kernels.heightfield.hfield_height reads it."""

    data: wp.array(dtype=float)
    adr: int
    nrow: int
    ncol: int
    size: wp.vec4
    pos: wp.vec3


@wp.kernel
def _sample_terrain_heights(
    # in
    hfield: HeightField,
    offsets: wp.array(dtype=wp.vec2),
    base_pos: wp.array(dtype=wp.vec3),
    heading: wp.array(dtype=float),
    # out
    heights_out: wp.array2d(dtype=float),
    base_height_out: wp.array(dtype=float),
):
    worldid, i = wp.tid()
    p = base_pos[worldid]
    x = p[0]
    y = p[1]
    if i < offsets.shape[0]:  # one extra thread per env: the point under the base itself
        o = offsets[i]
        c = wp.cos(heading[worldid])
        s = wp.sin(heading[worldid])
        x += c * o[0] - s * o[1]
        y += s * o[0] + c * o[1]
    h = hfield_height(hfield.data, hfield.adr, hfield.nrow, hfield.ncol, hfield.size, hfield.pos, x, y)
    if i < offsets.shape[0]:
        heights_out[worldid, i] = h
    else:
        base_height_out[worldid] = h


@wp.kernel
def _average_scan_heights(
    # in
    heights: wp.array2d(dtype=float),
    # out
    mean_out: wp.array(dtype=float),
):
    worldid = wp.tid()
    total = float(0.0)
    for i in range(heights.shape[1]):  # serial, not atomic: the same sum order on every device
        total += heights[worldid, i]
    mean_out[worldid] = total / float(heights.shape[1])


@wp.func
def _proprio_value(
    i: int,
    worldid: int,
    scales: ObsScales,
    default_qpos: wp.array(dtype=float),
    base_ang_vel: wp.array(dtype=wp.vec3),
    projected_gravity: wp.array(dtype=wp.vec3),
    joint_pos: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
    action: wp.array2d(dtype=float),
) -> float:
    """Entry i in [3, 45) of the noiseless, unclipped one-step observation (the layout, once)."""
    if i < 6:
        return base_ang_vel[worldid][i - 3] * scales.ang_vel
    if i < 9:
        return projected_gravity[worldid][i - 6]
    if i < 21:
        return (joint_pos[worldid, i - 9] - default_qpos[i - 9]) * scales.dof_pos
    if i < 33:
        return joint_vel[worldid, i - 21] * scales.dof_vel
    return action[worldid, i - 33]


@wp.func
def _noise_amplitude(i: int, scales: ObsScales) -> float:
    """Uniform noise amplitude of entry i of the actor observation (0: command and action)."""
    if i < 3:
        return 0.0
    if i < 6:
        return scales.noise_ang_vel
    if i < 9:
        return scales.noise_gravity
    if i < 21:
        return scales.noise_dof_pos
    if i < 33:
        return scales.noise_dof_vel
    return 0.0


@wp.kernel
def _compute_observations(
    # in
    seed: int,
    step: wp.array(dtype=int),
    add_noise: int,
    scales: ObsScales,
    default_qpos: wp.array(dtype=float),
    command: wp.array(dtype=wp.vec3),
    base_pos: wp.array(dtype=wp.vec3),
    base_lin_vel: wp.array(dtype=wp.vec3),
    base_ang_vel: wp.array(dtype=wp.vec3),
    projected_gravity: wp.array(dtype=wp.vec3),
    joint_pos: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
    action: wp.array2d(dtype=float),
    force: wp.array(dtype=wp.vec3),
    heights: wp.array2d(dtype=float),
    # out
    actor_out: wp.array2d(dtype=float),
    critic_out: wp.array2d(dtype=float),
):
    worldid = wp.tid()
    rng = env_rng(seed, STREAM_NOISE, step[0], worldid)
    lim = scales.clip
    cmd = command[worldid]
    for k in range(3):
        v = wp.clamp(cmd[k] * scales.command[k], -lim, lim)
        critic_out[worldid, k] = v
        actor_out[worldid, k] = v
    for i in range(3, NUM_ACTOR_OBS):
        v = _proprio_value(
            i, worldid, scales, default_qpos, base_ang_vel, projected_gravity, joint_pos, joint_vel, action
        )
        critic_out[worldid, i] = wp.clamp(v, -lim, lim)
        amplitude = _noise_amplitude(i, scales)
        if add_noise and amplitude > 0.0:
            v += (2.0 * wp.randf(rng) - 1.0) * amplitude
        actor_out[worldid, i] = wp.clamp(v, -lim, lim)
    u = base_lin_vel[worldid]
    f = force[worldid]
    for k in range(3):
        critic_out[worldid, 45 + k] = wp.clamp(u[k] * scales.lin_vel, -lim, lim)
        critic_out[worldid, 48 + k] = wp.clamp(f[k] * scales.force, -lim, lim)
    base_z = base_pos[worldid][2]
    for i in range(critic_out.shape[1] - 51):
        h = wp.clamp(base_z - 0.5 - heights[worldid, i], -1.0, 1.0) * scales.height
        critic_out[worldid, 51 + i] = wp.clamp(h, -lim, lim)


@wp.kernel
def _compute_estimator_target(
    # in
    scales: ObsScales,
    default_qpos: wp.array(dtype=float),
    base_lin_vel: wp.array(dtype=wp.vec3),
    base_ang_vel: wp.array(dtype=wp.vec3),
    projected_gravity: wp.array(dtype=wp.vec3),
    joint_pos: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
    action: wp.array2d(dtype=float),
    diverged: wp.array(dtype=int),
    # out
    target_out: wp.array2d(dtype=float),
):
    worldid = wp.tid()
    if diverged[worldid] != 0:
        # An exploded (or NaN) state has no next state worth predicting; its velocities, clipped,
        # would still be 10-1000x an ordinary sample's error and dominate the estimator's MSE.
        # Its target is the nominal standing state instead: zeros, gravity straight down.
        for i in range(target_out.shape[1]):
            target_out[worldid, i] = 0.0
        target_out[worldid, 8 - 3] = -1.0  # obs index 8: projected gravity z
        return
    lim = scales.clip
    for i in range(3, NUM_ACTOR_OBS):
        v = _proprio_value(
            i, worldid, scales, default_qpos, base_ang_vel, projected_gravity, joint_pos, joint_vel, action
        )
        target_out[worldid, i - 3] = wp.clamp(v, -lim, lim)
    u = base_lin_vel[worldid]
    for k in range(3):
        target_out[worldid, NUM_ACTOR_OBS - 3 + k] = wp.clamp(u[k] * scales.lin_vel, -lim, lim)


@wp.kernel
def _update_history(
    # in
    obs: wp.array2d(dtype=float),
    just_reset: wp.array(dtype=int),
    # out
    history_out: wp.array2d(dtype=float),
):
    worldid, c = wp.tid()
    nobs = obs.shape[1]
    length = history_out.shape[1] // nobs
    y = obs[worldid, c]
    if just_reset[worldid]:
        for i in range(length):
            history_out[worldid, i * nobs + c] = y
        return
    for ii in range(length - 1):
        i = length - 1 - ii
        history_out[worldid, i * nobs + c] = history_out[worldid, (i - 1) * nobs + c]
    history_out[worldid, c] = y


def terrain_heights(
    hfield: HeightField,
    offsets: wp.array,
    base_pos: wp.array,
    heading: wp.array,
    heights_out: wp.array,
    base_height_out: wp.array,
    scan_mean_out: wp.array | None = None,
):
    """Terrain z under each env's scan points and under its base, and the scan's mean.

    Args:
      hfield: the terrain heightfield.
      offsets: (npoint,) wp.vec2 scan offsets in the base-yaw frame (scan_offsets()); with
        npoint = 0 only the height under the base is computed.
      base_pos: (nworld,) base positions; heading: (nworld,) base yaw.
      heights_out: (nworld, npoint) world z of the terrain under the scan points.
      base_height_out: (nworld,) world z of the terrain under the base.
      scan_mean_out: (nworld,) if given, the mean of each env's npoint heights: the ground the
        base-height reward and the too-low termination measure from (legged_gym and HIMloco use
        the scan's mean too). On stairs the point under the base jumps by a riser as the base
        passes an edge; the mean over the 1.6 x 1.0 m scan moves smoothly.
    """
    if scan_mean_out is not None and offsets.shape[0] == 0:
        raise ValueError("terrain_heights: scan_mean_out needs at least one scan offset, got none")
    wp.launch(
        _sample_terrain_heights,
        dim=(base_pos.shape[0], offsets.shape[0] + 1),
        inputs=[hfield, offsets, base_pos, heading],
        outputs=[heights_out, base_height_out],
    )
    if scan_mean_out is not None:
        wp.launch(_average_scan_heights, dim=base_pos.shape[0], inputs=[heights_out], outputs=[scan_mean_out])


def observations(
    seed: int,
    step: wp.array,
    add_noise: bool,
    scales: ObsScales,
    default_qpos: wp.array,
    command: wp.array,
    base_pos: wp.array,
    base_lin_vel: wp.array,
    base_ang_vel: wp.array,
    projected_gravity: wp.array,
    joint_pos: wp.array,
    joint_vel: wp.array,
    action: wp.array,
    force: wp.array,
    heights: wp.array,
    actor_out: wp.array,
    critic_out: wp.array,
):
    """Write the actor (noisy) and critic (noiseless, privileged) observations.

    Args:
      seed: run seed; step: (1,) env-step counter (noise draws differ per step).
      add_noise: add the actor's uniform noise.
      scales: ObsScales.
      default_qpos: (12,) q0.
      command: (nworld,) (vx, vy, wz).
      base_pos, base_lin_vel, base_ang_vel, projected_gravity: (nworld,) vec3 (kernels.state).
      joint_pos, joint_vel: (nworld, 12).
      action: (nworld, 12) the action applied in the step just simulated.
      force: (nworld,) disturbance force on the base, N, base frame (kernels.randomisation).
      heights: (nworld, 187) terrain_heights() scan output.
      actor_out: (nworld, 45).
      critic_out: (nworld, 238).
    """
    wp.launch(
        _compute_observations,
        dim=actor_out.shape[0],
        inputs=[
            seed,
            step,
            int(add_noise),
            scales,
            default_qpos,
            command,
            base_pos,
            base_lin_vel,
            base_ang_vel,
            projected_gravity,
            joint_pos,
            joint_vel,
            action,
            force,
            heights,
        ],
        outputs=[actor_out, critic_out],
    )


def estimator_target(
    scales: ObsScales,
    default_qpos: wp.array,
    base_lin_vel: wp.array,
    base_ang_vel: wp.array,
    projected_gravity: wp.array,
    joint_pos: wp.array,
    joint_vel: wp.array,
    action: wp.array,
    diverged: wp.array,
    target_out: wp.array,
):
    """Write the estimator's next-step target (nworld, 45) from the current (pre-reset) state.

    Layout: noiseless o_t[3:45] (ang_vel, gravity, q - q0, qd, action: 42), lin_vel * scale (3).
    diverged: (nworld,) int, 1 where the state diverged (kernels.state): those worlds get the
    nominal standing target (all zeros but projected gravity z = -1), not their exploded state.
    """
    wp.launch(
        _compute_estimator_target,
        dim=target_out.shape[0],
        inputs=[
            scales,
            default_qpos,
            base_lin_vel,
            base_ang_vel,
            projected_gravity,
            joint_pos,
            joint_vel,
            action,
            diverged,
        ],
        outputs=[target_out],
    )


def update_history(obs: wp.array, just_reset: wp.array, history_out: wp.array):
    """Push obs (nworld, 45) into the stacked history (nworld, L * 45), newest first.

    Envs with just_reset (nworld,) set fill every slot with obs (as the GIM "hold" reset does).
    """
    wp.launch(_update_history, dim=obs.shape, inputs=[obs, just_reset], outputs=[history_out])
