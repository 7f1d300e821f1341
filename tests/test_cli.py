"""Every command checks its values (the device among them) before any work, naming the flag, the
value and what is allowed."""

import pytest
import warp as wp

from gimwarp import bench, bench_learning, evaluate, play, profile, stand
from gimwarp.cli import resolve_device
from gimwarp.env import Go2Env
from gimwarp.train_config import TrainConfig


def test_resolve_device():
    assert resolve_device("cpu") == wp.get_device("cpu")
    assert resolve_device(None) == wp.get_device(None)
    cuda = [str(d) for d in wp.get_cuda_devices()]
    allowed = (
        rf"cpu or one of \[{', '.join(repr(d) for d in cuda)}\]"
        if cuda
        else r"cpu \(this machine has no CUDA device\)"
    )
    for bad in ("tpu", f"cuda:{len(cuda)}"):
        with pytest.raises(ValueError, match=rf"^--device = '{bad}' is invalid: allowed {allowed}$"):
            resolve_device(bad)


@pytest.mark.parametrize(
    "command",
    [
        lambda: bench.main(bench.BenchConfig(device="tpu")),
        lambda: bench_learning.main(bench_learning.BenchLearningConfig(device="tpu")),
        lambda: profile.main(profile.ProfileConfig(device="tpu")),
        lambda: stand.main(stand.StandConfig(device="tpu")),
        # the checkpoints need not exist: the device comes first
        lambda: evaluate.main(evaluate.EvaluateArgs(checkpoint=["missing.pt"], device="tpu")),
        lambda: play.main(play.PlayConfig(checkpoint="missing.pt", device="tpu")),
    ],
    ids=["bench", "bench_learning", "profile", "stand", "evaluate", "play"],
)
def test_commands_check_the_device_first(command):
    with pytest.raises(ValueError, match=r"^--device = 'tpu' is invalid"):
        command()


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (lambda: bench.main(bench.BenchConfig(num_envs=(8, 0))), r"--num-envs = 0 .* integer >= 1"),
        (lambda: bench.main(bench.BenchConfig(num_envs=())), r"--num-envs = \(\) .* one or more"),
        (lambda: bench.main(bench.BenchConfig(steps=0)), r"--steps = 0 .* integer >= 1"),
        (lambda: bench.main(bench.BenchConfig(warmup=-1)), r"--warmup = -1 .* integer >= 0"),
        (lambda: bench.main(bench.BenchConfig(repeats=0)), r"--repeats = 0 .* integer >= 1"),
        (
            lambda: bench.main(bench.BenchConfig(throughput=False, startup=False)),
            r"--no-throughput with --no-startup measures nothing",
        ),
        (
            lambda: bench.main(bench.BenchConfig(terrain="rough")),
            r"--terrain = 'rough' .* \['grid', 'flat'\]",
        ),
        (lambda: bench.main(bench.BenchConfig(resolution=0.0)), r"--resolution = 0.0 .* number > 0"),
        (lambda: bench.main(bench.BenchConfig(njmax=8)), r"--njmax = 8 .* integer >= 16"),
        (lambda: bench.main(bench.BenchConfig(startup_num_envs=0)), r"--startup-num-envs = 0"),
        (lambda: profile.main(profile.ProfileConfig(steps=0)), r"--steps = 0 .* integer >= 1"),
        (lambda: profile.main(profile.ProfileConfig(top=-1)), r"--top = -1 .* integer >= 0"),
        (lambda: profile.main(profile.ProfileConfig(terrain="rough")), r"--terrain = 'rough'"),
        (lambda: stand.main(stand.StandConfig(seconds=float("nan"))), r"--seconds = nan .* number > 0"),
        (lambda: stand.main(stand.StandConfig(decimation=0)), r"--decimation = 0 .* integer >= 1"),
        (lambda: bench_learning.main(bench_learning.BenchLearningConfig(iterations=0)), r"--iterations = 0"),
        (
            lambda: bench_learning.main(bench_learning.BenchLearningConfig(variants=("gimloco", "rma"))),
            r"--variants = 'rma' .* one of \['gimloco'",
        ),
        (
            lambda: evaluate.main(evaluate.EvaluateArgs(checkpoint=["missing.pt"], device="cpu", trials=0)),
            r"--trials = 0 .* integer >= 1",
        ),
    ],
)
def test_commands_check_their_values_first(command, message, monkeypatch):
    # nothing may be built before the check
    import gimwarp.env as env_module

    monkeypatch.setattr(env_module.Go2Env, "__init__", lambda *a, **k: pytest.fail("an env was built"))
    monkeypatch.setattr(stand.StandingGo2, "__init__", lambda *a, **k: pytest.fail("a model was built"))
    with pytest.raises(ValueError, match=message):
        command()


def test_the_env_checks_its_device_before_building_the_terrain(monkeypatch):
    import gimwarp.env as env_module

    def no_scene(cfg):
        raise AssertionError("the terrain was built")

    monkeypatch.setattr(env_module, "build_scene", no_scene)
    with pytest.raises(ValueError, match=r"^Go2Env device = 'tpu' is invalid"):
        Go2Env(TrainConfig().env, device="tpu")


def test_a_file_that_is_no_checkpoint_is_named(tmp_path):
    import torch

    from gimwarp.export import load_policy

    text = tmp_path / "notes.pt"
    text.write_text("# not a checkpoint\n")
    with pytest.raises(ValueError, match=r"--checkpoint = '.*notes.pt' is invalid: not a torch checkpoint"):
        load_policy(str(text))
    other = tmp_path / "weights.pt"
    torch.save({"model": {}}, other)  # a torch file of something else
    with pytest.raises(
        ValueError, match=r"--checkpoint = '.*weights.pt' is invalid: not a train.py checkpoint \(no config"
    ):
        load_policy(str(other))
    with pytest.raises(ValueError, match=r"--checkpoint = '.*missing.pt' is invalid: allowed an existing"):
        load_policy(str(tmp_path / "missing.pt"))
    import train

    for path, why in ((text, "not a torch checkpoint"), (other, r"not a train.py checkpoint \(no config")):
        with pytest.raises(ValueError, match=rf"--resume = '.*{path.name}' is invalid: {why}"):
            train.main(train.TrainArgs(device="cpu", resume=str(path), export=False))
