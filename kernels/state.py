"""Robot state in the frames that observations and rewards use, read from MuJoCo Warp's data.

One thread per world reads the floating base and joints straight from `qpos`/`qvel` (so the state is
valid right after a reset writes them, before any physics step), and the feet from the kinematics of
the last physics substep (`xpos`, `cvel`: these lag the integrated state by one substep, 5 ms).
A second launch scans the contact list and flags feet, base and leg contacts per world.

Conventions: MuJoCo's free joint stores qpos[3:7] = (w, x, y, z) and qvel[3:6] = angular velocity
in the base frame; qvel[0:3] is the world-frame linear velocity. Warp quaternions are (x, y, z, w).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

GEOM_ROLE_NONE = wp.constant(-1)
GEOM_ROLE_BASE = wp.constant(4)
GEOM_ROLE_LEG = wp.constant(5)
"""Contact roles of robot geoms: 0..3 = foot index, 4 = base, 5 + k = k-th thigh/calf geom (k < 8),
-1 = not tracked."""


@wp.func
def base_quat(qpos: wp.array2d(dtype=float), worldid: int) -> wp.quat:
    """The free joint's orientation as a Warp quaternion (x, y, z, w)."""
    return wp.quat(qpos[worldid, 4], qpos[worldid, 5], qpos[worldid, 6], qpos[worldid, 3])


