"""rsl-rl's OnPolicyRunner with checkpoints that survive anything: atomic writes, the env's device
state and the random generators inside, and resume that continues the iteration count.

A checkpoint holds rsl-rl's model/optimiser dicts, the iteration it completed, the resolved
TrainConfig, every Warp buffer the env steps from (MuJoCo Warp's persistent data, observations,
GIM and history, curricula, counters), the torch generators and rsl-rl's running totals (training
time, env steps), so that on CPU a resumed run equals an uninterrupted one bit for bit.
"""

from __future__ import annotations

import datetime
import math
import os
import pickle
import sys
import time
import zipfile

import torch
from rsl_rl.runners import OnPolicyRunner

from gimwarp.cli import invalid
from gimwarp.config_io import atomic_write
from gimwarp.logger import DeviceLogger


def atomic_torch_save(obj, path: str) -> None:
    """torch.save through config_io.atomic_write: a crash mid-write leaves the previous checkpoint
    intact."""
    atomic_write(path, lambda f: torch.save(obj, f))


def load_checkpoint(path: str, keys: tuple[str, ...], flag: str = "--checkpoint") -> dict:
    """A train.py checkpoint, onto the CPU, or a ValueError naming `flag` when the file is missing,
    is no torch file or lacks one of `keys`."""
    if not os.path.isfile(path):
        raise invalid(flag, path, "an existing checkpoint file of train.py")
    try:
        loaded = torch.load(path, weights_only=False, map_location="cpu")
    except (pickle.UnpicklingError, EOFError, RuntimeError, zipfile.BadZipFile) as err:
        raise ValueError(f"{flag} = {path!r} is invalid: not a torch checkpoint ({err})") from err
    missing = [k for k in keys if not isinstance(loaded, dict) or k not in loaded]
    if missing:
        no = " or ".join(missing)
        raise ValueError(f"{flag} = {path!r} is invalid: not a train.py checkpoint (no {no})")
    return loaded


def rng_state() -> dict:
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    # Generator states are CPU byte tensors, also when the checkpoint was loaded onto a GPU.
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


def distributed_rank() -> tuple[int, int, int]:
    """(global rank, local rank, world size) from torchrun's environment; (0, 0, 1) without it."""
    return int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))


class _StopAfterIteration(Exception):
    """Raised after a completed iteration when the run is to stop there (the time limit, a signal);
    caught in `learn`, which saves that iteration's checkpoint."""


def time_limit_eta(
    elapsed: float, done: int, limit: float, it: int, last_it: int
) -> tuple[float, int] | None:
    """(seconds left, last iteration) of a run that stops after the first iteration ending past
    `limit` s, at the mean time per iteration so far (`done` iterations in `elapsed` s, the last
    of them `it`); None when the iteration limit `last_it` comes first."""
    per = elapsed / done
    more = max(1, math.ceil((limit - elapsed) / per))
    if it + more >= last_it:
        return None
    return more * per, it + more


