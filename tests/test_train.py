"""train.py end to end on the CPU: every variant trains, checkpoints resume exactly, bad flags fail
early, and the exported policy matches the trained actor."""

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

import train
from gimwarp.tables import read_scalars
from gimwarp.train_config import VARIANTS
from tests.tiny_training import on_small_grid
from tests.tiny_training import small_run_args as _args


@pytest.fixture(autouse=True)
def small_grid(monkeypatch):
    """Every run here uses a 2 x 3 grid of small tiles (the default grid takes longer to build)."""
    monkeypatch.setattr(train, "build_config", on_small_grid(train.build_config))


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_trains_with_finite_losses(tmp_path, variant):
    final = train.main(_args(tmp_path, variant=variant, num_envs=16))
    ckpt = torch.load(final, weights_only=False)
    assert ckpt["iter"] == 1
    for name, tensor in ckpt["actor_state_dict"].items():
        assert torch.isfinite(tensor).all(), name
    if variant != "ppo":
        assert "estimator_optimizer_state_dict" in ckpt
    run = tmp_path / variant / "run"
    losses = ["Loss/value", "Loss/surrogate", "Loss/entropy", "Loss/kl_mean", "Loss/kl_rollout"]
    losses += [] if variant == "ppo" else ["Loss/estimator_velocity", "Loss/estimator_swap"]
    scalars = read_scalars(str(run))
    for tag in losses:
        steps, values = scalars[tag]
        assert steps.tolist() == [0, 1] and np.isfinite(values).all(), tag
    # what the real env's rollout stored is what the update sees (a race or an in-place write of
    # an observation buffer after the policy read it would show here)
    assert (scalars["Loss/kl_rollout"][1] < 1e-8).all(), scalars["Loss/kl_rollout"][1]
    # The second iteration's update moved the policy and, beside it, the estimator.
    before = torch.load(run / "model_0.pt", weights_only=False)["actor_state_dict"]
    moved = {k for k, v in ckpt["actor_state_dict"].items() if not torch.equal(v, before[k])}
    assert any(not k.startswith("estimator.") for k in moved), sorted(moved)
    assert (variant == "ppo") != any(k.startswith("estimator.") for k in moved), sorted(moved)
    assert (tmp_path / variant / "run" / "config.yaml").is_file()
    info = json.loads((tmp_path / variant / "run" / "run_info.json").read_text())
    assert info["card"] and info["versions"]["warp"] and info["world_size"] == 1


def _params(path):
    ckpt = torch.load(path, weights_only=False)
    return {k: v.clone() for k, v in ckpt["actor_state_dict"].items()}, ckpt["iter"]


def test_resume_equals_an_uninterrupted_run(tmp_path):
    # 10-step episodes: some end in every iteration, and across the resume
    short = ("env.episode_length_s=0.2",)
    full = train.main(_args(tmp_path / "a", max_iterations=4, overrides=short))
    part = train.main(_args(tmp_path / "b", max_iterations=2, overrides=short))
    resumed = train.main(_args(tmp_path / "c", max_iterations=2, resume=part))
    p_full, it_full = _params(full)
    p_res, it_res = _params(resumed)
    assert it_full == it_res == 3
    for k in p_full:
        assert torch.equal(p_full[k], p_res[k]), k
    # rsl-rl's running totals go on across the resume: 4 iterations of 8 envs x 6 steps
    totals = [torch.load(p, weights_only=False)["logger_totals"] for p in (full, part, resumed)]
    assert totals[0]["tot_timesteps"] == totals[2]["tot_timesteps"] == 4 * 8 * 6
    assert totals[0]["iterations"] == totals[2]["iterations"] == 4
    assert totals[2]["tot_time"] > totals[1]["tot_time"] > 0
    # The logged metrics continue too: the first log after the resume covers only its own steps.
    scalars_full = read_scalars(str(tmp_path / "a" / "gimloco" / "run"))
    scalars_res = read_scalars(str(tmp_path / "c" / "gimloco" / "run"))
    # The episodes under way at the checkpoint travel with it: the episode statistics continue.
    for tag in ("Metrics/NLTS", "Metrics/NATS", "Train/mean_episode_length", "Train/mean_reward"):
        logged_full, logged_res = (dict(zip(*s[tag], strict=True)) for s in (scalars_full, scalars_res))
        assert sorted(logged_res) == [2, 3], tag
        for it in (2, 3):
            assert logged_res[it] == pytest.approx(logged_full[it], rel=1e-6, abs=1e-7), (tag, it)


