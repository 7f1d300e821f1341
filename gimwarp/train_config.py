"""Training configuration: the env, PPO, networks and estimator, and the paper's variants.

Every variant of docs/EVAL.md is a set of field overrides here (`apply_variant`), not a code copy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from gimwarp.config import EnvConfig

VARIANTS = ("gimloco", "gimloco_no_gim_input", "gimloco_no_onestep", "himloco", "himloco_tcn", "ppo")
"""Names accepted by --variant (docs/EVAL.md)."""

# What each variant's actor reads (TensorDict groups of the env) and its history length.
_ACTOR_GROUPS = {
    "gimloco": ["policy", "gim"],
    "gimloco_no_gim_input": ["policy", "gim"],
    "gimloco_no_onestep": ["gim"],
    "himloco": ["policy", "history"],
    "himloco_tcn": ["policy", "history"],
    "ppo": ["policy"],
}
_HISTORY_LENGTH = {"himloco_tcn": 50}


@dataclass
class PPOConfig:
    """rsl-rl PPO hyperparameters (HIMloco / legged_gym, docs/RECIPE.md)."""

    clip_param: float = 0.2
    """PPO ratio clip."""
    value_loss_coef: float = 1.0
    """Weight of the (clipped) value loss."""
    use_clipped_value_loss: bool = True
    """Clip the value update like the policy ratio."""
    entropy_coef: float = 0.01
    """Entropy bonus."""
    learning_rate: float = 1e-3
    """Initial learning rate (adapted to the KL target)."""
    schedule: str = "adaptive"
    """"adaptive" (KL-driven) or "fixed"."""
    desired_kl: float = 0.01
    """KL target of the adaptive schedule."""
    gamma: float = 0.99
    """Discount."""
    lam: float = 0.95
    """GAE lambda."""
    num_learning_epochs: int = 5
    """Epochs over each rollout."""
    num_mini_batches: int = 4
    """Minibatches per epoch."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip of actor and critic."""
    cuda_graph: bool = False
    """Replay each PPO minibatch step (estimator + PPO, forward, backward, Adam) as one CUDA graph
    on a single GPU (gimwarp.ppo); off until its GPU timing is measured. No effect on the CPU."""


