"""Train a GIMloco (or baseline) policy for the Go2 on MuJoCo Warp with rsl-rl.

    python train.py --variant gimloco --num-envs 4096 --max-iterations 2000 --seed 1 --device cuda
    python train.py --device cpu                       # small CPU configuration, a few minutes
    python train.py --resume logs/gimloco/<run>/model_500.pt --max-iterations 500

Writes into <log-dir>/<variant>/<run-name>/ (a --resume with neither flag: the checkpoint's own
folder, so that a resumed run stays one run): config.yaml (the resolved TrainConfig), rsl-rl's
TensorBoard logs, checkpoints model_<it>.pt (atomic; every --save-interval iterations, at the end
and on Ctrl-C), and at the end the deployable policy (policy.onnx, policy.pt, gim.json).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import sys
import time

import torch
import tyro
import warp as wp

from gimwarp.cli import invalid, resolve_device
from gimwarp.config import replace, validate
from gimwarp.config_io import apply_overrides, atomic_write_text, git_commit, save_yaml, to_dict
from gimwarp.train_config import (
    VARIANTS,
    TrainConfig,
    apply_variant,
    check_logger_can_run,
    rsl_rl_config,
    saved_train_config,
    set_tf32,
)


@dataclasses.dataclass
class TrainArgs:
    variant: str | None = None
    """One of gimloco, gimloco_no_gim_input, gimloco_no_onestep, himloco, himloco_tcn, ppo; None:
    gimloco (on a --resume: the checkpoint's; a different one is refused, as for every flag of the
    run's config below)."""
    num_envs: int | None = None
    """Parallel envs; None: 4096 on CUDA, 32 on CPU."""
    max_iterations: int | None = None
    """Learning iterations; None: 2000 on CUDA, 6 on CPU."""
    seed: int | None = None
    """Seed of the terrain, the env's draws and torch; None: 1."""
    device: str | None = None
    """"cuda", "cuda:N" or "cpu"; None: CUDA when present."""
    terrain: str | None = None
    """"grid" (curriculum) or "flat"; None: grid."""
    num_steps_per_env: int | None = None
    """Rollout length per iteration; None: 24."""
    save_interval: int | None = None
    """Iterations between checkpoints; None: 50 (on a --resume: the checkpoint's; a value given
    applies to the resumed part)."""
    resume: str | None = None
    """Checkpoint to continue from (its saved config is used; this run's iteration budget is added)."""
    log_dir: str | None = None
    """Root folder of the runs; None: logs (or, on a --resume without --run-name, the checkpoint's
    own folder)."""
    run_name: str = ""
    """Run folder name; empty: a timestamp with the seed (on a --resume without --log-dir, the
    checkpoint's own folder)."""
    export: bool = True
    """Export the policy (ONNX, TorchScript, GIM matrices) at the end."""
    checkpoint_env_state: bool = True
    """Store the env's device state in checkpoints, so a resume continues exactly (bit for bit on
    CPU); --no-checkpoint-env-state keeps checkpoints small (a few MB) and restarts the envs."""
    overrides: tuple[str, ...] = ()
    """Config fields to change, KEY=VALUE with dotted TrainConfig paths and YAML values, e.g.
    `--overrides env.rewards.only_positive_rewards=false env.sim.njmax=96` (on a resume they apply
    to the checkpoint's config)."""
    max_minutes: float | None = None
    """Stop after the first iteration that ends past this many minutes of training (start-up not
    counted), save and export as at the end of a run; None: run all iterations."""
    max_total_minutes: float | None = None
    """The run's training budget in minutes, counted across resumes (collection + learning, rsl-rl's
    "Time elapsed"): stop after the first iteration that reaches it, save and export as at the end
    of a run; a resume that has reached it trains nothing. Give every chunk of a long run the same
    value. None: no budget."""
    distributed: bool = False
    """Multi-process training under torchrun: rank r simulates --num-envs envs on cuda:r (or the
    CPU with --device cpu, over gloo), with env seed + 1000 r on the same terrain grid; gradients are
    all-reduced by rsl-rl; rank 0 alone logs, checkpoints and exports."""


def _fail(flag: str, value, allowed: str) -> ValueError:
    return invalid(f"--{flag.replace('_', '-')}", value, allowed)


_RUN_DEFAULTS = {
    "variant": "gimloco",
    "seed": 1,
    "terrain": "grid",
    "num_steps_per_env": 24,
    "save_interval": 50,
}
"""The values of TrainArgs' None-default run flags for a new run."""


def _run_flags(cfg: TrainConfig) -> dict:
    """The run flags' values in a resolved config (what a --resume continues)."""
    return {
        "variant": cfg.variant,
        "num_envs": cfg.env.num_envs,
        "seed": cfg.env.seed,
        "terrain": cfg.env.terrain.kind,
        "num_steps_per_env": cfg.num_steps_per_env,
    }


def check_resume_flags(args: TrainArgs, cfg: TrainConfig) -> None:
    """A --resume continues its checkpoint's run: a run flag that says otherwise is refused, not
    silently dropped (--overrides changes the resumed config on purpose)."""
    for name, saved in _run_flags(cfg).items():
        given = getattr(args, name)
        if given is not None and given != saved:
            raise _fail(
                name,
                given,
                f"the checkpoint's {saved!r} on a --resume (leave the flag out; change the config with "
                "--overrides)",
            )


_COUNT_MINIMA = {"num_envs": 1, "max_iterations": 0, "num_steps_per_env": 1, "save_interval": 1}


def _check_counts(args: TrainArgs) -> None:
    """The integer flags that are given, each at least its minimum (a new run and a --resume)."""
    for name, low in _COUNT_MINIMA.items():
        v = getattr(args, name)
        if v is not None and v < low:
            raise _fail(name, v, f">= {low}")


def build_config(args: TrainArgs, on_gpu: bool) -> TrainConfig:
    """The TrainConfig of these arguments (validated, before any device work)."""
    args = dataclasses.replace(args, **{k: v for k, v in _RUN_DEFAULTS.items() if getattr(args, k) is None})
    if args.variant not in VARIANTS:
        raise _fail("variant", args.variant, ", ".join(VARIANTS))
    if args.terrain not in ("grid", "flat"):
        raise _fail("terrain", args.terrain, "grid, flat")
    _check_counts(args)
    cfg = TrainConfig(
        variant=args.variant, num_steps_per_env=args.num_steps_per_env, save_interval=args.save_interval
    )
    num_envs = args.num_envs or (4096 if on_gpu else 32)
    cfg = replace(cfg, **{"env.num_envs": num_envs, "env.seed": args.seed, "env.terrain.kind": args.terrain})
    if not on_gpu and args.num_envs is None:
        # A CPU run that finishes in minutes: a 4 x 6 grid of smaller tiles, one column per terrain
        # type (the published shares need 20 columns to give every type one).
        grid = cfg.env.terrain.grid
        types = [t for t, share in grid.proportions.items() if share > 0]
        grid = dataclasses.replace(
            grid,
            rows=4,
            cols=len(types),
            border=5.0,
            tile_size=(6.0, 6.0),
            proportions={t: 1.0 / len(types) for t in types},
        )
        cfg = replace(cfg, **{"env.terrain.grid": grid})
    cfg = dataclasses.replace(
        cfg,
        max_iterations=args.max_iterations if args.max_iterations is not None else (2000 if on_gpu else 6),
    )
    cfg = apply_overrides(apply_variant(cfg), args.overrides)
    validate(cfg.env)
    return cfg


def run_info(device: wp.Device, world_size: int) -> dict:
    """What a reported figure needs beside the config: card, versions, commit, command line."""
    import platform

    card = torch.cuda.get_device_name(device.ordinal) if device.is_cuda else platform.processor() or "CPU"
    return {
        "card": card,
        "world_size": world_size,
        "commit": git_commit() or "",
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "command": " ".join(sys.argv),
        "versions": {"torch": torch.__version__, "warp": wp.__version__},
    }


def rank_config(cfg: TrainConfig, rank: int) -> TrainConfig:
    """The config distributed rank `rank` simulates: env seed + 1000 rank (its own robots, commands
    and noise), on rank 0's terrain grid. The grid is seeded by terrain.grid.seed + env.seed
    (gimwarp.scene.grid_config), so the grid seed is shifted back by as much: rank 0's curriculum
    levels, which every rank loads on a resume, then refer to the same tiles. (The shifted grid seed
    alone may be negative; only the sum seeds a generator.)"""
    if rank == 0:
        return cfg
    shift = 1000 * rank
    return replace(
        cfg, **{"env.seed": cfg.env.seed + shift, "env.terrain.grid.seed": cfg.env.terrain.grid.seed - shift}
    )


def run_folder(args: TrainArgs, cfg: TrainConfig) -> str:
    """<log-dir>/<variant>/<run-name>; a --resume with neither flag continues in the checkpoint's own
    folder, so that the resumed run is one folder of event files (one run for gimwarp.tables). Its
    checkpoint is not overwritten: the resumed run saves the iterations after it."""
    if args.resume and args.log_dir is None and not args.run_name:
        return os.path.dirname(os.path.abspath(args.resume))
    run_name = args.run_name or time.strftime("%Y-%m-%d_%H-%M-%S") + f"_seed{cfg.env.seed}"
    return os.path.join(args.log_dir or "logs", cfg.variant, run_name)


def setup(args: TrainArgs):
    """Validate, build the env and the runner (and load --resume): (runner, TrainConfig, rank);
    runner None when the resumed run's --max-total-minutes is spent already (nothing built)."""
    from gimwarp.runner import distributed_rank, load_checkpoint

    if args.max_minutes is not None and not (math.isfinite(args.max_minutes) and args.max_minutes > 0):
        raise _fail("max_minutes", args.max_minutes, "a finite number > 0 (or None: no limit)")
    if args.max_total_minutes is not None and not (
        math.isfinite(args.max_total_minutes) and args.max_total_minutes > 0
    ):
        raise _fail("max_total_minutes", args.max_total_minutes, "a finite number > 0 (or None: no budget)")
    rank, local_rank, world = distributed_rank() if args.distributed else (0, 0, 1)
    if args.distributed and world < 2:
        raise _fail("distributed", True, "a torchrun launch with WORLD_SIZE >= 2")
    if args.distributed and args.device != "cpu":
        args = dataclasses.replace(args, device=f"cuda:{local_rank}")
    device = resolve_device(args.device)
    resumed_iter = None
    if args.resume:
        saved = load_checkpoint(args.resume, ("config", "iter"), flag="--resume")
        if args.max_total_minutes is not None and "logger_totals" not in saved:
            raise _fail(
                "max_total_minutes",
                args.max_total_minutes,
                "None for this --resume: its checkpoint holds no training-time total (saved before "
                "checkpoints carried one; --max-minutes limits this part alone)",
            )
        cfg, resumed_iter = saved_train_config(saved["config"]), saved["iter"]
        spent = saved["logger_totals"]["tot_time"] / 60 if "logger_totals" in saved else 0.0
        if args.max_total_minutes is not None and spent >= args.max_total_minutes:
            # Before the env is built or the run folder written: nothing here would train.
            print(
                f"Training budget of {args.max_total_minutes:g} min already reached ({spent:.2f} min after "
                f"iteration {resumed_iter}): nothing to train"
            )
            return None, cfg, rank
        del saved
        _check_counts(args)
        check_resume_flags(args, cfg)
        if args.save_interval is not None:
            cfg = dataclasses.replace(cfg, save_interval=args.save_interval)
        if args.max_iterations is not None:
            cfg = dataclasses.replace(cfg, max_iterations=args.max_iterations)
        cfg = apply_overrides(cfg, args.overrides)
        # Validation only: the saved config is resolved already, and apply_variant's defaults (the
        # history length) would undo the run's own overrides and no longer fit its checkpoint.
        apply_variant(cfg)
        validate(cfg.env)
    else:
        cfg = build_config(args, device.is_cuda)
    if not device.is_cuda:
        n, it = cfg.env.num_envs, cfg.max_iterations
        print(f"No GPU in use: small CPU configuration ({n} envs, {it} iterations).")
    cfg = rank_config(cfg, rank)
    if rank == 0:  # the one rank that logs
        check_logger_can_run(cfg)
    torch.manual_seed(cfg.env.seed)
    set_tf32(cfg.tf32_matmul)
    log_dir = run_folder(args, cfg)
    run_name = os.path.basename(log_dir)
    if rank == 0:
        os.makedirs(log_dir, exist_ok=True)
        save_yaml(cfg, os.path.join(log_dir, "config.yaml"))
        info_path = os.path.join(log_dir, "run_info.json")
        if resumed_iter is not None and os.path.isfile(info_path):
            # A resume in a folder with a run in it: the earlier part's card, commit and command stay
            # beside this part's (named as scripts/collect_chunk.sh names one per chunk).
            # A retried resume from the same checkpoint keeps both earlier records.
            kept, k = os.path.join(log_dir, f"run_info_to_{resumed_iter}.json"), 1
            while os.path.exists(kept):
                k += 1
                kept = os.path.join(log_dir, f"run_info_to_{resumed_iter}_{k}.json")
            os.replace(info_path, kept)
        atomic_write_text(info_path, json.dumps(run_info(device, world), indent=1))

    from gimwarp.env import Go2Env
    from gimwarp.runner import GIMRunner

    env = Go2Env(cfg.env, device=str(device))
    env.log_interval = cfg.num_steps_per_env
    runner = GIMRunner(
        env,
        rsl_rl_config(cfg, run_name),
        log_dir if rank == 0 else None,
        str(env.device),
        to_dict(cfg),
        save_env_state=args.checkpoint_env_state,
        time_limit_s=None if args.max_minutes is None else 60 * args.max_minutes,
        total_time_limit_s=None if args.max_total_minutes is None else 60 * args.max_total_minutes,
    )
    if args.resume:
        runner.load(args.resume)
        print(f"Resumed {args.resume}: continuing at iteration {runner.current_learning_iteration}")
    return runner, cfg, rank


def main(args: TrainArgs) -> str:
    """Train; returns the final checkpoint's path (empty on ranks other than 0). Ctrl-C and
    SIGTERM (a scheduler's pre-emption, `timeout`, `kill`) stop the run after the iteration under
    way, save its checkpoint and raise KeyboardInterrupt (no export); a second one stops at once,
    unsaved (the last periodic checkpoint stays)."""
    runner, cfg, rank = setup(args)
    if runner is None:  # the resumed run's --max-total-minutes is spent already
        if rank == 0 and args.export:
            from gimwarp.export import export_checkpoint

            for p in export_checkpoint(args.resume):  # in case the chunk that reached it did not
                print(f"exported {p}")
        return args.resume if rank == 0 else ""
    stops = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, frame: runner.request_stop(signum)) for s in stops}
    try:
        runner.learn(num_learning_iterations=cfg.max_iterations)
    except KeyboardInterrupt:
        if runner.stop_saved is not None:  # a second signal while the log writer was closing
            print(
                f"\nInterrupted: saved {runner.stop_saved}; continue with --resume {runner.stop_saved}",
                file=sys.stderr,
            )
        else:
            print("\nInterrupted mid-iteration: no checkpoint written", file=sys.stderr)
        raise
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    try:
        if runner.stop_signal is not None:
            path = runner.checkpoint_path()
            if rank == 0:
                print(f"Interrupted: saved {path}; continue with --resume {path}", file=sys.stderr)
            raise KeyboardInterrupt(f"signal {runner.stop_signal}")
        if rank > 0:
            return ""
        final = runner.checkpoint_path()
        if args.export and os.path.isfile(final):
            from gimwarp.export import export_checkpoint

            for p in export_checkpoint(final):
                print(f"exported {p}")
        return final
    finally:
        _close_process_group()


def _close_process_group() -> None:
    """Wait for every rank (rank 0 may still be exporting), then close the process group. A rank
    that exits with the group open can abort in gloo's or NCCL's teardown ("terminate called
    without an active exception"), and torchrun then kills rank 0 before its export is written."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()


if __name__ == "__main__":
    main(tyro.cli(TrainArgs))
