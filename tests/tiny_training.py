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


def tiny_checkpoint(log_dir: str, variant: str = "gimloco") -> str:
    """One iteration of train.py on 8 envs and the small grid: the path of its checkpoint."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "build_config", on_small_grid(train.build_config))
        args = train.TrainArgs(
            variant=variant,
            num_envs=8,
            max_iterations=1,
            num_steps_per_env=4,
            device="cpu",
            log_dir=log_dir,
            run_name="tiny",
            export=False,
        )
        return train.main(args)
