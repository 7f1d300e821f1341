"""GIMPPO's sync-free update against rsl-rl's own update loop, from the same start."""

import io
import warnings

import pytest
import torch
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from gimwarp.ppo import GIMPPO, graph_blockers
from tests.test_models import GAUSSIAN, NUM_ACTIONS, N, fake_obs, make_actor

STEPS = 4


def _train(
    variant: str | None,
    device_lr: bool,
    iterations: int = 4,
    fused_reference: bool = True,
    device: str = "cpu",
    cuda_graph: bool = False,
    schedule: str = "adaptive",
    **ppo_kwargs,
):
    """(per-iteration loss dicts, learning rates, final parameters, algorithm) of a few PPO
    iterations on random rollouts (a new observation every step); variant None: a plain MLP actor
    (the ppo variant). With fused_reference, rsl-rl's loop (device_lr False) gets fused Adam too,
    so that the two loops can be compared bit for bit."""
    torch.manual_seed(0)
    if variant is None:
        obs = fake_obs()
        actor = MLPModel(
            obs, {"actor": ["policy"]}, "actor", NUM_ACTIONS, (64, 64), distribution_cfg=GAUSSIAN
        )
    else:
        actor, obs = make_actor(variant)
    critic = MLPModel(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=(64, 64))
    actor, critic, obs = actor.to(device), critic.to(device), obs.to(device)
    storage = RolloutStorage("rl", N, STEPS, obs, [NUM_ACTIONS], device)
    ppo = GIMPPO(
        actor,
        critic,
        storage,
        num_learning_epochs=2,
        num_mini_batches=2,
        learning_rate=1e-3,
        schedule=schedule,
        desired_kl=0.01,
        device_lr=device_lr,
        cuda_graph=cuda_graph,
        device=device,
        **ppo_kwargs,
    )
    assert ppo.device_lr == device_lr
    if not device_lr and fused_reference:
        ppo.optimizer = torch.optim.Adam(ppo.optimizer.param_groups[0]["params"], lr=1e-3, fused=True)
        if ppo.estimator is not None:
            ppo.estimator_optimizer = torch.optim.Adam(ppo.estimator.parameters(), lr=1e-3, fused=True)
    gen = torch.Generator(device=device).manual_seed(1)
    zeros = torch.zeros(N, dtype=torch.long, device=device)
    losses, lrs = [], []
    for it in range(iterations):
        # Reseeded per iteration: rsl-rl's update draws (and drops) an action sample per minibatch,
        # GIMPPO's does not, so the global stream after an update differs between the two loops.
        torch.manual_seed(2 + it)
        # under inference mode, as rsl-rl's runner collects (and as a graph capture needs)
        with torch.inference_mode():
            for step in range(STEPS):
                ppo.act(obs.clone())
                obs = fake_obs(variant or "gimloco", seed=100 * it + step + 1).to(device)
                ppo.process_env_step(obs, torch.randn(N, generator=gen, device=device), zeros, {})
            ppo.compute_returns(obs)
        losses.append(ppo.update())
        lrs.append(ppo.learning_rate)
    params = torch.cat([p.detach().flatten() for p in [*actor.parameters(), *critic.parameters()]])
    return losses, lrs, params, ppo


@pytest.mark.parametrize("variant", ["gimloco", "himloco", None])
def test_device_update_is_rsl_rl_update_bit_for_bit(variant):
    """Same optimiser arithmetic (fused Adam) on both sides: the sync-free loop gives rsl-rl's
    learning rates and parameters exactly, and its logged losses to float32 summation."""
    ref_losses, ref_lrs, ref_params, _ = _train(variant, device_lr=False)
    losses, lrs, params, ppo = _train(variant, device_lr=True)
    assert lrs == ref_lrs and any(lr != 1e-3 for lr in lrs), lrs  # the schedule moved
    assert isinstance(ppo.optimizer.param_groups[0]["lr"], torch.Tensor)
    assert torch.equal(params, ref_params)
    # rsl-rl sums the minibatch losses as Python floats, this loop as float32 tensors on the device
    for ref, got in zip(ref_losses, losses, strict=True):
        assert got.keys() - {"kl_mean", "kl_update"} == ref.keys()  # rsl-rl's loop keeps its KL
        for k in ref:
            assert got[k] == pytest.approx(ref[k], rel=1e-6, abs=1e-9), k


