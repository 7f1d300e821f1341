"""GIMPPO's sync-free update on CUDA (its fused Adam differs from the CPU kernel: it reads a
float32 learning-rate tensor), fresh and after a resume from a checkpoint of rsl-rl's optimiser,
and its minibatch step replayed as a CUDA graph against the same step launched eagerly."""

import pytest
import torch

from gimwarp.train_config import set_tf32
from tests.test_ppo_update import _train, params_after_updates, run_update_on


def test_sync_free_update_on_cuda(device):
    run_update_on(device)


def test_graph_replayed_update_matches_the_eager_one(device):
    eager = params_after_updates(device, cuda_graph=False)
    replayed = params_after_updates(device, cuda_graph=True)
    assert not torch.equal(
        eager, params_after_updates("cpu", cuda_graph=False).to(device)
    )  # sanity: device math
    torch.testing.assert_close(replayed, eager, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("tf32", [False, True])
def test_graph_replay_on_new_observations_each_step(device, tf32):
    """As training runs it: a new observation every rollout step, the learning-rate schedule on
    (the graph test above acts on one fixed observation). The stored policy and the update's
    rerun of it agree before the first step (Loss/kl_rollout; a mismatch would read as a too-large
    step and hold the learning rate at its floor), and the replayed update follows the eager one:
    the same schedule, its KL, and the parameters."""
    before = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    try:
        set_tf32(tf32)
        runs = {
            graph: _train("gimloco", device_lr=True, iterations=6, device=device, cuda_graph=graph)
            for graph in (False, True)
        }
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = before
    (eager_losses, eager_lrs, eager_params, _), (losses, lrs, params, ppo) = runs[False], runs[True]
    assert ppo.cuda_graph and ppo._graph is not None
    for loss in eager_losses + losses:
        assert loss["kl_rollout"] < 1e-6, loss["kl_rollout"]
    assert lrs == eager_lrs
    for ref, got in zip(eager_losses, losses, strict=True):
        assert got["kl_mean"] == pytest.approx(ref["kl_mean"], rel=1e-3, abs=1e-7)
    torch.testing.assert_close(params, eager_params, rtol=1e-4, atol=1e-5)


def test_graph_replay_with_a_scaled_estimator_rate(device):
    """estimator.learning_rate_scale: the estimator's rate tensor is refreshed from PPO's inside the
    captured step; the replay must follow the eager update as with the recipe's shared rate."""
    runs = [
        _train(
            "gimloco",
            device_lr=True,
            iterations=6,
            device=device,
            cuda_graph=graph,
            estimator_learning_rate_scale=0.1,
        )
        for graph in (False, True)
    ]
    (_, eager_lrs, eager_params, _), (_, lrs, params, ppo) = runs
    assert ppo.cuda_graph and ppo._graph is not None
    assert lrs == eager_lrs
    torch.testing.assert_close(params, eager_params, rtol=1e-4, atol=1e-5)
