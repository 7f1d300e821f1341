"""GIMPPO's sync-free update on CUDA (its fused Adam differs from the CPU kernel: it reads a
float32 learning-rate tensor), fresh and after a resume from a checkpoint of rsl-rl's optimiser,
and its minibatch step replayed as a CUDA graph against the same step launched eagerly."""

import torch

from tests.test_ppo_update import params_after_updates, run_update_on


def test_sync_free_update_on_cuda(device):
    run_update_on(device)


def test_graph_replayed_update_matches_the_eager_one(device):
    eager = params_after_updates(device, cuda_graph=False)
    replayed = params_after_updates(device, cuda_graph=True)
    assert not torch.equal(
        eager, params_after_updates("cpu", cuda_graph=False).to(device)
    )  # sanity: device math
    torch.testing.assert_close(replayed, eager, rtol=1e-5, atol=1e-6)
