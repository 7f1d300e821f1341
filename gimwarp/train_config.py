"""Training configuration: the env, PPO, networks and estimator, and the paper's variants.

Every variant of docs/EVAL.md is a set of field overrides here (`apply_variant`), not a code copy.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
from dataclasses import dataclass, field

import torch

from gimwarp.config import EnvConfig, is_int, is_number_in, validate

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

ACTIVATIONS = ("elu", "selu", "relu", "crelu", "lrelu", "tanh", "sigmoid", "softplus", "gelu", "swish",
               "mish", "identity")  # fmt: skip
"""Names rsl-rl's `resolve_nn_activation` accepts (rsl-rl-lib 5.x; it lower-cases them first)."""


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
    """Gradient-norm clip, of actor and critic each (rsl-rl 5 clips the two parameter sets apart;
    legged_gym's and HIMloco's one actor-critic module is clipped once, jointly): rsl-rl's as it
    ships, since the two networks share no parameter and have their own losses."""
    estimator_after_ppo: bool = False
    """False (the recipe, HIMloco): one estimator step before each PPO minibatch step, at PPO's
    learning rate. True: PPO's epochs first, on the rollout's estimator, then as many estimator
    steps. The estimator's steps move the policy's inputs (v_hat, z) and so its actions; in the
    recipe's order PPO's KL counts that, and the adaptive schedule lowers the rate for it. From
    session 19's grid checkpoint at iteration 660 (CPU, 4096 envs), the schedule read a KL of
    0.021-0.026 at the 1e-5 floor in the recipe's order, 0.007-0.008 in this one, whose estimator
    steps then moved the acting policy by 0.05-0.08 per update (Loss/kl_update; 0.01-0.02 in the
    recipe's order). Not yet compared in training (NOTES.md, session 19); no graph replay (the
    steps run eagerly)."""
    cuda_graph: bool = True
    """Replay each PPO minibatch step (estimator + PPO, forward, backward, Adam) as one CUDA graph
    on a single GPU (gimwarp.ppo): gimloco's learning 0.099 s per iteration against 0.151 s eager
    at 4096 envs (H100, results/gpu_figures/2026-12-15e_h100/bl11*.log); gpu_tests checks that
    it equals the eager update. No effect on the CPU or with several GPUs."""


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
    learning_rate: float | None = None
    """None: the estimator's Adam steps at PPO's learning rate, adaptive schedule and all, times
    learning_rate_scale. A number: that rate, fixed. Its steps move the velocity estimate, a policy
    input, and with it the actions (session 19: a KL of 0.009 over two updates at 1e-5, NOTES.md);
    a slower estimator leaves more of the schedule's KL to the policy's own steps."""
    learning_rate_scale: float = 0.01
    """Where learning_rate is None: the estimator's rate as this fraction of PPO's, which it follows
    through the schedule. 1 is RECIPE.md's (HIMloco's) tied rate. 0.01 departs from it on evidence:
    at 1 the estimator's steps alone filled the schedule's KL target and held PPO's rate at its
    1e-5 floor for most of session 19's grid run (level 4.70 at iteration 3974); at 0.01 the same
    run, seed and iterations reached level 5.42, and 5 first at iteration 1729 (8.5 training
    minutes on an H100; NOTES.md, session 21). Pass 1 to train, or resume, with the recipe's."""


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
    """Rollout length per env and iteration (rsl-rl / legged_gym's 24; HIMloco uses 100). 24: at
    4096 envs 98 K samples and 4 minibatches of 24.6 K per iteration, a policy update 4 x as often
    per sample as with 100 for the same learning cost per sample; RECIPE's wall-clock comparison of
    the two is owed on the GPU (NOTES.md "Still owed on a GPU")."""
    max_iterations: int = 2000
    """Learning iterations (the paper: 2000)."""
    save_interval: int = 50
    """Iterations between checkpoints (one more is written at the end and on Ctrl-C)."""
    logger: str = "tensorboard"
    """rsl-rl's log writer: "tensorboard", or "wandb" / "neptune" (TensorBoard's files as well,
    plus the upload; each needs its package, Neptune also NEPTUNE_API_TOKEN and NEPTUNE_USERNAME)."""
    log_project: str = "gimwarp"
    """The W&B or Neptune project the run goes to (unused by "tensorboard")."""
    tf32_matmul: bool = True
    """Let CUDA float32 matmuls (the MLPs' linear layers) and cuDNN convolutions (the TCN's) run on
    TF32 tensor cores: 10-bit mantissa inputs, float32 accumulation. False: both in full float32
    (torch's own default runs convolutions in TF32 but matmuls not, which would favour the TCN
    variant in Table IV). Process-wide, set when training starts; no effect on the CPU."""

    def validate(self) -> None:
        """`validate_train(self)`; config_io.apply_overrides calls it on its result."""
        validate_train(self)