def test_device_update_is_close_to_stock_rsl_rl():
    """Against rsl-rl exactly as shipped (foreach Adam): equal up to Adam's rounding."""
    _, _, start, _ = _train("gimloco", device_lr=False, iterations=0)
    ref_losses, ref_lrs, ref_params, _ = _train("gimloco", device_lr=False, fused_reference=False)
    losses, lrs, params, _ = _train("gimloco", device_lr=True)
    assert lrs == ref_lrs
    # Adam divides by sqrt(v): an element whose gradient is rounding noise steps by up to the
    # learning rate either way, so which elements differ depends on the CPU's vector kernels (one
    # in 556 K by 2e-4 on one machine, none on another). The update as a whole must agree.
    diff, update = params - ref_params, ref_params - start
    assert diff.norm() <= 1e-3 * update.norm(), (diff.norm(), update.norm())
    assert (diff.abs() > 1e-4).float().mean() <= 1e-4, int((diff.abs() > 1e-4).sum())
    for k in ref_losses[-1]:
        assert losses[-1][k] == pytest.approx(ref_losses[-1][k], rel=1e-4, abs=1e-6), k


@pytest.mark.parametrize("device_lr", [True, False])
def test_rollout_kl_is_zero_when_the_update_sees_the_rollout(device_lr):
    """Loss/kl_rollout, the stored policy against the same policy run again before the update's
    first step: zero up to rounding (the rollout's 8-row batches against one of 16 rows), in
    every iteration; the schedule's own KL (Loss/kl_mean) measures real steps and is not."""
    losses, _, _, _ = _train("gimloco", device_lr=device_lr)
    for loss in losses:
        assert 0.0 <= loss["kl_rollout"] < 1e-10, loss["kl_rollout"]
        if device_lr:
            assert loss["kl_mean"] > 1e-6


def test_rollout_kl_sees_observations_that_changed_after_the_rollout():
    """The check has teeth: a stored observation that is not what the policy acted on (a buffer
    written after the rollout read it) shows as a KL the size of a real policy step."""
    _, _, _, ppo = _train("gimloco", device_lr=True, iterations=1)
    gen = torch.Generator().manual_seed(5)
    obs = fake_obs()
    with torch.inference_mode():
        for _ in range(STEPS):
            ppo.act(obs.clone())
            ppo.process_env_step(obs, torch.randn(N, generator=gen), torch.zeros(N, dtype=torch.long), {})
    assert ppo._rollout_kl() < 1e-10
    gim = ppo.storage.observations["gim"]
    gim.add_(0.5 * torch.randn(gim.shape, generator=gen))
    assert ppo._rollout_kl() > 1e-3


def _policy_and_critic(ppo: GIMPPO) -> torch.Tensor:
    params = [*ppo._raw_actor.policy_parameters(), *ppo.critic.parameters()]
    return torch.cat([p.detach().flatten() for p in params])


