"""PPO on rsl-rl with the GIM / HIMloco estimator trained beside it, for zero-copy observations.

Two changes to rsl-rl's PPO, both by extension (no fork):
- Observation snapshots. rsl-rl's PPO.act keeps a reference to the observation TensorDict and
  copies it into the rollout storage only after env.step; gimwarp's env overwrites those views in
  place during the step, so `act` snapshots them first (the one copy the storage makes anyway).
  The snapshot's "estimator_target" group is then replaced by the NEXT step's target (computed by
  the env before any reset, so a reset env's target is its pre-reset state), so every stored
  transition carries what its estimator regresses onto.
- The estimator. When the actor has one (gimwarp.models.GIMActor), it is trained once per PPO
  minibatch with its own Adam at the current PPO learning rate (velocity MSE + swapped prediction),
  gradient-norm clip 10; its losses and the velocity-estimation error are logged. Its step comes
  before the minibatch's PPO forward, so the ratio and KL that PPO clips and adapts on see the
  policy as it now is (the estimator's v_hat and z feed the actor). HIMloco steps its estimator
  between the KL and the surrogate, after the actor's forward: there a minibatch's ratio misses
  the estimator step it just took.
- No host reads inside the update. rsl-rl's PPO.update reads the device four times per minibatch
  (the adaptive-KL comparison, three loss `.item()`s): 80 waits per iteration, each draining the
  GPU queue, so the CPU's launch time and the GPU's work add up. Here the learning rate is a
  device tensor (float32 on CUDA, float64 on the CPU) that fused Adam reads in place, the KL
  schedule is a `torch.where` on it,
  and the losses are summed on the device and read once at the end. The arithmetic is rsl-rl's
  (the same comparisons, bounds and factors in float64); fused Adam rounds differently from the
  foreach Adam in the last bits (tests/test_ppo_update.py compares the two updates). Recurrent models,
  RND, symmetry and optimisers other than Adam/AdamW keep rsl-rl's own update.
- Optionally (`cuda_graph`), that sync-free minibatch step replays as one CUDA graph: the step is
  a thousand small kernels whose launches, not their work, set the learning time on a GPU. The
  first WARMUP_MINIBATCHES minibatches run eagerly (they create Adam's state and the cuBLAS
  handles), the next is captured; every later one copies its tensors into the captured inputs and
  replays. Off with observation normalisation (its std is a new tensor after each update, which a
  graph would not see) and without the sync-free update (a warning names the reason), and on the
  CPU and with several GPUs (silently: the training config's default is on).
"""

from __future__ import annotations

import itertools
import warnings

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.utils.utils import reduce_gradients_in_buckets
from tensordict import TensorDict

ESTIMATOR_LOGS = ("estimator_velocity", "estimator_swap", "velocity_rmse_per_axis_mps")
"""What GIMPPO._update_estimator returns per minibatch; update() logs their means."""
WARMUP_MINIBATCHES = 3
"""Eager minibatches before the CUDA graph of the minibatch step is captured."""


def _update_distribution(actor, observations: TensorDict) -> None:
    """What rsl-rl's `actor(obs, stochastic_output=True)` does in PPO.update, less the sample it
    draws and never reads: `torch.normal` checks std >= 0 on the host, a device read per minibatch
    that a CUDA graph cannot capture (cudaErrorStreamCaptureUnsupported). Non-recurrent actors only
    (the only ones the sync-free update takes)."""
    actor.distribution.update(actor.mlp(actor.get_latent(observations)))


def _clone_batch(batch):
    """A deep copy of a minibatch (the graph's fixed inputs)."""
    copy = object.__new__(type(batch))
    for name, value in vars(batch).items():
        if isinstance(value, torch.Tensor | TensorDict):
            value = value.clone()
        elif isinstance(value, tuple) and any(isinstance(v, torch.Tensor) for v in value):
            value = tuple(v.clone() if isinstance(v, torch.Tensor) else v for v in value)
        setattr(copy, name, value)
    return copy


def _copy_batch(dst, src) -> bool:
    """Copy src's tensors into dst's in place; False (nothing copied) where a shape differs."""
    pairs = []
    for name, d in vars(dst).items():
        v = getattr(src, name)
        if isinstance(d, tuple):
            pairs += [(a, b) for a, b in zip(d, v, strict=True) if isinstance(a, torch.Tensor)]
        elif isinstance(d, TensorDict):
            pairs += [(d[k], v[k]) for k in d.keys()]
        elif isinstance(d, torch.Tensor):
            pairs.append((d, v))
    if any(a.shape != b.shape for a, b in pairs):
        return False
    for a, b in pairs:
        a.copy_(b)
    return True


