"""Per-step rewards: the HIMloco / legged_gym terms for the Go2, one thread per env.

Each term is a raw, unscaled quantity; the host folds its weight and the policy dt into one scale
(`reward_scales`), so the kernel's total is sum_i scale_i * term_i. A term whose scale is exactly 0
is skipped (not computed), so a disabled term costs nothing and its episode-sum column stays 0.
The total is clipped at 0 when `only_positive` is set (legged_gym's only_positive_rewards).

Terms, in REWARD_TERMS order (v, w: base-frame linear and angular velocity, g: projected gravity):
  tracking_lin_vel  exp(-|cmd_xy - v_xy|^2 / sigma)
  tracking_ang_vel  exp(-(cmd_wz - w_z)^2 / sigma)
  lin_vel_z         v_z^2
  ang_vel_xy        w_x^2 + w_y^2
  orientation       g_x^2 + g_y^2
  dof_acc           sum_j ((qd_j - qd_prev_j) / dt)^2
  joint_power       sum_j |qd_j| |tau_j|
  base_height       (base_z - terrain_height - target)^2, terrain_height the height scan's mean
  foot_clearance    sum_f (p_f,z - clearance_target)^2 * |v_f,xy|, where p_f = R^T (foot - base)
                    and v_f = R^T (foot_vel - base_vel): the foot's velocity relative to the
                    base's linear velocity, in the base frame (HIMloco's definition; a stance foot
                    of a walking robot moves at -v here, so it is asked to be at the clearance
                    height too, weighted by the walking speed)
  action_rate       sum_j (a_j - a_prev_j)^2
  smoothness        sum_j (a_j - 2 a_prev_j + a_prev2_j)^2
  collision         number of thigh/calf contacts
  dof_pos_limits    sum_j max(0, lower_j - q_j) + max(0, q_j - upper_j)   (soft limits)
"""

import math

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

REWARD_TERMS: tuple[str, ...] = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "lin_vel_z",
    "ang_vel_xy",
    "orientation",
    "dof_acc",
    "joint_power",
    "base_height",
    "foot_clearance",
    "action_rate",
    "smoothness",
    "collision",
    "dof_pos_limits",
)
"""Reward term names; a term's index here is its column in `scales` and `episode_sums_out`."""

NUM_TERMS = len(REWARD_TERMS)

# Column indices for the kernel; the assertion below keeps them tied to REWARD_TERMS.
_TRACKING_LIN_VEL = wp.constant(0)
_TRACKING_ANG_VEL = wp.constant(1)
_LIN_VEL_Z = wp.constant(2)
_ANG_VEL_XY = wp.constant(3)
_ORIENTATION = wp.constant(4)
_DOF_ACC = wp.constant(5)
_JOINT_POWER = wp.constant(6)
_BASE_HEIGHT = wp.constant(7)
_FOOT_CLEARANCE = wp.constant(8)
_ACTION_RATE = wp.constant(9)
_SMOOTHNESS = wp.constant(10)
_COLLISION = wp.constant(11)
_DOF_POS_LIMITS = wp.constant(12)
assert NUM_TERMS == 13 and REWARD_TERMS.index("dof_pos_limits") == 12


def reward_scales(weights: dict[str, float], dt: float) -> np.ndarray:
    """Per-term scales weight * dt in REWARD_TERMS order, for `compute_rewards`.

    Args:
      weights: term name -> weight (legged_gym's `scales`); missing terms get 0 (disabled).
      dt: policy step in seconds (the rewards are per second of simulated time times dt).

    Returns:
      (NUM_TERMS,) float32 scales.
    """
    unknown = sorted(set(weights) - set(REWARD_TERMS))
    if unknown:
        raise ValueError(f"unknown reward term(s) {unknown}; allowed terms: {', '.join(REWARD_TERMS)}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt}")
    scales = np.zeros(NUM_TERMS, dtype=np.float32)
    for name, weight in weights.items():
        if not math.isfinite(weight):
            raise ValueError(f"reward weight {name!r} is not finite: {weight}")
        scales[REWARD_TERMS.index(name)] = weight * dt
    return scales


@wp.func
def _record_term(
    scale: float, term: float, worldid: int, termid: int, episode_sums_out: wp.array2d(dtype=float)
) -> float:
    """Add the scaled term to the episode sum and return it for the step total."""
    r = scale * term
    episode_sums_out[worldid, termid] += r
    return r


@wp.func
def _count_bits(bits: int) -> int:
    n = int(0)
    b = bits
    while b != 0:
        n += b & 1
        b = b >> 1
    return n


