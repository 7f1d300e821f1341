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
    a = torch.load(out_dir / "actor_rank0.pt")
    b = torch.load(out_dir / "actor_rank1.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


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
    saved = torch.load(first / "gimloco" / "dist" / "model_1.pt", weights_only=False)
    assert "env_state" in saved