@pytest.mark.parametrize("device_lr", [True, False])
def test_estimator_after_ppo_leaves_ppo_the_rollouts_estimator(monkeypatch, device_lr):
    """estimator_after_ppo: PPO's epochs run on the estimator the rollout used, so the policy and
    critic come out of the update exactly as if the estimator had not trained at all; it trains
    after them, as many steps, in both update loops."""
    _, lrs, _, trained = _train("gimloco", device_lr=device_lr, iterations=1, estimator_after_ppo=True)
    steps = []
    monkeypatch.setattr(GIMPPO, "_update_estimator", lambda self, obs: steps.append(1) or {})
    _, frozen_lrs, _, frozen = _train("gimloco", device_lr=device_lr, iterations=1, estimator_after_ppo=True)
    assert len(steps) == 2 * 2  # epochs x minibatches, after PPO's
    assert lrs == frozen_lrs
    assert torch.equal(_policy_and_critic(trained), _policy_and_critic(frozen))
    pairs = zip(trained.estimator.parameters(), frozen.estimator.parameters(), strict=True)
    assert all(not torch.equal(a, b) for a, b in pairs)  # and the estimator did train


@pytest.mark.parametrize("device_lr", [True, False])
def test_an_estimator_rate_equal_to_ppos_fixed_one_is_the_recipe(device_lr):
    """estimator.learning_rate set to PPO's rate, with PPO's schedule fixed: the same update as
    the recipe's tied rate, to the bit."""
    tied = _train("gimloco", device_lr=device_lr, schedule="fixed")
    own = _train("gimloco", device_lr=device_lr, schedule="fixed", estimator_learning_rate=1e-3)
    assert tied[1] == own[1] == [1e-3] * 4
    assert "kl_mean" not in tied[0][0]  # no schedule, no schedule KL (rather than a logged 0)
    assert torch.equal(tied[2], own[2])


@pytest.mark.parametrize("device_lr", [True, False])
def test_the_estimator_keeps_its_own_rate_while_ppos_adapts(device_lr):
    _, lrs, params, ppo = _train("gimloco", device_lr=device_lr, estimator_learning_rate=1e-4)
    _, _, ref_params, _ = _train("gimloco", device_lr=device_lr)
    assert any(lr != 1e-3 for lr in lrs)  # PPO's schedule moved
    assert [float(g["lr"]) for g in ppo.estimator_optimizer.param_groups] == [1e-4]
    assert not torch.equal(params, ref_params)
    # and a resume keeps it (the checkpoint's param group carries a rate the loader replaces)
    saved = ppo.save()
    _, _, _, other = _train("gimloco", device_lr=device_lr, iterations=0, estimator_learning_rate=1e-4)
    other.load(saved, None, strict=True)
    assert [float(g["lr"]) for g in other.estimator_optimizer.param_groups] == [1e-4]
    assert other.learning_rate == ppo.learning_rate


@pytest.mark.parametrize("device_lr", [True, False])
def test_a_scaled_estimator_rate_follows_ppos_schedule(device_lr, monkeypatch):
    """estimator.learning_rate_scale: every estimator step at that fraction of PPO's rate as the
    schedule has it at that moment."""
    seen = []
    original = GIMPPO._update_estimator

    def record(self, obs):
        out = original(self, obs)
        seen.append(
            (
                float(self.estimator_optimizer.param_groups[0]["lr"]),
                float(self._lr if self.device_lr else self.learning_rate),
            )
        )
        return out

    monkeypatch.setattr(GIMPPO, "_update_estimator", record)
    _train("gimloco", device_lr=device_lr, estimator_learning_rate_scale=0.1)
    assert len(seen) == 4 * 2 * 2 and len({ppo for _, ppo in seen}) > 1  # the schedule moved
    for est, ppo in seen:
        assert est == pytest.approx(0.1 * ppo, rel=1e-12)


def test_both_loops_agree_with_a_scaled_estimator_rate():
    ref = _train("gimloco", device_lr=False, estimator_learning_rate_scale=0.1)
    got = _train("gimloco", device_lr=True, estimator_learning_rate_scale=0.1)
    assert got[1] == ref[1] and torch.equal(got[2], ref[2])


def test_both_loops_agree_with_the_estimators_own_rate():
    ref = _train("gimloco", device_lr=False, estimator_learning_rate=1e-4)
    got = _train("gimloco", device_lr=True, estimator_learning_rate=1e-4)
    assert got[1] == ref[1] and torch.equal(got[2], ref[2])