@wp.kernel
def _compute_rewards(
    # in
    scales: wp.array(dtype=float),
    tracking_sigma: float,
    dt: float,
    base_height_target: float,
    clearance_target: float,
    only_positive: int,
    soft_lower: wp.array(dtype=float),
    soft_upper: wp.array(dtype=float),
    command: wp.array(dtype=wp.vec3),
    base_pos: wp.array(dtype=wp.vec3),
    base_quat: wp.array(dtype=wp.quat),
    base_lin_vel: wp.array(dtype=wp.vec3),
    base_ang_vel: wp.array(dtype=wp.vec3),
    projected_gravity: wp.array(dtype=wp.vec3),
    terrain_height: wp.array(dtype=float),
    joint_pos: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
    joint_vel_prev: wp.array2d(dtype=float),
    joint_torque: wp.array2d(dtype=float),
    foot_pos: wp.array2d(dtype=wp.vec3),
    foot_vel: wp.array2d(dtype=wp.vec3),
    leg_contact: wp.array(dtype=int),
    action: wp.array2d(dtype=float),
    action_prev: wp.array2d(dtype=float),
    action_prev2: wp.array2d(dtype=float),
    diverged: wp.array(dtype=int),
    # out
    reward_out: wp.array(dtype=float),
    episode_sums_out: wp.array2d(dtype=float),
):
    worldid = wp.tid()
    if diverged[worldid] != 0:
        # A diverged state (NaN/inf or exploding speeds) has no reward: the env terminates and
        # resets this step, and its NaN or huge terms must not reach the episode sums (NLTS and the
        # logged rewards would read NaN or nonsense).
        reward_out[worldid] = 0.0
        return
    njoint = joint_pos.shape[1]
    cmd = command[worldid]
    v = base_lin_vel[worldid]
    w = base_ang_vel[worldid]
    total = float(0.0)

    s = scales[_TRACKING_LIN_VEL]
    if s != 0.0:
        ex = cmd[0] - v[0]
        ey = cmd[1] - v[1]
        term = wp.exp(-(ex * ex + ey * ey) / tracking_sigma)
        total += _record_term(s, term, worldid, _TRACKING_LIN_VEL, episode_sums_out)

    s = scales[_TRACKING_ANG_VEL]
    if s != 0.0:
        ez = cmd[2] - w[2]
        term = wp.exp(-(ez * ez) / tracking_sigma)
        total += _record_term(s, term, worldid, _TRACKING_ANG_VEL, episode_sums_out)

    s = scales[_LIN_VEL_Z]
    if s != 0.0:
        total += _record_term(s, v[2] * v[2], worldid, _LIN_VEL_Z, episode_sums_out)

    s = scales[_ANG_VEL_XY]
    if s != 0.0:
        total += _record_term(s, w[0] * w[0] + w[1] * w[1], worldid, _ANG_VEL_XY, episode_sums_out)

    s = scales[_ORIENTATION]
    if s != 0.0:
        g = projected_gravity[worldid]
        total += _record_term(s, g[0] * g[0] + g[1] * g[1], worldid, _ORIENTATION, episode_sums_out)

    s = scales[_DOF_ACC]
    if s != 0.0:
        # The squared difference first, then one division by dt^2: same value, 12 fewer divisions.
        acc = float(0.0)
        for j in range(njoint):
            dqd = joint_vel[worldid, j] - joint_vel_prev[worldid, j]
            acc += dqd * dqd
        total += _record_term(s, acc / (dt * dt), worldid, _DOF_ACC, episode_sums_out)

    s = scales[_JOINT_POWER]
    if s != 0.0:
        power = float(0.0)
        for j in range(njoint):
            power += wp.abs(joint_vel[worldid, j]) * wp.abs(joint_torque[worldid, j])
        total += _record_term(s, power, worldid, _JOINT_POWER, episode_sums_out)

    s = scales[_BASE_HEIGHT]
    if s != 0.0:
        dz = base_pos[worldid][2] - terrain_height[worldid] - base_height_target
        total += _record_term(s, dz * dz, worldid, _BASE_HEIGHT, episode_sums_out)

    s = scales[_FOOT_CLEARANCE]
    if s != 0.0:
        q = base_quat[worldid]
        p_base = base_pos[worldid]
        clearance = float(0.0)
        for f in range(foot_pos.shape[1]):
            p = wp.quat_rotate_inv(q, foot_pos[worldid, f] - p_base)
            u = wp.quat_rotate_inv(q, foot_vel[worldid, f]) - v  # R^T (v_foot - v_base)
            dz = p[2] - clearance_target
            clearance += dz * dz * wp.sqrt(u[0] * u[0] + u[1] * u[1])
        total += _record_term(s, clearance, worldid, _FOOT_CLEARANCE, episode_sums_out)

    s = scales[_ACTION_RATE]
    if s != 0.0:
        rate = float(0.0)
        for j in range(action.shape[1]):
            da = action[worldid, j] - action_prev[worldid, j]
            rate += da * da
        total += _record_term(s, rate, worldid, _ACTION_RATE, episode_sums_out)

    s = scales[_SMOOTHNESS]
    if s != 0.0:
        smooth = float(0.0)
        for j in range(action.shape[1]):
            dda = action[worldid, j] - 2.0 * action_prev[worldid, j] + action_prev2[worldid, j]
            smooth += dda * dda
        total += _record_term(s, smooth, worldid, _SMOOTHNESS, episode_sums_out)

    s = scales[_COLLISION]
    if s != 0.0:
        total += _record_term(
            s, float(_count_bits(leg_contact[worldid])), worldid, _COLLISION, episode_sums_out
        )

    s = scales[_DOF_POS_LIMITS]
    if s != 0.0:
        excess = float(0.0)
        for j in range(njoint):
            qj = joint_pos[worldid, j]
            excess += wp.max(soft_lower[j] - qj, 0.0) + wp.max(qj - soft_upper[j], 0.0)
        total += _record_term(s, excess, worldid, _DOF_POS_LIMITS, episode_sums_out)

    if only_positive:
        # legged_gym's only_positive_rewards: a negative step total is clipped to 0, so that ending
        # an episode early is never the way to a higher return (the episode sums stay unclipped).
        total = wp.max(total, 0.0)
    reward_out[worldid] = total


