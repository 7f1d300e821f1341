"""Every command checks --device before any work and names the flag and this machine's devices."""

import pytest
import warp as wp

from gimwarp import bench, bench_learning, evaluate, play, profile, stand
from gimwarp.device import resolve_device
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


def test_the_env_checks_its_device_before_building_the_terrain(monkeypatch):
    import gimwarp.env as env_module

    def no_scene(cfg):
        raise AssertionError("the terrain was built")

    monkeypatch.setattr(env_module, "build_scene", no_scene)
    with pytest.raises(ValueError, match=r"^Go2Env device = 'tpu' is invalid"):
        Go2Env(TrainConfig().env, device="tpu")