@wp.kernel
def _compute_robot_state(
    # in
    foot_body: wp.array(dtype=int),
    max_speed: float,
    max_lin_speed: float,
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    xpos: wp.array2d(dtype=wp.vec3),
    subtree_com: wp.array2d(dtype=wp.vec3),
    cvel: wp.array2d(dtype=wp.spatial_vector),
    # out
    base_pos_out: wp.array(dtype=wp.vec3),
    base_quat_out: wp.array(dtype=wp.quat),
    base_lin_vel_out: wp.array(dtype=wp.vec3),
    base_ang_vel_out: wp.array(dtype=wp.vec3),
    projected_gravity_out: wp.array(dtype=wp.vec3),
    heading_out: wp.array(dtype=float),
    joint_pos_out: wp.array2d(dtype=float),
    joint_vel_out: wp.array2d(dtype=float),
    foot_pos_out: wp.array2d(dtype=wp.vec3),
    foot_vel_out: wp.array2d(dtype=wp.vec3),
    foot_contact_out: wp.array2d(dtype=int),
    base_contact_out: wp.array(dtype=int),
    leg_contact_out: wp.array(dtype=int),
    diverged_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    q = base_quat(qpos, worldid)
    base_quat_out[worldid] = q
    base_pos_out[worldid] = wp.vec3(qpos[worldid, 0], qpos[worldid, 1], qpos[worldid, 2])
    v_world = wp.vec3(qvel[worldid, 0], qvel[worldid, 1], qvel[worldid, 2])
    base_lin_vel_out[worldid] = wp.quat_rotate_inv(q, v_world)
    base_ang_vel_out[worldid] = wp.vec3(qvel[worldid, 3], qvel[worldid, 4], qvel[worldid, 5])
    projected_gravity_out[worldid] = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    forward = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    heading_out[worldid] = wp.atan2(forward[1], forward[0])

    # Diverged: NaN/inf anywhere, or a speed no Go2 motion reaches. Exploding contacts mostly give
    # huge but finite velocities (foot_clearance episode sums of -1e13 on the grid otherwise).
    ok = int(1)
    for i in range(qpos.shape[1]):
        ok = ok & int(wp.isfinite(qpos[worldid, i]))
    for i in range(qvel.shape[1]):
        # written so that NaN fails it too
        ok = ok & int(wp.abs(qvel[worldid, i]) <= max_speed)
    ok = ok & int(wp.length(v_world) <= max_lin_speed)
    diverged_out[worldid] = 1 - ok

    for j in range(joint_pos_out.shape[1]):
        joint_pos_out[worldid, j] = qpos[worldid, 7 + j]
        joint_vel_out[worldid, j] = qvel[worldid, 6 + j]

    # cvel is the spatial velocity (angular; linear) about the root subtree's centre of mass.
    com = subtree_com[worldid, 1]
    for f in range(foot_body.shape[0]):
        b = foot_body[f]
        p = xpos[worldid, b]
        v = cvel[worldid, b]
        ang = wp.spatial_top(v)
        lin = wp.spatial_bottom(v)
        foot_pos_out[worldid, f] = p
        foot_vel_out[worldid, f] = lin + wp.cross(ang, p - com)
        foot_contact_out[worldid, f] = 0
    base_contact_out[worldid] = 0
    leg_contact_out[worldid] = 0


@wp.kernel
def _accumulate_contacts(
    # in
    geom_role: wp.array(dtype=int),
    nacon: wp.array(dtype=int),
    contact_dist: wp.array(dtype=float),
    contact_geom: wp.array(dtype=wp.vec2i),
    contact_worldid: wp.array(dtype=int),
    # out
    foot_contact_out: wp.array2d(dtype=int),
    base_contact_out: wp.array(dtype=int),
    leg_contact_out: wp.array(dtype=int),
):
    cid = wp.tid()
    # The launch covers the contact buffer; nacon counts past it when the buffer overflows.
    if cid >= nacon[0]:
        return
    if contact_dist[cid] > 0.0:
        return
    worldid = contact_worldid[cid]
    g = contact_geom[cid]
    role = wp.max(geom_role[g[0]], geom_role[g[1]])  # the terrain side is GEOM_ROLE_NONE
    if role >= 0 and role < 4:
        foot_contact_out[worldid, role] = 1
    elif role == GEOM_ROLE_BASE:
        base_contact_out[worldid] = 1
    elif role >= GEOM_ROLE_LEG:
        # A bit per leg geom: a calf touching at two points counts once (legged_gym counts bodies).
        wp.atomic_or(leg_contact_out, worldid, 1 << (role - GEOM_ROLE_LEG))


def robot_state(
    foot_body: wp.array,
    max_speed: float,
    max_lin_speed: float,
    qpos: wp.array,
    qvel: wp.array,
    xpos: wp.array,
    subtree_com: wp.array,
    cvel: wp.array,
    base_pos_out: wp.array,
    base_quat_out: wp.array,
    base_lin_vel_out: wp.array,
    base_ang_vel_out: wp.array,
    projected_gravity_out: wp.array,
    heading_out: wp.array,
    joint_pos_out: wp.array,
    joint_vel_out: wp.array,
    foot_pos_out: wp.array,
    foot_vel_out: wp.array,
    foot_contact_out: wp.array,
    base_contact_out: wp.array,
    leg_contact_out: wp.array,
    diverged_out: wp.array,
):
    """Fill the per-world robot state from MuJoCo Warp data, and clear the contact flags.

    Run twice per env step (after physics, and again after resets wrote qpos/qvel): the state it
    fills is right after either call, but the contact flags are cleared by both and refilled only
    by contact_flags (after the first): read them between contact_flags and the second call (the
    rewards and terminations do); after the step they read zero.

    Args:
      foot_body: (4,) body ids of the feet, policy leg order.
      max_speed: a |qvel| entry above this (m/s, rad/s) marks the world as diverged.
      max_lin_speed: so does a base (free joint) linear speed above this, m/s.
      qpos, qvel: (nworld, nq), (nworld, nv) MuJoCo Warp state; a floating base first.
      xpos, subtree_com: (nworld, nbody) body positions and subtree centres of mass.
      cvel: (nworld, nbody) com-based spatial velocities.
      base_pos_out: (nworld,) base position, world frame.
      base_quat_out: (nworld,) base orientation, Warp quaternion (x, y, z, w).
      base_lin_vel_out, base_ang_vel_out: (nworld,) base velocities in the base frame.
      projected_gravity_out: (nworld,) unit gravity direction in the base frame.
      heading_out: (nworld,) yaw of the base x axis in the world, rad.
      joint_pos_out, joint_vel_out: (nworld, 12) joint angles and velocities.
      foot_pos_out, foot_vel_out: (nworld, 4) feet positions and velocities, world frame.
      foot_contact_out, base_contact_out, leg_contact_out: cleared (see contact_flags).
      diverged_out: (nworld,) 1 where qpos or qvel holds NaN or inf, a |qvel| entry exceeds
        max_speed or the base's linear speed max_lin_speed.
    """
    wp.launch(
        _compute_robot_state,
        dim=qpos.shape[0],
        inputs=[foot_body, float(max_speed), float(max_lin_speed), qpos, qvel, xpos, subtree_com, cvel],
        outputs=[
            base_pos_out,
            base_quat_out,
            base_lin_vel_out,
            base_ang_vel_out,
            projected_gravity_out,
            heading_out,
            joint_pos_out,
            joint_vel_out,
            foot_pos_out,
            foot_vel_out,
            foot_contact_out,
            base_contact_out,
            leg_contact_out,
            diverged_out,
        ],
    )


def contact_flags(
    geom_role: wp.array,
    nacon: wp.array,
    contact_dist: wp.array,
    contact_geom: wp.array,
    contact_worldid: wp.array,
    foot_contact_out: wp.array,
    base_contact_out: wp.array,
    leg_contact_out: wp.array,
):
    """Flag terrain contacts per world from MuJoCo Warp's contact list (after robot_state cleared them).

    Args:
      geom_role: (ngeom,) GEOM_ROLE_* of every geom (foot index, base, leg, or none).
      nacon: (1,) number of contacts; contact_dist, contact_geom, contact_worldid: (naconmax,).
      foot_contact_out: (nworld, 4) 1 where the foot touches the terrain.
      base_contact_out: (nworld,) 1 where the base box touches the terrain.
      leg_contact_out: (nworld,) bitmask of the thigh/calf geoms touching the terrain.
    """
    wp.launch(
        _accumulate_contacts,
        dim=contact_dist.shape[0],
        inputs=[geom_role, nacon, contact_dist, contact_geom, contact_worldid],
        outputs=[foot_contact_out, base_contact_out, leg_contact_out],
    )
