"""Multi-process training on the CPU through torch.distributed (gloo), as rsl-rl's multi-GPU mode
runs it on GPUs: after the updates every rank holds the same parameters."""

import os
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def _torchrun(out_dir: Path, *extra: str) -> None:
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29517"]
    cmd += [str(ROOT / "tests" / "distributed_worker.py"), str(out_dir), *extra]
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, timeout=600)


def _same_parameters(out_dir: Path) -> None:
    """Both ranks end with the same parameters, and the updates moved them (equal because trained
    alike, not because left as built)."""
    a = torch.load(out_dir / "actor_rank0.pt")
    b = torch.load(out_dir / "actor_rank1.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    start = torch.load(out_dir / "actor_start0.pt")
    assert any(not torch.equal(a[k], start[k]) for k in a)


def test_two_ranks_train_resume_and_end_with_identical_parameters(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    _torchrun(first)
    _same_parameters(first)
    # rank 0 alone logs and checkpoints
    runs = list((first / "gimloco").iterdir())
    assert [r.name for r in runs] == ["dist"]
    assert sorted(p.name for p in (first / "gimloco" / "dist").glob("model_*.pt")) == [
        "model_0.pt",
        "model_1.pt",
    ]
    # Resume: the iteration count goes on from the checkpoint, parameters stay identical across
    # ranks, rank 0 gets its envs back and rank 1 starts its own (not a copy of rank 0's).
    _torchrun(second, str(first / "gimloco" / "dist" / "model_1.pt"))
    _same_parameters(second)
    assert sorted(p.name for p in (second / "gimloco" / "dist").glob("model_*.pt")) == ["model_2.pt"]
    assert torch.equal(torch.load(second / "obs_start0.pt"), torch.load(first / "obs_end0.pt"))
    assert not torch.equal(torch.load(second / "obs_start1.pt"), torch.load(first / "obs_end0.pt"))
    # ... and, run through train.main as the README's torchrun command is, rank 0 exported the
    # policy before the ranks closed the process group.
    exported = second / "gimloco" / "dist"
    assert all((exported / f).is_file() for f in ("policy.onnx", "policy.pt", "gim.json"))
    saved = torch.load(first / "gimloco" / "dist" / "model_1.pt", weights_only=False)
    assert "env_state" in saved


def test_a_training_budget_stops_every_rank_after_the_same_iteration(tmp_path):
    """--max-total-minutes under torchrun: rank 0 holds the run's training time and every rank stops
    after its decision (a rank that went on would wait for the others' gradients until the timeout);
    a resume past the budget returns on every rank before any of them builds an env."""
    out, again = tmp_path / "budget", tmp_path / "again"
    _torchrun(out, "", "1e-5")  # 0.6 ms: the first iteration is past it
    run = out / "gimloco" / "dist"
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_0.pt"]
    _same_parameters(out)
    _torchrun(again, str(run / "model_0.pt"), "1e-5")
    assert not (again / "gimloco").exists()


def test_every_rank_walks_rank_0s_grid_with_its_own_draws():
    """Rank r draws from env seed + 1000 r (its own robots, commands, noise) on rank 0's terrain
    grid, which rank 0's curriculum levels (loaded by every rank on a resume) refer to."""
    import dataclasses

    import numpy as np

    import train
    from gimwarp.config import replace
    from gimwarp.scene import grid_config
    from gimwarp.train_config import TrainConfig
    from terrains.grid import build_grid
    from tests.test_env import SMALL_GRID

    random_tiles = dataclasses.replace(SMALL_GRID, cols=2, proportions={"discrete": 0.5, "rough_slope": 0.5})
    for kind in ("flat", "grid"):
        cfg = replace(
            TrainConfig(), **{"env.seed": 7, "env.terrain.kind": kind, "env.terrain.grid": random_tiles}
        )
        ranks = [train.rank_config(cfg, r) for r in range(3)]
        assert [c.env.seed for c in ranks] == [7, 1007, 2007]
        assert grid_config(cfg.env).seed == random_tiles.seed + 7
        assert all(grid_config(c.env) == grid_config(cfg.env) for c in ranks), kind
    # ... and the grid built on rank 1 is rank 0's, sample for sample (its env seed alone would not be).
    rank0, rank1 = (build_grid(grid_config(c.env)).heights for c in ranks[:2])
    np.testing.assert_array_equal(rank0, rank1)
    moved = build_grid(grid_config(dataclasses.replace(cfg.env, seed=ranks[1].env.seed))).heights
    assert not np.array_equal(rank0, moved)
