"""train.py sized for the CPU tests: the small grid in place of the default one, and a tiny
checkpoint of an untrained policy."""

import dataclasses

import pytest

import train
from tests.test_env import SMALL_GRID


def on_small_grid(build_config):
    """`build_config` (train.build_config) with the 2 x 3 grid of small tiles instead of the default
    grid, which takes longer to build."""

    def build(args, on_gpu):
        cfg = build_config(args, on_gpu)
        terrain = dataclasses.replace(cfg.env.terrain, grid=SMALL_GRID)
        return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, terrain=terrain))

    return build


def small_run_args(tmp_path, **kw) -> train.TrainArgs:
    """train.py's arguments for a CPU test run: 8 envs, 2 iterations of 6 steps, a checkpoint every
    iteration, no export, into tmp_path/<variant>/run; `kw` changes any of them."""
    base = dict(
        num_envs=8,
        max_iterations=2,
        num_steps_per_env=6,
        save_interval=1,
        device="cpu",
        log_dir=str(tmp_path),
        run_name="run",
        export=False,
    )
    base.update(kw)
    return train.TrainArgs(**base)


def tiny_checkpoint(log_dir: str, variant: str = "gimloco") -> str:
    """One iteration of train.py on 8 envs and the small grid: the path of its checkpoint."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "build_config", on_small_grid(train.build_config))
        args = small_run_args(
            log_dir,
            variant=variant,
            max_iterations=1,
            num_steps_per_env=4,
            run_name="tiny",
            save_interval=None,
        )
        return train.main(args)