@dataclass
class PolicyConfig:
    """Actor and critic networks."""

    actor_hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Head of the actor (HIMloco's 512-256-128)."""
    critic_hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Critic MLP on the privileged observation."""
    one_step_branch_dims: tuple[int, ...] = (128,)
    """gimloco's branch on [o_t, v_hat, z] (64 inputs): one layer to 128 features."""
    gim_branch_dims: tuple[int, ...] = (256, 128)
    """gimloco's branch on eta_T (450 inputs): two layers down to 128 features, so both branches
    reach the head at the same width and scale (Fig. 3: the inputs live in different spaces)."""
    activation: str = "elu"
    """Activation of every MLP."""
    init_std: float = 1.0
    """Initial action standard deviation (learnable)."""


@dataclass
class EstimatorConfig:
    """HIMloco's estimator: velocity head and contrastive latent (docs/RECIPE.md)."""

    latent_dim: int = 16
    """Dimension of the L2-normalised latent z."""
    num_prototypes: int = 32
    """Learnable prototypes of the swapped-prediction loss."""
    hidden_dims: tuple[int, ...] = (128, 64)
    """Source and target encoder hidden layers."""
    temperature: float = 3.0
    """Softmax temperature of the swapped prediction."""
    sinkhorn_eps: float = 0.05
    """Sinkhorn-Knopp entropy regularisation."""
    sinkhorn_iters: int = 3
    """Sinkhorn-Knopp iterations."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip of the estimator's own Adam step."""


@dataclass
class TrainConfig:
    """Everything a training run needs; saved (resolved) beside every checkpoint."""

    variant: str = "gimloco"
    """One of VARIANTS."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """Networks."""
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    """Estimator (unused by the "ppo" variant)."""
    num_steps_per_env: int = 24
    """Rollout length per env and iteration (rsl-rl / legged_gym's 24; HIMloco uses 100)."""
    max_iterations: int = 2000
    """Learning iterations (the paper: 2000)."""
    save_interval: int = 50
    """Iterations between checkpoints (one more is written at the end and on Ctrl-C)."""
    logger: str = "tensorboard"
    """rsl-rl writer: "tensorboard" (or "wandb" / "neptune" if installed)."""
    tf32_matmul: bool = False
    """Let CUDA float32 matmuls (the MLPs' linear layers) run on TF32 tensor cores: 10-bit mantissa
    inputs, float32 accumulation; torch's default is off (its cuDNN convolutions already default to
    TF32). Process-wide, set when training starts; no effect on the CPU. Off until its effect on
    learning time is measured (gimwarp.bench_learning --tf32)."""


def set_tf32(enabled: bool) -> None:
    """TrainConfig.tf32_matmul: TF32 tensor cores for CUDA float32 matmuls, or torch's default."""
    torch.backends.cuda.matmul.allow_tf32 = bool(enabled)


def apply_variant(cfg: TrainConfig) -> TrainConfig:
    """Validate the variant and set the env fields it needs (history length)."""
    if cfg.variant not in VARIANTS:
        raise ValueError(f"TrainConfig.variant = {cfg.variant!r} is invalid: allowed {VARIANTS}")
    if cfg.num_steps_per_env < 1:
        raise ValueError(f"TrainConfig.num_steps_per_env = {cfg.num_steps_per_env} is invalid: allowed >= 1")
    if cfg.max_iterations < 0:
        raise ValueError(f"TrainConfig.max_iterations = {cfg.max_iterations} is invalid: allowed >= 0")
    if cfg.save_interval < 1:
        raise ValueError(f"TrainConfig.save_interval = {cfg.save_interval} is invalid: allowed >= 1")
    obs = cfg.env.observations
    history = _HISTORY_LENGTH.get(cfg.variant, 6)
    obs = dataclasses.replace(obs, history_length=history)
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, observations=obs))


def rsl_rl_config(cfg: TrainConfig, run_name: str = "") -> dict:
    """The dict rsl-rl's OnPolicyRunner takes, with gimwarp's classes resolved by name."""
    p, e = cfg.policy, cfg.estimator
    distribution = {"class_name": "GaussianDistribution", "init_std": p.init_std}
    if cfg.variant == "ppo":
        actor = {
            "class_name": "MLPModel",
            "hidden_dims": list(p.actor_hidden_dims),
            "activation": p.activation,
            "distribution_cfg": distribution,
        }
    else:
        actor = {
            "class_name": "gimwarp.models:GIMActor",
            "hidden_dims": list(p.actor_hidden_dims),
            "activation": p.activation,
            "distribution_cfg": distribution,
            "variant": cfg.variant,
            "one_step_branch_dims": list(p.one_step_branch_dims),
            "gim_branch_dims": list(p.gim_branch_dims),
            "estimator_cfg": {
                "latent_dim": e.latent_dim,
                "num_prototypes": e.num_prototypes,
                "hidden_dims": list(e.hidden_dims),
                "temperature": e.temperature,
                "sinkhorn_eps": e.sinkhorn_eps,
                "sinkhorn_iters": e.sinkhorn_iters,
            },
        }
    algorithm = {"class_name": "gimwarp.ppo:GIMPPO", **dataclasses.asdict(cfg.ppo)}
    algorithm["estimator_max_grad_norm"] = e.max_grad_norm
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "run_name": run_name,
        "logger": cfg.logger,
        "obs_groups": {"actor": list(_ACTOR_GROUPS[cfg.variant]), "critic": ["critic"]},
        "algorithm": algorithm,
        "actor": actor,
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.critic_hidden_dims),
            "activation": p.activation,
        },
        # The env resets diverged (NaN, exploding) envs itself; a host check per step costs a sync.
        "check_for_nan": False,
    }