def test_kl_update_measures_the_whole_update():
    """Loss/kl_update: the acting policy after the update against the rollout's, on the same
    samples; it moved (4 PPO steps at 1e-3), not by more than a trust region's order."""
    for after in (False, True):
        losses, _, _, ppo = _train("gimloco", device_lr=True, estimator_after_ppo=after)
        assert ppo.estimator_after_ppo == after and not ppo.cuda_graph
        assert all(1e-6 < loss["kl_update"] < 1.0 for loss in losses), [loss["kl_update"] for loss in losses]


@pytest.mark.parametrize("device_lr", [True, False])
def test_ppo_clips_the_policy_gradient_alone(monkeypatch, device_lr):
    """The estimator trains first on each minibatch with its own optimiser; PPO's gradient clip
    over the actor's parameters must then see the policy's gradients only (HIMloco's PPO zeroes
    the estimator's with its own zero_grad), in both update loops."""
    seen = []
    clip = torch.nn.utils.clip_grad_norm_

    def record(parameters, max_norm, *args, **kwargs):
        parameters = list(parameters)
        seen.append([p for p in parameters if p.grad is not None])
        return clip(parameters, max_norm, *args, **kwargs)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", record)
    _, _, _, ppo = _train("gimloco", device_lr=device_lr, iterations=1)
    estimator = {id(p) for p in ppo.estimator.parameters()}
    policy = {id(p) for p in ppo._raw_actor.policy_parameters()}
    actor_clips = [ps for ps in seen if {id(p) for p in ps} & policy]
    assert len(actor_clips) == 2 * 2  # epochs x minibatches
    for ps in actor_clips:
        assert not {id(p) for p in ps} & estimator
    assert all(p.grad is None for p in ppo.estimator.parameters())


def test_learning_rate_survives_save_and_load():
    _, lrs, _, ppo = _train("gimloco", device_lr=True, iterations=2)
    saved = ppo.save()
    _, _, _, other = _train("gimloco", device_lr=True, iterations=0)
    assert other.learning_rate == 1e-3
    other.load(saved, None, strict=True)
    assert other.learning_rate == lrs[-1]
    groups = other.optimizer.param_groups + other.estimator_optimizer.param_groups
    assert all(g["lr"] is other._lr for g in groups)  # one tensor the schedule updates in place
    # an older checkpoint (rsl-rl's own optimiser) stored a float learning rate and fused None
    for key in ("optimizer_state_dict", "estimator_optimizer_state_dict"):
        for group in saved[key]["param_groups"]:
            group.update(lr=5e-4, fused=None)
    other.load(saved, None, strict=True)
    groups = other.optimizer.param_groups + other.estimator_optimizer.param_groups
    assert other.learning_rate == 5e-4 and all(g["lr"] is other._lr for g in groups)
    assert all(g["fused"] is True and g["foreach"] is None for g in groups)


@pytest.mark.parametrize("device", ["cpu"])
def test_sync_free_update_runs_on_the_device_after_a_resume(device):
    """One update from a fresh optimiser and one after loading a checkpoint of rsl-rl's own
    optimiser: the learning rate is a tensor of the dtype the device's fused Adam reads.
    gpu_tests/test_ppo_cuda.py runs this on CUDA."""
    run_update_on(device)


def _gimloco_ppo(device: str, **kwargs) -> tuple[GIMPPO, TensorDict]:
    """A fresh GIMPPO on a gimloco actor (the same start every call) and the observation it acts on."""
    actor, obs = make_actor("gimloco")
    critic = MLPModel(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=(64, 64))
    actor, critic, obs = actor.to(device), critic.to(device), obs.to(device)
    storage = RolloutStorage("rl", N, STEPS, obs, [NUM_ACTIONS], device)
    return GIMPPO(actor, critic, storage, num_mini_batches=2, device=device, **kwargs), obs