FIELD_VALUE_BEFORE_IT_EXISTED = {("estimator", "learning_rate_scale"): 1.0}
"""(group, field) -> the behaviour of runs saved before the field was added, where that is not the
field's default now (the estimator's rate was PPO's until a scale existed)."""


def saved_train_config(data: dict) -> TrainConfig:
    """The TrainConfig of a saved run (a checkpoint's or gim.json's to_dict output). A field added
    after the run was saved takes the value the run trained with, not today's default, so a resume
    continues the run it was."""
    from gimwarp.config_io import from_dict

    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for (group, name), value in FIELD_VALUE_BEFORE_IT_EXISTED.items():
        if isinstance(data.get(group), dict) and name not in data[group]:
            data[group][name] = value
    return from_dict(TrainConfig, data)


def set_tf32(enabled: bool) -> None:
    """TrainConfig.tf32_matmul: TF32 tensor cores for CUDA float32 matmuls and cuDNN convolutions
    alike, or full float32 for both."""
    torch.backends.cuda.matmul.allow_tf32 = bool(enabled)
    torch.backends.cudnn.allow_tf32 = bool(enabled)


def _fail(name: str, value, allowed: str) -> ValueError:
    return ValueError(f"TrainConfig.{name} = {value!r} is invalid: allowed {allowed}")


def _check_number(name: str, value, allowed: str, low: float, high: float = math.inf, open_low=False) -> None:
    """`value` a finite number in [low, high] ((low, high] with open_low), else _fail."""
    if not is_number_in(value, low, high, open_low):
        raise _fail(name, value, allowed)


def _check_int(name: str, value, low: int) -> None:
    if not (is_int(value) and value >= low):
        raise _fail(name, value, f"an integer >= {low}")


def _check_dims(name: str, dims) -> None:
    # rsl-rl's MLP needs at least one hidden layer; gimwarp.models reads a branch's last entry as
    # its feature width. (rsl-rl's -1, "as wide as the input", is not used here.)
    if not (isinstance(dims, tuple | list) and dims and all(is_int(d) and d >= 1 for d in dims)):
        raise _fail(name, dims, "a non-empty sequence of layer sizes, each an integer >= 1")


_LOG_WRITERS = {
    "wandb": ("WandbLogWriter", "wandb", ()),
    "neptune": ("NeptuneLogWriter", "neptune", ("NEPTUNE_API_TOKEN", "NEPTUNE_USERNAME")),
}
"""TrainConfig.logger -> (rsl-rl's writer class, the package it imports, the environment it reads)."""


def _check_logger(cfg: TrainConfig) -> None:
    """The writer's name and project (what the config alone decides; `check_logger_can_run` does
    the machine's part)."""
    if cfg.logger == "tensorboard":
        return
    if cfg.logger not in _LOG_WRITERS:
        raise _fail("logger", cfg.logger, "'tensorboard', 'wandb' or 'neptune'")
    if not (isinstance(cfg.log_project, str) and cfg.log_project):
        raise _fail("log_project", cfg.log_project, f"a non-empty project name for {cfg.logger}")


def check_logger_can_run(cfg: TrainConfig) -> None:
    """The writer's package (and Neptune's credentials) on this machine: train.py checks them
    before the env is built, since rsl-rl builds the writer after it. Not part of `validate_train`,
    which also runs where a checkpoint of a W&B run is only read (evaluation, probes). W&B's login
    is not checked: WANDB_MODE=offline runs without one."""
    _check_logger(cfg)
    if cfg.logger == "tensorboard":
        return
    _, package, variables = _LOG_WRITERS[cfg.logger]
    if importlib.util.find_spec(package) is None:
        raise _fail(
            "logger", cfg.logger, f"'tensorboard' here ({package!r} is not installed: pip install {package})"
        )
    unset = [v for v in variables if not os.environ.get(v)]
    if unset:
        raise _fail("logger", cfg.logger, f"'tensorboard' here ({' and '.join(unset)} not set)")


