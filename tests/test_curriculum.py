"""Terrain-level and velocity-command curricula against numpy references and hand-built cases."""

import numpy as np
import warp as wp

from kernels.curriculum import (
    initial_terrain_levels,
    masked_mean,
    mean_terrain_level,
    sample_reset_step_score,
    update_command_curriculum,
    update_env_origins,
    update_terrain_levels,
)

F = np.float32
TILE = 8.0
EPISODE_S = 20.0
LEVELS = 10


def _levels_reference(done, base_pos, origin, command, level, given_s=None):
    """legged_gym's rule for whole episodes (given_s, default all, equal to EPISODE_S), except the
    random level past the top (returned as -1 here); an episode that began part-way stays."""
    given_s = np.full(len(level), EPISODE_S) if given_s is None else given_s
    distance = np.linalg.norm(base_pos[:, :2] - origin[:, :2], axis=1)
    up = distance > TILE / 2
    down = (distance < np.linalg.norm(command[:, :2], axis=1) * EPISODE_S * 0.5) & ~up
    new = np.maximum(level + up.astype(int) - down.astype(int), 0)
    new[new >= LEVELS] = -1
    return np.where((done != 0) & (given_s == EPISODE_S), new, level)


def _update_levels(
    device,
    done,
    base_pos,
    origin,
    command,
    level,
    step=0,
    seed=11,
    given_s=None,
    given_out=None,
    diverged=None,
):
    """The updated levels; given_out (a list) receives episode_given_s after the launch."""
    with wp.ScopedDevice(device):
        out = wp.array(np.asarray(level, np.int32), dtype=int)
        given_s = np.full(len(level), EPISODE_S) if given_s is None else given_s
        given = wp.array(np.asarray(given_s, F), dtype=float)
        update_terrain_levels(
            seed,
            EPISODE_S,
            TILE,
            LEVELS,
            wp.array([step], dtype=int),
            wp.array(np.asarray(done, np.int32), dtype=int),
            wp.array(np.zeros(len(level), np.int32) if diverged is None else np.asarray(diverged, np.int32)),
            wp.array(np.asarray(base_pos, F), dtype=wp.vec3),
            wp.array(np.asarray(origin, F), dtype=wp.vec3),
            wp.array(np.asarray(command, F), dtype=wp.vec3),
            given,
            out,
        )
        if given_out is not None:
            given_out.append(given.numpy())
        return out.numpy()


def test_terrain_level_hand_built_cases(device):
    origin = np.array([10.0, -3.0, 0.4], F)
    #         (distance walked along a diagonal, |cmd_xy| (wz 2 everywhere), level, expected level)
    cases = [
        (4.02, 0.0, 3, 4),  # just beyond half a tile: up
        (3.98, 0.0, 3, 3),  # just short, nothing asked: stay
        (3.98, 1.0, 3, 2),  # asked 10 m: down
        (3.02, 0.3, 3, 3),  # asked 3 m, walked a bit more: stay
        (2.98, 0.3, 3, 2),  # asked 3 m, walked a bit less: down
        (5.00, 1.0, 3, 4),  # up and short of the ask: up wins
        (0.00, 0.5, 0, 0),  # down from level 0: stays at 0
        (0.00, 0.0, 0, 0),  # stood still on a zero command: stay
        (4.02, 0.0, 8, 9),  # up to the top level
    ]
    n = len(cases)
    d = np.array([c[0] for c in cases], F)
    speed = np.array([c[1] for c in cases], F)
    direction = np.array([0.6, -0.8, 0.0], F)
    base_pos = origin + d[:, None] * direction + np.array([0.0, 0.0, 5.0], F)  # z must not count
    command = np.stack([speed * 0.8, speed * 0.6, np.full(n, 2.0, F)], axis=1)
    level = np.array([c[2] for c in cases], np.int32)
    expected = np.array([c[3] for c in cases], np.int32)
    origins = np.tile(origin, (n, 1))
    got = _update_levels(device, np.ones(n), base_pos, origins, command, level)
    assert np.array_equal(got, expected)
    assert np.array_equal(_levels_reference(np.ones(n), base_pos, origins, command, level), expected)
    # the same envs not done: untouched
    assert np.array_equal(_update_levels(device, np.zeros(n), base_pos, origins, command, level), level)


