"""What the CPU probes of a trained policy share (probe_outliers.py, probe_diverged.py): the
checkpoint's actor, a CPU env built from the checkpoint's own config, and actions drawn like PPO's
exploration (the policy's mean plus seeded Gaussian noise)."""

import dataclasses

import torch

WARMUP_STEPS = 20
"""Policy steps a probe runs before it records (start transients)."""


@dataclasses.dataclass
class PolicyProbeConfig:
    checkpoint: str
    """A training checkpoint (model_N.pt)."""
    num_envs: int = 256
    """Envs on the CPU."""
    steps: int = 200
    """Policy steps (the first WARMUP_STEPS = 20 are dropped: start transients)."""
    max_init_level: int = 9
    """Start levels drawn from 0..this."""
    action_noise: float = 0.5
    """Std of the Gaussian noise added to the policy's mean action."""
    seed: int = 0
    """Seed of the action noise."""


def load_probe(cfg: PolicyProbeConfig, overrides=()):
    """(actor, the checkpoint's TrainConfig with `overrides` applied: KEY=VALUE, dotted paths)."""
    from gimwarp.config_io import apply_overrides
    from gimwarp.export import load_actor

    actor, tcfg, _ = load_actor(cfg.checkpoint)
    return actor, apply_overrides(tcfg, overrides)


def probe_env(cfg: PolicyProbeConfig, tcfg, **env_changes):
    """A CPU Go2Env of tcfg's env config with cfg's num_envs and start levels and `env_changes`
    (dotted EnvConfig paths)."""
    from gimwarp.config import replace
    from gimwarp.env import Go2Env

    changes = {"terrain.max_init_level": cfg.max_init_level, **env_changes}
    return Go2Env(replace(tcfg.env, num_envs=cfg.num_envs, **changes), device="cpu")


def explore(actor, obs, cfg: PolicyProbeConfig, gen: torch.Generator) -> torch.Tensor:
    """The policy's mean action plus N(0, cfg.action_noise) noise from `gen`."""
    return actor(obs) + cfg.action_noise * torch.randn((cfg.num_envs, 12), generator=gen)
