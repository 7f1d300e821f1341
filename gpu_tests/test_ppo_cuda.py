"""GIMPPO's sync-free update on CUDA (its fused Adam differs from the CPU kernel: it reads a
float32 learning-rate tensor), fresh and after a resume from a checkpoint of rsl-rl's optimiser."""

from tests.test_ppo_update import run_update_on


def test_sync_free_update_on_cuda(device):
    run_update_on(device)
