"""The command and curriculum launchers replayed from a CUDA graph match direct launches (CUDA only:
run with GIMWARP_TEST_DEVICE=cuda:0)."""

import numpy as np
import warp as wp

from kernels.commands import command_timer, heading_command, resample_commands
from kernels.curriculum import (
    masked_mean,
    mean_terrain_level,
    update_command_curriculum,
    update_env_origins,
    update_terrain_levels,
)


@wp.kernel
def _advance(step: wp.array(dtype=int), iteration: wp.array(dtype=int), episode_step: wp.array(dtype=int)):
    i = wp.tid()
    episode_step[i] = episode_step[i] + 1
    if i == 0:
        step[0] = step[0] + 1
        iteration[0] = iteration[0] + 50  # a fast clock so the 200-iteration gate opens in the test


def _make_state(n, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    f = np.float32
    return {
        "step": wp.zeros(1, dtype=int),
        "iteration": wp.zeros(1, dtype=int),
        "last": wp.zeros(1, dtype=int),
        "lin_x_range": wp.array([-1.0, 1.0], dtype=float),
        "episode_step": wp.array(rng.integers(0, 30, n).astype(np.int32)),
        "reset": wp.array((rng.uniform(size=n) < 0.2).astype(np.int32)),
        "resample": wp.zeros(n, dtype=int),
        "command": wp.zeros(n, dtype=wp.vec3),
        "heading": wp.array(rng.uniform(-np.pi, np.pi, n).astype(f)),
        "heading_target": wp.zeros(n, dtype=float),
        "base_pos": wp.array(rng.uniform(-6, 6, (n, 3)).astype(f), dtype=wp.vec3),
        "env_origin": wp.zeros(n, dtype=wp.vec3),
        "level": wp.array(rng.integers(0, 10, n).astype(np.int32)),
        "diverged": wp.array((rng.uniform(size=n) < 0.05).astype(np.int32)),
        "given_s": wp.array(rng.uniform(1.0, 20.0, n).astype(np.float32)),
        "terrain_type": wp.array(rng.integers(0, 20, n).astype(np.int32)),
        "tiles": wp.array(rng.normal(size=(10, 20, 3)).astype(f), dtype=wp.vec3),
        "score_sum": wp.array(rng.uniform(18, 20, n).astype(f)),
        "accum": wp.zeros(2, dtype=float),
        "tracking": wp.zeros(1, dtype=float),
        "mean_level": wp.zeros(1, dtype=float),
    }


def _step(s):
    command_timer(25, s["episode_step"], s["reset"], s["resample"])
    resample_commands(
        3, 1, 0.2, 0.2, (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0),
        s["step"], s["resample"], s["lin_x_range"], s["command"], s["heading_target"],
    )  # fmt: skip
    heading_command(0.5, 2.0, s["heading"], s["heading_target"], s["command"])
    update_terrain_levels(
        3, 20.0, 8.0, 10, s["step"], s["reset"], s["diverged"], s["base_pos"], s["env_origin"], s["command"],
        s["given_s"], s["level"],
    )  # fmt: skip
    update_env_origins(s["level"], s["terrain_type"], s["tiles"], s["env_origin"])
    masked_mean(1.0 / 20.0, s["score_sum"], s["reset"], s["accum"], s["tracking"])
    update_command_curriculum(0.2, 2.0, 0.8, 200, s["tracking"], s["iteration"], s["last"], s["lin_x_range"])
    mean_terrain_level(s["level"], s["mean_level"])
    wp.launch(_advance, dim=s["reset"].shape[0], inputs=[s["step"], s["iteration"], s["episode_step"]])


def test_graph_replay_matches_direct_launches(device):
    n, steps = 512, 12
    with wp.ScopedDevice(device):
        direct, graphed = _make_state(n), _make_state(n)
        _step(graphed)  # compile every module before capture
        graphed = _make_state(n)
        with wp.ScopedCapture() as capture:
            _step(graphed)
        history = []
        for _ in range(steps):
            _step(direct)
            wp.capture_launch(capture.graph)
            history.append(graphed["command"].numpy().copy())
        for key in ("command", "heading_target", "level", "env_origin", "lin_x_range", "last", "step"):
            np.testing.assert_array_equal(graphed[key].numpy(), direct[key].numpy(), err_msg=key)
        for key in ("tracking", "mean_level"):
            np.testing.assert_allclose(graphed[key].numpy(), direct[key].numpy(), rtol=1e-5, err_msg=key)
    assert not np.array_equal(history[0], history[1]), "each replay draws new commands"
    assert graphed["lin_x_range"].numpy()[1] > 1.0, "the curriculum widened inside the graph"