def test_small_checkpoints_without_env_state_still_resume(tmp_path):
    part = train.main(_args(tmp_path / "b", max_iterations=1, checkpoint_env_state=False))
    saved = torch.load(part, weights_only=False)
    assert "env_state" not in saved
    # The curricula travel in small checkpoints: a resume goes on from the saved levels and range
    # (set here to values the run could not reach by itself in one iteration).
    saved["curriculum_state"]["terrain_level"][:] = 1
    saved["curriculum_state"]["lin_x_range"][:] = (-1.6, 1.6)
    torch.save(saved, part)
    resumed = train.main(_args(tmp_path / "c", max_iterations=1, resume=part))
    ckpt = torch.load(resumed, weights_only=False)
    assert ckpt["iter"] == 1
    # the env-step counter that keys every random draw goes on (the fresh start's draws, then the
    # resumed iteration's 6 steps): new numbers, not the first iteration's again
    step_count = saved["curriculum_state"]["step_count"]
    np.testing.assert_array_equal(ckpt["curriculum_state"]["step_count"], step_count + 1 + 6)
    np.testing.assert_allclose(ckpt["curriculum_state"]["lin_x_range"], (-1.6, 1.6))
    levels = ckpt["curriculum_state"]["terrain_level"]
    assert levels.min() >= 0 and levels.mean() > 0.5  # from all at 1: a demotion or two at most


def test_overrides_change_the_saved_config(tmp_path):
    import yaml

    flags = ("env.rewards.only_positive_rewards=false", "env.sim.njmax=96", "env.control.kp=25")
    train.main(_args(tmp_path, max_iterations=1, overrides=flags))
    saved = yaml.safe_load((tmp_path / "gimloco" / "run" / "config.yaml").read_text())
    assert saved["env"]["rewards"]["only_positive_rewards"] is False
    assert saved["env"]["sim"]["njmax"] == 96 and saved["env"]["control"]["kp"] == 25.0


def test_no_iteration_no_checkpoint(tmp_path):
    """Zero iterations write nothing: an untrained or merely reloaded state is no completed iteration."""
    train.main(_args(tmp_path / "a", max_iterations=0))
    assert not list((tmp_path / "a").rglob("*.pt"))
    part = train.main(_args(tmp_path / "b", max_iterations=1))
    train.main(_args(tmp_path / "b", max_iterations=0, resume=part, log_dir=None, run_name=""))
    assert sorted(p.name for p in (tmp_path / "b" / "gimloco" / "run").glob("*.pt")) == ["model_0.pt"]


@pytest.mark.parametrize(
    ("kwargs", "flag"),
    [({"num_envs": 16}, "--num-envs"), ({"variant": "himloco"}, "--variant"), ({"seed": 2}, "--seed")],
)
def test_a_resume_refuses_run_flags_that_differ_from_its_checkpoint(tmp_path, kwargs, flag):
    part = train.main(_args(tmp_path, max_iterations=1))
    with pytest.raises(ValueError, match=f"{flag}.*checkpoint's"):
        train.main(_args(tmp_path / "c", resume=part, **kwargs))