def graph_blockers(
    device, multi_gpu: bool, device_lr: bool, normalised: bool, estimator_after_ppo: bool = False
) -> tuple[bool, list[str]]:
    """Whether the graph replay applies to this machine (one CUDA GPU) and the run's config choices
    that rule it out. Where it does not apply it is off without a word (the training config's
    default is on, and a CPU run is normal); a config choice that rules it out is worth naming."""
    applies = torch.device(device).type == "cuda" and not multi_gpu
    blockers = {
        "it needs the sync-free update (device_lr)": not device_lr,
        "observation normalisation's std is a new tensor after each update": normalised,
        "the estimator's steps after PPO's (estimator_after_ppo) are not captured": estimator_after_ppo,
    }
    return applies, [why for why, blocks in blockers.items() if blocks]


class GIMPPO(PPO):
    """rsl-rl PPO + the estimator update (HIMloco's recipe), for gimwarp's env."""

    def __init__(
        self,
        actor,
        critic,
        storage,
        estimator_max_grad_norm: float = 10.0,
        device_lr: bool = True,
        cuda_graph: bool = False,
        estimator_after_ppo: bool = False,
        estimator_learning_rate: float | None = None,
        estimator_learning_rate_scale: float = 1.0,
        **kwargs,
    ):
        super().__init__(actor, critic, storage, **kwargs)
        self.estimator = getattr(self._raw_actor, "estimator", None)
        self.estimator_max_grad_norm = estimator_max_grad_norm
        self.estimator_after_ppo = estimator_after_ppo and self.estimator is not None
        """The estimator's steps after PPO's epochs instead of one before each PPO step (the
        recipe): PPO then sees the rollout's estimator, and its KL only its own step."""
        opt_class = type(self.optimizer)
        # device_lr False keeps rsl-rl's own update loop (kept to compare the two).
        self.device_lr = (
            device_lr
            and opt_class in (torch.optim.Adam, torch.optim.AdamW)
            and not (self.rnd or self.symmetry or self.actor.is_recurrent or self.critic.is_recurrent)
        )
        # The sync-free path's learning rate: a device tensor that fused Adam reads in place and
        # the KL schedule updates; self.learning_rate mirrors it after each update. rsl-rl's path
        # has only the float self.learning_rate. CUDA's fused Adam reads a float32 tensor (a
        # float64 one fails there); the CPU kernel reads it as a double, so float64 keeps the CPU
        # schedule bit-identical to rsl-rl's Python floats.
        lr_dtype = torch.float32 if torch.device(self.device).type == "cuda" else torch.float64
        self._lr = (
            torch.tensor(float(self.learning_rate), dtype=lr_dtype, device=self.device)
            if self.device_lr
            else None
        )
        lr = self._lr if self.device_lr else self.learning_rate
        fused = {"fused": True} if self.device_lr else {}
        # The estimator's rate: PPO's (the recipe), a fixed one, or PPO's times a scale. The
        # sync-free loop gives fused Adam a tensor of its own for the last two (as it reads PPO's);
        # a scaled one is refreshed from PPO's before each estimator step, on the device.
        self._estimator_scale = float(estimator_learning_rate_scale)
        self._estimator_fixed = None if estimator_learning_rate is None else float(estimator_learning_rate)
        self._estimator_lr = None
        if self.device_lr and (self._estimator_fixed is not None or self._estimator_scale != 1.0):
            first = self._estimator_fixed
            if first is None:
                first = self.learning_rate * self._estimator_scale
            self._estimator_lr = torch.tensor(first, dtype=lr_dtype, device=self.device)
        if self.estimator is not None:
            # PPO's optimiser gets the policy's parameters only: the estimator has its own Adam.
            params = itertools.chain(self._raw_actor.policy_parameters(), self._raw_critic.parameters())
            self.optimizer = opt_class(params, lr=lr, **fused)
            self.estimator_optimizer = torch.optim.Adam(
                self.estimator.parameters(), lr=self._estimator_rate(), **fused
            )
        elif self.device_lr:
            params = list(dict.fromkeys(itertools.chain(self.actor.parameters(), self.critic.parameters())))
            self.optimizer = opt_class(params, lr=lr, **fused)
        modules = [*self.actor.modules(), *self.critic.modules()]
        normalised = any(type(m).__name__ == "EmpiricalNormalization" for m in modules)
        applies, reasons = graph_blockers(
            self.device, self.is_multi_gpu, self.device_lr, normalised, self.estimator_after_ppo
        )
        if cuda_graph and applies and reasons:
            warnings.warn(f"ppo.cuda_graph is off for this run: {'; '.join(reasons)}", stacklevel=2)
        self.cuda_graph = cuda_graph and applies and not reasons
        """Replay the sync-free minibatch step as a CUDA graph (see the module docstring)."""
        self._graph: torch.cuda.CUDAGraph | None = None
        self._graph_batch = None
        self._eager_minibatches = 0
        self._sums: dict[str, torch.Tensor] = {}
        if self.cuda_graph:
            self._capturable()

    def _estimator_rate(self):
        """The estimator's learning rate for its next step: its fixed one, PPO's times the scale,
        or PPO's itself (the tensor the sync-free loop adapts in place, or rsl-rl's float)."""
        if self._estimator_fixed is not None:
            return self._estimator_lr if self.device_lr else self._estimator_fixed
        if self._estimator_scale == 1.0:
            return self._lr if self.device_lr else self.learning_rate
        if self.device_lr:
            self._estimator_lr.copy_(self._lr * self._estimator_scale)  # no host read
            return self._estimator_lr
        return self.learning_rate * self._estimator_scale

    def _optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.optimizer] + ([self.estimator_optimizer] if self.estimator is not None else [])

    def _capturable(self) -> None:
        """Adam steps that a CUDA graph may capture (step counters on the device, no host reads)."""
        for opt in self._optimizers():
            for group in opt.param_groups:
                group["capturable"] = True

    def act(self, obs: TensorDict) -> torch.Tensor:
        return super().act(obs.clone())

    def process_env_step(self, obs: TensorDict, rewards, dones, extras) -> None:
        if "estimator_target" in obs.keys():
            # copied into the storage by the parent before the next env.step overwrites it
            self.transition.observations["estimator_target"] = obs["estimator_target"]
        super().process_env_step(obs, rewards, dones, extras)

    def update(self) -> dict[str, float]:
        kl_rollout = None if self.actor.is_recurrent else self._rollout_kl()
        if self.device_lr:
            losses = self._update_on_device()
        elif self.estimator is None:
            losses = super().update()
        else:
            losses = self._update_with_estimator()
        if kl_rollout is not None:
            losses["kl_rollout"] = float(kl_rollout)  # after the update's one host read
        return losses

    def _rollout_kl(self) -> torch.Tensor:
        """KL between the policy the rollout stored and the policy as it is now, on the rollout's
        first minibatch-size share of samples. One forward, no host read. Non-recurrent actors (a
        recurrent one needs the rollout's hidden states).

        Before the update's first step (Loss/kl_rollout) it is zero up to rounding when the
        update sees what the rollout saw (the observations, the estimator, the networks): the
        adaptive schedule reads the KL as the update's own policy change, so a mismatch would be
        taken for a too-large step and hold the learning rate down. After the update
        (Loss/kl_update, sync-free loop) it is how far the update moved the acting policy, its
        estimator's steps included, which the schedule's KL (Loss/kl_mean) leaves out where the
        estimator steps after PPO (estimator_after_ppo)."""
        n = max(1, self.storage.num_envs * self.storage.num_transitions_per_env // self.num_mini_batches)
        with torch.no_grad():
            obs = self.storage.observations.flatten(0, 1)[:n]
            old = tuple(p.flatten(0, 1)[:n] for p in self.storage.distribution_params)
            _update_distribution(self.actor, obs)
            return self.actor.get_kl_divergence(old, self.actor.output_distribution_params).mean()

    def _update_with_estimator(self) -> dict[str, float]:
        """rsl-rl's own update loop, with the estimator step on each of its minibatches."""
        sums: dict[str, torch.Tensor | float] = dict.fromkeys(ESTIMATOR_LOGS, 0.0)
        parent_generator = self.storage.mini_batch_generator
        count = 0

        def with_estimator_step(num_mini_batches, num_epochs=8):
            nonlocal count
            for batch in parent_generator(num_mini_batches, num_epochs):
                if not self.estimator_after_ppo:
                    self._estimator_step(batch.observations, sums)
                    count += 1
                yield batch
            # after PPO's last minibatch, before the parent clears the storage
            if self.estimator_after_ppo:
                count += self._estimator_pass(parent_generator, sums)

        # The parent's update loop stays untouched: its minibatches pass through the estimator step.
        self.storage.mini_batch_generator = with_estimator_step
        try:
            loss_dict = super().update()
        finally:
            del self.storage.mini_batch_generator
        # one host read for all minibatches (the estimator step itself never synchronises)
        loss_dict.update({k: float(v) / max(count, 1) for k, v in sums.items()})
        return loss_dict

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's adaptive schedule (divide by 1.5 above 2 x desired KL, multiply below half of
        it, within [1e-5, 1e-2]) on the device tensor, without reading it."""
        lr = self._lr
        lower = torch.clamp(lr / 1.5, min=1e-5)
        higher = torch.clamp(lr * 1.5, max=1e-2)
        up = (kl_mean < self.desired_kl / 2.0) & (kl_mean > 0.0)
        lr.copy_(torch.where(kl_mean > self.desired_kl * 2.0, lower, torch.where(up, higher, lr)))

    def _update_on_device(self) -> dict[str, float]:
        """The PPO epochs of rsl-rl's update (non-recurrent, no RND / symmetry), with the
        estimator step first on every minibatch (or, estimator_after_ppo, all of its steps after
        PPO's, as many, over a new shuffle), and no host read until the end."""
        if not self._sums:
            zero = torch.zeros((), device=self.device)
            names = ("value", "surrogate", "entropy")
            names += ("kl_mean",) if self.desired_kl is not None and self.schedule == "adaptive" else ()
            names += ESTIMATOR_LOGS if self.estimator is not None else ()
            self._sums = {k: zero.clone() for k in names}
        for v in self._sums.values():
            v.zero_()
        count = 0
        for batch in self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs):
            if self.cuda_graph:
                self._graph_step(batch)
            else:
                self._minibatch_step(batch, self._sums)
            count += 1
        if self.estimator_after_ppo:
            self._estimator_pass(self.storage.mini_batch_generator, self._sums)
        kl_update = self._rollout_kl()  # what this update changed, the estimator's steps included
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        self.storage.clear()
        self.learning_rate = float(self._lr)  # the one host read, for the runner's log
        return {**{k: float(v) / max(count, 1) for k, v in self._sums.items()}, "kl_update": float(kl_update)}

    def _graph_step(self, batch) -> None:
        """One minibatch step: eager during the warm-up, then captured once and replayed."""
        if self._graph is None and self._eager_minibatches < WARMUP_MINIBATCHES:
            self._minibatch_step(batch, self._sums)
            self._eager_minibatches += 1
            return
        if self._graph is None:
            self._graph_batch = _clone_batch(batch)
            # The actor's distribution still holds the last eager step's autograd graph, and with
            # it the parameters' gradient accumulators, made on the default stream: alive into the
            # capture they tie its backward to that stream (cudaErrorStreamCaptureImplicit on the
            # CUDA test). Refreshed without a graph, nothing of the eager steps stays alive.
            with torch.no_grad():
                _update_distribution(self.actor, self._graph_batch.observations)
            self._graph = self._capture(lambda: self._minibatch_step(self._graph_batch, self._sums))
        elif not _copy_batch(self._graph_batch, batch):
            self._minibatch_step(batch, self._sums)  # a minibatch of another size: eager
            return
        self._graph.replay()

    @staticmethod
    def _capture(step) -> torch.cuda.CUDAGraph:
        """A CUDA graph of `step` (recorded, not run: replay it to run it)."""
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            step()
        return graph

    def _minibatch_step(self, batch, sums: dict[str, torch.Tensor]) -> None:
        """The estimator step, then PPO's, on one minibatch; the losses are added to `sums` in
        place. No host reads, and no writes to `batch` (a captured graph's inputs)."""
        if self.estimator is not None and not self.estimator_after_ppo:
            self._estimator_step(batch.observations, sums)
        advantages = batch.advantages
        if self.normalize_advantage_per_mini_batch and advantages.numel() > 1:
            with torch.no_grad():
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        with torch.amp.autocast(
            device_type=torch.device(self.device).type,
            enabled=self.use_mixed_precision,
            dtype=torch.bfloat16,
        ):
            _update_distribution(self.actor, batch.observations)
            log_prob = self.actor.get_output_log_prob(batch.actions)
            values = self.critic(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1])
            entropy = self.actor.output_entropy
            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.no_grad():
                    kl = self.actor.get_kl_divergence(
                        batch.old_distribution_params, self.actor.output_distribution_params
                    )
                    kl_mean = torch.mean(kl)
                    if self.is_multi_gpu:
                        torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                        kl_mean /= self.gpu_world_size
                    sums["kl_mean"] += kl_mean  # the schedule's input, logged as Loss/kl_mean
                    if self.gpu_global_rank == 0:
                        self._adapt_learning_rate(kl_mean)
                    if self.is_multi_gpu:
                        torch.distributed.broadcast(self._lr, src=0)
            advantages = advantages.squeeze(-1)
            ratio = torch.exp(log_prob - batch.old_actions_log_prob.squeeze(-1))
            clipped = torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
            surrogate_loss = torch.max(-advantages * ratio, -advantages * clipped).mean()
            if self.use_clipped_value_loss:
                change = (values - batch.values).clamp(-self.clip_param, self.clip_param)
                value_clipped = batch.values + change
                value_loss = torch.max(
                    (values - batch.returns).pow(2), (value_clipped - batch.returns).pow(2)
                ).mean()
            else:
                value_loss = (batch.returns - values).pow(2).mean()
            entropy_mean = entropy.mean()
            loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean
        self.optimizer.zero_grad()
        loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        sums["value"] += value_loss.detach()
        sums["surrogate"] += surrogate_loss.detach()
        sums["entropy"] += entropy_mean.detach()

    def _estimator_step(self, obs: TensorDict, sums: dict) -> None:
        """One estimator step, its logged losses added to `sums` (tensors in place, or floats)."""
        for key, value in self._update_estimator(obs).items():
            sums[key] += value

    def _estimator_pass(self, generator, sums: dict) -> int:
        """estimator_after_ppo: as many estimator steps as PPO took, over a new shuffle of the
        rollout; returns their count."""
        count = 0
        for batch in generator(self.num_mini_batches, self.num_learning_epochs):
            self._estimator_step(batch.observations, sums)
            count += 1
        return count

    def _update_estimator(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        for group in self.estimator_optimizer.param_groups:
            # rsl-rl's loop adapts the float self.learning_rate; the sync-free one the tensor in place
            group["lr"] = self._estimator_rate()
        losses = self.estimator.loss(self._raw_actor.estimator_source(obs), obs["estimator_target"])
        self.estimator_optimizer.zero_grad()
        losses["total"].backward()
        if self.is_multi_gpu:  # rsl-rl reduces the PPO gradients; the estimator's are ours to reduce
            reduce_gradients_in_buckets(
                self.estimator.parameters(), self.gpu_world_size, self.grad_reduce_bucket_mb
            )
        torch.nn.utils.clip_grad_norm_(self.estimator.parameters(), self.estimator_max_grad_norm)
        self.estimator_optimizer.step()
        # The estimator is a submodule of the actor but not in PPO's optimiser, whose zero_grad
        # leaves these gradients alone: left in place they would join the norm of PPO's
        # clip_grad_norm_(actor.parameters()) (both loops) and shrink the policy's step by an
        # amount set by the estimator's loss. Dropped, they are skipped there.
        self.estimator_optimizer.zero_grad(set_to_none=True)
        self.estimator.normalize_prototypes()
        velocity = losses["velocity"].detach()
        # targets are lin_vel * 2, so sqrt(mse) / 2 is the RMS error of one velocity component in
        # m/s (MSE averages the 3 axes): the error of the velocity vector is sqrt(3) times that
        return {
            "estimator_velocity": velocity,
            "estimator_swap": losses["swap"].detach(),
            "velocity_rmse_per_axis_mps": velocity.sqrt() / 2.0,
        }

    def save(self) -> dict:
        saved = super().save()
        if self.estimator is not None:
            saved["estimator_optimizer_state_dict"] = self.estimator_optimizer.state_dict()
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        result = super().load(loaded_dict, load_cfg, strict)
        if self.estimator is not None and "estimator_optimizer_state_dict" in loaded_dict:
            if load_cfg is None or load_cfg.get("optimizer"):
                self.estimator_optimizer.load_state_dict(loaded_dict["estimator_optimizer_state_dict"])
        if self.device_lr:
            # A loaded state dict brings its own param-group settings: lr (a float from older
            # checkpoints, else a copy of the tensor) and fused / foreach (None from a checkpoint of
            # rsl-rl's own optimiser). Carry the lr value into the one tensor every group shares,
            # and put back fused Adam, whose step counters live on the parameters' device.
            self._lr.fill_(float(self.optimizer.param_groups[0]["lr"]))
            self.learning_rate = float(self._lr)
            for opt in self._optimizers():
                rate = self._estimator_rate() if opt is not self.optimizer else self._lr
                for group in opt.param_groups:
                    group.update(lr=rate, fused=True, foreach=None)
                    for p in group["params"]:
                        state = opt.state.get(p, {})
                        if "step" in state:
                            state["step"] = state["step"].to(device=p.device, dtype=torch.float32)
        if self.cuda_graph:
            # The loaded optimiser state lives in new tensors: capture again, from a new warm-up.
            self._capturable()
            self._graph, self._graph_batch, self._eager_minibatches = None, None, 0
        return result
