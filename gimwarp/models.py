"""Learning models: the HIMloco-style estimator (velocity + contrastive latent) and GIMloco's actor.

- `sinkhorn`, `swapped_prediction_loss`: the SwAV-style contrastive objective HIMloco uses to shape
  the estimator's latent (RECIPE.md, "HIMloco estimator").
- `TCNEncoder`: an RMA-style temporal convolution over a long history (the "himloco_tcn" baseline
  of the paper's learning-time table).
- `Estimator`: source encoder (velocity estimate + latent), target encoder and prototypes.
- `GIMActor`: an rsl-rl `MLPModel` whose input latent is built per variant (EVAL.md, "Variants")
  from the one-step observation o_t, the GIM state eta_T or the stacked history, and the
  estimator's (detached) outputs; the dual-branch policy of the paper's Fig. 3 is variant
  "gimloco". The critic is rsl-rl's plain `MLPModel` on the "critic" group.

Shapes: B is the batch, D the latent dimension (16), K the number of prototypes (32).
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
import torch.nn.functional as F
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, HiddenState
from rsl_rl.utils import resolve_nn_activation
from tensordict import TensorDict

# ------------------------------------------------------------------------------------------------
# Contrastive objective


def sinkhorn(scores: torch.Tensor, eps: float = 0.05, iters: int = 3) -> torch.Tensor:
    """Soft assignments of samples to prototypes by Sinkhorn-Knopp (no gradient).

    Starting from Q = exp(scores / eps) (B, K), alternately rescales the prototype columns so that
    each holds 1/K of the total mass and the sample rows so that each holds 1/B, `iters` times; the
    row step comes last, so every row of the result sums to exactly 1 and each prototype's column
    sum is pushed towards B / K (equal use of the prototypes, which prevents the collapse of every
    sample onto one prototype).

    Args:
        scores: (B, K) similarity of each sample to each prototype.
        eps: entropic regularisation; small eps gives sharper assignments.
        iters: Sinkhorn iterations (column then row normalisation each).

    Returns:
        (B, K) assignments q, rows summing to 1, detached from the graph.
    """
    if iters < 1:
        raise ValueError(f"sinkhorn: iters must be >= 1 (the row normalisation ends each), got {iters}")
    with torch.no_grad():
        batch, num_prototypes = scores.shape
        # Subtracting the global max is exact (the first normalisation removes any common factor)
        # and keeps exp from overflowing for small eps.
        logits = scores / eps
        q = torch.exp(logits - logits.max())
        q = q / q.sum()
        for _ in range(iters):
            q = q / (q.sum(dim=0, keepdim=True) * num_prototypes)  # each prototype: mass 1/K
            q = q / (q.sum(dim=1, keepdim=True) * batch)  # each sample: mass 1/B
        return q * batch


def swapped_prediction_loss(
    z_s: torch.Tensor,
    z_t: torch.Tensor,
    prototypes: torch.Tensor,
    temperature: float = 3.0,
    eps: float = 0.05,
    iters: int = 3,
) -> torch.Tensor:
    """SwAV swapped-prediction loss between source and target latents.

    With P = normalize(prototypes) (rows of unit length), the cosine scores are
    score_s = z_s @ P.T and score_t = z_t @ P.T (B, K); the Sinkhorn codes q_s = sinkhorn(score_s),
    q_t = sinkhorn(score_t) (no gradient) are the targets, each predicted from the *other* view:

        loss = -0.5 / (B K) * sum_b sum_k ( q_s[b, k] * log_softmax(score_t[b] / temperature)[k]
                                          + q_t[b, k] * log_softmax(score_s[b] / temperature)[k] )

    i.e. RECIPE.md's (and HIMloco's) mean over every (sample, prototype) element, which is the
    batch mean of the two cross-entropies divided by K. The 1 / K matters: the estimator's loss is
    velocity MSE + this, so a per-sample sum (SwAV's usual form) would weigh the swap term K = 32
    times more against the velocity regression than the recipe does. Gradients reach z_s, z_t and
    the prototypes through the log-softmax terms only.

    Args:
        z_s: (B, D) source latents, L2-normalised.
        z_t: (B, D) target latents, L2-normalised.
        prototypes: (K, D) prototype vectors (normalised here for the scores).
        temperature: softmax temperature (HIMloco: 3.0).
        eps, iters: Sinkhorn parameters.

    Returns:
        Scalar loss.
    """
    protos = F.normalize(prototypes, dim=-1)
    score_s = z_s @ protos.T
    score_t = z_t @ protos.T
    q_s = sinkhorn(score_s, eps, iters)
    q_t = sinkhorn(score_t, eps, iters)
    log_p_s = F.log_softmax(score_s / temperature, dim=-1)
    log_p_t = F.log_softmax(score_t / temperature, dim=-1)
    return -0.5 * (q_s * log_p_t + q_t * log_p_s).mean()


# ------------------------------------------------------------------------------------------------
# Encoders


def _branch(input_dim: int, dims: tuple[int, ...] | list[int], activation: str) -> nn.Sequential:
    """Linear + activation per entry of `dims`; the output (dims[-1]) is a hidden feature layer."""
    if not dims:
        raise ValueError("a branch needs at least one layer size")
    layers: list[nn.Module] = []
    for dim in dims:
        layers += [nn.Linear(input_dim, dim), resolve_nn_activation(activation)]
        input_dim = dim
    return nn.Sequential(*layers)


class TCNEncoder(nn.Module):
    """RMA-style temporal convolution over a stacked observation history.

    Input (B, history_length * num_obs), newest step first (the env's "history" layout). Each step
    is embedded (num_obs -> embed_dim, ELU), then a Conv1d stack runs over time oldest -> newest,
    the result is flattened and mapped linearly to output_dim.

    The convolutions are unpadded, so a stride can leave steps uncovered; those are dropped at the
    *oldest* end (the input is trimmed to the length the stack actually reads), so the newest
    observation is always inside the last window. With the default stack and history_length=50:
    48 steps are read, time lengths 48 -> 11 -> 7 -> 3, flatten 32 x 3 = 96 -> output_dim.
    """

    def __init__(
        self,
        num_obs: int = 45,
        history_length: int = 50,
        output_dim: int = 19,
        embed_dim: int = 32,
        conv_layers: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (32, 5, 1), (32, 5, 1)),
        activation: str = "elu",
    ) -> None:
        """conv_layers: (out_channels, kernel_size, stride) per Conv1d layer."""
        super().__init__()
        # Output length of each unpadded conv, then the input length those outputs actually read.
        length = history_length
        for _, kernel, stride in conv_layers:
            length = (length - kernel) // stride + 1
            if length < 1:
                raise ValueError(
                    f"TCNEncoder: history_length={history_length} is too short for the conv stack "
                    f"{conv_layers} (minimum {self._min_history(conv_layers)})"
                )
        used = length
        for _, kernel, stride in reversed(conv_layers):
            used = (used - 1) * stride + kernel
        self.num_obs = num_obs
        self.history_length = history_length
        self.used_length = used
        self.output_dim = output_dim
        self.embed = nn.Sequential(nn.Linear(num_obs, embed_dim), resolve_nn_activation(activation))
        convs: list[nn.Module] = []
        channels = embed_dim
        for out_channels, kernel, stride in conv_layers:
            convs += [nn.Conv1d(channels, out_channels, kernel, stride), resolve_nn_activation(activation)]
            channels = out_channels
        self.convs = nn.Sequential(*convs)
        self.out = nn.Linear(channels * length, output_dim)

    @staticmethod
    def _min_history(conv_layers: tuple[tuple[int, int, int], ...]) -> int:
        """Shortest history for which every conv layer has an output of length >= 1."""
        needed = 1
        for _, kernel, stride in reversed(conv_layers):
            needed = (needed - 1) * stride + kernel
        return needed

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        """(B, history_length * num_obs) newest first -> (B, output_dim)."""
        x = history.reshape(history.shape[0], self.history_length, self.num_obs)
        # Keep the newest `used_length` steps, then order them oldest -> newest for the convolution.
        x = torch.flip(x[:, : self.used_length], dims=[1])
        x = self.embed(x).transpose(1, 2)  # (B, embed_dim, T)
        return self.out(self.convs(x).flatten(1))


class Estimator(nn.Module):
    """HIMloco's estimator: velocity estimate + contrastive latent from a source observation.

    - source encoder: source (B, source_dim) -> (B, 3 + latent_dim); an MLP (hidden_dims, e.g.
      450 -> 128 -> 64 -> 19) or a `TCNEncoder` over the history. The first 3 outputs estimate the
      next step's base linear velocity x 2 (v_hat), the rest, L2-normalised, is the latent z.
    - target encoder: target (B, target_dim) -> 128 -> 64 -> latent_dim, L2-normalised: the next
      step's noiseless one-step obs without the command (42) + base linear velocity x 2 (3).
    - prototypes (K, D), re-normalised after each optimiser step (`normalize_prototypes`).

    Trained by its own loss (`loss`), never by PPO: the actor detaches its outputs.
    """

    def __init__(
        self,
        source_dim: int,
        source: str = "mlp",
        num_obs: int = 45,
        history_length: int | None = None,
        target_dim: int = 45,
        latent_dim: int = 16,
        num_prototypes: int = 32,
        hidden_dims: tuple[int, ...] | list[int] = (128, 64),
        activation: str = "elu",
        temperature: float = 3.0,
        sinkhorn_eps: float = 0.05,
        sinkhorn_iters: int = 3,
    ) -> None:
        super().__init__()
        out_dim = 3 + latent_dim
        if source == "mlp":
            self.source_encoder: nn.Module = MLP(source_dim, out_dim, hidden_dims, activation)
        elif source == "tcn":
            if history_length is None:
                if source_dim % num_obs:
                    raise ValueError(
                        f"Estimator: source_dim {source_dim} is not a multiple of num_obs {num_obs}"
                    )
                history_length = source_dim // num_obs
            if history_length * num_obs != source_dim:
                raise ValueError(
                    f"Estimator: source_dim {source_dim} != history_length {history_length}"
                    f" x num_obs {num_obs}"
                )
            self.source_encoder = TCNEncoder(num_obs, history_length, out_dim, activation=activation)
        else:
            raise ValueError(f"Estimator: source must be 'mlp' or 'tcn', got {source!r}")
        self.target_encoder = MLP(target_dim, latent_dim, hidden_dims, activation)
        self.prototypes = nn.Parameter(F.normalize(torch.randn(num_prototypes, latent_dim), dim=-1))
        self.source_dim = source_dim
        self.target_dim = target_dim
        self.latent_dim = latent_dim
        self.temperature = temperature
        self.sinkhorn_eps = sinkhorn_eps
        self.sinkhorn_iters = sinkhorn_iters

    def forward(self, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, source_dim) -> (v_hat (B, 3), z (B, latent_dim) L2-normalised)."""
        out = self.source_encoder(source)
        return out[:, :3], F.normalize(out[:, 3:], dim=-1)

    def loss(self, source: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """Estimator losses for a batch.

        Args:
            source: (B, source_dim) encoder input (what the actor feeds the estimator).
            target: (B, target_dim) next-step target; its last 3 entries are base lin vel x 2.

        Returns:
            dict with scalar "velocity" (MSE of v_hat against target[:, -3:]), "swap" (swapped
            prediction between z and the target latent) and "total" (their sum).
        """
        vel, z_s = self(source)
        z_t = F.normalize(self.target_encoder(target), dim=-1)
        velocity = F.mse_loss(vel, target[:, -3:])
        swap = swapped_prediction_loss(
            z_s, z_t, self.prototypes, self.temperature, self.sinkhorn_eps, self.sinkhorn_iters
        )
        return {"total": velocity + swap, "velocity": velocity, "swap": swap}

    @torch.no_grad()
    def normalize_prototypes(self) -> None:
        """Project the prototypes back onto the unit sphere (call after each optimiser step)."""
        self.prototypes.copy_(F.normalize(self.prototypes, dim=-1))


# ------------------------------------------------------------------------------------------------
# Actor

# Per variant: the observation roles it reads, the estimator's source role and encoder, and the
# policy head's input ("dual": the two branches of Fig. 3; "one_step": [o_t, v_hat, z];
# "gim": [eta_T, v_hat, z]). EVAL.md, "Variants"; "ppo" is rsl-rl's plain MLPModel on "policy".
_VARIANTS: dict[str, dict] = {
    "gimloco": {"roles": ("one_step", "gim"), "source": "gim", "encoder": "mlp", "head": "dual"},
    "gimloco_no_gim_input": {
        "roles": ("one_step", "gim"),
        "source": "gim",
        "encoder": "mlp",
        "head": "one_step",
    },
    "gimloco_no_onestep": {"roles": ("gim",), "source": "gim", "encoder": "mlp", "head": "gim"},
    "himloco": {"roles": ("one_step", "history"), "source": "history", "encoder": "mlp", "head": "one_step"},
    "himloco_tcn": {
        "roles": ("one_step", "history"),
        "source": "history",
        "encoder": "tcn",
        "head": "one_step",
    },
}
_HEAD_MODES = {"dual": 0, "one_step": 1, "gim": 2}


class _LatentMixin:
    """The policy head's input from the concatenated observation and the estimator's outputs.

    Shared by the actor and its export module (TorchScript compiles it from either), so training
    and deployment build the latent with the same code. Needs the attributes `head_mode`,
    `one_step_start/_end`, `gim_start/_end`, `one_step_branch`, `gim_branch`.
    """

    def _combine(self, x: torch.Tensor, vel: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """x (B, obs_dim) concatenated groups, vel (B, 3), z (B, D) -> (B, head input)."""
        if self.head_mode == 0:
            one_step = torch.cat([x[:, self.one_step_start : self.one_step_end], vel, z], dim=-1)
            gim = x[:, self.gim_start : self.gim_end]
            return torch.cat([self.one_step_branch(one_step), self.gim_branch(gim)], dim=-1)
        if self.head_mode == 1:
            return torch.cat([x[:, self.one_step_start : self.one_step_end], vel, z], dim=-1)
        return torch.cat([x[:, self.gim_start : self.gim_end], vel, z], dim=-1)


class GIMActor(_LatentMixin, MLPModel):
    """rsl-rl actor for GIMloco and its baselines: estimator + (dual-branch) policy MLP.

    Variants (estimator input / policy head input), EVAL.md:

    | variant              | obs groups read     | estimator     | head input                         |
    |----------------------|---------------------|---------------|------------------------------------|
    | gimloco              | one_step, gim       | MLP on eta_T  | [A([o_t, v_hat, z]), B(eta_T)]     |
    | gimloco_no_gim_input | one_step, gim       | MLP on eta_T  | [o_t, v_hat, z]                    |
    | gimloco_no_onestep   | gim                 | MLP on eta_T  | [eta_T, v_hat, z]                  |
    | himloco              | one_step, history   | MLP on hist.  | [o_t, v_hat, z]                    |
    | himloco_tcn          | one_step, history   | TCN on hist.  | [o_t, v_hat, z]                    |

    Layer sizes (defaults) and why:
    - head `self.mlp` (MLPModel's): hidden_dims 512-256-128 ELU -> 12, HIMloco's actor, kept as
      the paper keeps all HIMloco hyperparameters.
    - branch A (gimloco): [o_t, v_hat, z] 45 + 3 + 16 = 64 -> 128 ELU; branch B: eta_T 450 -> 256
      -> 128 ELU. The paper gives no sizes for Fig. 3; both branches end at 128 features so that
      neither input dominates the concatenation by width (eta_T is 7x larger and on a different
      scale, which is why Fig. 3 separates them), and B takes two steps to compress 450 values.
      The head then reads 256 features.
    - estimator: HIMloco's 128-64 MLPs, latent 16, 32 prototypes (see `Estimator`).

    The estimator is `self.estimator`. Its outputs enter the policy detached (computed under
    no_grad), so PPO gradients never reach it: train it with `self.estimator.loss(
    self.estimator_source(obs), obs["estimator_target"])` and its own optimiser, and give PPO's
    optimiser `policy_parameters()` (an optimiser over all of `parameters()` would apply its own
    step to the estimator whenever the estimator's gradients are still in `.grad`).

    Observation normalisation (off by default; HIMloco's inputs are pre-scaled): when on, MLPModel's
    normaliser runs over the concatenation of the read groups (in obs_groups order) and every part
    (one-step obs, eta_T, history) is taken from the normalised vector; `estimator_source` returns
    the estimator's input normalised the same way.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        variant: str = "gimloco",
        one_step_group: str = "policy",
        gim_group: str = "gim",
        history_group: str = "history",
        one_step_branch_dims: tuple[int, ...] | list[int] = (128,),
        gim_branch_dims: tuple[int, ...] | list[int] = (256, 128),
        estimator_cfg: dict | None = None,
    ) -> None:
        """Args as MLPModel's, plus:

        variant: one of the table above.
        one_step_group, gim_group, history_group: names of the env's groups for o_t (45), eta_T
            (450) and the stacked history (L x 45, newest first).
        one_step_branch_dims, gim_branch_dims: layer sizes of branches A and B ("gimloco" only).
        estimator_cfg: keyword arguments of `Estimator` other than source_dim and source, which the
            variant sets (num_obs and history_length are derived from the groups for the TCN).
        """
        if variant not in _VARIANTS:
            raise ValueError(f"GIMActor: unknown variant {variant!r}; expected one of {list(_VARIANTS)}")
        spec = _VARIANTS[variant]
        role_group = {"one_step": one_step_group, "gim": gim_group, "history": history_group}
        expected = [role_group[role] for role in spec["roles"]]
        given = list(obs_groups[obs_set])
        if sorted(given) != sorted(expected):
            raise ValueError(
                f"GIMActor variant {variant!r} reads exactly the observation groups {expected} (any order); "
                f"obs_groups[{obs_set!r}] = {given}"
            )
        for group in given:
            if group not in obs.keys() or obs[group].dim() != 2:
                raise ValueError(f"GIMActor: observation group {group!r} missing or not of shape (N, dim)")

        # Where each group sits in the concatenated input (the layout of the exported policy's "obs").
        self.group_slices: dict[str, tuple[int, int]] = {}
        offset = 0
        for group in given:
            self.group_slices[group] = (offset, offset + obs[group].shape[-1])
            offset += obs[group].shape[-1]
        none = (0, 0)
        self.one_step_start, self.one_step_end = self.group_slices.get(one_step_group, none)
        self.gim_start, self.gim_end = self.group_slices.get(gim_group, none)
        self.source_group = role_group[spec["source"]]
        self.source_start, self.source_end = self.group_slices[self.source_group]
        self.variant = variant
        self.head_mode = _HEAD_MODES[spec["head"]]

        estimator_cfg = dict(estimator_cfg or {})
        for key in ("source_dim", "source"):
            if key in estimator_cfg:
                raise ValueError(f"GIMActor: estimator_cfg must not set {key!r}; the variant decides it")
        estimator_cfg.setdefault("activation", activation)
        if spec["encoder"] == "tcn":
            estimator_cfg.setdefault("num_obs", obs[one_step_group].shape[-1])
        estimator = Estimator(self.source_end - self.source_start, source=spec["encoder"], **estimator_cfg)
        estimates = 3 + estimator.latent_dim
        if self.head_mode == 0:
            one_step_branch = _branch(
                self.one_step_end - self.one_step_start + estimates, one_step_branch_dims, activation
            )
            gim_branch = _branch(self.gim_end - self.gim_start, gim_branch_dims, activation)
            self._head_input_dim = one_step_branch_dims[-1] + gim_branch_dims[-1]
        else:
            one_step_branch, gim_branch = nn.Identity(), nn.Identity()
            part = (
                (self.one_step_end - self.one_step_start)
                if self.head_mode == 1
                else (self.gim_end - self.gim_start)
            )
            self._head_input_dim = part + estimates

        # MLPModel builds the head self.mlp on _get_latent_dim() inputs, the normaliser, the distribution.
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        self.estimator = estimator
        self.one_step_branch = one_step_branch
        self.gim_branch = gim_branch

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """The head's input (N, head input dim); the estimator runs without gradient."""
        x = super().get_latent(obs)  # read groups concatenated in obs_groups order, normalised
        with torch.no_grad():
            vel, z = self.estimator(x[:, self.source_start : self.source_end])
        return self._combine(x, vel, z)

    def _get_latent_dim(self) -> int:
        return self._head_input_dim

    def estimator_source(self, obs: TensorDict) -> torch.Tensor:
        """The estimator's input (N, source_dim) exactly as the policy feeds it (normalised if on)."""
        if not self.obs_normalization:
            return obs[self.source_group]
        return super().get_latent(obs)[:, self.source_start : self.source_end]

    def estimate(self, obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """(v_hat (N, 3), z (N, D)) the policy sees, without gradient (for logging and evaluation)."""
        with torch.no_grad():
            return self.estimator(self.estimator_source(obs))

    def policy_parameters(self) -> list[nn.Parameter]:
        """Every parameter except the estimator's: what PPO's optimiser should update."""
        return [p for name, p in self.named_parameters() if not name.startswith("estimator.")]

    def as_jit(self) -> nn.Module:
        """TorchScript-compatible deterministic policy (see `_ExportedGIMPolicy`)."""
        return _ExportedGIMPolicy(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        """ONNX-exportable deterministic policy (see `_ExportedGIMPolicy`)."""
        return _ExportedGIMPolicy(self, verbose)


class _ExportedGIMPolicy(_LatentMixin, nn.Module):
    """Deployable GIMActor: normaliser + estimator + branches + head -> mean action.

    One input "obs" (B, obs_dim): the actor's observation groups concatenated in obs_groups order,
    with `group_slices[name] = (start, end)` giving the layout (e.g. gimloco: policy 0:45,
    gim 45:495). One output "actions" (B, num_actions), the distribution's deterministic output.

    The GIM update itself is not part of this graph: eta_T is an input, computed on the robot by the
    GIM recursion (GIM.md, kernels/gim.py) from the same one-step observations with the same
    matrices and window as in training; likewise the stacked history for the HIMloco variants.
    """

    def __init__(self, model: GIMActor, verbose: bool = False) -> None:
        super().__init__()
        self.verbose = verbose
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.estimator = copy.deepcopy(model.estimator)
        self.one_step_branch = copy.deepcopy(model.one_step_branch)
        self.gim_branch = copy.deepcopy(model.gim_branch)
        self.mlp = copy.deepcopy(model.mlp)
        if model.distribution is not None:
            self.deterministic_output = model.distribution.as_deterministic_output_module()
        else:
            self.deterministic_output = nn.Identity()
        self.variant = model.variant
        self.obs_groups = list(model.obs_groups)
        self.group_slices = dict(model.group_slices)
        self.input_size = model.obs_dim
        self.head_mode = model.head_mode
        self.one_step_start, self.one_step_end = model.one_step_start, model.one_step_end
        self.gim_start, self.gim_end = model.gim_start, model.gim_end
        self.source_start, self.source_end = model.source_start, model.source_end
        self.input_names = ["obs"]
        self.output_names = ["actions"]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) concatenated observation groups -> (B, num_actions) mean action."""
        x = self.obs_normalizer(x)
        vel, z = self.estimator(x[:, self.source_start : self.source_end])
        return self.deterministic_output(self.mlp(self._combine(x, vel, z)))

    def get_dummy_inputs(self) -> tuple[torch.Tensor]:
        """Representative input for ONNX tracing: one zero observation."""
        return (torch.zeros(1, self.input_size),)

    @torch.jit.export
    def reset(self) -> None:
        """No recurrent state (kept for rsl-rl's exported-policy interface)."""
        pass
