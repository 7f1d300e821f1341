"""Evaluation tools: Table I's metric against a hand computation, a tiny evaluation end to end on the
CPU, and the training-log tables (II, III, IV and Fig. 4) from synthetic TensorBoard logs."""

import csv
import json
import math

import numpy as np
import pytest
import torch

from gimwarp import evaluate as ev
from gimwarp.config_io import to_dict
from gimwarp.export import build_actor
from gimwarp.train_config import TrainConfig, apply_variant
from terrains import generators as gen
from terrains.grid import GridConfig, build_grid, column_types

TINY_GRID = GridConfig(tile_size=(4.0, 4.0), border=2.0, resolution=0.1)
"""Small tiles for fast env builds (the training types' parameters are unchanged)."""

# ------------------------------------------------------------------------------------------------
# Table I's metric


def test_alive_mask_stops_at_the_first_termination():
    terminated = np.array([[0, 0], [0, 0], [0, 1], [0, 0], [0, 1]], dtype=bool)
    alive = ev.alive_mask(terminated).numpy()
    np.testing.assert_array_equal(alive[:, 0], [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(alive[:, 1], [1, 1, 0, 0, 0])


def test_tracking_mse_matches_a_hand_computation_with_a_fall():
    # 2 trials x 3 steps; trial 1 terminates on step 1 (steps 1 and 2 excluded).
    v = np.zeros((3, 2, 2))
    w = np.zeros((3, 2))
    cmd = np.zeros((3, 2, 3))
    # trial 0: errors (lin, ang) per step: (1+4, 0.25), (0, 1), (9, 0)
    cmd[:, 0] = [[1.0, 2.0, 0.5], [0.5, 0.0, -1.0], [0.0, 0.0, 0.0]]
    v[:, 0] = [[0.0, 0.0], [0.5, 0.0], [3.0, 0.0]]
    w[:, 0] = [0.0, 0.0, 0.0]
    # trial 1: step 0 counts (lin 0.25, ang 4); steps 1, 2 are garbage after the fall
    cmd[:, 1] = [[0.5, 0.0, 2.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
    v[:, 1] = [[0.0, 0.0], [100.0, 100.0], [-50.0, 7.0]]
    w[:, 1] = [0.0, 99.0, -99.0]
    terminated = np.array([[0, 0], [0, 1], [0, 0]], dtype=bool)
    m = ev.tracking_mse(v, w, cmd, ev.alive_mask(terminated))
    assert m["counted_steps"] == 4
    assert m["trials"] == 2
    assert m["lin_mse"] == pytest.approx((5.0 + 0.0 + 9.0 + 0.25) / 4)
    assert m["ang_mse"] == pytest.approx((0.25 + 1.0 + 0.0 + 4.0) / 4)
    assert m["fall_rate"] == pytest.approx(0.5)


def test_tracking_mse_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="shapes"):
        ev.tracking_mse(np.zeros((3, 2, 2)), np.zeros((3, 2)), np.zeros((3, 2, 3)), np.ones((2, 3), bool))


@pytest.mark.parametrize("terrain", list(ev.TERRAINS))
def test_eval_grid_tiles_are_the_training_tiles_at_the_difficulty(terrain):
    d = 0.7
    train_grid = TINY_GRID
    grid = build_grid(ev.eval_grid(train_grid, terrain, d, cols=2))
    assert grid.heights.shape[1] == round((4.0 + 2 * 2.0) / 0.1) + 1  # one row of tiles along x
    res = train_grid.resolution
    xs = -2.0 + res * np.arange(41)
    gx, gy = np.meshgrid(xs, xs)
    names = column_types(grid.config)
    assert set(names) == set(ev.TERRAINS[terrain])
    for j, (tile, name) in enumerate(zip(grid.tiles[0], names, strict=True)):
        fn, cfg_name = gen.GENERATORS[name]
        rng = np.random.default_rng([0, 0, j])
        reference = fn(d, train_grid.tile_size, rng, getattr(train_grid.types, cfg_name))
        np.testing.assert_allclose(tile.sample(gx, gy), reference.sample(gx, gy), atol=1e-9)


# ------------------------------------------------------------------------------------------------
# A tiny evaluation end to end


def _checkpoint(tmp_path, variant: str) -> str:
    """An untrained actor saved the way train.py's runner saves one (config + actor weights)."""
    cfg = apply_variant(TrainConfig(variant=variant))
    torch.manual_seed(0)
    actor, _ = build_actor(cfg)
    path = str(tmp_path / f"{variant}.pt")
    torch.save({"config": to_dict(cfg), "actor_state_dict": actor.state_dict(), "iter": 0}, path)
    return path


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ckpt")
    paths = [_checkpoint(tmp, "gimloco"), _checkpoint(tmp, "himloco")]
    report = ev.evaluate(
        paths,
        device="cpu",
        num_envs=4,
        steps=30,
        terrains=("slopes", "stairs"),
        ranges=("linear", "combined_1_1"),
        cols=2,
        grid=TINY_GRID,
        verbose=False,
    )
    return report


def test_tiny_evaluation_fills_every_cell(tiny_report):
    cells = tiny_report["results"]
    assert len(cells) == 2 * 2 * 2
    assert {c["label"] for c in cells} == {"gimloco", "himloco"}
    for c in cells:
        assert math.isfinite(c["lin_mse"]) and math.isfinite(c["ang_mse"]), c
        assert 0.0 <= c["fall_rate"] <= 1.0
        assert 0.0 <= c["off_platform"] <= 1.0
        assert c["trials"] == 4
        assert c["counted_steps"] > 0
    s = tiny_report["settings"]
    assert s["card"] == "CPU"
    assert s["terrains"]["stairs"]["step_height"] == pytest.approx(0.05 + 0.18 * 0.5)
    assert s["terrains"]["slopes"]["slope"] == pytest.approx(0.2)
    table = ev.format_table(tiny_report)
    for text in ("TABLE I", "Slopes", "Stairs", "Linear", "Combined", "[-1, 1] m/s, [-1, 1] rad/s"):
        assert text in table


def test_tiny_evaluation_report_files(tiny_report, tmp_path):
    json_path, csv_path, txt_path = ev.write_report(tiny_report, str(tmp_path))
    with open(json_path) as f:
        saved = json.load(f)
    assert saved["settings"]["difficulty"] == 0.5
    assert len(saved["results"]) == 8
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    by_key = {(r["label"], r["terrain"], r["range"]): r for r in rows}
    for c in tiny_report["results"]:
        r = by_key[(c["label"], c["terrain"], c["range"])]
        assert float(r["lin_mse"]) == pytest.approx(c["lin_mse"])
        assert r["card"] == "CPU"
    with open(txt_path) as f:
        assert f.read().startswith("TABLE I")


def test_trials_beyond_num_envs_repeat_the_rollout(tmp_path):
    """5 trials of 3 envs: two rollouts (the next seed), the second cut to 2 trials; a zero
    command range (standing still) gives finite errors."""
    path = _checkpoint(tmp_path, "ppo")
    zero = ev.CommandRange(0.0, 0.0, "Combined", "zero")
    ev.RANGES["zero_test"] = zero
    try:
        report = ev.evaluate(
            [path],
            num_envs=3,
            trials=5,
            steps=10,
            terrains=("discrete",),
            ranges=("zero_test",),
            cols=1,
            grid=TINY_GRID,
            verbose=False,
        )
    finally:
        del ev.RANGES["zero_test"]
    (cell,) = report["results"]
    assert cell["trials"] == 5  # two rollouts of 3 envs, the last one cut to 2
    assert report["settings"]["repeats"] == 2
    assert cell["lin_mse"] > 0.0 and math.isfinite(cell["ang_mse"])


def test_cli_arguments_parse():
    import tyro

    args = tyro.cli(
        ev.EvaluateArgs,
        args=["--checkpoint", "a.pt", "b.pt", "--device", "cpu", "--num-envs", "8", "--trials", "16"],
    )
    assert args.checkpoint == ["a.pt", "b.pt"]
    assert (args.num_envs, args.trials, args.difficulty, args.steps) == (8, 16, 0.5, 500)
    with pytest.raises(ValueError, match="terrain"):
        ev.evaluate(["a.pt"], terrains=("moon",))
