"""Terrain-level and velocity-command curricula, kept entirely on the device.

Terrain (legged_gym rule, paper "Training Curriculum Design"): when an env's episode ends, compare
the distance it walked from its tile origin with the tile and with its command:

    up    = distance > tile_size / 2
    down  = distance < |cmd_xy| * given_s / 2   and not up
    level = level + up - down, clipped below at 0; a level past the top becomes U{0..num_levels-1}

given_s is the episode's full length (legged_gym's rule). An episode that began part-way, at a random
episode step (the first episode of each env in a run or after a resume, which spreads the
time-outs), moves no level: it was given only the rest of an episode, too short for the 4 m of a
promotion but not for a fall, so counting it demoted robots that a whole episode would have
promoted. Asking it the full distance cost half a level at each resume (session 9); asking it the
distance of its own time still cost 0.1-0.2 (session 19's H200 run, iterations 660 and 2366).

An episode ended by a diverged state (kernels.state: NaN or exploded contacts, a simulator fault)
moves no level: its end position is the fault's, not the robot's walk (an exploded base can land
tiles away and be promoted; one stopped early would be demoted).

The random level past the top keeps robots that solved the hardest row spread over all rows, so
they do not forget the easy ones. Run update_terrain_levels on the done mask before the reset moves
the base and before commands are resampled, then update_env_origins for the new tiles.

Velocity command (paper + HIMloco): widen the wide group's vx range (kernels/commands) by step_size
at both ends, up to +/- max_limit, when the normalised tracking score exceeds the threshold and at
least min_iterations PPO iterations have passed since the last increase. The score, the iteration
counter and the range are (1,)/(2,) device arrays, so the whole check replays inside a graph.
"""

import warp as wp

from kernels.random import STREAM_CURRICULUM, env_rng

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

INIT_LEVEL_STEP = wp.constant(-1)
"""Step key of the initial level draws: the per-step updates use step >= 0, so never this one."""


