"""Evaluation tools: Table I's metric against a hand computation, a tiny evaluation end to end on the
CPU, and the training-log tables (II, III, IV and Fig. 4) from synthetic TensorBoard logs."""

import csv
import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from gimwarp import evaluate as ev
from gimwarp import table1
from gimwarp.config_io import to_dict
from gimwarp.env import Go2Env
from gimwarp.export import build_actor
from gimwarp.train_config import TrainConfig, apply_variant
from terrains import generators as gen
from terrains.grid import GridConfig, build_grid, column_types
from tests.recording import recording_env_class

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
    assert grid.heights.shape[1] == round((ev.EVAL_ROWS * 4.0 + 2 * 2.0) / 0.1) + 1  # rows along x
    res = train_grid.resolution
    xs = -2.0 + res * np.arange(41)
    gx, gy = np.meshgrid(xs, xs)
    names = column_types(grid.config)
    assert set(names) == set(ev.TERRAINS[terrain])
    assert len(grid.tiles) == ev.EVAL_ROWS  # every row holds the tiles of `d`, not of i / rows
    for i, row in enumerate(grid.tiles):
        for j, (tile, name) in enumerate(zip(row, names, strict=True)):
            fn, cfg_name = gen.GENERATORS[name]
            rng = np.random.default_rng([0, i, j])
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
        assert 0.0 <= c["off_grid"] <= c["off_platform"]  # past the tiles is off the platform too
        assert c["trials"] == 4
        assert c["counted_steps"] > 0
    s = tiny_report["settings"]
    assert s["card"] == "CPU"
    assert s["terrains"]["stairs"]["step_height"] == pytest.approx(0.05 + 0.18 * 0.5)
    assert s["terrains"]["slopes"]["slope"] == pytest.approx(0.2)
    table = table1.format_table(tiny_report)
    for text in ("TABLE I", "Slopes", "Stairs", "Linear", "Combined", "[-1, 1] m/s, [-1, 1] rad/s"):
        assert text in table


def test_tiny_evaluation_report_files(tiny_report, tmp_path):
    json_path, csv_path, txt_path = table1.write_report(tiny_report, str(tmp_path))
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


# ------------------------------------------------------------------------------------------------
# A cell's numbers against the rollout's raw physics state


