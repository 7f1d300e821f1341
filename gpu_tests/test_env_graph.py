"""The graph-captured env step on CUDA follows the same trajectory as eager launches."""

import torch

from gimwarp.env import Go2Env
from tests.test_env import small_cfg


def test_graph_step_matches_eager_step(device):
    envs = [Go2Env(small_cfg(64, seed=5), device=device) for _ in range(2)]
    envs[1].use_graph = False
    gen = torch.Generator(device="cuda").manual_seed(0)
    # Few steps: MuJoCo Warp fills contact slots with atomics, so the solver's summation order (and
    # the last bits) can differ between two runs, and random actions amplify that over time.
    for _ in range(4):
        a = torch.rand((64, 12), generator=gen, device="cuda") * 2 - 1
        (obs_g, rew_g, done_g, _), (obs_e, rew_e, done_e, _) = (env.step(a) for env in envs)
        torch.testing.assert_close(obs_g["critic"], obs_e["critic"], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(obs_g["gim"], obs_e["gim"], atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(rew_g, rew_e, atol=1e-5, rtol=1e-4)
        assert torch.equal(done_g, done_e)
    assert envs[0].graphs is not None and envs[1].graphs is None
