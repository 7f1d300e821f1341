"""PD joint control at the physics rate, with per-env gains, motor strength and action delay.

    tau = strength * (kp * (q0 + scale * a - q) - kd * qdot),   clipped to +/- torque_limit

`a` is the policy action held over the decimation substeps; with an action delay of k substeps the
previous action is applied on substeps 0..k-1 and the new one from substep k on (the delay models
the real robot's communication latency, 0-3 substeps in HIMloco's randomisation).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py


@wp.kernel
def _compute_pd_torque(
    # in
    substep: int,
    qpos_adr: int,
    dof_adr: int,
    action_scale: float,
    default_qpos: wp.array(dtype=float),
    torque_limit: wp.array(dtype=float),
    action: wp.array2d(dtype=float),
    action_prev: wp.array2d(dtype=float),
    delay: wp.array(dtype=int),
    kp: wp.array2d(dtype=float),
    kd: wp.array2d(dtype=float),
    motor_strength: wp.array2d(dtype=float),
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    # out
    ctrl_out: wp.array2d(dtype=float),
):
    worldid, j = wp.tid()
    a = action[worldid, j]
    if substep < delay[worldid]:
        a = action_prev[worldid, j]
    q = qpos[worldid, qpos_adr + j]
    qd = qvel[worldid, dof_adr + j]
    tau = motor_strength[worldid, j] * (
        kp[worldid, j] * (default_qpos[j] + action_scale * a - q) - kd[worldid, j] * qd
    )
    lim = torque_limit[j]
    ctrl_out[worldid, j] = wp.clamp(tau, -lim, lim)


def pd_torque(
    substep: int,
    qpos_adr: int,
    dof_adr: int,
    action_scale: float,
    default_qpos: wp.array,
    torque_limit: wp.array,
    action: wp.array,
    action_prev: wp.array,
    delay: wp.array,
    kp: wp.array,
    kd: wp.array,
    motor_strength: wp.array,
    qpos: wp.array,
    qvel: wp.array,
    ctrl_out: wp.array,
):
    """Write clipped PD torques for all worlds into `ctrl_out`.

    Args:
      substep: index of this physics substep within the policy step (0 .. decimation-1).
      qpos_adr: qpos index of the first actuated joint (7 for a free-floating base).
      dof_adr: qvel index of the first actuated joint (6 for a free-floating base).
      action_scale: radians per unit action.
      default_qpos: (njoint,) default joint angles q0.
      torque_limit: (njoint,) symmetric torque limits.
      action: (nworld, njoint) current policy action.
      action_prev: (nworld, njoint) action of the previous policy step (applied while delayed).
      delay: (nworld,) action delay in substeps.
      kp, kd, motor_strength: (nworld, njoint) per-env gains and strength factor.
      qpos: (nworld, nq) MuJoCo Warp joint positions.
      qvel: (nworld, nv) MuJoCo Warp joint velocities.
      ctrl_out: (nworld, nu) torques, one actuator per joint in the same order.
    """
    wp.launch(
        _compute_pd_torque,
        dim=action.shape,
        inputs=[
            substep,
            qpos_adr,
            dof_adr,
            action_scale,
            default_qpos,
            torque_limit,
            action,
            action_prev,
            delay,
            kp,
            kd,
            motor_strength,
            qpos,
            qvel,
        ],
        outputs=[ctrl_out],
    )