class GIMRunner(OnPolicyRunner):
    """OnPolicyRunner + env state in checkpoints, atomic saves, resume at the next iteration, and
    multi-process training on CPU (gloo) as well as on GPUs (NCCL)."""

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's set-up, with gloo when the ranks run on the CPU (NCCL needs one GPU per rank)."""
        rank, local_rank, world = distributed_rank()
        self.gpu_world_size, self.gpu_local_rank, self.gpu_global_rank = world, local_rank, rank
        self.is_distributed = world > 1
        if not self.is_distributed:
            self.cfg["multi_gpu"] = None
            return
        self.cfg["multi_gpu"] = {"global_rank": rank, "local_rank": local_rank, "world_size": world}
        on_cpu = torch.device(self.device).type == "cpu"
        if not on_cpu and self.device != f"cuda:{local_rank}":
            raise ValueError(
                f"device {self.device!r} does not match local rank {local_rank}: use cuda:{local_rank}"
            )
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(
                backend="gloo" if on_cpu else "nccl", rank=rank, world_size=world
            )
        if not on_cpu:
            torch.cuda.set_device(local_rank)

    def __init__(
        self,
        env,
        train_cfg: dict,
        log_dir: str | None,
        device: str,
        resolved_config: dict,
        save_env_state: bool = True,
        time_limit_s: float | None = None,
        total_time_limit_s: float | None = None,
    ):
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.resolved_config = resolved_config
        self.save_env_state = save_env_state
        """Put the env's device state in checkpoints (exact resume; ~7 KB per env). Without it a
        checkpoint is a few MB and a resume starts the envs afresh."""
        self.time_limit_s = time_limit_s
        """Stop after the first iteration that ends this many seconds after `learn` began (then
        save and return as at the end of a run): a chunk of a long run fits a bounded job."""
        self.total_time_limit_s = total_time_limit_s
        """Stop after the first iteration at which the run's training time reaches this many seconds,
        counted across resumes (rsl-rl's tot_time, collection + learning, which checkpoints carry).
        Every chunk of a long run given the same budget ends the run there, however the chunks
        fall; train.py does not build a runner for a resume that has reached it."""
        self._learn_start = 0.0
        self._learn_iterations = (0, 0)
        """(first iteration, iteration count) of the `learn` under way."""
        self.stop_signal: int | None = None
        """A signal asked the run to stop (`request_stop`): it stops after the iteration under way."""
        self.stop_saved: str | None = None
        """The checkpoint a time limit's or a signal's stop has written (the writer closes after it)."""
        self._completed_here = False
        """An iteration completed in this process (a save before one would repeat the last state
        under the next iteration's number)."""
        # Same arguments as the parent's Logger; per-step bookkeeping stays on the device.
        self.logger = DeviceLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
        )
        self.logger.after_log = self._after_iteration

    def request_stop(self, signum: int) -> None:
        """Stop after the iteration under way, with its checkpoint (train.py's Ctrl-C and SIGTERM
        handler). A signal mid-iteration must not save: the env, the rollout and the update would
        be caught half done and stored under the last completed iteration's number. A second
        signal stops at once, without a checkpoint."""
        if self.stop_signal is not None:
            if self.stop_saved is not None:
                raise KeyboardInterrupt(
                    f"signal {signum} again: stopped closing the log writer, {self.stop_saved} saved"
                )
            raise KeyboardInterrupt(f"signal {signum} again: stopped mid-iteration, nothing saved")
        self.stop_signal = signum
        print(f"\nsignal {signum}: stopping after this iteration (again: at once, unsaved)", file=sys.stderr)

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        self._learn_start = time.monotonic()
        self._learn_iterations = (self.current_learning_iteration, num_learning_iterations)
        try:
            super().learn(num_learning_iterations, init_at_random_ep_len)
        except _StopAfterIteration as stop:
            self._close_after_stop(stop)
        except BaseException:
            # Anything else on the way out of a planned stop (a second signal inside rsl-rl's own
            # handler): the writer rsl-rl left open for the stop's save is closed, as interrupted.
            if self.logger.defer_abort:
                self.logger.defer_abort = False
                self.logger.abort_logging_writer()
            raise

    def _close_after_stop(self, stop: _StopAfterIteration) -> None:
        """Save the stop's checkpoint, then close the writer (an uploading writer such as W&B's takes
        no file once closed): as finished at the time limit, as interrupted after a signal or a
        failed save."""
        self.logger.defer_abort = False
        try:
            if self.logger.writer is not None:
                path = self.checkpoint_path()
                self.save(path)
                self.stop_saved = path
                if hasattr(self.logger.writer, "flush"):  # SummaryWriters (TensorBoard, W&B, Neptune)
                    self.logger.writer.flush()
        except BaseException:
            self.logger.abort_logging_writer()
            raise
        if self.stop_signal is None:
            self.logger.stop_logging_writer()
        else:
            self.logger.abort_logging_writer()
        print(f"{stop} after iteration {self.current_learning_iteration}")

    def _budget_spent(self) -> bool:
        """The run's training time has reached total_time_limit_s (rank 0's logger holds it)."""
        return self.total_time_limit_s is not None and self.logger.tot_time >= self.total_time_limit_s

    def _rank0_decides(self, *flags: bool) -> list[bool]:
        """Rank 0's values of `flags` on every rank, so that all ranks stop at the same iteration."""
        t = torch.tensor([float(f) for f in flags])
        if self.is_distributed:
            t = t.to(self.device)
            torch.distributed.broadcast(t, src=0)
        return [bool(v) for v in t.tolist()]

    def _after_iteration(self, it: int) -> None:
        self._completed_here = True
        elapsed = time.monotonic() - self._learn_start
        timed_out = self.time_limit_s is not None and elapsed >= self.time_limit_s
        timed_out, signalled, spent = self._rank0_decides(
            timed_out, self.stop_signal is not None, self._budget_spent()
        )
        if signalled or timed_out or spent:
            # rsl-rl's learn closes the writer as aborted on the way out; `learn` here saves
            # first and then closes it.
            self.logger.defer_abort = True
        if signalled:
            raise _StopAfterIteration(f"Stopped by signal {self.stop_signal}")
        if timed_out:
            raise _StopAfterIteration(f"Time limit of {self.time_limit_s / 60:g} min reached")
        if spent:
            raise _StopAfterIteration(f"Training budget of {self.total_time_limit_s / 60:g} min reached")
        if self.logger.writer is None:
            return
        # rsl-rl's ETA counts to the iteration limit; these to the time limits that come first
        first, count = self._learn_iterations
        last_it = first + count - 1
        for kind, limit, used, done in (
            ("limit", self.time_limit_s, elapsed, it + 1 - first),
            ("budget", self.total_time_limit_s, self.logger.tot_time, self.logger.timed_iterations),
        ):
            eta = None if limit is None else time_limit_eta(used, done, limit, it, last_it)
            if eta is not None:
                seconds, last = eta
                title = "ETA (time limit):" if kind == "limit" else "ETA (training budget):"
                print(
                    f"{title:>40} {datetime.timedelta(seconds=int(seconds))}, "
                    f"after iteration ~{last} of the {limit / 60:g} min {kind}"
                )

    def save(self, path: str, infos: dict | None = None) -> None:
        if not self._completed_here:
            # rsl-rl's end-of-run save after zero iterations: the loaded (or untrained) state
            # would be stored as one more completed iteration.
            print(f"No iteration completed: {os.path.basename(path)} not written", file=sys.stderr)
            return
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = infos
        saved["config"] = self.resolved_config
        if self.save_env_state:
            saved["env_state"] = self.env.state_dict()
            saved["logger_state"] = {  # the episodes under way, for the episode statistics
                "cur_reward_sum": self.logger.cur_reward_sum.cpu(),
                "cur_episode_length": self.logger.cur_episode_length.cpu(),
            }
        saved["curriculum_state"] = self.env.curriculum_state_dict()
        saved["logger_totals"] = self.logger.totals_state()
        saved["rng"] = rng_state()
        atomic_torch_save(saved, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location=None) -> dict:
        # Onto this rank's device (a checkpoint saved from cuda:0 must not land on cuda:0 for rank 1).
        loaded = torch.load(path, weights_only=False, map_location=map_location or self.device)
        if self.alg.load(loaded, load_cfg, strict):
            # The checkpoint's iteration is complete: continue with the next one.
            self.current_learning_iteration = loaded["iter"] + 1
        if self.is_distributed and self.gpu_global_rank > 0:
            # The env state and RNG in a checkpoint are rank 0's: another rank taking them would
            # duplicate rank 0's robots and action noise. Its envs start afresh from its own seed,
            # at rank 0's terrain levels and command range (a distribution, not a duplicate).
            if "curriculum_state" in loaded:
                self.env.load_curriculum_state_dict(loaded["curriculum_state"])
            return loaded.get("infos")
        if "env_state" in loaded:
            self.env.load_state_dict(loaded["env_state"])
            if "logger_state" in loaded:
                for k, v in loaded["logger_state"].items():
                    getattr(self.logger, k).copy_(v)
        elif "curriculum_state" in loaded:
            self.env.load_curriculum_state_dict(loaded["curriculum_state"])
        if "logger_totals" in loaded:
            self.logger.load_totals_state(loaded["logger_totals"])
        if "rng" in loaded:
            set_rng_state(loaded["rng"])
        return loaded.get("infos")

    def checkpoint_path(self, name: str | None = None) -> str:
        name = name or f"model_{self.current_learning_iteration}.pt"
        return os.path.join(self.logger.log_dir, name)
