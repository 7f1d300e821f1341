"""Velocity commands: resampling timer, sampling (heading mode or yaw-rate mode), heading tracking.

A command is (vx, vy, wz) in the base frame. Per env step the env runs, in this order:

    command_timer      -> resample mask (reset this step, or the resampling interval elapsed)
    resample_commands  -> new vx, vy and a heading target (heading mode) or wz (yaw-rate mode)
    heading_command    -> wz = clip(stiffness * wrap(target - heading), +/- limit)  (heading mode)

One resample call per step with the combined mask matters: the draws are keyed on the step counter,
so a second call in the same step would repeat the first one's numbers.

Training (RECIPE): vx, vy ~ U(-1, 1), heading mode, stiffness 0.5, wz limit 2, interval 500 steps
(10 s), |cmd_xy| <= 0.2 zeroed. Evaluation (paper): fixed ranges from the caller, heading mode
off, interval 25 steps.

Velocity-command curriculum: the forward range of a subset of envs (the "wide group") is read from
a device array `lin_x_range` that kernels/curriculum.py widens, so a captured graph follows it.
Membership rule, stable over the whole run and independent of num_envs:

    wide(worldid)  <=>  frac(worldid * 0.6180339887...) < wide_fraction

i.e. Fibonacci hashing (worldid * 2654435769 mod 2^32, over 2^32). The sequence is equidistributed,
so any block of consecutive envs - and envs are laid out on terrain columns in consecutive blocks -
holds the fraction up to a few envs; "the first ceil(frac * N) envs" would instead put the whole
wide group on the first terrain types. Env 0 is always in the group when wide_fraction > 0.
"""

import warp as wp

from kernels.random import STREAM_COMMANDS, STREAM_HEADING, env_rng, scale_unit

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

_FIB_HASH = wp.constant(wp.uint32(2654435769))  # round(2^32 / golden ratio)


@wp.func
def wrap_to_pi(angle: float) -> float:
    """The angle mapped into [-pi, pi)."""
    two_pi = 2.0 * wp.pi
    return angle - two_pi * wp.floor((angle + wp.pi) / two_pi)


@wp.func
def in_wide_group(worldid: int, wide_fraction: float) -> bool:
    """Whether env `worldid` samples vx from the curriculum's range (see the module docstring)."""
    h = wp.uint32(worldid) * _FIB_HASH  # wraps mod 2^32
    # float64 keeps all 32 bits of the hash, so the comparison does not depend on float32 rounding
    return wp.float64(h) * wp.float64(2.3283064365386963e-10) < wp.float64(wide_fraction)


@wp.kernel
def _sample_commands(
    # in
    seed: int,
    heading_mode: int,
    wide_fraction: float,
    small_command_threshold: float,
    base_lin_x: wp.vec2,
    lin_y: wp.vec2,
    ang_z: wp.vec2,
    step: wp.array(dtype=int),
    resample: wp.array(dtype=int),
    lin_x_range: wp.array(dtype=float),
    # out
    command_out: wp.array(dtype=wp.vec3),
    heading_target_out: wp.array(dtype=float),
):
    worldid = wp.tid()
    if resample[worldid] == 0:
        return
    t = step[0]
    # vx, vy (and wz) come from one stream, the heading target from another, so vx and vy are the
    # same draws whether heading mode is on or off
    state = env_rng(seed, STREAM_COMMANDS, t, worldid)
    lo = base_lin_x[0]
    hi = base_lin_x[1]
    if in_wide_group(worldid, wide_fraction):
        lo = lin_x_range[0]
        hi = lin_x_range[1]
    vx = scale_unit(wp.randf(state), lo, hi)
    vy = scale_unit(wp.randf(state), lin_y[0], lin_y[1])
    wz = scale_unit(wp.randf(state), ang_z[0], ang_z[1])
    if heading_mode != 0:
        hstate = env_rng(seed, STREAM_HEADING, t, worldid)
        heading_target_out[worldid] = scale_unit(wp.randf(hstate), -wp.pi, wp.pi)
        # heading_command overwrites wz this same step; 0 until then rather than a stale rate
        wz = 0.0
    # tiny xy commands are zeroed so that standing still is trained explicitly (legged_gym)
    if wp.sqrt(vx * vx + vy * vy) <= small_command_threshold:
        vx = 0.0
        vy = 0.0
    command_out[worldid] = wp.vec3(vx, vy, wz)