def test_an_episode_that_began_part_way_moves_no_level(device):
    # 1 m/s forward: 2.5 m walked (a whole 20 s episode asked 10 m: down) and 6 m (up), each in a
    # whole episode and in ones given 4 s and 19.98 s (one env step short of whole)
    origin = np.zeros((6, 3), F)
    base_pos = np.array([[2.5, 0.0, 0.0]] * 3 + [[6.0, 0.0, 0.0]] * 3, F)
    command = np.array([[1.0, 0.0, 0.0]] * 6, F)
    given_s = np.array([EPISODE_S, 4.0, 19.98] * 2)
    cases = [
        (np.ones(6), [2, 3, 3, 4, 3, 3], [EPISODE_S] * 6),  # done: the next episodes are whole
        (np.zeros(6), [3] * 6, given_s.tolist()),  # not done: neither the level nor the time moves
    ]
    for done, levels, given_after in cases:
        given_out = []
        got = _update_levels(
            device, done, base_pos, origin, command, np.full(6, 3), given_s=given_s, given_out=given_out
        )
        assert got.tolist() == levels
        np.testing.assert_allclose(given_out[0], given_after, rtol=1e-6)
        assert (
            got.tolist()
            == _levels_reference(done, base_pos, origin, command, np.full(6, 3), given_s).tolist()
        )


def test_a_diverged_episode_moves_no_level(device):
    # three finished episodes at 6 m (up) and three at 0 m under 1 m/s (down); the diverged ones stay
    origin = np.zeros((6, 3), F)
    base_pos = np.array([[6.0, 0.0, 0.0]] * 3 + [[0.0, 0.0, 0.0]] * 3, F)
    command = np.array([[1.0, 0.0, 0.0]] * 6, F)
    diverged = np.array([1, 0, 1, 0, 1, 0])
    given_out = []
    got = _update_levels(
        device, np.ones(6), base_pos, origin, command, np.full(6, 3), diverged=diverged, given_out=given_out
    )
    assert got.tolist() == [3, 4, 3, 2, 3, 2]
    assert given_out[0].tolist() == [EPISODE_S] * 6  # the next episodes are whole either way


def test_terrain_levels_match_numpy(device):
    rng = np.random.default_rng(3)
    n = 2000
    done = (rng.uniform(size=n) < 0.5).astype(np.int32)
    origin = rng.uniform(-50, 50, (n, 3)).astype(F)
    base_pos = (origin + rng.uniform(-7, 7, (n, 3))).astype(F)
    command = rng.uniform(-1, 1, (n, 3)).astype(F)
    level = rng.integers(0, LEVELS, n).astype(np.int32)
    # a quarter began part-way
    given_s = np.where(rng.uniform(size=n) < 0.25, rng.uniform(0.1, EPISODE_S - 0.02, n), EPISODE_S).astype(F)
    got = _update_levels(device, done, base_pos, origin, command, level, given_s=given_s)
    ref = _levels_reference(done, base_pos, origin, command, level, given_s)
    top = ref == -1
    assert top.sum() > 10 and np.any(ref[~top] != level[~top])
    assert np.array_equal(got[~top], ref[~top])
    assert np.all((got[top] >= 0) & (got[top] < LEVELS))


def test_past_the_top_is_a_random_level(device):
    n = 5000
    origin = np.zeros((n, 3), F)
    base_pos = np.tile(np.array([6.0, 0.0, 0.0], F), (n, 1))
    level = np.full(n, LEVELS - 1, np.int32)
    got = _update_levels(device, np.ones(n), base_pos, origin, np.zeros((n, 3)), level, step=9)
    assert np.all((got >= 0) & (got < LEVELS))
    counts = np.bincount(got, minlength=LEVELS)
    assert np.all(counts > 0.7 * n / LEVELS), counts  # about uniform over every level
    again = _update_levels(device, np.ones(n), base_pos, origin, np.zeros((n, 3)), level, step=9)
    other = _update_levels(device, np.ones(n), base_pos, origin, np.zeros((n, 3)), level, step=10)
    assert np.array_equal(got, again) and np.mean(got != other) > 0.8


def test_initial_terrain_levels(device):
    n = 6000
    with wp.ScopedDevice(device):
        a, b = wp.zeros(n, dtype=int), wp.zeros(n, dtype=int)
        initial_terrain_levels(5, 5, a)
        initial_terrain_levels(6, 5, b)
        a, b = a.numpy(), b.numpy()
    assert np.all((a >= 0) & (a <= 5))
    assert np.all(np.bincount(a, minlength=6) > 0.8 * n / 6)
    assert np.mean(a != b) > 0.7


def test_env_origins_lookup(device):
    rng = np.random.default_rng(4)
    n, rows, cols = 300, LEVELS, 20
    tiles = rng.normal(size=(rows, cols, 3)).astype(F)
    level = rng.integers(0, rows, n).astype(np.int32)
    kind = rng.integers(0, cols, n).astype(np.int32)
    with wp.ScopedDevice(device):
        out = wp.zeros(n, dtype=wp.vec3)
        update_env_origins(wp.array(level), wp.array(kind), wp.array(tiles, dtype=wp.vec3), out)
        got = out.numpy()
    assert np.array_equal(got, tiles[level, kind])


def _curriculum_reference(schedule, lin_range, last, step=0.2, limit=2.0, threshold=0.8, wait=200):
    lo, hi = F(lin_range[0]), F(lin_range[1])
    for it, score in schedule:
        if score > threshold and it - last >= wait:
            lo, hi = max(F(lo - F(step)), F(-limit)), min(F(hi + F(step)), F(limit))
            last = it
    return np.array([lo, hi], F), last