def compute_rewards(
    scales: wp.array,
    tracking_sigma: float,
    dt: float,
    base_height_target: float,
    clearance_target: float,
    only_positive: bool,
    soft_lower: wp.array,
    soft_upper: wp.array,
    command: wp.array,
    base_pos: wp.array,
    base_quat: wp.array,
    base_lin_vel: wp.array,
    base_ang_vel: wp.array,
    projected_gravity: wp.array,
    terrain_height: wp.array,
    joint_pos: wp.array,
    joint_vel: wp.array,
    joint_vel_prev: wp.array,
    joint_torque: wp.array,
    foot_pos: wp.array,
    foot_vel: wp.array,
    leg_contact: wp.array,
    action: wp.array,
    action_prev: wp.array,
    action_prev2: wp.array,
    diverged: wp.array,
    reward_out: wp.array,
    episode_sums_out: wp.array,
):
    """Write the step reward of every env and add each scaled term to its episode sum.

    Args:
      scales: (NUM_TERMS,) weight * dt per term, REWARD_TERMS order (`reward_scales`); 0 skips a term.
      tracking_sigma: velocity tracking width, (m/s)^2 and (rad/s)^2 (0.25).
      dt: policy step in seconds, for the joint accelerations.
      base_height_target: target base height above the terrain, m.
      clearance_target: target foot z in the base frame, m (-0.20: below the base).
      only_positive: clip the step total at 0 (legged_gym's only_positive_rewards).
      soft_lower, soft_upper: (njoint,) soft joint position limits, rad.
      command: (nworld,) commanded (vx, vy, wz): base-frame m/s and rad/s.
      base_pos: (nworld,) base position, world frame.
      base_quat: (nworld,) base orientation, Warp (x, y, z, w) quaternion, unit norm.
      base_lin_vel, base_ang_vel: (nworld,) base velocities, base frame.
      projected_gravity: (nworld,) unit gravity direction, base frame.
      terrain_height: (nworld,) the ground under the base, world z (the env passes the mean of
        the height scan, observations.terrain_heights).
      joint_pos, joint_vel: (nworld, njoint) joint angles and velocities.
      joint_vel_prev: (nworld, njoint) joint velocities one policy step earlier.
      joint_torque: (nworld, njoint) applied joint torques.
      foot_pos, foot_vel: (nworld, 4) feet positions and velocities, world frame.
      leg_contact: (nworld,) bitmask of thigh/calf geoms touching the terrain (kernels.state);
        the collision term counts the set bits.
      action, action_prev, action_prev2: (nworld, njoint) policy actions at t, t-1, t-2.
      diverged: (nworld,) int, 1 where the state diverged (NaN/inf or |qvel| beyond the bound;
        kernels.state): that env's reward is 0 and its episode sums are left as they were.
      reward_out: (nworld,) overwritten with sum_i scales[i] * term_i (clipped at 0 with only_positive).
      episode_sums_out: (nworld, NUM_TERMS) accumulates scales[i] * term_i; the env zeroes a row
        at reset.
    """
    if scales.shape != (NUM_TERMS,) or episode_sums_out.shape[1:] != (NUM_TERMS,):
        raise ValueError(
            f"scales must be ({NUM_TERMS},) and episode_sums_out (nworld, {NUM_TERMS}); "
            f"got {scales.shape} and {episode_sums_out.shape}"
        )
    wp.launch(
        _compute_rewards,
        dim=reward_out.shape[0],
        inputs=[
            scales,
            tracking_sigma,
            dt,
            base_height_target,
            clearance_target,
            int(only_positive),
            soft_lower,
            soft_upper,
            command,
            base_pos,
            base_quat,
            base_lin_vel,
            base_ang_vel,
            projected_gravity,
            terrain_height,
            joint_pos,
            joint_vel,
            joint_vel_prev,
            joint_torque,
            foot_pos,
            foot_vel,
            leg_contact,
            action,
            action_prev,
            action_prev2,
            diverged,
        ],
        outputs=[reward_out, episode_sums_out],
    )