def test_atomic_writes_leave_usual_permissions_and_no_temporary_file(tmp_path):
    import os
    import stat

    from gimwarp.config_io import atomic_write, atomic_write_text

    mask = os.umask(0o022)
    try:
        atomic_write_text(str(tmp_path / "a.json"), "{}")
        assert stat.S_IMODE(os.stat(tmp_path / "a.json").st_mode) == 0o644

        def broken(f):
            f.write(b"half")
            raise RuntimeError("disk full")

        with pytest.raises(RuntimeError):
            atomic_write(str(tmp_path / "a.json"), broken)
    finally:
        os.umask(mask)
    assert (tmp_path / "a.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


@pytest.mark.parametrize(
    ("kwargs", "flag"),
    [
        ({"variant": "gim"}, "--variant"),
        ({"num_envs": 0}, "--num-envs"),
        ({"terrain": "moon"}, "--terrain"),
        ({"num_steps_per_env": 0}, "--num-steps-per-env"),
        ({"device": "tpu"}, "--device"),
        ({"resume": "/no/such/model.pt"}, "--resume"),
        ({"max_minutes": 0.0}, "--max-minutes"),
        ({"max_total_minutes": -1.0}, "--max-total-minutes"),
        ({"max_total_minutes": float("inf")}, "--max-total-minutes"),
        ({"max_minutes": float("nan")}, "--max-minutes"),
        ({"overrides": ("env.sim.njmax",)}, "--overrides"),
        ({"overrides": ("env.sim.nosuch=1",)}, "--overrides"),
        ({"overrides": ("env.sim.njmax=lots",)}, "--overrides"),
        ({"overrides": ("env.sim.njmax=8",)}, "sim.njmax"),  # parsed, then rejected by validate
        ({"overrides": ("env.termination.diverged_speed=-1",)}, "termination.diverged_speed"),
        ({"overrides": ("env.sim.compile_workers=0",)}, "sim.compile_workers"),
    ],
)
def test_bad_flags_fail_before_any_work(tmp_path, kwargs, flag):
    with pytest.raises(ValueError, match=flag):
        train.main(_args(tmp_path, **kwargs))


@pytest.mark.parametrize("variant", ["gimloco", "himloco", "ppo"])
def test_exported_onnx_matches_the_actor(tmp_path, variant):
    import onnxruntime as ort

    from gimwarp.export import export_checkpoint, load_actor

    final = train.main(_args(tmp_path, variant=variant, max_iterations=1))
    onnx_path, jit_path, info_path = export_checkpoint(final)
    actor, _, rcfg = load_actor(final)
    with open(info_path) as f:
        info = json.load(f)
    sizes = [d for _, d in info["input_layout"]]
    x = torch.randn(5, sum(sizes))
    with torch.no_grad():
        expected = actor.as_onnx()(x).numpy()
    session = ort.InferenceSession(onnx_path)
    got = session.run(None, {session.get_inputs()[0].name: x.numpy()})[0]
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=1e-5)
    meta = session.get_modelmeta().custom_metadata_map  # the layout travels inside the file too
    assert json.loads(meta["gimwarp.input_layout"]) == info["input_layout"]
    assert json.loads(meta["gimwarp.joint_order"]) == info["joint_order"]
    assert meta["gimwarp.variant"] == variant
    scripted = torch.jit.load(jit_path)
    np.testing.assert_allclose(scripted(x).detach().numpy(), expected, atol=1e-5, rtol=1e-5)
    # ... and both equal the trained actor's deterministic action on the same observation groups
    groups = rcfg["obs_groups"]["actor"]
    obs = TensorDict(dict(zip(groups, torch.split(x, sizes, dim=1), strict=True)), batch_size=[5])
    with torch.no_grad():
        direct = actor(obs).numpy()
    np.testing.assert_allclose(direct, expected, atol=1e-5, rtol=1e-5)


def test_onnx_module_calls_both_rsl_rl_signatures():
    from gimwarp.export import onnx_module

    class Old(torch.nn.Module):  # rsl-rl 5.5.1
        def as_onnx(self, verbose):
            return ("old", verbose)

    class New(torch.nn.Module):  # rsl-rl 5.5.2
        def as_onnx(self):
            return ("new",)

    assert onnx_module(Old()) == ("old", False)
    assert onnx_module(New()) == ("new",)


def test_the_callers_commit_names_the_run(monkeypatch):
    """On the GPU machine the tree's .git can lag the files that travelled: GIMWARP_COMMIT wins."""
    import warp as wp

    from gimwarp.config_io import git_commit

    monkeypatch.setenv("GIMWARP_COMMIT", "abc1234")
    assert train.run_info(wp.get_device("cpu"), 1)["commit"] == "abc1234"
    assert git_commit() == "abc1234"
    monkeypatch.delenv("GIMWARP_COMMIT")
    assert len(train.run_info(wp.get_device("cpu"), 1)["commit"]) == 40  # this checkout's HEAD


def test_tf32_switch_sets_torch_matmul_precision():
    from gimwarp.train_config import set_tf32

    before = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    try:
        set_tf32(True)
        assert torch.backends.cuda.matmul.allow_tf32 and torch.backends.cudnn.allow_tf32
        set_tf32(False)  # the convolutions too: torch's default would leave them on TF32
        assert not torch.backends.cuda.matmul.allow_tf32 and not torch.backends.cudnn.allow_tf32
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = before


def test_resume_keeps_an_overridden_history_length(tmp_path):
    """A resume takes the checkpoint's resolved config as saved: the variant's default history
    length (6) must not replace the run's own, or the actor no longer fits the checkpoint."""
    flags = ("env.observations.history_length=3",)
    part = train.main(_args(tmp_path / "b", variant="himloco", max_iterations=1, overrides=flags))
    resumed = train.main(_args(tmp_path / "c", max_iterations=1, resume=part))
    ckpt = torch.load(resumed, weights_only=False)
    assert ckpt["iter"] == 1
    assert ckpt["config"]["env"]["observations"]["history_length"] == 3


