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
from policy_probe import WARMUP_STEPS, PolicyProbeConfig, explore, load_probe, probe_env


@dataclasses.dataclass
class ProbeConfig(PolicyProbeConfig):
    outlier: float = 10.0
    """|velocity target| (scaled, m/s x 2) above which an env step counts as exploded."""
    overrides: tuple[str, ...] = ()
    """EnvConfig fields to change, KEY=VALUE with dotted paths under env (e.g.
    env.termination.diverged_speed=100)."""


def _pct(x: np.ndarray) -> str:
    return " / ".join(f"{np.percentile(x, p):.2f}" for p in (50, 99, 99.9)) + f" / {x.max():.2f}"


def main(cfg: ProbeConfig) -> None:
    wp.config.quiet = True
    actor, tcfg = load_probe(cfg, cfg.overrides)
    env = probe_env(cfg, tcfg)
    env.log_interval = 10**9  # keep the robustness counters for the read below
    qvel = wp.to_torch(env.d.qvel)
    gen = torch.Generator().manual_seed(cfg.seed)
    obs = env.get_observations()
    est, target, lin, joint, diverged = [], [], [], [], 0
    with torch.inference_mode():
        for t in range(cfg.steps):
            v_hat, _ = actor.estimate(obs)
            obs, _, _, _ = env.step(explore(actor, obs, cfg, gen))
            diverged += int(env.counters.numpy()[0])
            env.counters.zero_()
            if t < WARMUP_STEPS:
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
        f"{cfg.num_envs} envs x {cfg.steps - WARMUP_STEPS} steps, levels 0-{cfg.max_init_level}, "
        f"action noise {cfg.action_noise}, bounds {env.cfg.termination.diverged_speed:g} rad/s / "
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
