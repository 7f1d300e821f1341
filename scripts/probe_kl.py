"""The learning-rate schedule's inputs on the GPU, graph replay and TF32 each on and off.

Session 19's grid run (H200, graph replay + TF32) held PPO's adaptive learning rate at its 1e-5
floor for 81-87 % of iterations 200-1000, the CPU runs of the same code for 1-12 %: a KL the
schedule reads as too large a step although, at 1e-5, the steps are tiny. This trains gimloco for
a few iterations per setting, in a process each, and prints per block of iterations the learning
rate, the schedule's KL (Loss/kl_mean) and the KL of the stored policy against its rerun before
the first step (Loss/kl_rollout: zero up to rounding when the update sees what the rollout saw).

    python scripts/probe_kl.py --iterations 40 --out-dir logs/kl
"""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import tyro

from gimwarp.tables import read_scalars

SETTINGS = {
    "graph_tf32": "ppo.cuda_graph=true tf32_matmul=true",
    "graph_fp32": "ppo.cuda_graph=true tf32_matmul=false",
    "eager_tf32": "ppo.cuda_graph=false tf32_matmul=true",
    "eager_fp32": "ppo.cuda_graph=false tf32_matmul=false",
}


@dataclasses.dataclass
class Args:
    iterations: int = 40
    """Learning iterations per setting."""
    settings: tuple[str, ...] = tuple(SETTINGS)
    """Which of graph_tf32, graph_fp32, eager_tf32, eager_fp32 to run."""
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


def main(args: Args) -> None:
    unknown = [s for s in args.settings if s not in SETTINGS]
    if unknown:
        raise SystemExit(f"--settings {unknown}: allowed {', '.join(SETTINGS)}")
    for name in args.settings:
        cmd = [sys.executable, "train.py", "--variant", "gimloco", "--terrain", args.terrain]
        cmd += ["--num-envs", str(args.num_envs), "--max-iterations", str(args.iterations)]
        cmd += ["--device", args.device, "--log-dir", args.out_dir, "--run-name", name, "--no-export"]
        cmd += ["--save-interval", str(10 * args.iterations), "--overrides", *SETTINGS[name].split()]
        print("==", " ".join(cmd), flush=True)
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            print(done.stdout[-2000:], done.stderr[-2000:], sep="\n")
            continue
        s = read_scalars(os.path.join(args.out_dir, "gimloco", name))
        steps, lr = s["Loss/learning_rate"]
        kl, kl_rollout = s["Loss/kl_mean"][1], s["Loss/kl_rollout"][1]
        print(f"{name}: iterations | lr (geometric mean) | at the 1e-5 floor | kl_mean | kl_rollout max")
        for a in range(0, len(steps), args.block):
            b = slice(a, a + args.block)
            print(
                f"  {steps[a]:4d}-{steps[b][-1]:4d} | {np.exp(np.log(lr[b]).mean()):.2e} | "
                f"{(lr[b] <= 1.01e-5).mean():4.0%} | {kl[b].mean():.2e} | {kl_rollout[b].max():.2e}"
            )


if __name__ == "__main__":
    main(tyro.cli(Args))
