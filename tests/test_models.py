"""Learning models (CPU): Sinkhorn, swapped prediction loss, TCN, estimator, GIMActor, exports.

Tolerances: float32 results against float64 numpy references use rtol 1e-5 (a handful of float32
operations on O(1) values, u = 6e-8 each); exported policies against the torch module use atol
1e-5 on actions of size O(1) (same float32 arithmetic, possibly reordered by the runtime).
"""

import itertools
from types import SimpleNamespace

import numpy as np
import onnxruntime as ort
import pytest
import torch
import torch.nn.functional as F
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import resolve_class
from tensordict import TensorDict
from torch.distributions import Normal

from gimwarp.models import Estimator, GIMActor, TCNEncoder, sinkhorn, swapped_prediction_loss
from gimwarp.train_config import VARIANTS, TrainConfig, rsl_rl_config

N = 8
NUM_ACTIONS = 12
GAUSSIAN = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0}
TCN_HISTORY = 50

# variant -> the actor's obs_groups (the groups it reads)
VARIANT_GROUPS = {
    "gimloco": ["policy", "gim"],
    "gimloco_no_gim_input": ["policy", "gim"],
    "gimloco_no_onestep": ["gim"],
    "himloco": ["policy", "history"],
    "himloco_tcn": ["policy", "history"],
}


def fake_obs(variant: str = "gimloco", seed: int = 0) -> TensorDict:
    """A TensorDict with the env's groups and shapes (the TCN variant gets a 50-step history)."""
    g = torch.Generator().manual_seed(seed)
    steps = TCN_HISTORY if variant == "himloco_tcn" else 6
    sizes = {"policy": 45, "critic": 238, "gim": 450, "history": steps * 45, "estimator_target": 45}
    return TensorDict({k: torch.randn(N, d, generator=g) for k, d in sizes.items()}, batch_size=[N])


def make_actor(variant: str, **kwargs) -> tuple[GIMActor, TensorDict]:
    torch.manual_seed(0)
    obs = fake_obs(variant)
    actor = GIMActor(
        obs,
        {"actor": VARIANT_GROUPS[variant]},
        "actor",
        NUM_ACTIONS,
        distribution_cfg=GAUSSIAN,
        variant=variant,
        **kwargs,
    )
    return actor, obs


def concat(obs: TensorDict, variant: str) -> torch.Tensor:
    return torch.cat([obs[g] for g in VARIANT_GROUPS[variant]], dim=-1)


# ------------------------------------------------------------------------------------------------
# Sinkhorn and the swapped prediction loss