@wp.kernel
def _move_terrain_levels(
    # in
    seed: int,
    episode_length_s: float,
    tile_size: float,
    num_levels: int,
    step: wp.array(dtype=int),
    done: wp.array(dtype=int),
    diverged: wp.array(dtype=int),
    base_pos: wp.array(dtype=wp.vec3),
    env_origin: wp.array(dtype=wp.vec3),
    command: wp.array(dtype=wp.vec3),
    # in-out
    episode_given_s: wp.array(dtype=float),
    # out
    terrain_level_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    if done[worldid] == 0:
        return
    p = base_pos[worldid]
    o = env_origin[worldid]
    distance = wp.length(wp.vec2(p[0] - o[0], p[1] - o[1]))
    c = command[worldid]
    # the distance the command asked for, with the command held at the end of the episode and the
    # whole time the episode was given (legged_gym): an early fall or a mid-episode change to a
    # faster command both count against the robot
    asked = wp.length(wp.vec2(c[0], c[1])) * episode_length_s * 0.5
    # began part-way: given less than a whole episode (1 ms of slack, far below one env step)
    part_way = episode_length_s - episode_given_s[worldid] > 1.0e-3
    episode_given_s[worldid] = episode_length_s  # the next episode starts at step 0
    if diverged[worldid] != 0 or part_way:
        return
    level = terrain_level_out[worldid]
    if distance > 0.5 * tile_size:
        level += 1
    elif distance < asked:
        level -= 1
    if level >= num_levels:
        state = env_rng(seed, STREAM_CURRICULUM, step[0], worldid)
        level = wp.randi(state, 0, num_levels)
    terrain_level_out[worldid] = wp.max(level, 0)


def update_terrain_levels(
    seed: int,
    episode_length_s: float,
    tile_size: float,
    num_levels: int,
    step: wp.array,
    done: wp.array,
    diverged: wp.array,
    base_pos: wp.array,
    env_origin: wp.array,
    command: wp.array,
    episode_given_s: wp.array,
    terrain_level_out: wp.array,
):
    """Move each finished env up or down one terrain level (see the module docstring).

    Args:
      seed: the run's seed.
      episode_length_s: the maximum episode length in seconds (20); written to episode_given_s of
        every finished env, for its next episode.
      tile_size: tile length in m (8: up beyond 4 m).
      num_levels: number of terrain rows (10).
      step: (1,) int env-step counter; keys the random level past the top.
      done: (nworld,) int, nonzero where the episode ended this step; other envs are not written.
      diverged: (nworld,) int, nonzero where the state diverged this step (kernels.state): those
        episodes move no level.
      base_pos: (nworld,) vec3 world base position at the end of the episode (before the reset).
      env_origin: (nworld,) vec3 origin of the tile the episode started on.
      command: (nworld,) vec3 the env's last command; only |(vx, vy)| is used.
      episode_given_s: (nworld,) float seconds the ending episode was given (episode_length_s,
        less where it began part-way: those move no level); read, then set to episode_length_s
        where done.
      terrain_level_out: (nworld,) int terrain row, read and updated in place.
    """
    wp.launch(
        _move_terrain_levels,
        dim=done.shape[0],
        inputs=[
            seed,
            episode_length_s,
            tile_size,
            num_levels,
            step,
            done,
            diverged,
            base_pos,
            env_origin,
            command,
        ],
        outputs=[episode_given_s, terrain_level_out],
    )


@wp.kernel
def _draw_initial_levels(
    # in
    seed: int,
    max_init_level: int,
    # out
    terrain_level_out: wp.array(dtype=int),
):
    worldid = wp.tid()
    state = env_rng(seed, STREAM_CURRICULUM, INIT_LEVEL_STEP, worldid)
    terrain_level_out[worldid] = wp.randi(state, 0, max_init_level + 1)


def initial_terrain_levels(seed: int, max_init_level: int, terrain_level_out: wp.array):
    """Start every env on a level ~ U{0..max_init_level} (5 in legged_gym; num_levels - 1 without
    the curriculum).

    Args:
      seed: the run's seed.
      max_init_level: highest starting level, inclusive; must be below the number of levels.
      terrain_level_out: (nworld,) int terrain row.
    """
    wp.launch(
        _draw_initial_levels,
        dim=terrain_level_out.shape[0],
        inputs=[seed, max_init_level],
        outputs=[terrain_level_out],
    )


@wp.kernel
def _lookup_env_origins(
    # in
    terrain_level: wp.array(dtype=int),
    terrain_type: wp.array(dtype=int),
    tile_origins: wp.array2d(dtype=wp.vec3),
    # out
    env_origin_out: wp.array(dtype=wp.vec3),
):
    worldid = wp.tid()
    env_origin_out[worldid] = tile_origins[terrain_level[worldid], terrain_type[worldid]]


def update_env_origins(
    terrain_level: wp.array, terrain_type: wp.array, tile_origins: wp.array, env_origin_out: wp.array
):
    """Write each env's origin from its tile (row = level, column = terrain type).

    Args:
      terrain_level: (nworld,) int terrain row.
      terrain_type: (nworld,) int terrain column.
      tile_origins: (num_levels, num_types) vec3 tile origins (the tile centres).
      env_origin_out: (nworld,) vec3 env origin.
    """
    wp.launch(
        _lookup_env_origins,
        dim=terrain_level.shape[0],
        inputs=[terrain_level, terrain_type, tile_origins],
        outputs=[env_origin_out],
    )


@wp.kernel
def _widen_command_range(
    # in
    step_size: float,
    max_limit: float,
    threshold: float,
    min_iterations: int,
    mean_tracking: wp.array(dtype=float),
    iteration: wp.array(dtype=int),
    # out
    last_increase_out: wp.array(dtype=int),
    lin_x_range_out: wp.array(dtype=float),
):
    it = iteration[0]
    if mean_tracking[0] > threshold and it - last_increase_out[0] >= min_iterations:
        lin_x_range_out[0] = wp.max(lin_x_range_out[0] - step_size, -max_limit)
        lin_x_range_out[1] = wp.min(lin_x_range_out[1] + step_size, max_limit)
        last_increase_out[0] = it


def update_command_curriculum(
    step_size: float,
    max_limit: float,
    threshold: float,
    min_iterations: int,
    mean_tracking: wp.array,
    iteration: wp.array,
    last_increase_out: wp.array,
    lin_x_range_out: wp.array,
):
    """Widen the wide group's vx range when tracking is good and the last increase is old enough.

    Can run every env step (after masked_mean of the finished episodes' scores): the iteration gate
    allows at most one increase per min_iterations. With last_increase starting at 0 the first
    increase also waits min_iterations (policies track poorly that early anyway); start it at
    -min_iterations to allow one at once.

    Args:
      step_size: widening of each end per increase in m/s (0.2).
      max_limit: the range never leaves [-max_limit, max_limit] (2.0).
      threshold: normalised tracking score to exceed, as a fraction of its maximum (0.8).
      min_iterations: PPO iterations between increases (200).
      mean_tracking: (1,) float normalised lin-velocity tracking score in [0, 1]: over the episodes
        that ended, episode_sum / (reward_scale * dt * max_episode_steps), i.e. the per-step
        reward over its per-step maximum (scale x dt, RECIPE), averaged over the maximum episode
        length as HIMloco does, so that falling early counts against the score. masked_mean with
        scale = 1 / (reward_scale * dt * max_episode_steps) computes it.
      iteration: (1,) int PPO iteration counter, advanced by the training loop on the device.
      last_increase_out: (1,) int iteration of the last increase, read and updated.
      lin_x_range_out: (2,) float (low, high) vx range, read and widened in place.
    """
    wp.launch(
        _widen_command_range,
        dim=1,
        inputs=[step_size, max_limit, threshold, min_iterations, mean_tracking, iteration],
        outputs=[last_increase_out, lin_x_range_out],
    )


@wp.kernel
def _sample_reset_step_score(
    # in
    max_episode_steps: int,
    term: int,
    inv_max_sum: float,
    step: wp.array(dtype=int),
    done: wp.array(dtype=int),
    episode_sums: wp.array2d(dtype=float),
    # out
    sample_out: wp.array(dtype=float),
):
    worldid = wp.tid()
    # step[0] counts the steps before this one: the max_episode_steps-th step and its multiples, as
    # legged_gym's counter (incremented before its check) has it
    if done[worldid] == 0 or (step[0] + 1) % max_episode_steps != 0:
        return
    wp.atomic_add(sample_out, 0, inv_max_sum * episode_sums[worldid, term])
    wp.atomic_add(sample_out, 1, 1.0)


def sample_reset_step_score(
    max_episode_steps: int,
    term: int,
    inv_max_sum: float,
    step: wp.array,
    done: wp.array,
    episode_sums: wp.array,
    sample_out: wp.array,
):
    """Accumulate the score legged_gym's and HIMloco's command curriculum reads, for logging.

    Their rule runs on the envs that reset at one env step in every max_episode_steps (a handful at
    4096 envs), not on all the episodes that ended since the last check as update_command_curriculum
    does here: the same mean, a far wider spread. Summed over those steps' finished episodes only;
    the training does not use it. Run before the finished episodes' sums are cleared.

    Args:
      max_episode_steps: episode length in env steps; the sampled steps are its multiples (counted
        from 1).
      term: column of the linear tracking term in episode_sums.
      inv_max_sum: 1 / (reward_scale * dt * max_episode_steps), the normalisation of mean_tracking.
      step: (1,) int env-step counter (the steps before the one being finished).
      done: (nworld,) int envs whose episode ended at this step.
      episode_sums: (nworld, nterm) per-term episode sums, before the reset clears them.
      sample_out: (2,) float accumulated (sum of scores, episodes) over the sampled steps.
    """
    wp.launch(
        _sample_reset_step_score,
        dim=done.shape[0],
        inputs=[max_episode_steps, term, inv_max_sum, step, done, episode_sums],
        outputs=[sample_out],
    )


@wp.kernel
def _accumulate_masked(
    # in
    scale: float,
    values: wp.array(dtype=float),
    mask: wp.array(dtype=int),
    # out
    accum_out: wp.array(dtype=float),
):
    worldid = wp.tid()
    if mask[worldid] != 0:
        wp.atomic_add(accum_out, 0, scale * values[worldid])
        wp.atomic_add(accum_out, 1, 1.0)


@wp.kernel
def _divide_accum(
    # in
    accum: wp.array(dtype=float),
    # out
    mean_out: wp.array(dtype=float),
):
    # no env in the mask: keep the previous mean rather than report 0 or NaN
    if accum[1] > 0.0:
        mean_out[0] = accum[0] / accum[1]


def masked_mean(scale: float, values: wp.array, mask: wp.array, accum_out: wp.array, mean_out: wp.array):
    """Mean of scale * values over the envs in the mask, on the device (no host sync).

    The sum uses float atomics, so on a GPU its last bits depend on the thread order; a curriculum
    threshold decision may therefore differ between runs when the mean sits on the threshold.

    Args:
      scale: factor applied to every value (a normalisation, e.g. for mean_tracking).
      values: (nworld,) float per-env values.
      mask: (nworld,) int, nonzero for the envs averaged.
      accum_out: (2,) float scratch (sum, count), zeroed here.
      mean_out: (1,) float mean; left unchanged when the mask is empty.
    """
    accum_out.zero_()
    wp.launch(_accumulate_masked, dim=values.shape[0], inputs=[scale, values, mask], outputs=[accum_out])
    wp.launch(_divide_accum, dim=1, inputs=[accum_out], outputs=[mean_out])


@wp.kernel
def _accumulate_levels(
    # in
    inv_n: float,
    terrain_level: wp.array(dtype=int),
    # out
    mean_out: wp.array(dtype=float),
):
    wp.atomic_add(mean_out, 0, inv_n * float(terrain_level[wp.tid()]))


def mean_terrain_level(terrain_level: wp.array, mean_out: wp.array):
    """Mean terrain level over all envs, for logging, on the device.

    Args:
      terrain_level: (nworld,) int terrain row.
      mean_out: (1,) float mean level.
    """
    mean_out.zero_()
    n = terrain_level.shape[0]
    wp.launch(_accumulate_levels, dim=n, inputs=[1.0 / n, terrain_level], outputs=[mean_out])