def _reference_cell(rollouts, command_scale, grid: GridConfig, cols: int, platform_half: float) -> dict:
    """A cell's metrics by the module docstring's definitions, pooled over (record, kept envs) pairs:
    the base-frame velocity after each step from the free joint's qpos / qvel, the command from
    the observation the policy acted on, and a trial counted up to (not including) its first
    termination."""
    from scipy.spatial.transform import Rotation

    lx, ly = grid.tile_size
    totals = dict(lin=0.0, ang=0.0, counted=0, off_platform=0, off_grid=0, trials=0, fell=0)
    for rec, keep in rollouts:
        qpos, qvel = np.stack(rec["qpos"])[:, keep], np.stack(rec["qvel"])[:, keep]
        steps, n = qpos.shape[:2]
        cmd = np.stack([o["policy"][:, :3].cpu().numpy() for o in rec["obs"]])[:, keep] / command_scale
        base = Rotation.from_quat(qpos[..., 3:7].reshape(-1, 4), scalar_first=True)  # MuJoCo: w first
        v = base.inv().apply(qvel[..., :3].reshape(-1, 3)).reshape(steps, n, 3)  # world -> base frame
        wz = qvel[..., 5]  # a free joint's angular velocity is in the body frame already
        assert not np.stack(rec["time_out"]).any()
        terminated = np.stack(rec["done"])[:, keep]
        counted = np.zeros((steps, n), dtype=bool)
        for k in range(n):
            ends = np.flatnonzero(terminated[:, k])
            counted[: ends[0] if len(ends) else steps, k] = True
        # every robot starts on the middle row, on its column's tile (rows along x, from 0)
        spawn = rec["spawn"][keep]
        assert (np.floor(spawn[:, 0] / lx) == ev.EVAL_ROWS // 2).all()
        centre = np.stack([(np.floor(spawn[:, :2] / (lx, ly)) + 0.5) * (lx, ly)] * steps)
        xy = qpos[..., :2]
        off_platform = np.abs(xy - centre).max(axis=-1) > platform_half
        off_grid = (xy < 0).any(axis=-1) | (xy[..., 0] > ev.EVAL_ROWS * lx) | (xy[..., 1] > cols * ly)
        totals["lin"] += float((((v[..., :2] - cmd[..., :2]) ** 2).sum(-1) * counted).sum())
        totals["ang"] += float((((wz - cmd[..., 2]) ** 2) * counted).sum())
        totals["counted"] += int(counted.sum())
        totals["off_platform"] += int((off_platform & counted).sum())
        totals["off_grid"] += int((off_grid & counted).sum())
        totals["trials"] += n
        totals["fell"] += int(terminated.any(axis=0).sum())
    c = totals["counted"]
    return {
        "lin_mse": totals["lin"] / c,
        "ang_mse": totals["ang"] / c,
        "fall_rate": totals["fell"] / totals["trials"],
        "counted_steps": c,
        "trials": totals["trials"],
        "off_platform": totals["off_platform"] / c,
        "off_grid": totals["off_grid"] / c,
    }


def _assert_cell_matches(cell: dict, ref: dict):
    assert (cell["counted_steps"], cell["trials"]) == (ref["counted_steps"], ref["trials"])
    for key in ("lin_mse", "ang_mse", "fall_rate", "off_platform", "off_grid"):
        assert cell[key] == pytest.approx(ref[key], rel=1e-5, abs=1e-9), key


def _reference_actor(path: str):
    """The checkpoint's actor rebuilt from its weights, run below through rsl-rl's deterministic
    output (the mean action, no sampling)."""
    saved = torch.load(path, weights_only=False, map_location="cpu")
    actor, _ = build_actor(apply_variant(TrainConfig(variant=saved["config"]["variant"])))
    actor.load_state_dict(saved["actor_state_dict"])
    return actor.eval()


def _onto_the_border_tilted_and_centred(env):
    """Robot 0 onto the flat border past its column's outer edge (steps off the grid to count);
    robot 1 rolled by 0.9 rad, just short of the 1 rad tilt limit and raised clear of the ground,
    so that it topples after a few counted steps (a fall to exclude); robot 2 to its tile's centre,
    at its height over the terrain (steps on the platform)."""
    from scipy.spatial.transform import Rotation

    q = env.d.qpos.numpy().copy()
    size = np.asarray(env.cfg.terrain.grid.tile_size)
    assert q[0, 1] < size[1]  # env 0 is on column 0 (envs fill the columns in order)
    q[0, 1] = -0.3
    centre = (np.floor(q[2, :2] / size) + 0.5) * size
    ground = env.scene.grid.height_at(np.array([q[2, 0], centre[0]]), np.array([q[2, 1], centre[1]]))
    q[2, :3] = (*centre, q[2, 2] + ground[1] - ground[0])
    rolled = Rotation.from_quat(q[1, 3:7], scalar_first=True) * Rotation.from_rotvec([0.9, 0.0, 0.0])
    q[1, 3:7] = rolled.as_quat(scalar_first=True)
    q[1, 2] += 0.1
    env.d.qpos.assign(q)


def test_a_cell_is_the_rollouts_tracking_error_from_the_physics_state(tmp_path, monkeypatch):
    """evaluate's cell against the definitions applied to the same rollout's raw MuJoCo Warp state:
    which velocities, commands and steps it counts, its fall rate and its platform / border shares.
    The slope platform is cut to 1 m so that the 3 m spawn square lies mostly off it."""
    types = TINY_GRID.types
    grid = dataclasses.replace(
        TINY_GRID, types=dataclasses.replace(types, slope=dataclasses.replace(types.slope, platform=1.0))
    )
    path = _checkpoint(tmp_path, "ppo")
    records = []
    recording = recording_env_class(records, _onto_the_border_tilted_and_centred)
    monkeypatch.setattr("gimwarp.env.Go2Env", recording)
    steps = 50
    report = ev.evaluate(
        [path],
        num_envs=6,
        steps=steps,
        seed=3,
        terrains=("slopes",),
        ranges=("combined_2_2",),
        cols=2,
        grid=grid,
        verbose=False,
    )
    (cell,) = report["results"]
    (rec,) = records
    assert rec["seed"] == 3  # the tool's seed, not the checkpoint's training seed
    actor = _reference_actor(path)
    with torch.inference_mode():
        for obs, actions in zip(rec["obs"], rec["actions"], strict=True):
            torch.testing.assert_close(actions, actor(obs, stochastic_output=False), rtol=1e-6, atol=1e-6)
    cmd_scale = np.asarray(apply_variant(TrainConfig(variant="ppo")).env.observations.command_scale)
    ref = _reference_cell([(rec, slice(None))], cmd_scale, grid, cols=2, platform_half=0.5)
    _assert_cell_matches(cell, ref)
    # The test can tell: some trials fall and some steps lie on the platform, off it and off the grid.
    assert 0.0 < ref["fall_rate"] < 1.0 and 0.0 < ref["off_platform"] < 1.0 and ref["off_grid"] > 0.0
    done = np.stack(rec["done"])
    assert done[:, 1].any() and np.argmax(done[:, 1]) > 0  # the tilted robot counts a few steps first
    # Commands: drawn from the range, held for 25 steps (0.5 s) then redrawn.
    cmd = np.stack([o["policy"][:, :3].cpu().numpy() for o in rec["obs"]]) / cmd_scale
    standing = ~done.any(axis=0)
    assert standing.any()
    held = cmd[:, standing]
    np.testing.assert_allclose(held[:25], np.broadcast_to(held[0], held[:25].shape), atol=1e-6)
    np.testing.assert_allclose(held[25:], np.broadcast_to(held[25], held[25:].shape), atol=1e-6)
    assert (np.abs(held[0] - held[25]) > 1e-3).all()
    assert np.abs(cmd).max() <= 2.0 + 1e-6


def test_trials_beyond_num_envs_repeat_the_rollout(tmp_path, monkeypatch):
    """5 trials of 3 envs: two rollouts (the next seed), the second cut to 2 trials, pooled into one
    cell; a zero command range (standing still) makes the errors the robots' own drift."""
    path = _checkpoint(tmp_path, "ppo")
    zero = ev.CommandRange(0.0, 0.0, "Combined", "zero")
    records = []
    monkeypatch.setattr("gimwarp.env.Go2Env", recording_env_class(records))
    monkeypatch.setitem(ev.RANGES, "zero_test", zero)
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
    (cell,) = report["results"]
    assert report["settings"]["repeats"] == 2
    assert [r["seed"] for r in records] == [1, 2]  # --seed, then --seed + 1
    cmd_scale = np.asarray(apply_variant(TrainConfig(variant="ppo")).env.observations.command_scale)
    half = TINY_GRID.types.discrete.platform / 2
    # the cut rollout keeps envs 0 and 1 of 3 (floor(i * 3 / 2): evenly spread over the columns)
    rollouts = [(records[0], slice(None)), (records[1], [0, 1])]
    ref = _reference_cell(rollouts, cmd_scale, TINY_GRID, cols=1, platform_half=half)
    assert ref["trials"] == 5
    _assert_cell_matches(cell, ref)
    assert ref["lin_mse"] > 0.0  # the robots do drift: the pooled means can tell the rollouts apart


@pytest.mark.parametrize("num_envs, keep, cols", [(8, 3, 4), (3000, 1096, 4), (6, 2, 2), (5, 5, 2)])
def test_kept_trials_keep_the_columns_shares(num_envs, keep, cols):
    """Envs fill the columns in consecutive blocks (env_setup's rule); the kept envs of a cut
    repeat are distinct and split over the columns as evenly as whole envs allow."""
    idx = ev.kept_trials(num_envs, keep).numpy()
    assert len(set(idx)) == keep and idx.min() >= 0 and idx.max() < num_envs
    column = np.minimum(np.floor(np.arange(num_envs) / (num_envs / cols)), cols - 1).astype(int)
    counts = np.bincount(column[idx], minlength=cols)
    assert counts.max() - counts.min() <= 1, counts


def test_robots_start_on_the_evaluated_terrain_unless_told_otherwise():
    """The default spawn square covers the tile less 0.5 m at each edge, past the 3 m platform;
    spawn_range 1.0 is training's spawn, on the platform."""
    grid = GridConfig(tile_size=(8.0, 8.0), border=1.0, resolution=0.1)
    train_env = apply_variant(TrainConfig(variant="ppo")).env
    assert ev.default_spawn_range(grid) == pytest.approx(3.5)
    for spawn, low, high in ((None, 1.5, 3.5), (1.0, 0.5, 1.0)):
        cfg = ev.eval_env_config(
            train_env,
            "stairs",
            ev.RANGES["linear"],
            num_envs=64,
            steps=10,
            difficulty=0.5,
            seed=1,
            cols=2,
            grid=grid,
            spawn_range=spawn,
        )
        assert cfg.init.xy_range == pytest.approx(high)
        env = Go2Env(cfg, device="cpu")
        assert (env.terrain_level.numpy() == ev.EVAL_ROWS // 2).all()  # all on the middle row
        offset = np.abs(env.base_pos.numpy()[:, :2] - env.env_origin.numpy()[:, :2]).max(axis=1)
        assert offset.max() <= high + 1e-5
        assert offset.max() > low  # 64 draws: some robot starts past the platform (or near 1 m)


def test_spawn_range_beyond_half_a_tile_is_refused(tmp_path):
    path = _checkpoint(tmp_path, "ppo")
    with pytest.raises(ValueError, match="spawn_range"):
        ev.evaluate([path], spawn_range=4.5, verbose=False)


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


# ------------------------------------------------------------------------------------------------
# Tables II, III, IV and Fig. 4 from training logs

ITERS = 20
FINAL = {("gimloco", 1): 0.7, ("gimloco", 2): 0.8, ("himloco", 1): 0.6, ("himloco", 2): 0.9}
"""Final NLTS per (variant, seed); the other metrics are offsets of it."""
LEARN = {"gimloco": 2.0, "himloco": 0.5}


def _write_run(root, variant: str, seed: int) -> str:
    import yaml
    from torch.utils.tensorboard import SummaryWriter

    run = root / variant / f"run_seed{seed}"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(
        yaml.safe_dump({"variant": variant, "env": {"seed": seed, "num_envs": 8}})
    )
    writer = SummaryWriter(log_dir=str(run))
    f = FINAL[(variant, seed)]
    for it in range(ITERS):
        # last 10 % = iterations 18, 19: f - 0.01 and f + 0.01 (mean f); before: a ramp
        nlts = f + (0.02 * (it - 18) - 0.01 if it >= 18 else -0.5 + 0.01 * it)
        writer.add_scalar("Metrics/NLTS", nlts, it)
        writer.add_scalar("Metrics/NATS", nlts - 0.1, it)
        writer.add_scalar("Curriculum/terrain_level", 10 * nlts, it)
        writer.add_scalar("Curriculum/max_command_x", 2 * nlts, it)
        writer.add_scalar("Perf/learning_time", 100.0 if it == 0 else LEARN[variant], it)
        writer.add_scalar("Perf/collection_time", 50.0 if it == 0 else 1.0, it)
    writer.close()
    return str(run)


@pytest.fixture
def synthetic_runs(tmp_path):
    return [_write_run(tmp_path / "logs", v, s) for v, s in FINAL], tmp_path


def test_tables_from_synthetic_logs(synthetic_runs):
    from gimwarp import tables

    _, tmp_path = synthetic_runs
    out = tmp_path / "out"
    summary = tables.main(tables.TablesArgs(runs=[str(tmp_path / "logs")], out_dir=str(out)))
    v = summary["variants"]
    assert set(v) == {"gimloco", "himloco"}
    for name, (a, b) in {"gimloco": (0.7, 0.8), "himloco": (0.6, 0.9)}.items():
        e = v[name]
        assert e["runs"] == 2 and sorted(e["seeds"]) == [1, 2]
        std = abs(b - a) / math.sqrt(2)  # sample std of two values
        for metric, scale, offset in (("NLTS", 1, 0), ("NATS", 1, -0.1), ("MRTL", 10, 0), ("MVC", 2, 0)):
            assert e[f"{metric}_mean"] == pytest.approx(scale * ((a + b) / 2 + offset)), (name, metric)
            assert e[f"{metric}_std"] == pytest.approx(scale * std), (name, metric)
        assert e["learning_time_mean"] == pytest.approx(LEARN[name])  # first iteration skipped
        assert e["collection_time_mean"] == pytest.approx(1.0)
        assert e["iteration_time_mean"] == pytest.approx(LEARN[name] + 1.0)
    # files
    import matplotlib.image

    img = matplotlib.image.imread(str(out / "fig4.png"))
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert float(img[..., :3].std()) > 0.01  # not a blank canvas
    with open(out / "tables.json") as f:
        saved = json.load(f)
    assert saved["variants"]["himloco"]["NLTS_mean"] == pytest.approx(0.75)
    with open(out / "tables.csv") as f:
        rows = {r["variant"]: r for r in csv.DictReader(f)}
    assert float(rows["gimloco"]["NLTS_std"]) == pytest.approx(0.1 / math.sqrt(2))
    assert float(rows["himloco"]["learning_time_mean"]) == pytest.approx(0.5)
    with open(out / "runs.csv") as f:
        per_run = list(csv.DictReader(f))
    assert len(per_run) == 4
    text = (out / "tables.txt").read_text()
    for t in ("TABLE II", "TABLE III", "TABLE IV", "gimloco", "himloco"):
        assert t in text


def test_tables_up_to_an_iteration(synthetic_runs):
    from gimwarp import tables

    _, tmp_path = synthetic_runs
    args = tables.TablesArgs(runs=[str(tmp_path / "logs")], out_dir=str(tmp_path / "o"), up_to_iteration=9)
    v = tables.main(args)["variants"]
    # 10 iterations kept, last 10 % = iteration 9 alone: NLTS = final - 0.5 + 0.09
    assert v["gimloco"]["NLTS_mean"] == pytest.approx(0.75 - 0.41)
    assert v["himloco"]["MRTL_mean"] == pytest.approx(10 * (0.75 - 0.41))
    with pytest.raises(ValueError, match="--up-to-iteration"):
        tables.main(dataclasses.replace(args, up_to_iteration=-1))


def test_tables_read_gzipped_event_files_like_plain_ones(tmp_path):
    """results/ keeps a run's event files gzipped (scripts/collect_chunk.sh); a folder holding one
    plain part and one gzipped part reads as both parts' iterations, the same values."""
    import gzip
    import shutil

    from torch.utils.tensorboard import SummaryWriter

    from gimwarp import tables

    plain, mixed = tmp_path / "plain", tmp_path / "mixed"
    for part, its in ((1, range(0, 3)), (2, range(3, 5))):  # two processes: a run and its resume
        writer = SummaryWriter(log_dir=str(plain), filename_suffix=f".part{part}")
        for it in its:
            writer.add_scalar("Metrics/NLTS", 0.1 * it, it)
        writer.close()
    mixed.mkdir()
    first, second = sorted(plain.iterdir())
    shutil.copy(first, mixed)
    with open(second, "rb") as src, gzip.open(mixed / (second.name + ".gz"), "wb") as dst:
        shutil.copyfileobj(src, dst)
    assert tables.discover_runs([str(mixed)]) == [str(mixed)]
    steps, values = tables.read_scalars(str(mixed))["Metrics/NLTS"]
    assert steps.tolist() == [0, 1, 2, 3, 4] and values.tolist() == pytest.approx([0, 0.1, 0.2, 0.3, 0.4])
    ref_steps, ref_values = tables.read_scalars(str(plain))["Metrics/NLTS"]
    assert steps.tolist() == ref_steps.tolist() and values.tolist() == ref_values.tolist()
    assert sorted(p.name for p in mixed.iterdir()) == [first.name, second.name + ".gz"]  # left as it was


def test_tables_drop_nonfinite_logged_values(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    from gimwarp import tables

    writer = SummaryWriter(log_dir=str(tmp_path))
    for it, x in enumerate([0.1, float("nan"), 0.3, float("inf")]):
        writer.add_scalar("Metrics/NLTS", x, it)
    writer.close()
    steps, values = tables.load_run(str(tmp_path)).scalars["Metrics/NLTS"]
    assert steps.tolist() == [0, 2] and values.tolist() == pytest.approx([0.1, 0.3])


def test_curves_average_over_seeds(synthetic_runs):
    from gimwarp import tables

    runs, _ = synthetic_runs
    loaded = [tables.load_run(r) for r in runs]
    (it, mean, std) = tables.curves(loaded, "Metrics/NLTS")["gimloco"]
    np.testing.assert_array_equal(it, np.arange(ITERS))
    assert mean[-1] == pytest.approx(0.75 + 0.01)
    assert std[-1] == pytest.approx(0.05)  # band: ddof 0 over the two seeds


def test_time_to_target_sums_training_time(synthetic_runs):
    from gimwarp import tables

    runs, _ = synthetic_runs
    by_seed = {r.seed: r for r in (tables.load_run(p) for p in runs) if r.variant == "gimloco"}
    # seed 2 (final 0.8): NLTS 0.79 at iteration 18, 0.81 at 19 -> iteration 19; its time is the
    # first iteration's 150 s plus 19 iterations of 2 + 1 s.
    it, minutes = tables.time_to_reach(by_seed[2], "Metrics/NLTS", 0.8)
    assert it == 19 and minutes == pytest.approx((150 + 19 * 3) / 60)
    assert tables.time_to_reach(by_seed[1], "Metrics/NLTS", 0.8)[0] is None  # peaks at 0.71
    assert tables.time_to_reach(by_seed[1], "Metrics/NLTS", -1.0) == (0, pytest.approx(150 / 60))
    row = next(r for r in tables.summarise(list(by_seed.values()))["runs"] if r["seed"] == 2)
    assert row["NLTS>=0.8 iteration"] == 19
    assert row["MRTL>=5 iteration"] == 18  # 10 NLTS: 10 (0.3 + 0.01 it) < 5 until the jump at 18


def test_variant_summary_lists_its_runs_num_envs_in_numeric_order(synthetic_runs):
    import dataclasses

    from gimwarp import tables

    runs, _ = synthetic_runs
    gim = [tables.load_run(r) for r in runs if "gimloco" in r][:2]
    mixed = [dataclasses.replace(gim[0], num_envs=32), dataclasses.replace(gim[1], num_envs=8)]
    assert tables.summarise(mixed)["variants"]["gimloco"]["num_envs"] == [8, 32]
    unknown = [mixed[0], dataclasses.replace(gim[1], num_envs=None)]
    assert tables.summarise(unknown)["variants"]["gimloco"]["num_envs"] == [32, None]


def test_tables_reductions():
    from gimwarp import tables

    steps = np.arange(20)
    assert tables.final_value(steps, np.arange(20.0), 0.1) == pytest.approx(18.5)  # iterations 18, 19
    assert tables.final_value(steps[:5], np.arange(5.0), 0.1) == pytest.approx(4.0)  # at least one value
    # iteration 18's value was dropped (non-finite): the window stays iterations 18-19
    kept = steps != 18
    assert tables.final_value(steps[kept], np.arange(20.0)[kept], 0.1) == pytest.approx(19.0)
    assert math.isnan(tables.mean_std([1.0])[1])
    assert tables.per_iteration_time(np.array([10.0, 1.0, 3.0])) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="--runs"):
        tables.discover_runs(["/no/such/folder"])


@pytest.mark.filterwarnings("ignore:GridConfig.proportions")
def test_tables_read_the_tags_rsl_rl_writes(tmp_path, monkeypatch):
    """A real (tiny) training run: rsl-rl's logger writes every tag the tables read."""
    import train
    from gimwarp import tables
    from tests.tiny_training import on_small_grid, small_run_args

    monkeypatch.setattr(train, "build_config", on_small_grid(train.build_config))
    args = small_run_args(tmp_path, variant="himloco", num_steps_per_env=4, seed=3, save_interval=None)
    train.main(args)
    run = tables.load_run(str(tmp_path / "himloco" / "run"))
    assert (run.variant, run.seed, run.num_envs) == ("himloco", 3, 8)
    for tag in (*tables.METRICS.values(), *tables.TIMES.values()):
        steps, values = run.scalars[tag]
        assert len(steps) == 2 and np.isfinite(values).all(), tag
    row = tables.summarise([run])["runs"][0]
    assert math.isfinite(row["NLTS"]) and math.isfinite(row["learning_time"])


def test_an_exported_onnx_policy_evaluates_like_its_checkpoint(tmp_path):
    from gimwarp.export import export_checkpoint

    path = _checkpoint(tmp_path, "gimloco")
    onnx_path = export_checkpoint(path, str(tmp_path / "exported"))[0]
    kw = dict(
        device="cpu", num_envs=3, steps=12, terrains=("slopes",), ranges=("linear",), cols=1, grid=TINY_GRID
    )
    a, b = (ev.evaluate([p], verbose=False, **kw)["results"][0] for p in (path, onnx_path))
    assert b["label"] == "gimloco"
    assert b["lin_mse"] == pytest.approx(a["lin_mse"], rel=1e-3, abs=1e-5)
    assert b["ang_mse"] == pytest.approx(a["ang_mse"], rel=1e-3, abs=1e-5)
