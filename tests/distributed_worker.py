"""Run by tests/test_distributed.py under torchrun: a tiny distributed training on the CPU (gloo),
resumed from RESUME when given; every rank writes its final actor parameters and its envs'
observations after set-up and at the end to OUT_DIR/actor_rank<r>.pt, obs_start<r>.pt and
obs_end<r>.pt, and its actor parameters after set-up to actor_start<r>.pt. The resumed run goes
through train.main as the README's torchrun command does (rank 0 exports, every rank closes the
process group); the first calls setup and learn itself. With BUDGET (minutes), the run goes through
train.main with --max-total-minutes BUDGET and up to 5 iterations, resumed or not."""

import dataclasses
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import train
from tests.tiny_training import on_small_grid


def main(out_dir: str, resume: str | None, budget: float | None = None) -> None:
    train.build_config = on_small_grid(train.build_config)
    args = train.TrainArgs(
        variant="gimloco",
        num_envs=6,
        num_steps_per_env=4,
        device="cpu",
        log_dir=out_dir,
        run_name="dist",
        export=False,
        distributed=True,
        resume=resume,
        max_iterations=5 if budget is not None else 1 if resume else 2,
        max_total_minutes=budget,
    )
    built, setup = [], train.setup

    def setup_and_record(a):
        runner, cfg, rank = setup(a)
        if runner is None:  # the budget was spent before: nothing built
            return runner, cfg, rank
        obs = runner.env.get_observations()["policy"].clone()
        torch.save(obs, os.path.join(out_dir, f"obs_start{rank}.pt"))
        initial = {k: v.clone() for k, v in runner.alg.get_policy().state_dict().items()}
        torch.save(initial, os.path.join(out_dir, f"actor_start{rank}.pt"))
        built.append((runner, rank))
        return runner, cfg, rank

    train.setup = setup_and_record
    if budget is not None:
        train.main(args)
        if not built:
            return
    elif resume:
        train.main(dataclasses.replace(args, export=True))
        assert not torch.distributed.is_initialized(), "train.main left the process group open"
    else:
        runner, cfg, rank = train.setup(args)
        runner.learn(num_learning_iterations=cfg.max_iterations)
        torch.distributed.barrier()
    runner, rank = built[0]
    torch.save(runner.alg.get_policy().state_dict(), os.path.join(out_dir, f"actor_rank{rank}.pt"))
    torch.save(runner.env.get_observations()["policy"].clone(), os.path.join(out_dir, f"obs_end{rank}.pt"))


if __name__ == "__main__":
    resume = sys.argv[2] if len(sys.argv) > 2 and sys.argv[2] else None
    main(sys.argv[1], resume, float(sys.argv[3]) if len(sys.argv) > 3 else None)
