"""PPO on rsl-rl, adapted to an env whose observations are zero-copy views.

rsl-rl's PPO.act keeps a reference to the observation TensorDict and copies it into the rollout
storage only after env.step; gimwarp's env overwrites those views in place during the step, so the
stored observation would be the next one. `act` here takes the snapshot first: one device copy of
the observation groups per step, the copy the storage makes anyway.
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO as RslPPO
from tensordict import TensorDict


class PPO(RslPPO):
    """rsl-rl PPO that snapshots the observations it is given before the env overwrites them."""

    def act(self, obs: TensorDict) -> torch.Tensor:
        return super().act(obs.clone())
