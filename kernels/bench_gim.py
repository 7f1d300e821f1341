"""Benchmark: the GIM update against the history encodings the paper compares (Table IV).

    python -m kernels.bench_gim [--device cpu|cuda] [--num-envs 4096 16384 65536]

Per rollout step, for each num_envs:
- GIM update (one Warp launch, the kernel compiled for (dim, window); on CUDA timed inside a
  captured graph of --graph-steps updates, and eagerly, to show the launch overhead), with the
  effective bandwidth of the bytes it must move;
- stacking a 6-step history for an MLP (HIMloco's torch.cat of the (N, 6*45) buffer per step);
- with --compare-previous (default), the other window kernels on observers like it, timed the same
  way: the generic kernel (runtime dim and window), the unrolled kernel whose threads store their
  own states (the default before the tiled store) and, on CUDA, the tiled one without the ring
  prefetch (the default before it), the thread store with it, and other blocks.
Per learning minibatch (PPO: 4096 envs * 24 steps / 4 minibatches by default), forward + backward:
- a TCN encoder over a 50-step history (RMA-style adaptation module: per-step linear 45 -> 32,
  three 1-D convolutions, linear -> 19), which must be recomputed on every minibatch;
- an MLP encoder on the GIM state (450 -> 512 -> 256 -> 128 -> 19), computed once in the rollout;
- the same MLP on the stacked 6 x 45 history (270 inputs), HIMloco's estimator.
Figures on this CPU are for checking the script; the GPU figures are to be taken on an H100.
"""

import dataclasses
import itertools
import platform
import time

import torch
import warp as wp

from kernels.gim import GIMObserver
from kernels.gim_update import TILE_BLOCK, encode_window_per_channel

NUM_CHANNELS = 45
LATENT = 19  # HIMloco: 3 velocity + 16 latent


def _sync(device: wp.Device) -> None:
    wp.synchronize_device(device)
    if device.is_cuda:
        torch.cuda.synchronize(wp.device_to_torch(device))


def _time(fn, device: wp.Device, iters: int, warmup: int = 3) -> float:
    """Seconds per call of fn, synchronising only around the timed loop."""
    for _ in range(warmup):
        fn()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    _sync(device)
    return (time.perf_counter() - t0) / iters


def _time_update(update, device: wp.Device, steps: int) -> tuple[float, float]:
    """(seconds per update in a graph or loop, seconds per eager update)."""
    eager = _time(update, device, steps, warmup=10)
    if not device.is_cuda:
        return eager, eager
    with wp.ScopedCapture(device=device) as cap:
        for _ in range(steps):
            update()
    graph = _time(lambda: wp.capture_launch(cap.graph), device, 10) / steps
    return graph, eager


def bench_gim(
    num_envs: int,
    device: wp.Device,
    steps: int,
    dim: int,
    window: int,
    tiled: bool | None = None,
    block_dim: int = TILE_BLOCK,
    prefetch: bool | None = None,
) -> tuple[float, float]:
    """(seconds per update in a graph or loop, seconds per eager update); tiled / block_dim /
    prefetch pick the window kernel's state store and ring loads (the observer's default: tiled
    on CUDA, TILE_BLOCK threads, prefetch on CUDA)."""
    ob = GIMObserver(num_envs, NUM_CHANNELS, dim=dim, window=window, device=device)
    if tiled is not None:
        ob._set_window_kernel(tiled, block_dim, prefetch)
    obs = torch.randn((num_envs, NUM_CHANNELS), device=wp.device_to_torch(device))
    return _time_update(lambda: ob.update(obs), device, steps)


def bench_gim_previous(
    num_envs: int, device: wp.Device, steps: int, dim: int, window: int
) -> tuple[float, float]:
    """bench_gim for the generic kernel (runtime dim and window; the previous default), driven on
    the device buffers of an observer like bench_gim's: same arrays, same bytes, same results."""
    ob = GIMObserver(num_envs, NUM_CHANNELS, dim=dim, window=window, device=device)
    obs = wp.from_torch(torch.randn((num_envs, NUM_CHANNELS), device=wp.device_to_torch(device)))

    def update():
        encode_window_per_channel(
            obs, ob.weights, ob._reset_weights, ob._reset_fill, ob._ring, ob._ctrl, ob._state
        )

    return _time_update(update, device, steps)


