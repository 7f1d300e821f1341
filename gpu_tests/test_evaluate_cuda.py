"""gimwarp.evaluate on CUDA, before a 4096-trial Table I: the cells of a short rollout agree with the
CPU's, and the env it builds per cell leaves the device with the cell."""

import pytest
import torch

from gimwarp import evaluate as ev
from tests.test_evaluate import TINY_GRID, _checkpoint


def test_cuda_cells_match_the_cpu_ones(device, tmp_path):
    path = _checkpoint(tmp_path, "gimloco")
    kw = dict(num_envs=8, steps=8, terrains=("slopes",), ranges=("linear", "combined_1_1"), cols=1)
    cpu, cuda = (
        ev.evaluate([path], device=d, grid=TINY_GRID, verbose=False, **kw)["results"] for d in ("cpu", device)
    )
    assert [(c["terrain"], c["range"]) for c in cuda] == [(c["terrain"], c["range"]) for c in cpu]
    # Few steps: MuJoCo Warp's contact order (atomics) differs between devices in the last bits,
    # and the rollout amplifies that over time.
    for a, b in zip(cpu, cuda, strict=True):
        assert b["lin_mse"] == pytest.approx(a["lin_mse"], rel=1e-2, abs=1e-4)
        assert b["ang_mse"] == pytest.approx(a["ang_mse"], rel=1e-2, abs=1e-4)
        assert b["fall_rate"] == a["fall_rate"]


def test_an_env_per_cell_does_not_pile_up_in_device_memory(device, tmp_path, monkeypatch):
    path = _checkpoint(tmp_path, "gimloco")
    free, rollout = [], ev.rollout

    def measured(env, *args, **kwargs):
        torch.cuda.synchronize()
        free.append(torch.cuda.mem_get_info()[0])
        return rollout(env, *args, **kwargs)

    monkeypatch.setattr(ev, "rollout", measured)
    torch.cuda.synchronize()
    before = torch.cuda.mem_get_info()[0]
    ev.evaluate([path], device=device, num_envs=2048, steps=5, terrains=("slopes",), verbose=False)
    assert len(free) == len(ev.RANGES)
    one_env = before - free[0]
    assert one_env > 0
    # the later cells reuse what the first one's env freed (Warp's memory pool) instead of adding
    # an env's worth each
    assert free[1] - free[-1] < 0.5 * one_env, (before, free)
