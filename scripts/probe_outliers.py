"""What a trained policy's rollouts feed the estimator: the velocity MSE, how much of it a few
exploded envs make, and the base and joint speeds of healthy and exploded env steps (CPU; figures
in NOTES.md, "Exploded envs in the estimator's loss").

    python scripts/probe_outliers.py --checkpoint PATH [--num-envs 256] [--steps 200]
        [--max-init-level 9] [--action-noise 0.5] [--overrides env.termination.diverged_speed=100]

Runs the checkpoint's policy mean plus Gaussian noise of --action-noise (PPO's exploration at an
action std of ~0.5), with start levels drawn from 0..--max-init-level (a late-curriculum spread),
and records after every env step, for every env: the estimator's velocity estimate against the
next-step target the estimator trains on (base linear velocity x 2, clipped like the
observations), the base's world linear speed and the largest joint speed. The first 20 steps are
dropped (start transients). An env step counts as exploded when its target exceeds --outlier
(scaled units: 10 = 5 m/s, far beyond a Go2's gait).
"""

import dataclasses

import numpy as np
import torch
import tyro
import warp as wp


@dataclasses.dataclass
class ProbeConfig:
    checkpoint: str
    """A training checkpoint (model_N.pt)."""
    num_envs: int = 256
    """Envs on the CPU."""
    steps: int = 200
    """Policy steps."""
    max_init_level: int = 9
    """Start levels drawn from 0..this."""
    action_noise: float = 0.5
    """Std of the Gaussian noise added to the policy's mean action."""
    outlier: float = 10.0
    """|velocity target| (scaled, m/s x 2) above which an env step counts as exploded."""
    overrides: tuple[str, ...] = ()
    """EnvConfig fields to change, KEY=VALUE with dotted paths under env (e.g.
    env.termination.diverged_speed=100)."""
    seed: int = 0
    """Seed of the action noise."""


def _pct(x: np.ndarray) -> str:
    return " / ".join(f"{np.percentile(x, p):.2f}" for p in (50, 99, 99.9)) + f" / {x.max():.2f}"


def main(cfg: ProbeConfig) -> None:
    wp.config.quiet = True
    from gimwarp.config import replace
    from gimwarp.config_io import apply_overrides
    from gimwarp.env import Go2Env
    from gimwarp.export import load_actor

    actor, tcfg, _ = load_actor(cfg.checkpoint)
    tcfg = apply_overrides(tcfg, cfg.overrides)
    env_cfg = replace(tcfg.env, num_envs=cfg.num_envs, **{"terrain.max_init_level": cfg.max_init_level})
    env = Go2Env(env_cfg, device="cpu")
    env.log_interval = 10**9  # keep the robustness counters for the read below
    qvel = wp.to_torch(env.d.qvel)
    gen = torch.Generator().manual_seed(cfg.seed)
    obs = env.get_observations()
    est, target, lin, joint, diverged = [], [], [], [], 0
    with torch.inference_mode():
        for t in range(cfg.steps):
            v_hat, _ = actor.estimate(obs)
            action = actor(obs) + cfg.action_noise * torch.randn((cfg.num_envs, 12), generator=gen)
            obs, _, _, _ = env.step(action)
            diverged += int(env.counters.numpy()[0])
            env.counters.zero_()
            if t < 20:
                continue
            est.append(v_hat.clone())
            target.append(obs["estimator_target"][:, -3:].clone())
            # after the step's resets: the speeds of envs that stayed in their episode
            lin.append(qvel[:, :3].norm(dim=1).clone())
            joint.append(qvel[:, 6:].abs().amax(dim=1).clone())
    est, target = torch.cat(est).numpy(), torch.cat(target).numpy()
    lin, joint = torch.cat(lin).numpy(), torch.cat(joint).numpy()
    err = ((est - target) ** 2).mean(axis=1)
    out = np.abs(target).max(axis=1) > cfg.outlier
    print(
        f"{cfg.num_envs} envs x {cfg.steps - 20} steps, levels 0-{cfg.max_init_level}, action noise "
        f"{cfg.action_noise}, bounds {env.cfg.termination.diverged_speed:g} rad/s / "
        f"{env.cfg.termination.diverged_lin_speed:g} m/s: diverged resets {diverged}"
    )
    print(
        f"velocity MSE {err.mean():.4f}; without the {out.sum()} exploded env steps "
        f"({100 * out.mean():.3f} %) {err[~out].mean():.4f}; their share of the MSE "
        f"{err[out].sum() / err.sum():.3f}"
    )
    print(f"base speed m/s, percentiles 50 / 99 / 99.9 / max: healthy {_pct(lin[~out])}")
    print(f"joint speed rad/s, percentiles 50 / 99 / 99.9 / max: healthy {_pct(joint[~out])}")
    if out.any():
        # the target is the terminal (pre-reset) state's: |target| / 2 is its base speed component
        terminal = np.abs(target[out]).max(axis=1) / 2.0
        print(
            "exploded env steps: largest base-frame velocity component of the target, m/s: "
            + ", ".join(f"{v:.1f}" for v in np.sort(terminal))
        )


if __name__ == "__main__":
    main(tyro.cli(ProbeConfig))
