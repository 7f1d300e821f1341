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