def test_command_curriculum(device):
    with wp.ScopedDevice(device):
        score = wp.zeros(1, dtype=float)
        iteration = wp.zeros(1, dtype=int)
        last = wp.zeros(1, dtype=int)
        lin_range = wp.array([-1.0, 1.0], dtype=float)

        def call(it, s):
            score.fill_(s)
            iteration.fill_(it)
            update_command_curriculum(0.2, 2.0, 0.8, 200, score, iteration, last, lin_range)
            return lin_range.numpy().copy(), int(last.numpy()[0])

        r, k = call(199, 0.95)
        assert np.array_equal(r, [-1.0, 1.0]) and k == 0, "too early since the last increase"
        r, k = call(250, 0.8)
        assert np.array_equal(r, [-1.0, 1.0]) and k == 0, "not above the threshold"
        r, k = call(250, 0.81)
        np.testing.assert_allclose(r, [-1.2, 1.2], rtol=1e-6)
        assert k == 250
        r, k = call(449, 0.99)
        np.testing.assert_allclose(r, [-1.2, 1.2], rtol=1e-6)
        r, k = call(450, 0.99)
        np.testing.assert_allclose(r, [-1.4, 1.4], rtol=1e-6)
        assert k == 450
        for it in range(451, 3000, 50):
            r, k = call(it, 0.9)
        np.testing.assert_allclose(r, [-2.0, 2.0])
        assert r[0] >= -2.0 and r[1] <= 2.0

        # an asymmetric range: each end stops at the limit on its own; compared with a numpy loop
        rng = np.random.default_rng(5)
        schedule = [(it, float(rng.uniform(0.6, 1.0))) for it in range(0, 4000, 7)]
        lin_range.assign(np.array([-0.3, 1.5], F))
        last.fill_(-200)
        for it, s in schedule:
            r, k = call(it, s)
        ref, ref_last = _curriculum_reference(schedule, (-0.3, 1.5), -200)
        np.testing.assert_allclose(r, ref, rtol=1e-6)
        assert k == ref_last
        assert r[1] == F(2.0) and r[0] < -1.5


def test_masked_mean_and_mean_level(device):
    rng = np.random.default_rng(6)
    n = 1000
    values = rng.uniform(0, 20, n).astype(F)
    mask = (rng.uniform(size=n) < 0.3).astype(np.int32)
    level = rng.integers(0, LEVELS, n).astype(np.int32)
    scale = 1.0 / (1.0 * 0.02 * 1000)  # reward_scale x dt x max_episode_steps
    with wp.ScopedDevice(device):
        accum = wp.zeros(2, dtype=float)
        mean = wp.full(1, 123.0, dtype=float)
        masked_mean(scale, wp.array(values), wp.array(mask), accum, mean)
        np.testing.assert_allclose(mean.numpy()[0], scale * values[mask != 0].mean(), rtol=1e-5)
        masked_mean(scale, wp.array(values), wp.array(mask), accum, mean)  # scratch re-zeroed
        np.testing.assert_allclose(mean.numpy()[0], scale * values[mask != 0].mean(), rtol=1e-5)
        previous = mean.numpy()[0]
        masked_mean(scale, wp.array(values), wp.zeros(n, dtype=int), accum, mean)
        assert mean.numpy()[0] == previous, "an empty mask keeps the last mean"

        level_mean = wp.full(1, 5.0, dtype=float)
        mean_terrain_level(wp.array(level), level_mean)
        np.testing.assert_allclose(level_mean.numpy()[0], level.mean(), rtol=1e-5)


def test_reset_step_sample_reads_only_the_episode_lengths_multiples(device):
    """legged_gym's command-curriculum sample: the finished episodes' normalised linear tracking
    sums at the L-th, 2L-th, ... env step (counted from 1), summed with their count; nothing from
    running envs or from other steps."""
    rng = np.random.default_rng(8)
    n, nterm, term, length = 300, 5, 2, 50
    inv = 1.0 / (1.0 * 0.02 * length)
    with wp.ScopedDevice(device):
        sample = wp.zeros(2, dtype=float)
        expected = np.zeros(2)
        for step in (0, 48, 49, 50, 98, 99, 149):  # steps before the finished one
            done = (rng.uniform(size=n) < 0.1).astype(np.int32)
            sums = rng.uniform(0.0, 1.0, (n, nterm)).astype(F)
            sample_reset_step_score(
                length, term, inv, wp.array([step], dtype=int), wp.array(done), wp.array(sums), sample
            )
            if (step + 1) % length == 0:
                expected += [inv * sums[done != 0, term].sum(), (done != 0).sum()]
        assert expected[1] > 0  # three sampled steps, envs among them done
        np.testing.assert_allclose(sample.numpy(), expected, rtol=1e-5)
