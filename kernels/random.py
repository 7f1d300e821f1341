"""Counter-based random numbers for per-env sampling inside captured CUDA graphs.

Every sampling kernel derives its generator from (seed, stream, step, worldid): `seed` is the run's
seed, `stream` a constant per use (so commands, pushes and resets never share numbers), `step` the
env-step counter read from a device array (so a replayed graph draws new numbers each step), and
`worldid` the env. The same seed gives the same numbers on every device and at any num_envs split.
"""

import warp as wp

STREAM_COMMANDS = wp.constant(1)
STREAM_HEADING = wp.constant(2)
STREAM_RESET_STATE = wp.constant(3)
STREAM_RESET_GAINS = wp.constant(4)
STREAM_PUSH = wp.constant(5)
STREAM_FORCE = wp.constant(6)
STREAM_NOISE = wp.constant(7)
STREAM_CURRICULUM = wp.constant(8)
STREAM_STARTUP = wp.constant(9)


@wp.func
def env_rng(seed: int, stream: int, step: int, worldid: int) -> wp.uint32:
    """A generator for one env at one step of one stream (pass to wp.randf / wp.randi)."""
    key = wp.rand_init(seed, stream)
    key = wp.rand_init(int(wp.randi(key)), step)
    return wp.rand_init(int(wp.randi(key)), worldid)


@wp.func
def scale_unit(u: float, low: float, high: float) -> float:
    """Map a draw u in [0, 1) to U(low, high). Call as scale_unit(wp.randf(state), low, high) in the
    kernel itself: wp.randf advances `state` only in the scope that owns it, so a helper that took
    the state by value would return the same number every time."""
    return low + (high - low) * u