def test_resume_without_a_run_name_continues_in_the_checkpoints_folder(tmp_path):
    """One run, one folder: the resumed part writes beside the checkpoint it started from (which it
    leaves as it was), and gimwarp.tables reads both parts' iterations from that folder."""
    from gimwarp.tables import discover_runs

    part = train.main(_args(tmp_path, max_iterations=1))
    before = (tmp_path / "gimloco" / "run" / "model_0.pt").read_bytes()
    resumed = train.main(_args(tmp_path, max_iterations=1, resume=part, log_dir=None, run_name=""))
    run = tmp_path / "gimloco" / "run"
    assert resumed == str(run / "model_1.pt")
    assert (run / "model_0.pt").read_bytes() == before
    assert sorted(p.name for p in run.glob("run_info*.json")) == ["run_info.json", "run_info_to_0.json"]
    assert discover_runs([str(tmp_path)]) == [str(run)]
    assert sorted(read_scalars(str(run))["Metrics/NLTS"][0]) == [0, 1]
    # Either flag given: the old behaviour, a folder of its own.
    other = train.main(_args(tmp_path, max_iterations=1, resume=part, run_name="other"))
    assert other == str(tmp_path / "gimloco" / "other" / "model_1.pt")


def _run_train_chunk(tmp_path, stub_body: str, *args: str, **env_extra: str):
    """scripts/train_chunk.sh ARGS in tmp_path, with `python` a bash stub running stub_body and
    env_extra added to the environment; returns the finished process."""
    import os
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "train_chunk.sh"
    stub = tmp_path / "bin" / "python"
    stub.parent.mkdir()
    stub.write_text("#!/usr/bin/env bash\n" + stub_body)
    stub.chmod(0o755)
    env = {**os.environ, "PATH": f"{stub.parent}{os.pathsep}{os.environ['PATH']}", **env_extra}
    return subprocess.run(
        ["bash", str(script), *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60
    )


@pytest.mark.parametrize("fails", [True, False])
def test_train_chunk_fails_with_train_py(tmp_path, fails):
    """scripts/train_chunk.sh with a stub `python`: a failed train.py fails the chunk (no older
    checkpoint passed off as its result); a run whose log filter prints nothing still succeeds."""
    run = "logs/gimloco/gimloco_grid_s1"
    (tmp_path / run).mkdir(parents=True)
    for name in ("model_0.pt", "config.yaml", "run_info.json"):  # an earlier chunk's files
        (tmp_path / run / name).touch()
    done = _run_train_chunk(
        tmp_path,
        "echo 'Module gimwarp.env loaded'\n"
        + ("echo 'Traceback: boom'\nexit 1\n" if fails else "")
        + f"mkdir -p {run} && touch {run}/model_3.pt {run}/config.yaml {run}/run_info.json\n",
        *("gimloco", "grid", "3", "1", "out"),
    )
    out = tmp_path / "out"
    if fails:
        assert done.returncode == 1
        assert "train.py failed" in done.stderr and "out/train.log" in done.stderr
        assert "boom" in done.stderr and "boom" in (out / "train.log").read_text()
        assert sorted(p.name for p in out.iterdir()) == ["train.log"]
    else:
        assert done.returncode == 0, done.stderr
        assert sorted(p.name for p in out.iterdir()) == ["chunk.tgz", "model_3.pt"]


def test_train_chunk_resumes_from_the_newest_checkpoint(tmp_path):
    """scripts/train_chunk.sh RESUME_CHECKPOINT "last": train.py gets --resume with the newest
    model_*.pt of the run's folder (the warm GPU machine's logs/), not the highest number; and
    TOTAL_MINUTES as --max-total-minutes."""
    import os

    run = tmp_path / "logs/gimloco/gimloco_grid_s1_r2"
    run.mkdir(parents=True)
    for i, name in enumerate(("model_100.pt", "model_75.pt", "config.yaml", "run_info.json")):
        (run / name).touch()
        os.utime(run / name, (1_000_000 + i, 1_000_000 + i))  # model_75.pt written last
    done = _run_train_chunk(
        tmp_path,
        f'echo "$@" > {tmp_path}/args.txt\ntouch {run}/model_9.pt\n',
        *("gimloco", "grid", "3", "1", "out", "last"),
        RUN_SUFFIX="_r2",
        TOTAL_MINUTES="20",
    )
    assert done.returncode == 0, done.stderr
    args = (tmp_path / "args.txt").read_text().split()
    assert args[args.index("--resume") + 1] == "logs/gimloco/gimloco_grid_s1_r2/model_75.pt"
    assert args[args.index("--run-name") + 1] == "gimloco_grid_s1_r2"
    assert args[args.index("--max-total-minutes") + 1] == "20"  # the run's budget across chunks


@pytest.mark.parametrize("carried", [True, False])
def test_train_chunk_resumes_on_a_fresh_machine_from_the_carried_checkpoint(tmp_path, carried):
    """RESUME_CHECKPOINT "last" where logs/ holds no checkpoint (a machine taken back, a later
    session): the one scripts/collect_chunk.sh kept in results/training/RUN/checkpoint/, which the
    call carries; with neither, the chunk fails before train.py starts, naming both places."""
    run = tmp_path / "logs/himloco/himloco_grid_s1_r3"
    kept = tmp_path / "results/training/himloco_grid_s1_r3/checkpoint"
    kept.mkdir(parents=True)
    if carried:
        (kept / "model_50.pt").touch()
    done = _run_train_chunk(
        tmp_path,
        f'echo "$@" > {tmp_path}/args.txt\nmkdir -p {run}\n'
        f"touch {run}/model_51.pt {run}/config.yaml {run}/run_info.json\n",
        *("himloco", "grid", "3", "1", "out", "last"),
        RUN_SUFFIX="_r3",
    )
    if carried:
        assert done.returncode == 0, done.stderr
        args = (tmp_path / "args.txt").read_text().split()
        resumed = args[args.index("--resume") + 1]
        assert resumed == "results/training/himloco_grid_s1_r3/checkpoint/model_50.pt"
        assert args[args.index("--run-name") + 1] == "himloco_grid_s1_r3"
        assert (tmp_path / "out" / "model_51.pt").exists()
    else:
        assert done.returncode == 2
        assert "logs/himloco/himloco_grid_s1_r3/" in done.stderr
        assert "results/training/himloco_grid_s1_r3/checkpoint/" in done.stderr
        assert not (tmp_path / "args.txt").exists()  # train.py never ran


def _stored_targets(tmp_path, name: str, steps: int, *overrides: str):
    """A rollout of train.py's runner as rsl-rl's learn loop runs it (act, env.step,
    process_env_step), noise and random episode starts off: (the estimator targets its storage
    holds, the observations env.step returned, the dones), one entry per step."""
    quiet = ("env.observations.add_noise=false", "env.init.random_episode_start=false", *overrides)
    args = _args(tmp_path, num_envs=4, num_steps_per_env=steps, run_name=name, overrides=quiet)
    runner, _, _ = train.setup(args)
    env, alg = runner.env, runner.alg
    torch.manual_seed(0)
    alg.train_mode()
    obs, seen, dones = env.get_observations(), [], []
    with torch.inference_mode():
        for _ in range(steps):
            obs, rewards, done, extras = env.step(alg.act(obs))
            seen.append(obs.clone())
            dones.append(done.clone())
            alg.process_env_step(obs, rewards, done, extras)
    return alg.storage.observations["estimator_target"].clone(), seen, dones


def _state_of(obs) -> torch.Tensor:
    """The estimator-target layout of a noiseless observation: policy[3:45] (command first, left
    out) and the critic's base velocity x 2 (its entries 45-47)."""
    return torch.cat([obs["policy"][:, 3:45], obs["critic"][:, 45:48]], dim=1)


def test_the_estimator_learns_each_step_from_the_next_state_reset_or_not(tmp_path):
    """The transition of step t stores the noiseless state that follows its action: o_{t+1}[3:45]
    and the base velocity x 2. At a reset env.step returns the new episode's observation, and the
    target stays the state the action led to (the pre-reset one), checked against the same run
    without the reset (a 20 s episode), which is the same run up to that step."""
    steps = 5
    targets, seen, dones = _stored_targets(tmp_path, "long", steps)
    assert not any(d.any() for d in dones)
    for t in range(steps):
        torch.testing.assert_close(targets[t], _state_of(seen[t]), rtol=0, atol=0)
    # 3 policy steps of 0.02 s: every env times out at the third step and starts afresh
    short, seen_short, dones_short = _stored_targets(tmp_path, "short", steps, "env.episode_length_s=0.06")
    assert [bool(d.all()) for d in dones_short] == [False, False, True, False, False]
    assert torch.equal(short[:3], targets[:3])  # up to the time-out, the long run's targets
    assert not torch.allclose(short[2], _state_of(seen_short[2]), atol=1e-3)  # not the new start
    for t in (3, 4):  # and from the new episode on, its own next states again
        torch.testing.assert_close(short[t], _state_of(seen_short[t]), rtol=0, atol=0)
