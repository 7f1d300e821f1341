"""Peak joint and base speeds under random actions on the default grid, on the CPU: the evidence
behind EnvConfig.termination.diverged_speed (a bound that healthy envs must never reach).

    python scripts/probe_speeds.py [--num-envs 64] [--steps 300] [--action-scale 3.0] [--bound 1000]

The speeds are read after each env step, when the envs that diverged in it (|qvel| above the bound)
have already been reset: they show the envs that stayed below it, so the count of diverged resets
(the env's own counter) is the figure that says how often the bound is crossed.
"""

import argparse

import numpy as np
import torch
import warp as wp

from gimwarp.config import EnvConfig, replace
from gimwarp.env import Go2Env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--action-scale", type=float, default=3.0, help="actions uniform in +-this")
    parser.add_argument("--bound", type=float, default=None, help="termination.diverged_speed")
    args = parser.parse_args()
    wp.config.quiet = True
    cfg = EnvConfig(num_envs=args.num_envs)
    if args.bound is not None:
        cfg = replace(cfg, **{"termination.diverged_speed": args.bound})
    env = Go2Env(cfg, device="cpu")
    env.log_interval = 10**9  # the episode log would zero the counter read below
    gen = torch.Generator().manual_seed(0)
    joint, base, diverged = [], [], 0
    for _ in range(args.steps):
        env.step((torch.rand((args.num_envs, 12), generator=gen) * 2 - 1) * args.action_scale)
        speeds = np.abs(env.d.qvel.numpy())  # after the step (reset envs already restarted)
        joint.append(speeds[:, 6:].max())
        base.append(speeds[:, :6].max())
        diverged += int(env.counters.numpy()[0])  # diverged resets of this step
        env.counters.zero_()
    print(
        f"{args.num_envs} envs x {args.steps} steps, actions +-{args.action_scale}: peak joint speed "
        f"{max(joint):.1f} rad/s (99th percentile of per-step peaks {np.percentile(joint, 99):.1f}), "
        f"peak base speed {max(base):.1f}, diverged resets {diverged} "
        f"(bound {env.cfg.termination.diverged_speed:g})"
    )


if __name__ == "__main__":
    main()
