"""Multi-process training on the CPU through torch.distributed (gloo), as rsl-rl's multi-GPU mode
runs it on GPUs: after the updates every rank holds the same parameters."""

import os
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def test_two_ranks_end_with_identical_parameters(tmp_path):
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        "29517",
        str(ROOT / "tests" / "distributed_worker.py"),
        str(tmp_path),
    ]
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, timeout=600)
    a = torch.load(tmp_path / "actor_rank0.pt")
    b = torch.load(tmp_path / "actor_rank1.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # rank 0 alone logs and checkpoints
    runs = list((tmp_path / "gimloco").iterdir())
    assert [r.name for r in runs] == ["dist"]
    assert list((tmp_path / "gimloco" / "dist").glob("model_*.pt"))