def cosine_scores(batch: int, num_prototypes: int, dim: int = 16, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    z = F.normalize(torch.randn(batch, dim, generator=g), dim=-1)
    p = F.normalize(torch.randn(num_prototypes, dim, generator=g), dim=-1)
    return z @ p.T


def test_sinkhorn_rows_sum_to_one():
    for iters in (1, 3, 10):
        q = sinkhorn(cosine_scores(256, 32), iters=iters)
        assert q.shape == (256, 32)
        assert (q >= 0).all()
        torch.testing.assert_close(q.sum(dim=1), torch.ones(256), rtol=0, atol=1e-5)


def test_sinkhorn_balances_prototypes():
    """Max relative deviation of a prototype's mass from B/K, for cosine scores (B=256, K=32, D=16).

    A plain row softmax at eps 0.05 (no balancing) leaves it at 0.76; Sinkhorn shrinks it with each
    iteration (measured 0.74, 0.38, 0.018, 2e-5 at 1, 3, 10, 30 iterations). Asserted: strictly
    decreasing, < 0.5 and < 0.6 x the softmax's at HIMloco's 3 iterations, < 1e-3 at 30.
    """
    scores = cosine_scores(256, 32)
    target = 256 / 32

    def deviation(q):
        return ((q.sum(dim=0) - target).abs().max() / target).item()

    softmax = deviation(torch.softmax(scores / 0.05, dim=1))
    devs = [deviation(sinkhorn(scores, eps=0.05, iters=i)) for i in (1, 3, 10, 30)]
    assert all(a > b for a, b in itertools.pairwise(devs)), devs
    assert devs[1] < 0.5 and devs[1] < 0.6 * softmax, (devs, softmax)
    assert devs[-1] < 1e-3, devs


def test_sinkhorn_has_no_gradient():
    scores = cosine_scores(16, 4).requires_grad_(True)
    q = sinkhorn(scores)
    assert not q.requires_grad and q.grad_fn is None
    with pytest.raises(ValueError, match="iters"):
        sinkhorn(scores, iters=0)


def numpy_sinkhorn(scores: np.ndarray, eps: float, iters: int) -> np.ndarray:
    """SwAV's formulation, on the (K, B) transpose: prototypes as rows."""
    q = np.exp(scores / eps).T
    q /= q.sum()
    k, b = q.shape
    for _ in range(iters):
        q /= q.sum(axis=1, keepdims=True) * k
        q /= q.sum(axis=0, keepdims=True) * b
    return (q * b).T


def numpy_log_softmax(x: np.ndarray) -> np.ndarray:
    x = x - x.max(axis=1, keepdims=True)
    return x - np.log(np.exp(x).sum(axis=1, keepdims=True))


@pytest.mark.parametrize(("temperature", "eps", "iters"), [(3.0, 0.05, 3), (0.5, 0.3, 1), (1.0, 1.0, 5)])
def test_swapped_loss_matches_hand_computation(temperature, eps, iters):
    """B=2, K=3, D=2: angles on the unit circle, unnormalised prototypes."""
    z_s = np.array([[np.cos(0.3), np.sin(0.3)], [np.cos(2.0), np.sin(2.0)]])
    z_t = np.array([[np.cos(0.5), np.sin(0.5)], [np.cos(-1.0), np.sin(-1.0)]])
    protos = np.array([[2.0, 0.0], [0.0, 0.5], [-1.0, -1.0]])
    p = protos / np.linalg.norm(protos, axis=1, keepdims=True)
    s_s, s_t = z_s @ p.T, z_t @ p.T
    q_s, q_t = numpy_sinkhorn(s_s, eps, iters), numpy_sinkhorn(s_t, eps, iters)
    # RECIPE.md: swap = -0.5 * mean(q_s * log softmax(score_t / T) + q_t * log softmax(score_s / T)),
    # the mean over all B x K elements
    terms = q_s * numpy_log_softmax(s_t / temperature) + q_t * numpy_log_softmax(s_s / temperature)
    expected = -0.5 * sum(terms[b, k] for b in range(2) for k in range(3)) / 6

    t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
    got = swapped_prediction_loss(t(z_s), t(z_t), t(protos), temperature, eps, iters)
    np.testing.assert_allclose(got.item(), expected, rtol=1e-5)
    np.testing.assert_allclose(sinkhorn(t(s_s), eps, iters).numpy(), q_s, rtol=1e-5, atol=1e-7)


def test_swapped_loss_is_symmetric():
    g = torch.Generator().manual_seed(1)
    z_s = F.normalize(torch.randn(64, 16, generator=g), dim=-1)
    z_t = F.normalize(torch.randn(64, 16, generator=g), dim=-1)
    protos = torch.randn(32, 16, generator=g)
    a = swapped_prediction_loss(z_s, z_t, protos)
    b = swapped_prediction_loss(z_t, z_s, protos)
    torch.testing.assert_close(a, b, rtol=1e-6, atol=0)


# ------------------------------------------------------------------------------------------------
# Estimator


@pytest.fixture
def one_thread():
    """Small-matrix training on one torch thread: on a loaded 2-core machine two threads thrashed
    (measured 1 s alone vs 60 s beside other jobs for the same 300 steps)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_estimator_learns_a_velocity_map(one_thread):
    """Velocity = a fixed random, mildly nonlinear map of a 450-d source; MSE must fall >= 10x
    (measured 1.17 -> 0.012 in 200 Adam steps of 128 samples, about 0.5 s)."""
    torch.manual_seed(0)
    w = torch.randn(450, 3) / 450**0.5
    u = torch.randn(450, 3) / 450**0.5

    def batch(size=128):
        x = torch.randn(size, 450)
        vel = x @ w + 0.3 * torch.tanh(x @ u)
        target = torch.cat([torch.randn(size, 42) * 0.1 + vel.repeat(1, 14), vel], dim=-1)
        return x, target

    est = Estimator(450)
    opt = torch.optim.Adam(est.parameters(), lr=1e-3)
    x_val, t_val = batch(1024)
    with torch.no_grad():
        start = est.loss(x_val, t_val)["velocity"].item()
    for _ in range(200):
        losses = est.loss(*batch())
        opt.zero_grad()
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(est.parameters(), 10.0)
        opt.step()
        est.normalize_prototypes()
        assert torch.isfinite(losses["swap"])
    with torch.no_grad():
        end = est.loss(x_val, t_val)
    assert end["velocity"].item() * 10 <= start, (start, end["velocity"].item())
    assert torch.isfinite(end["swap"]) and torch.isfinite(end["total"])
    torch.testing.assert_close(end["total"], end["velocity"] + end["swap"])
    torch.testing.assert_close(est.prototypes.norm(dim=-1), torch.ones(32))


def test_estimator_outputs():
    est = Estimator(270)
    vel, z = est(torch.randn(5, 270))
    assert vel.shape == (5, 3) and z.shape == (5, 16)
    torch.testing.assert_close(z.norm(dim=-1), torch.ones(5))
    with pytest.raises(ValueError, match="source"):
        Estimator(270, source="rnn")
    with pytest.raises(ValueError, match="multiple"):
        Estimator(271, source="tcn")


# ------------------------------------------------------------------------------------------------
# TCN


def test_tcn_shape_and_gradient():
    tcn = TCNEncoder(45, TCN_HISTORY, 19)
    x = torch.randn(4, TCN_HISTORY * 45, requires_grad=True)
    out = tcn(x)
    assert out.shape == (4, 19)
    out.square().sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    for name, p in tcn.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_tcn_reads_the_newest_steps():
    """Default stack, 50 steps: 48 are read; the 2 oldest (the end of the newest-first input) are not."""
    tcn = TCNEncoder(45, TCN_HISTORY, 19)
    assert tcn.used_length == 48
    x = torch.randn(2, TCN_HISTORY, 45)
    base = tcn(x.flatten(1))
    newest, oldest = x.clone(), x.clone()
    newest[:, 0] += 1.0
    oldest[:, -2:] += 1.0
    assert (tcn(newest.flatten(1)) - base).abs().max() > 1e-4
    torch.testing.assert_close(tcn(oldest.flatten(1)), base)


def test_tcn_rejects_short_history():
    TCNEncoder(45, 40, 19)  # the shortest the default stack accepts: 40 -> 9 -> 5 -> 1
    with pytest.raises(ValueError, match=r"too short.*minimum 40"):
        TCNEncoder(45, 39, 19)
    with pytest.raises(ValueError, match="too short"):
        Estimator(6 * 45, source="tcn")


# ------------------------------------------------------------------------------------------------
# GIMActor


@pytest.mark.parametrize("variant", list(VARIANT_GROUPS))
def test_actor_forward_sample_log_prob(variant):
    actor, obs = make_actor(variant)
    mean = actor(obs)
    assert mean.shape == (N, NUM_ACTIONS)
    sample = actor(obs, stochastic_output=True)
    assert sample.shape == (N, NUM_ACTIONS)
    assert not torch.allclose(sample, mean)
    torch.testing.assert_close(actor.output_mean, mean)
    assert actor.get_output_log_prob(sample).shape == (N,)
    assert actor.output_entropy.shape == (N,)
    assert actor.output_std.shape == (N, NUM_ACTIONS)
    actor.update_normalization(obs)  # no-op with normalisation off, must not fail
    vel, z = actor.estimate(obs)
    assert vel.shape == (N, 3) and z.shape == (N, 16)


def reference_estimates(actor, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """HIMloco's estimator read by hand: of the source encoder's output, the first 3 entries are
    v_hat and the rest, scaled to unit length, is z."""
    out = actor.estimator.source_encoder(source)
    return out[:, :3], out[:, 3:] / out[:, 3:].norm(dim=-1, keepdim=True)


def reference_mean(actor, variant: str, part: dict[str, torch.Tensor]):
    """The action mean per docs/EVAL.md's variants table (Fig. 3 for gimloco), from the actor's
    submodules, with the concatenations done here. part: group name -> what the actor sees of it.

    Returns (mean, estimator source, (v_hat, z)); the last two are None for "ppo"."""
    o_t, eta, history = part.get("policy"), part.get("gim"), part.get("history")
    if variant == "ppo":
        return actor.mlp(o_t), None, None
    source = history if variant in ("himloco", "himloco_tcn") else eta
    v_hat, z = reference_estimates(actor, source)
    if variant == "gimloco":
        head = torch.cat(
            [actor.one_step_branch(torch.cat([o_t, v_hat, z], dim=-1)), actor.gim_branch(eta)], dim=-1
        )
    elif variant == "gimloco_no_onestep":
        head = torch.cat([eta, v_hat, z], dim=-1)
    else:  # gimloco_no_gim_input, himloco, himloco_tcn
        head = torch.cat([o_t, v_hat, z], dim=-1)
    return actor.mlp(head), source, (v_hat, z)


@pytest.mark.parametrize("normalize", [False, True], ids=["raw", "normalised"])
@pytest.mark.parametrize("reverse", [False, True], ids=["config_order", "reversed_groups"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_actor_output_rebuilt_from_its_parts(variant, reverse, normalize):
    """The actor rsl-rl builds from rsl_rl_config (as the runner does) against `reference_mean`:
    deterministic output, distribution (log_prob, entropy) and estimates. Reversed group order and
    observation normalisation check that each part is read from the right place of the normalised
    concatenation; the estimator's outputs must enter the policy detached (GIMActor's docstring)."""
    rcfg = rsl_rl_config(TrainConfig(variant=variant))
    groups = list(rcfg["obs_groups"]["actor"])
    if reverse:
        groups.reverse()
    obs = fake_obs(variant)
    if normalize:
        # Offset and scale so that normalising changes every input by O(1), not by a few percent.
        obs = obs.apply(lambda t: 2.0 * t + 0.5)
    actor_class, actor_cfg = resolve_class(rcfg["actor"])
    torch.manual_seed(0)
    actor = actor_class(
        obs, {"actor": groups}, "actor", NUM_ACTIONS, obs_normalization=normalize, **actor_cfg
    )
    actor.update_normalization(obs)  # a no-op when off
    # Distinct per-action stds, so that a wrong std (or std taken as variance) shows in log_prob.
    std = torch.linspace(0.3, 1.7, NUM_ACTIONS)
    with torch.no_grad():
        actor.distribution.std_param.copy_(std)

    x = torch.cat([obs[g] for g in groups], dim=-1)
    if normalize:
        x = actor.obs_normalizer(x)
        assert (x - torch.cat([obs[g] for g in groups], dim=-1)).abs().mean() > 0.5
    part = dict(zip(groups, torch.split(x, [obs[g].shape[-1] for g in groups], dim=-1), strict=True))
    expected, source, estimates = reference_mean(actor, variant, part)

    # Same float32 operations on the same values; z's normalisation may round differently.
    close = {"rtol": 1e-5, "atol": 1e-6}
    mean = actor(obs)
    torch.testing.assert_close(mean, expected, **close)
    sample = actor(obs, stochastic_output=True)
    assert not torch.allclose(sample, expected)
    reference = Normal(expected, std.expand(N, NUM_ACTIONS))
    torch.testing.assert_close(actor.output_mean, expected, **close)
    torch.testing.assert_close(actor.output_std, std.expand(N, NUM_ACTIONS))
    torch.testing.assert_close(actor.get_output_log_prob(sample), reference.log_prob(sample).sum(-1), **close)
    torch.testing.assert_close(actor.output_entropy, reference.entropy().sum(-1), **close)
    if variant == "ppo":
        return

    torch.testing.assert_close(actor.estimator_source(obs), source)
    for got, want in zip(actor.estimate(obs), estimates, strict=True):
        torch.testing.assert_close(got, want, **close)
    # Detached: the policy's output has no path back to the estimator; the reference, built
    # without detaching, has one (so this check can fail).
    encoder = list(actor.estimator.source_encoder.parameters())
    assert all(g is None for g in torch.autograd.grad(mean.sum(), encoder, allow_unused=True))
    assert any(g.abs().sum() > 0 for g in torch.autograd.grad(expected.sum(), encoder))


def test_actor_layer_sizes():
    actor, _ = make_actor("gimloco")
    linears = lambda m: [(l.in_features, l.out_features) for l in m if isinstance(l, torch.nn.Linear)]  # noqa: E731
    assert linears(actor.one_step_branch) == [(64, 128)]
    assert linears(actor.gim_branch) == [(450, 256), (256, 128)]
    assert linears(actor.mlp) == [(256, 512), (512, 256), (256, 128), (128, 12)]
    assert linears(actor.estimator.source_encoder) == [(450, 128), (128, 64), (64, 19)]
    assert linears(actor.estimator.target_encoder) == [(45, 128), (128, 64), (64, 16)]
    assert actor.estimator.prototypes.shape == (32, 16)
    assert actor.group_slices == {"policy": (0, 45), "gim": (45, 495)}
    assert linears(make_actor("gimloco_no_onestep")[0].mlp)[0] == (450 + 19, 512)
    assert linears(make_actor("himloco")[0].estimator.source_encoder)[0] == (270, 128)


def has_parameters(module: torch.nn.Module) -> bool:
    return any(True for _ in module.parameters())


@pytest.mark.parametrize("variant", list(VARIANT_GROUPS))
def test_ppo_gradients_do_not_reach_the_estimator(variant):
    actor, obs = make_actor(variant)
    # Only gimloco's dual head has trainable branches (EVAL.md); elsewhere they are pass-throughs,
    # so a gradient check over them would check nothing and is not made.
    branches = [actor.one_step_branch, actor.gim_branch]
    assert [has_parameters(b) for b in branches] == [variant == "gimloco"] * 2
    trained = [actor.mlp] + [b for b in branches if has_parameters(b)]

    # The estimator must feed the policy (else "no gradient reaches it" would hold vacuously):
    # moving its velocity output moves the action.
    with torch.no_grad():
        before = actor(obs)
        last = [m for m in actor.estimator.source_encoder.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias[:3] += 1.0
        moved = actor(obs)
        last.bias[:3] -= 1.0
    assert (moved - before).abs().max() > 1e-4

    sample = actor(obs, stochastic_output=True)
    actor(obs, stochastic_output=True)  # PPO's update re-evaluates the distribution
    loss = (
        -actor.get_output_log_prob(sample).mean()
        - 0.01 * actor.output_entropy.mean()
        + actor(obs).square().mean()
    )
    loss.backward()
    # None, not merely zero: a zero .grad would still let an optimiser over all parameters move the
    # estimator (Adam's momentum, weight decay); the estimator must not be in PPO's graph at all.
    for name, p in actor.estimator.named_parameters():
        assert p.grad is None, name
    for module in trained:
        for name, p in module.named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, name
    std_grad = actor.distribution.std_param.grad
    assert std_grad is not None and std_grad.abs().sum() > 0
    estimator_ids = {id(p) for p in actor.estimator.parameters()}
    policy_ids = {id(p) for p in actor.policy_parameters()}
    assert not estimator_ids & policy_ids
    assert estimator_ids | policy_ids == {id(p) for p in actor.parameters()}


def test_estimator_trains_on_what_the_actor_feeds_it():
    actor, obs = make_actor("gimloco")
    assert actor.estimator_source(obs) is obs["gim"]
    losses = actor.estimator.loss(actor.estimator_source(obs), obs["estimator_target"])
    losses["total"].backward()
    assert all(p.grad is not None for p in actor.estimator.source_encoder.parameters())
    assert all(p.grad is None for p in actor.policy_parameters())


def test_actor_obs_normalization():
    actor, obs = make_actor("gimloco", obs_normalization=True)
    actor.train()
    actor.update_normalization(obs)
    x = actor.obs_normalizer(concat(obs, "gimloco"))
    torch.testing.assert_close(actor.estimator_source(obs), x[:, 45:495])
    assert actor(obs).shape == (N, NUM_ACTIONS)


@pytest.mark.parametrize(
    ("variant", "groups"),
    [
        ("gimloco", ["policy"]),
        ("gimloco", ["policy", "history"]),
        ("gimloco", ["policy", "gim", "history"]),
        ("gimloco_no_onestep", ["policy", "gim"]),
        ("himloco", ["policy", "gim"]),
    ],
)
def test_actor_rejects_wrong_groups(variant, groups):
    obs = fake_obs(variant)
    with pytest.raises(ValueError, match=rf"variant '{variant}' reads exactly the observation groups"):
        GIMActor(obs, {"actor": groups}, "actor", NUM_ACTIONS, distribution_cfg=GAUSSIAN, variant=variant)


def test_actor_rejects_bad_config():
    obs = fake_obs()
    groups = {"actor": ["policy", "gim"]}
    with pytest.raises(ValueError, match="unknown variant"):
        GIMActor(obs, groups, "actor", NUM_ACTIONS, variant="ppo")
    with pytest.raises(ValueError, match="must not set 'source'"):
        GIMActor(obs, groups, "actor", NUM_ACTIONS, estimator_cfg={"source": "tcn"})
    with pytest.raises(ValueError, match="too short"):  # a TCN on the 6-step history
        GIMActor(
            fake_obs("himloco"), {"actor": ["policy", "history"]}, "actor", NUM_ACTIONS, variant="himloco_tcn"
        )


def test_actor_estimator_cfg_is_passed_on():
    actor, obs = make_actor("gimloco", estimator_cfg={"latent_dim": 8, "num_prototypes": 10})
    assert actor.estimator.prototypes.shape == (10, 8)
    assert actor.one_step_branch[0].in_features == 45 + 3 + 8
    assert actor(obs).shape == (N, NUM_ACTIONS)


# ------------------------------------------------------------------------------------------------
# Export: through rsl-rl's own runner methods, so runner.export_policy_to_onnx/jit work unchanged


def fake_runner(actor: GIMActor) -> SimpleNamespace:
    return SimpleNamespace(alg=SimpleNamespace(get_policy=lambda: actor))


@pytest.mark.parametrize("variant", ["gimloco", "himloco", "himloco_tcn", "gimloco_no_onestep"])
def test_onnx_export_matches_torch(variant, tmp_path):
    actor, obs = make_actor(variant)
    actor.eval()
    OnPolicyRunner.export_policy_to_onnx(fake_runner(actor), str(tmp_path))
    session = ort.InferenceSession(str(tmp_path / "policy.onnx"))
    assert [i.name for i in session.get_inputs()] == ["obs"]
    assert [o.name for o in session.get_outputs()] == ["actions"]
    x = concat(obs, variant)
    expected = actor(obs).detach().numpy()
    # rsl-rl exports with the dummy input's batch of 1: run the envs one at a time.
    got = np.concatenate([session.run(None, {"obs": x[i : i + 1].numpy()})[0] for i in range(N)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("variant", list(VARIANT_GROUPS))
def test_jit_export_matches_torch(variant, tmp_path):
    actor, obs = make_actor(variant)
    actor.eval()
    OnPolicyRunner.export_policy_to_jit(fake_runner(actor), str(tmp_path))
    scripted = torch.jit.load(str(tmp_path / "policy.pt"))
    x = concat(obs, variant)
    torch.testing.assert_close(scripted(x), actor(obs), rtol=0, atol=1e-5)
    assert dict(scripted.group_slices) == actor.group_slices
    scripted.reset()


def test_export_layout_and_normaliser():
    actor, obs = make_actor("himloco", obs_normalization=True)
    actor.train()
    actor.update_normalization(obs)
    actor.eval()
    exported = actor.as_onnx()
    assert exported.input_names == ["obs"] and exported.output_names == ["actions"]
    assert exported.group_slices == {"policy": (0, 45), "history": (45, 315)}
    assert exported.get_dummy_inputs()[0].shape == (1, 315)
    torch.testing.assert_close(exported(concat(obs, "himloco")), actor(obs))


# ------------------------------------------------------------------------------------------------
# rsl-rl PPO end to end


def test_rsl_rl_ppo_update_leaves_the_estimator_alone():
    """Stock rsl-rl PPO (optimiser over all actor parameters) on GIMActor + MLPModel critic: a short
    rollout and an update run, the policy changes, the estimator does not (its grads stay None)."""
    from rsl_rl.algorithms import PPO
    from rsl_rl.models import MLPModel
    from rsl_rl.storage import RolloutStorage

    actor, obs = make_actor("gimloco")
    critic = MLPModel(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=(512, 256, 128))
    steps = 4
    storage = RolloutStorage("rl", N, steps, obs, [NUM_ACTIONS], "cpu")
    ppo = PPO(actor, critic, storage, num_learning_epochs=2, num_mini_batches=2)
    estimator_before = {k: v.clone() for k, v in actor.estimator.state_dict().items()}
    head_before = actor.mlp[0].weight.clone()
    for step in range(steps):
        ppo.act(obs.clone())
        obs = fake_obs(seed=step + 1)
        ppo.process_env_step(obs, torch.randn(N), torch.zeros(N, dtype=torch.long), {})
    ppo.compute_returns(obs)
    losses = ppo.update()
    assert all(np.isfinite(v) for v in losses.values()), losses
    assert not torch.equal(actor.mlp[0].weight, head_before)
    for k, v in actor.estimator.state_dict().items():
        assert torch.equal(v, estimator_before[k]), k