def validate_train(cfg: TrainConfig) -> None:
    """Raise ValueError naming the first invalid field of `cfg` (env included) and what is allowed;
    everything is checked before any env or device work starts."""
    if cfg.variant not in VARIANTS:
        raise _fail("variant", cfg.variant, VARIANTS)
    _check_logger(cfg)
    _check_int("num_steps_per_env", cfg.num_steps_per_env, 1)
    _check_int("max_iterations", cfg.max_iterations, 0)
    _check_int("save_interval", cfg.save_interval, 1)
    p = cfg.ppo
    if p.schedule not in ("adaptive", "fixed"):
        raise _fail("ppo.schedule", p.schedule, "'adaptive' or 'fixed'")
    positive = "a finite number > 0"
    for name in ("learning_rate", "clip_param", "max_grad_norm", "desired_kl"):
        _check_number(f"ppo.{name}", getattr(p, name), positive, 0.0, open_low=True)
    for name in ("entropy_coef", "value_loss_coef"):
        _check_number(f"ppo.{name}", getattr(p, name), "a finite number >= 0", 0.0)
    _check_number("ppo.gamma", p.gamma, "a discount in (0, 1]", 0.0, 1.0, open_low=True)
    _check_number("ppo.lam", p.lam, "a GAE lambda in [0, 1]", 0.0, 1.0)
    _check_int("ppo.num_learning_epochs", p.num_learning_epochs, 1)
    _check_int("ppo.num_mini_batches", p.num_mini_batches, 1)
    batch = cfg.env.num_envs * cfg.num_steps_per_env
    if p.num_mini_batches > batch:
        # rsl-rl's storage raises this only at the first update, after a whole rollout.
        allowed = f"at most env.num_envs x num_steps_per_env = {batch} (one transition per minibatch)"
        raise _fail("ppo.num_mini_batches", p.num_mini_batches, allowed)
    n = cfg.policy
    for name in ("actor_hidden_dims", "critic_hidden_dims", "one_step_branch_dims", "gim_branch_dims"):
        _check_dims(f"policy.{name}", getattr(n, name))
    if not (isinstance(n.activation, str) and n.activation.lower() in ACTIVATIONS):
        raise _fail("policy.activation", n.activation, f"one of {ACTIVATIONS} (rsl-rl's names)")
    _check_number("policy.init_std", n.init_std, positive, 0.0, open_low=True)
    e = cfg.estimator
    _check_int("estimator.latent_dim", e.latent_dim, 1)
    _check_int("estimator.num_prototypes", e.num_prototypes, 1)
    _check_dims("estimator.hidden_dims", e.hidden_dims)
    for name in ("temperature", "sinkhorn_eps", "max_grad_norm"):
        _check_number(f"estimator.{name}", getattr(e, name), positive, 0.0, open_low=True)
    _check_int("estimator.sinkhorn_iters", e.sinkhorn_iters, 1)
    if e.learning_rate is not None:
        allowed = "None or a number in (0, 1]"
        _check_number("estimator.learning_rate", e.learning_rate, allowed, 0.0, 1.0, open_low=True)
    scale = e.learning_rate_scale
    _check_number("estimator.learning_rate_scale", scale, "a number in (0, 1]", 0.0, 1.0, open_low=True)
    validate(cfg.env)


def apply_variant(cfg: TrainConfig) -> TrainConfig:
    """Set the env fields the variant needs (history length) and validate the result
    (`validate_train`; config_io.apply_overrides validates again after --overrides)."""
    if cfg.variant not in VARIANTS:
        raise _fail("variant", cfg.variant, VARIANTS)
    obs = cfg.env.observations
    history = _HISTORY_LENGTH.get(cfg.variant, 6)
    obs = dataclasses.replace(obs, history_length=history)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, observations=obs))
    validate_train(cfg)
    return cfg


def _writer_cfg(cfg: TrainConfig) -> str | dict:
    """rsl-rl's `logger` entry: its "tensorboard" string, or the class form of an uploading writer
    (the plain "wandb" / "neptune" strings are deprecated in rsl-rl 5 and leave the project unset)."""
    if cfg.logger == "tensorboard":
        return "tensorboard"
    return {"class_name": _LOG_WRITERS[cfg.logger][0], "project_name": cfg.log_project}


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
    algorithm["estimator_learning_rate"] = e.learning_rate
    algorithm["estimator_learning_rate_scale"] = e.learning_rate_scale
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "run_name": run_name,
        "logger": _writer_cfg(cfg),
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
