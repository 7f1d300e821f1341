"""Run by tests/test_distributed.py under torchrun: a tiny distributed training on the CPU (gloo);
every rank writes its final actor parameters to OUT_DIR/actor_rank<r>.pt."""

import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import train
from tests.test_train import SMALL_GRID


def main(out_dir: str) -> None:
    original = train.build_config

    def build(args, on_gpu):
        import dataclasses

        cfg = original(args, on_gpu)
        terrain = dataclasses.replace(cfg.env.terrain, grid=SMALL_GRID)
        return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, terrain=terrain))

    train.build_config = build
    args = train.TrainArgs(
        variant="gimloco",
        num_envs=6,
        max_iterations=2,
        num_steps_per_env=4,
        device="cpu",
        log_dir=out_dir,
        run_name="dist",
        export=False,
        distributed=True,
    )
    runner, cfg, rank = train.setup(args)
    runner.learn(num_learning_iterations=cfg.max_iterations)
    torch.save(runner.alg.get_policy().state_dict(), os.path.join(out_dir, f"actor_rank{rank}.pt"))
    torch.distributed.barrier()


if __name__ == "__main__":
    main(sys.argv[1])