def _rollout_and_update(ppo: GIMPPO, obs: TensorDict, gen: torch.Generator) -> dict[str, float]:
    """One rollout of STEPS random-reward steps on a fixed observation, then one update; every
    logged loss finite."""
    device = obs.device
    # under inference mode, as rsl-rl's runner collects: a rollout with autograd graphs would keep
    # the parameters' gradient accumulators (made on the default stream) alive into a graph capture
    with torch.inference_mode():
        for _ in range(STEPS):
            ppo.act(obs.clone())
            rewards = torch.randn(N, generator=gen, device=device)
            ppo.process_env_step(obs, rewards, torch.zeros(N, dtype=torch.long, device=device), {})
        ppo.compute_returns(obs)
    losses = ppo.update()
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
    return losses


def params_after_updates(device: str, cuda_graph: bool, updates: int = 3) -> torch.Tensor:
    """Actor and critic parameters after a few sync-free updates from a fixed start (random
    rollouts), with or without the CUDA-graph replay of the minibatch step."""
    ppo, obs = _gimloco_ppo(device, num_learning_epochs=2, cuda_graph=cuda_graph)
    assert ppo.cuda_graph == cuda_graph
    gen = torch.Generator(device=device).manual_seed(1)
    torch.manual_seed(2)
    for _ in range(updates):
        _rollout_and_update(ppo, obs, gen)
    if cuda_graph:
        assert ppo._graph is not None
    return torch.cat([p.detach().flatten() for p in [*ppo.actor.parameters(), *ppo.critic.parameters()]])


def _all_params(ppo: GIMPPO) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in [*ppo.actor.parameters(), *ppo.critic.parameters()]])


def run_update_on(device: str) -> None:
    """An update, a checkpoint written as rsl-rl's optimiser writes it (float lr, CPU step
    counters), and the next update twice: by the original and by a fresh GIMPPO loaded from the
    checkpoint. The two must move the parameters alike (the resume loses nothing of Adam's state)."""
    ppo, obs = _gimloco_ppo(device, num_learning_epochs=1)
    assert ppo.device_lr and ppo._lr.device.type == torch.device(device).type
    _rollout_and_update(ppo, obs, torch.Generator(device=device).manual_seed(1))
    # Through bytes, as a checkpoint goes: the state dict's moment tensors are the optimiser's own.
    buffer = io.BytesIO()
    torch.save(ppo.save(), buffer)
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=False)
    for key in ("optimizer_state_dict", "estimator_optimizer_state_dict"):
        for group in saved[key]["param_groups"]:
            group.update(lr=float(group["lr"]), fused=None)
        for state in saved[key]["state"].values():
            state["step"] = state["step"].cpu()
    other, other_obs = _gimloco_ppo(device, num_learning_epochs=1)
    other.load(saved, None, strict=True)
    before = _all_params(ppo)
    assert torch.equal(_all_params(other), before)
    for p, o in ((ppo, obs), (other, other_obs)):
        torch.manual_seed(3)  # the same action noise and minibatch order for both
        _rollout_and_update(p, o, torch.Generator(device=device).manual_seed(2))
    after = _all_params(ppo)
    assert not torch.equal(after, before)
    torch.testing.assert_close(_all_params(other), after)


class _ReplayByCalling:
    """Stands in for a CUDA graph on the CPU: capture records the step, replay runs it again on
    the captured inputs, as a graph replays its kernels on their fixed buffers."""

    def __init__(self, step):
        self.step, self.replays = step, 0

    def replay(self):
        self.replays += 1
        self.step()