def resample_commands(
    seed: int,
    heading_mode: int,
    wide_fraction: float,
    small_command_threshold: float,
    base_lin_x: tuple[float, float],
    lin_y: tuple[float, float],
    ang_z: tuple[float, float],
    step: wp.array,
    resample: wp.array,
    lin_x_range: wp.array,
    command_out: wp.array,
    heading_target_out: wp.array,
):
    """Draw new commands for the envs whose `resample` flag is set; other envs are not written.

    Args:
      seed: the run's seed.
      heading_mode: nonzero: draw a heading target ~ U(-pi, pi) and set wz = 0 (heading_command
        computes it); zero: draw wz ~ U(ang_z) and leave heading_target_out untouched.
      wide_fraction: fraction of envs (the wide group, see the module docstring) whose vx is drawn
        from `lin_x_range`; the others draw from `base_lin_x`. 0 disables the curriculum range.
      small_command_threshold: xy commands with |(vx, vy)| <= this are set to (0, 0) (0.2).
      base_lin_x: (low, high) vx range of envs outside the wide group.
      lin_y: (low, high) vy range.
      ang_z: (low, high) wz range (yaw-rate mode only).
      step: (1,) int env-step counter; keys the random draws so a replayed graph draws anew.
      resample: (nworld,) int, nonzero where a new command is drawn.
      lin_x_range: (2,) float (low, high) vx range of the wide group, widened by the curriculum.
      command_out: (nworld,) vec3 (vx, vy, wz) command.
      heading_target_out: (nworld,) float heading target in rad (world yaw).
    """
    wp.launch(
        _sample_commands,
        dim=resample.shape[0],
        inputs=[
            seed,
            heading_mode,
            wide_fraction,
            small_command_threshold,
            wp.vec2(*base_lin_x),
            wp.vec2(*lin_y),
            wp.vec2(*ang_z),
            step,
            resample,
            lin_x_range,
        ],
        outputs=[command_out, heading_target_out],
    )


@wp.kernel
def _track_heading(
    # in
    heading_stiffness: float,
    wz_limit: float,
    heading: wp.array(dtype=float),
    heading_target: wp.array(dtype=float),
    # out
    command_out: wp.array(dtype=wp.vec3),
):
    worldid = wp.tid()
    err = wrap_to_pi(heading_target[worldid] - heading[worldid])
    c = command_out[worldid]
    command_out[worldid] = wp.vec3(c[0], c[1], wp.clamp(heading_stiffness * err, -wz_limit, wz_limit))


def heading_command(
    heading_stiffness: float,
    wz_limit: float,
    heading: wp.array,
    heading_target: wp.array,
    command_out: wp.array,
):
    """Heading mode: set the yaw-rate command of every env from its heading error, every step.

    Args:
      heading_stiffness: rad/s of yaw rate per rad of heading error (0.5).
      wz_limit: symmetric clip of the yaw-rate command in rad/s (2.0).
      heading: (nworld,) float current base heading atan2(forward_y, forward_x) (kernels/state).
      heading_target: (nworld,) float heading targets from resample_commands.
      command_out: (nworld,) vec3 commands; only wz (component 2) is written.
    """
    wp.launch(
        _track_heading,
        dim=heading.shape[0],
        inputs=[heading_stiffness, wz_limit, heading, heading_target],
        outputs=[command_out],
    )


@wp.kernel
def _flag_resample(
    # in
    interval_steps: int,
    episode_step: wp.array(dtype=int),
    reset: wp.array(dtype=int),
    # out
    resample_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    flag = int(0)
    if reset[worldid] != 0 or episode_step[worldid] % interval_steps == 0:
        flag = 1
    resample_out[worldid] = flag


def command_timer(interval_steps: int, episode_step: wp.array, reset: wp.array, resample_out: wp.array):
    """Flag the envs that need a new command this step.

    Args:
      interval_steps: resampling period in env steps (500 = 10 s in training, 25 in evaluation).
      episode_step: (nworld,) int steps since the env's episode began.
      reset: (nworld,) int, nonzero where the env was reset this step.
      resample_out: (nworld,) int, 1 where reset or episode_step % interval_steps == 0, else 0.
    """
    wp.launch(
        _flag_resample,
        dim=episode_step.shape[0],
        inputs=[interval_steps, episode_step, reset],
        outputs=[resample_out],
    )
