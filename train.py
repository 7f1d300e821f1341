"""gimwarp's main job.

Training (GIM estimator + dual-branch policy + PPO on rsl-rl) arrives with the learning issue; until
then this runs the real simulation that exists: N Go2s standing under the project's PD kernel in
MuJoCo Warp on the chosen device, printing physics and env steps/s. There is no training loop here
yet, and nothing pretends to be one.

    python train.py                      # CUDA if present (4096 envs), else a small CPU run
    python train.py --num-envs 16384 --seconds 10 --device cuda
"""

from __future__ import annotations

import dataclasses

import tyro
import warp as wp

from gimwarp import stand


@dataclasses.dataclass
class TrainArgs:
    num_envs: int | None = None
    """Number of robots; None: 4096 on CUDA, 16 on CPU (a run of about a minute on a laptop)."""
    seconds: float | None = None
    """Simulated seconds; None: 10 on CUDA, 2 on CPU."""
    device: str | None = None
    """Warp device ("cpu", "cuda", "cuda:N"); None: CUDA when present, else CPU."""


def main(args: TrainArgs) -> None:
    device = wp.get_device(args.device)
    on_gpu = device.is_cuda
    num_envs = args.num_envs or (4096 if on_gpu else 16)
    seconds = args.seconds or (10.0 if on_gpu else 2.0)
    if not on_gpu:
        print(f"No GPU selected: running the small CPU configuration ({num_envs} envs, {seconds} s).")
    print("Training arrives with the learning issue; this job simulates standing Go2s under the PD law.")
    stand.main(stand.StandConfig(num_envs=num_envs, seconds=seconds, device=str(device)))


if __name__ == "__main__":
    main(tyro.cli(TrainArgs))
