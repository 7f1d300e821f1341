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
  gradient-norm clip 10; its losses and the velocity-estimation error are logged.
"""

from __future__ import annotations

import itertools

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.utils.utils import reduce_gradients_in_buckets
from tensordict import TensorDict


class GIMPPO(PPO):
    """rsl-rl PPO + the estimator update (HIMloco's recipe), for gimwarp's env."""

    def __init__(self, actor, critic, storage, estimator_max_grad_norm: float = 10.0, **kwargs):
        super().__init__(actor, critic, storage, **kwargs)
        self.estimator = getattr(self._raw_actor, "estimator", None)
        self.estimator_max_grad_norm = estimator_max_grad_norm
        if self.estimator is not None:
            # PPO's optimiser gets the policy's parameters only: the estimator has its own Adam.
            params = itertools.chain(self._raw_actor.policy_parameters(), self._raw_critic.parameters())
            self.optimizer = type(self.optimizer)(params, lr=self.learning_rate)
            self.estimator_optimizer = torch.optim.Adam(self.estimator.parameters(), lr=self.learning_rate)

    def act(self, obs: TensorDict) -> torch.Tensor:
        return super().act(obs.clone())

    def process_env_step(self, obs: TensorDict, rewards, dones, extras) -> None:
        if "estimator_target" in obs.keys():
            # copied into the storage by the parent before the next env.step overwrites it
            self.transition.observations["estimator_target"] = obs["estimator_target"]
        super().process_env_step(obs, rewards, dones, extras)

    def update(self) -> dict[str, float]:
        if self.estimator is None:
            return super().update()
        sums: dict[str, torch.Tensor | float] = {
            "estimator_velocity": 0.0,
            "estimator_swap": 0.0,
            "velocity_error_mps": 0.0,
        }
        parent_generator = self.storage.mini_batch_generator
        count = 0

        def with_estimator_step(num_mini_batches, num_epochs=8):
            nonlocal count
            for batch in parent_generator(num_mini_batches, num_epochs):
                for key, value in self._update_estimator(batch.observations).items():
                    sums[key] += value
                count += 1
                yield batch

        # The parent's update loop stays untouched: its minibatches pass through the estimator step.
        self.storage.mini_batch_generator = with_estimator_step
        try:
            loss_dict = super().update()
        finally:
            del self.storage.mini_batch_generator
        # one host read for all minibatches (the estimator step itself never synchronises)
        loss_dict.update({k: float(v) / max(count, 1) for k, v in sums.items()})
        return loss_dict

    def _update_estimator(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        for group in self.estimator_optimizer.param_groups:
            group["lr"] = self.learning_rate
        losses = self.estimator.loss(self._raw_actor.estimator_source(obs), obs["estimator_target"])
        self.estimator_optimizer.zero_grad()
        losses["total"].backward()
        if self.is_multi_gpu:  # rsl-rl reduces the PPO gradients; the estimator's are ours to reduce
            reduce_gradients_in_buckets(
                self.estimator.parameters(), self.gpu_world_size, self.grad_reduce_bucket_mb
            )
        torch.nn.utils.clip_grad_norm_(self.estimator.parameters(), self.estimator_max_grad_norm)
        self.estimator_optimizer.step()
        self.estimator.normalize_prototypes()
        velocity = losses["velocity"].detach()
        # targets are lin_vel * 2, so the RMS error in m/s is sqrt(mse) / 2
        return {
            "estimator_velocity": velocity,
            "estimator_swap": losses["swap"].detach(),
            "velocity_error_mps": velocity.sqrt() / 2.0,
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
        return result