def bench_physics(mjcf: str, num_envs: int, device: wp.Device, steps: int) -> float:
    """Seconds per raw mujoco_warp.step of the given MJCF at nworld = num_envs (graph on CUDA): the
    2 % budget of the GIM update is measured against this, in the same run."""
    import mujoco
    import mujoco_warp as mjw

    mjm = mujoco.MjModel.from_xml_path(mjcf)
    mjd = mujoco.MjData(mjm)
    if mjm.nkey:
        mujoco.mj_resetDataKeyframe(mjm, mjd, 0)
    mujoco.mj_forward(mjm, mjd)
    with wp.ScopedDevice(device):
        m = mjw.put_model(mjm)
        m.opt.warn_overflow = 0
        d = mjw.put_data(mjm, mjd, nworld=num_envs, nconmax=16, njmax=96)
        mjw.step(m, d)  # load every kernel before timing / capture
        if not device.is_cuda:
            return _time(lambda: mjw.step(m, d), device, max(steps // 10, 1), warmup=1)
        with wp.ScopedCapture() as cap:
            for _ in range(steps):
                mjw.step(m, d)
        return _time(lambda: wp.capture_launch(cap.graph), device, 3, warmup=1) / steps


def bench_stack(num_envs: int, device: wp.Device, steps: int, history: int = 6) -> float:
    tdev = wp.device_to_torch(device)
    obs = torch.randn((num_envs, NUM_CHANNELS), device=tdev)
    buf = [torch.zeros((num_envs, history * NUM_CHANNELS), device=tdev)]

    def step():
        buf[0] = torch.cat((obs, buf[0][:, :-NUM_CHANNELS]), dim=-1)

    return _time(step, device, steps, warmup=10)


class TCNEncoder(torch.nn.Module):
    """RMA's adaptation module shape: per-step embedding, 3 strided 1-D convolutions, linear head."""

    def __init__(self, channels: int, history: int, out: int):
        super().__init__()
        self.embed = torch.nn.Sequential(torch.nn.Linear(channels, 32), torch.nn.ELU())
        self.conv = torch.nn.Sequential(
            torch.nn.Conv1d(32, 32, 8, stride=4),
            torch.nn.ELU(),
            torch.nn.Conv1d(32, 32, 5, stride=1),
            torch.nn.ELU(),
            torch.nn.Conv1d(32, 32, 5, stride=1),
            torch.nn.ELU(),
        )
        with torch.no_grad():
            n = self.conv(torch.zeros(1, 32, history)).numel()
        self.head = torch.nn.Linear(n, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: (batch, history, channels)
        h = self.embed(x).transpose(1, 2)
        return self.head(self.conv(h).flatten(1))


def _mlp(inputs: int, out: int) -> torch.nn.Module:
    dims = [inputs, 512, 256, 128]
    layers = []
    for a, b in itertools.pairwise(dims):
        layers += [torch.nn.Linear(a, b), torch.nn.ELU()]
    return torch.nn.Sequential(*layers, torch.nn.Linear(dims[-1], out))


def bench_learning(model: torch.nn.Module, x: torch.Tensor, device: wp.Device, iters: int) -> float:
    def step():
        model.zero_grad(set_to_none=True)
        model(x).square().mean().backward()

    return _time(step, device, iters)


@dataclasses.dataclass
class BenchGIMConfig:
    device: str = "cuda" if torch.cuda.is_available() else "cpu"
    """"cpu" or "cuda"."""
    num_envs: tuple[int, ...] = (4096, 16384, 65536)
    """Env counts to measure."""
    graph_steps: int = 100
    """Updates per captured graph / timed loop."""
    minibatch: int = 4096 * 24 // 4
    """Samples per learning minibatch (PPO: 4096 envs x 24 steps / 4 minibatches)."""
    tcn_history: int = 50
    """Steps of history the TCN encodes."""
    learn_iters: int = 20
    """Timed forward + backward passes per encoder."""
    dim: int = 10
    """GIM state dimension per channel."""
    window: int = 6
    """GIM window T."""
    physics_mjcf: str | None = None
    """Also time raw mujoco_warp.step of this MJCF (e.g. assets/go2/go2.xml) per num_envs."""
    tf32: bool = False
    """TF32 tensor cores for the encoders' matmuls and the TCN's convolutions alike; off: float32
    for both (torch's default would give the convolutions alone TF32, favouring the TCN)."""
    compare_previous: bool = True
    """Also time the other window kernels: the generic one (runtime dim and window), the unrolled
    one storing each state from its own thread (the default before the tiled store), and the tiled
    one with other block sizes."""


def main(args: BenchGIMConfig) -> None:
    if args.device not in ("cpu", "cuda"):
        raise ValueError(f"--device {args.device!r} is invalid: allowed cpu, cuda")
    wp.config.quiet = True
    wp.init()
    torch.backends.cuda.matmul.allow_tf32 = args.tf32
    torch.backends.cudnn.allow_tf32 = args.tf32
    device = wp.get_device("cuda:0" if args.device == "cuda" else "cpu")
    tdev = wp.device_to_torch(device)
    name = torch.cuda.get_device_name(tdev) if device.is_cuda else (platform.processor() or "cpu")
    print(f"device: {device} ({name}); warp {wp.__version__}; torch {torch.__version__}; TF32 {args.tf32}")
    print(f"GIM: {NUM_CHANNELS} channels, dim {args.dim}, window {args.window}")
    # Bytes the direct ring form must move per (env, channel) per step (see kernels/gim_update.py).
    bytes_per = 4 * args.window + 4 * args.dim + 8

    print()
    print("per rollout step (us)")
    header = f"{'num_envs':>9} | {'GIM update':>10} | {'GIM eager':>9} | {'GIM GB/s':>8} | {'stack 6x45':>10}"
    if args.physics_mjcf:
        header += f" | {'physics step':>12} | {'GIM/physics':>11}"
    print(header)
    current = {}
    for n in args.num_envs:
        gim, eager = bench_gim(n, device, args.graph_steps, args.dim, args.window)
        current[n] = gim
        stack = bench_stack(n, device, args.graph_steps)
        gbs = n * NUM_CHANNELS * bytes_per / gim / 1e9
        row = f"{n:>9} | {gim * 1e6:>10.1f} | {eager * 1e6:>9.1f} | {gbs:>8.1f} | {stack * 1e6:>10.1f}"
        if args.physics_mjcf:
            phys = bench_physics(args.physics_mjcf, n, device, args.graph_steps)
            row += f" | {phys * 1e6:>12.1f} | {100 * gim / phys:>10.2f}%"
        print(row)
    if device.is_cuda:
        print(
            f"(GIM update: inside a CUDA graph of {args.graph_steps} updates; eager: one wp.launch per step)"
        )
    if args.compare_previous:
        # Rows labelled by kernel, so that each num_envs still has one row starting with its number.
        others = [("generic", None), ("thread", (False, TILE_BLOCK, False))]
        if device.is_cuda:
            # the default is pf-tile{TILE_BLOCK}; tile{TILE_BLOCK} was it before the prefetch
            others += [
                ("pf-thread", (False, TILE_BLOCK, True)),
                (f"tile{TILE_BLOCK}", (True, TILE_BLOCK, False)),
            ]
            others += [(f"pf-tile{b}", (True, b, True)) for b in (64, 256) if b != TILE_BLOCK]
        print()
        print(
            "GIM update with the other kernels (us): generic = runtime dim and window; thread = "
            "unrolled, each thread storing its own state; tileN = tiled store, N threads per block; "
            "pf- = the same with the ring column prefetched before the control word"
        )
        header = f"{'kernel':>9} | {'num_envs':>8} | {'GIM update':>10} | {'GIM eager':>9} | {'GIM GB/s':>8}"
        print(header + " | speed-up")
        for label, kind in others:
            for n in args.num_envs:
                if kind is None:
                    t, eager = bench_gim_previous(n, device, args.graph_steps, args.dim, args.window)
                else:
                    t, eager = bench_gim(n, device, args.graph_steps, args.dim, args.window, *kind)
                gbs = n * NUM_CHANNELS * bytes_per / t / 1e9
                row = f"{label:>9} | {n:>8} | {t * 1e6:>10.1f} | {eager * 1e6:>9.1f} | {gbs:>8.1f}"
                print(row + f" | {t / current[n]:>7.2f}x")
        print("(speed-up: that kernel's time / the default's, same observer arrays and bytes)")

    torch.manual_seed(0)
    mb = args.minibatch
    cases = [
        (
            f"TCN over {args.tcn_history} steps",
            TCNEncoder(NUM_CHANNELS, args.tcn_history, LATENT),
            torch.randn(mb, args.tcn_history, NUM_CHANNELS),
        ),
        (
            "MLP on GIM state (450)",
            _mlp(NUM_CHANNELS * args.dim, LATENT),
            torch.randn(mb, NUM_CHANNELS * args.dim),
        ),
        ("MLP on stacked 6x45 (270)", _mlp(NUM_CHANNELS * 6, LATENT), torch.randn(mb, NUM_CHANNELS * 6)),
    ]
    print()
    print(f"per learning minibatch of {mb} samples, forward + backward (ms)")
    results = []
    for label, model, x in cases:
        model, x = model.to(tdev), x.to(tdev)
        results.append(bench_learning(model, x, device, args.learn_iters))
        print(f"{label:>27} | {results[-1] * 1e3:>9.2f}")
    print(f"TCN / GIM-MLP: {results[0] / results[1]:.1f}x")


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BenchGIMConfig))
