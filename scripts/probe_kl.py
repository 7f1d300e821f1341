"""The learning-rate schedule's inputs on the GPU: the recipe's tied estimator rate (graph replay, then
eager float32, then the estimator's steps after PPO's), and the estimator at a hundredth of PPO's rate.

Session 19's grid run (H200, graph replay + TF32) held PPO's adaptive learning rate at its 1e-5
floor for 81-87 % of iterations 200-1000, the CPU runs of 512 envs for 1-12 %: a KL that the
schedule reads as too large a step although, at 1e-5, the steps are tiny. On the CPU at 4096 envs,
from that run's checkpoint, the same KL came back without graph or TF32, two thirds of it from the
estimator's steps (NOTES.md, session 19). This trains gimloco for a few iterations per setting, in a
process each, and prints per block of iterations the learning rate, the schedule's KL
(Loss/kl_mean), the KL of the stored policy against its rerun before the first step
(Loss/kl_rollout: zero up to rounding when the update sees what the rollout saw), what the whole
update moved (Loss/kl_update) and NLTS.

    python scripts/probe_kl.py --iterations 40 --out-dir logs/kl
    python scripts/probe_kl.py --no-train --out-dir logs/kl    # the table of runs already there
"""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import tyro

from gimwarp.tables import read_scalars

# The first three keep the estimator at PPO's rate (the recipe's, the default until session 21), as
# when their runs in results/probes/ were made; the last is the default since.
SETTINGS = {
    "graph_tf32": "ppo.cuda_graph=true tf32_matmul=true estimator.learning_rate_scale=1",
    "eager_fp32": "ppo.cuda_graph=false tf32_matmul=false estimator.learning_rate_scale=1",
    "estimator_after": "ppo.estimator_after_ppo=true tf32_matmul=true estimator.learning_rate_scale=1",
    "estimator_hundredth": "estimator.learning_rate_scale=0.01",
}
COLUMNS = (
    "iterations | lr (geometric mean) | at the 1e-5 floor | kl_mean (median) | kl_rollout max | kl_update"
    " | NLTS | NATS | terrain level | estimator velocity loss"
)


@dataclasses.dataclass
class Args:
    iterations: int = 40
    """Learning iterations per setting."""
    settings: tuple[str, ...] = tuple(SETTINGS)
    """Which of graph_tf32 (the recipe's defaults), eager_fp32, estimator_after, estimator_hundredth
    to run."""
    num_envs: int = 4096
    """Envs per run."""
    terrain: str = "grid"
    """Terrain of the runs."""
    block: int = 10
    """Iterations per printed row."""
    out_dir: str = "logs/kl"
    """Log folder of the runs (train.py --log-dir)."""
    device: str = "cuda"
    """Device of the runs."""
    resume: str | None = None
    """A checkpoint every setting resumes from (train.py --resume); None: fresh runs."""
    train: bool = True
    """False: train nothing, print the table of the settings' runs already in out_dir."""


def _at_steps(logged: tuple[np.ndarray, np.ndarray], steps: np.ndarray) -> np.ndarray:
    """A tag's values at the given iterations: read_scalars keeps finite values only, NaN elsewhere."""
    at = dict(zip(*(a.tolist() for a in logged), strict=True))
    return np.array([at.get(int(t), np.nan) for t in steps])


def main(args: Args) -> None:
    unknown = [s for s in args.settings if s not in SETTINGS]
    if unknown:
        raise SystemExit(f"--settings {unknown}: allowed {', '.join(SETTINGS)}")
    for name in args.settings:
        cmd = [sys.executable, "train.py", "--variant", "gimloco", "--terrain", args.terrain]
        cmd += ["--num-envs", str(args.num_envs), "--max-iterations", str(args.iterations)]
        cmd += ["--device", args.device, "--log-dir", args.out_dir, "--run-name", name, "--no-export"]
        cmd += ["--save-interval", str(10 * args.iterations), "--no-checkpoint-env-state"]
        cmd += ["--resume", args.resume] if args.resume else []
        cmd += ["--overrides", *SETTINGS[name].split()]
        if args.train:
            print("==", " ".join(cmd), flush=True)
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                print(done.stdout[-2000:], done.stderr[-2000:], sep="\n")
                continue
        s = read_scalars(os.path.join(args.out_dir, "gimloco", name))
        steps, lr = s["Loss/learning_rate"]
        kl, kl_rollout, kl_update = (s[f"Loss/{k}"][1] for k in ("kl_mean", "kl_rollout", "kl_update"))
        tags = ("Metrics/NLTS", "Metrics/NATS", "Curriculum/terrain_level", "Loss/estimator_velocity")
        nlts, nats, level, vel = (_at_steps(s[tag], steps) for tag in tags)
        print(f"{name}: {COLUMNS}")
        for a in range(0, len(steps), args.block):
            b = slice(a, a + args.block)
            print(
                f"  {steps[a]:4d}-{steps[b][-1]:4d} | {np.exp(np.log(lr[b]).mean()):.2e} | "
                f"{(lr[b] <= 1.01e-5).mean():4.0%} | {kl[b].mean():.2e} ({np.median(kl[b]):.2e}) | "
                f"{kl_rollout[b].max():.2e} | {kl_update[b].mean():.2e} | {np.nanmean(nlts[b]):.3f} | "
                f"{np.nanmean(nats[b]):.3f} | {np.nanmean(level[b]):.3f} | {np.nanmean(vel[b]):.3f}"
            )


if __name__ == "__main__":
    main(tyro.cli(Args))