def test_graph_replay_path_is_the_eager_update_bit_for_bit(monkeypatch):
    """The CUDA-graph orchestration (warm-up, capture, copying each minibatch into the captured
    inputs, replay) on the CPU, with the graph replaced by a re-run of the captured step: equal to
    the eager update to the bit, so the step reads only its inputs and writes none of them.
    gpu_tests/test_ppo_cuda.py replays a real graph."""
    import gimwarp.ppo as ppo_mod

    _, ref_lrs, ref_params, _ = _train("gimloco", device_lr=True)
    monkeypatch.setattr(ppo_mod.GIMPPO, "_capture", staticmethod(_ReplayByCalling))
    original = ppo_mod.GIMPPO.__init__

    def graph_on(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.cuda_graph = True  # the CPU normally turns it off

    monkeypatch.setattr(ppo_mod.GIMPPO, "__init__", graph_on)
    _, lrs, params, ppo = _train("gimloco", device_lr=True)
    assert ppo._graph is not None and ppo._graph.replays == 4 * 2 * 2 - ppo_mod.WARMUP_MINIBATCHES
    assert lrs == ref_lrs
    assert torch.equal(params, ref_params)


def test_a_minibatch_of_another_shape_is_not_copied():
    from gimwarp.ppo import _clone_batch, _copy_batch

    obs = fake_obs()
    batch = RolloutStorage.Batch(
        observations=obs, actions=torch.randn(N, 12), old_distribution_params=(torch.randn(N, 12),)
    )
    static = _clone_batch(batch)
    assert static.observations is not obs and torch.equal(static.observations["gim"], obs["gim"])
    other = RolloutStorage.Batch(
        observations=fake_obs(seed=3),
        actions=torch.randn(N, 12),
        old_distribution_params=(torch.randn(N, 12),),
    )
    assert _copy_batch(static, other)
    assert torch.equal(static.observations["gim"], other.observations["gim"])
    assert torch.equal(static.old_distribution_params[0], other.old_distribution_params[0])
    smaller = RolloutStorage.Batch(
        observations=fake_obs()[:4], actions=torch.randn(4, 12), old_distribution_params=(torch.randn(4, 12),)
    )
    before = static.actions.clone()
    assert not _copy_batch(static, smaller) and torch.equal(static.actions, before)


def _ppo_on_the_cpu(**kwargs) -> GIMPPO:
    actor, obs = make_actor("gimloco")
    critic = MLPModel(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=(64, 64))
    storage = RolloutStorage("rl", N, STEPS, obs, [NUM_ACTIONS], "cpu")
    return GIMPPO(actor, critic, storage, **kwargs)


def test_cuda_graph_is_off_on_the_cpu_without_a_warning():
    """The training config's default is on; a CPU run (every test, a laptop) must not warn of it."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not _ppo_on_the_cpu(cuda_graph=True).cuda_graph


def test_graph_blockers_name_only_the_config_choices():
    assert graph_blockers("cpu", False, True, False) == (False, [])
    assert graph_blockers("cuda:0", True, True, False) == (False, [])  # several GPUs: does not apply
    assert graph_blockers("cuda", False, True, False) == (True, [])
    applies, reasons = graph_blockers("cuda", False, False, True)
    assert applies and len(reasons) == 2
    assert "sync-free update (device_lr)" in reasons[0] and "normalisation" in reasons[1]


@pytest.mark.parametrize("variant", ["gimloco", None])
def test_sync_free_update_draws_no_action_sample(variant, monkeypatch):
    """torch.normal checks std >= 0 on the host (a device read that stops CUDA graph capture); the
    update needs the distribution, not a sample, so the sync-free loop must never call it."""
    _, _, _, ppo = _train(variant, device_lr=True, iterations=1)  # storage still holds its rollout
    before = [p.detach().clone() for p in ppo.actor.parameters()]

    def no_normal(*args, **kwargs):
        raise AssertionError("torch.normal inside the update")

    monkeypatch.setattr(torch, "normal", no_normal)
    losses = ppo.update()
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
    assert any(not torch.equal(a, p) for a, p in zip(before, ppo.actor.parameters(), strict=True))
