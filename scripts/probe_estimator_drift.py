"""Which of the estimator's outputs moves the policy when the estimator trains: v_hat or z.

Rolls the base checkpoint's policy out on its training terrain (deterministic actions), then feeds
the base policy's head the estimator outputs of the base checkpoint and of each later one, one
output swapped at a time, and prints the KL of the action distribution against the base's
(the head's std, so a pure shift of the mean), with the size of each output's change:

    python scripts/probe_estimator_drift.py --checkpoint A.pt --later B.pt C.pt --device cpu

Session 19 (NOTES.md): from the grid run's iteration-660 checkpoint to two more iterations, v_hat
moved by an RMS of 0.045-0.063 (units of the regression target, 2 x m/s), z by 1 - cos < 1e-4;
v_hat alone gave the whole KL.
"""

import dataclasses

import torch
import tyro

from gimwarp.config import replace
from gimwarp.env import Go2Env
from gimwarp.export import load_actor


@dataclasses.dataclass
class Args:
    checkpoint: str
    """The base model_<it>.pt (a gimloco or himloco run of train.py)."""
    later: tuple[str, ...]
    """Later checkpoints of the same run whose estimators are compared with the base's."""
    num_envs: int = 256
    """Envs of the roll-out."""
    steps: int = 48
    """Env steps; the second half's observations are used (the first settles the GIM state)."""
    device: str = "cpu"
    """Warp / torch device."""


def _kl_of_mean_shift(mean: torch.Tensor, base_mean: torch.Tensor, std: torch.Tensor) -> float:
    return float((((mean - base_mean) ** 2) / (2 * std**2)).sum(-1).mean())


def main(args: Args) -> None:
    base, cfg, _ = load_actor(args.checkpoint)
    env = Go2Env(replace(cfg.env, num_envs=args.num_envs), device=args.device)
    base = base.to(env.device)
    obs, kept = env.get_observations(), []
    with torch.no_grad():
        for t in range(args.steps):
            obs, *_ = env.step(base(obs.clone()))
            if t >= args.steps // 2:
                kept.append(obs.clone())
        obs = torch.cat(kept)
        x = super(type(base), base).get_latent(obs)  # the groups concatenated, as the head reads them
        source = x[:, base.source_start : base.source_end]
        v0, z0 = base.estimator(source)

        def head_mean(v, z):
            return base.mlp(base._combine(x, v, z))

        base_mean = head_mean(v0, z0)
        base.distribution.update(base_mean)
        std = base.output_distribution_params[1]
        v_rms = float(v0.pow(2).mean().sqrt())
        print(f"base {args.checkpoint}: action std {float(std.mean()):.3f}, v_hat RMS {v_rms:.3f}")
        print("later checkpoint | v_hat change (RMS) | z change (1 - cos) | KL, v_hat alone | z alone | both")
        for path in args.later:
            v1, z1 = load_actor(path)[0].to(env.device).estimator(source)
            kls = [
                _kl_of_mean_shift(head_mean(v, z), base_mean, std) for v, z in ((v1, z0), (v0, z1), (v1, z1))
            ]
            dv = float((v1 - v0).pow(2).mean().sqrt())
            dz = float((1 - (z0 * z1).sum(-1)).mean())
            print(f"{path} | {dv:.4f} | {dz:.5f} | {kls[0]:.4f} | {kls[1]:.4f} | {kls[2]:.4f}")


if __name__ == "__main__":
    main(tyro.cli(Args))
