"""How much of MuJoCo Warp's contact and constraint capacity the env uses: the distribution of
constraint rows per world (d.nefc; njmax caps it per world) and of contacts per world (d.nacon is
pooled over worlds; nconmax x nworld caps the total), over a roll-out with resets.

    python scripts/contact_capacity.py --device cpu --num-envs 64 --steps 300 --actions random
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import tyro
import warp as wp

from gimwarp.bench import env_config
from gimwarp.env import Go2Env


@dataclasses.dataclass
class CapacityArgs:
    device: str | None = None
    """Warp device; None: CUDA when present."""
    num_envs: int = 64
    """Parallel envs."""
    steps: int = 300
    """Env steps recorded."""
    actions: str = "random"
    """"random": U(-1, 1) each step; "noisy": N(0, 0.3); "zero": stand under the PD law."""
    terrain: str = "grid"
    """"grid" or "flat"."""


def main(args: CapacityArgs) -> dict:
    if args.actions not in ("random", "noisy", "zero"):
        raise ValueError(f"--actions {args.actions!r} is invalid: allowed random, noisy, zero")
    env = Go2Env(env_config(args.num_envs, args.terrain), device=args.device)
    gen = torch.Generator(device=env.device).manual_seed(0)
    a = torch.zeros((args.num_envs, 12), device=env.device)
    nefc, nacon = [], []
    with wp.ScopedDevice(env.wp_device):
        for _ in range(args.steps):
            if args.actions == "random":
                a.uniform_(-1.0, 1.0, generator=gen)
            elif args.actions == "noisy":
                a.normal_(0.0, 0.3, generator=gen)
            env.step(a)
            nefc.append(env.d.nefc.numpy().copy())
            nacon.append(int(env.d.nacon.numpy()[0]))
    rows, contacts = np.stack(nefc), np.array(nacon) / args.num_envs
    out = {
        "rows_mean": float(rows.mean()),
        "rows_p99": float(np.percentile(rows, 99)),
        "rows_p999": float(np.percentile(rows, 99.9)),
        "rows_max": int(rows.max()),
        "contacts_mean": float(contacts.mean()),
        "contacts_max_of_step_means": float(contacts.max()),
    }
    print(
        f"{args.actions} actions, {args.num_envs} envs x {args.steps} steps on {args.terrain}: "
        f"constraint rows per world mean {out['rows_mean']:.1f}, p99 {out['rows_p99']:.0f}, "
        f"p99.9 {out['rows_p999']:.0f}, "
        f"max {out['rows_max']} (njmax {env.cfg.sim.njmax}); contacts per world mean "
        f"{out['contacts_mean']:.2f}, worst step {out['contacts_max_of_step_means']:.2f} "
        f"(nconmax {env.cfg.sim.nconmax})"
    )
    return out


if __name__ == "__main__":
    main(tyro.cli(CapacityArgs))
