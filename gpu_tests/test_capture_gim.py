"""GIMObserver.update captured in a CUDA graph replays exactly like eager launches."""

import numpy as np
import torch
import warp as wp

from kernels.gim import GIMObserver
from tests.test_gim import _random_obs, run_observer


def test_update_in_cuda_graph(device):
    ys = _random_obs(np.random.default_rng(2), 12, 64, 45)
    _, eager = run_observer(ys, device, window=6)
    ob = GIMObserver(64, 45, window=6, device=device)
    buf = torch.zeros((64, 45), device=wp.device_to_torch(ob.device))
    with wp.ScopedCapture(device=ob.device) as cap:
        ob.update(buf)
    states = []
    for t in range(12):
        buf.copy_(torch.from_numpy(ys[t]))
        wp.capture_launch(cap.graph)
        states.append(ob.state.cpu().numpy().copy())
    assert np.array_equal(np.stack(states), eager)


def test_tiled_kernel_matches_generic_on_cuda(device):
    """The CUDA default (tiled state store, TILE_BLOCK threads) and a 64-thread block, bit for bit
    against the generic kernel, with the last block partly past the 37 x 45 rows."""
    from kernels.gim_update import TILE_BLOCK
    from tests.test_gim import _compare_with_generic

    for block_dim in (TILE_BLOCK, 64):
        _compare_with_generic(device, 37, 10, 6, "hold", steps=16, channels=45, block_dim=block_dim)
