"""The graph-captured env step on CUDA follows the same trajectory as eager launches."""

import torch

from gimwarp.env import Go2Env
from tests.test_env import small_cfg


def test_graph_step_matches_eager_step(device):
    envs = [Go2Env(small_cfg(64, seed=5), device=device) for _ in range(2)]
    envs[1].use_graph = False
    gen = torch.Generator(device="cuda").manual_seed(0)
    for _ in range(30):
        a = torch.rand((64, 12), generator=gen, device="cuda") * 2 - 1
        outs = [env.step(a) for env in envs]
    assert envs[0].graph is not None and envs[1].graph is None
    (obs_g, rew_g, _, _), (obs_e, rew_e, _, _) = outs
    # MuJoCo Warp's contact slots are filled by atomics, so solver order (and the last bits) may differ.
    torch.testing.assert_close(obs_g["critic"], obs_e["critic"], atol=2e-3, rtol=1e-3)
    torch.testing.assert_close(rew_g, rew_e, atol=1e-4, rtol=1e-3)
    assert torch.isfinite(obs_g["gim"]).all()
