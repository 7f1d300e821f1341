"""Throughput of the full env step against raw MuJoCo Warp physics, measured in one run.

    python -m gimwarp.bench --device cuda --num-envs 4096 8192 16384 --steps 500
    python -m gimwarp.bench --device cpu --num-envs 64 --steps 20

For each num_envs it builds the env on the curriculum grid and prints:
- env steps/s of `env.step` with uniform random actions in [-1, 1] (graph-captured step on CUDA),
  the median of --repeats wall-clock blocks of --steps steps, each block printed too;
- raw physics: `decimation` x `mujoco_warp.step` on the same model and data, in env steps/s
  (physics steps/s / decimation), i.e. the ceiling, and the env's share of it;
- the per-step split, timed in place with CUDA events around the env's two graphs: physics (PD
  kernel + mujoco_warp.step x decimation) and the project's other kernels (state, rewards, resets,
  commands, observations, GIM); and the torch side (random actions and the clamped copy into the
  env's action buffer), timed alone; the rest of the wall-clock step (the gap between graph
  launches, the episode log every log_interval steps) is printed as the remainder;
- the raw ceiling is replayed on the env's own states (interleaved with env steps, which reset the
  robots it lets fall), so that both see robots standing on the same terrain; on a state where
  robots lie on the ground it would be far slower. It is MuJoCo Warp's own collision of every geom
  (no guard, no project collision), so its contact set differs from the env's: both counts are
  printed. Each raw replay is timed by CUDA events around its graph (no launch gap counted), the
  env by the wall clock over pipelined steps: the share of raw is the stricter for it;
- start-up: terrain build, model build, and the first steps (JIT compilation, then the graph
  capture), with a cold and with a warm cache (each in a fresh process): Warp's kernel cache and
  the CUDA driver's JIT cache both start empty for the cold one (the OS file cache is not cleared).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import mujoco_warp as mjw
import torch
import warp as wp

from gimwarp.cli import check_choice, check_int, check_positive, invalid, resolve_device
from gimwarp.config import TERRAIN_KINDS, EnvConfig
from gimwarp.env import Go2Env


@dataclasses.dataclass
class BenchConfig:
    device: str | None = None
    """Warp device; None: CUDA when present, else CPU."""
    num_envs: tuple[int, ...] = (4096, 8192, 16384)
    """Env counts to measure."""
    steps: int = 300
    """Timed env steps per measurement (after warm-up)."""
    warmup: int = 20
    """Untimed env steps first (also lets resets spread out)."""
    repeats: int = 3
    """Wall-clock blocks of `steps` env steps; the table's env figure is their median and prints
    each block (a fresh machine's first process has read 0.65-0.78 of raw where the next read 0.96:
    the blocks show whether such a reading is a transient)."""
    terrain: str = "grid"
    """"grid" (the curriculum grid) or "flat"."""
    leg_collisions: bool = True
    """Keep the thigh/calf collision geoms (the collision penalty's input); off measures their cost."""
    hfield_guard: bool = True
    """sim.guard_hfield_contacts (kernels/hfield_contacts.py, inside every physics step) when
    MuJoCo Warp collides the feet and legs (--no-project-hfield-collision); off measures its
    cost. The raw-physics ceiling never runs it."""
    project_hfield_collision: bool = True
    """sim.project_hfield_collision (the env's default): the feet and legs collide with the terrain
    by the project's prism contacts (kernels/hfield_collision.py); --no-project-hfield-collision
    measures MuJoCo Warp's collision with the guard (or without it: --no-hfield-guard). The raw
    ceiling stays MuJoCo Warp's own collision of every geom (a second model of the same
    randomisation)."""
    resolution: float | None = None
    """Heightfield sample spacing of the grid in m; None: the config's (0.05). Measures its cost."""
    nconmax: int | None = None
    """Contact slots per world (pooled over worlds); None: the config's. Measures the capacity's cost."""
    njmax: int | None = None
    """Constraint rows per world; None: the config's."""
    compile_workers: int | None = None
    """sim.compile_workers of every env built (1: Warp's lazy one-at-a-time compile); None: the
    config's (parallel on CUDA). Compares start-up with and without the parallel precompile."""
    throughput: bool = True
    """Measure the env step against the raw ceiling for each num_envs (off, --no-throughput: the
    start-up alone, about 100 s on a fresh GPU machine instead of 3-4 minutes)."""
    startup: bool = True
    """Also measure start-up with a cold and a warm kernel cache, in fresh processes."""
    startup_num_envs: int = 4096
    """num_envs of the start-up measurement (CPU: the smallest of num_envs)."""
    json_out: str | None = None
    """Write the results as JSON here too."""


def _sync(device: wp.Device) -> None:
    wp.synchronize_device(device)


def _time(fn, iters: int, device: wp.Device) -> float:
    """Seconds per call of fn (after one untimed call), synchronised at both ends."""
    fn()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    _sync(device)
    return (time.perf_counter() - t0) / iters


def machine_load(device: wp.Device) -> dict:
    """The host's 1-minute load average and, on CUDA, the GPU's SM clock in MHz (nvidia-smi, by
    the device's ordinal; None where it is missing): what a low reading is checked against (a busy
    host launches late, a clocked-down GPU runs slow)."""
    clock = None
    if device.is_cuda and shutil.which("nvidia-smi"):
        query = [
            "nvidia-smi",
            "--query-gpu=clocks.sm",
            "--format=csv,noheader,nounits",
            "-i",
            str(device.ordinal),
        ]
        out = subprocess.run(query, capture_output=True, text=True, timeout=10)
        if out.returncode == 0 and out.stdout.strip().isdigit():
            clock = int(out.stdout.strip())
    return {"load_avg_1min": os.getloadavg()[0], "gpu_sm_clock_mhz": clock}


def _graph_or_call(fn, device: wp.Device):
    """A callable replaying fn as a CUDA graph (fn's kernels loaded first), or fn itself on CPU."""
    if not device.is_cuda:
        return fn
    with wp.ScopedDevice(device):
        fn()
        with wp.ScopedCapture() as cap:
            fn()
    graph = cap.graph
    return lambda: wp.capture_launch(graph)


def env_config(
    num_envs: int,
    terrain: str,
    leg_collisions: bool = True,
    resolution: float | None = None,
    nconmax: int | None = None,
    njmax: int | None = None,
    compile_workers: int | None = None,
    hfield_guard: bool = True,
    project_hfield_collision: bool = True,
) -> EnvConfig:
    cfg = EnvConfig(num_envs=num_envs)
    grid = cfg.terrain.grid
    if resolution is not None:
        grid = dataclasses.replace(grid, resolution=resolution)
    sim = dataclasses.replace(
        cfg.sim,
        leg_collisions=leg_collisions,
        compile_workers=compile_workers,
        guard_hfield_contacts=hfield_guard,
        project_hfield_collision=project_hfield_collision,
    )
    if nconmax is not None:
        sim = dataclasses.replace(sim, nconmax=nconmax)
    if njmax is not None:
        sim = dataclasses.replace(sim, njmax=njmax)
    return dataclasses.replace(
        cfg, terrain=dataclasses.replace(cfg.terrain, kind=terrain, grid=grid), sim=sim
    )


class StageTimer:
    """CUDA events around the env's two graphs (physics | rest), one triple per step."""

    def __init__(self, steps: int, device: wp.Device):
        self.events = [[wp.Event(device, enable_timing=True) for _ in range(3)] for _ in range(steps)]
        self.i = 0

    def record(self, k: int) -> None:
        wp.record_event(self.events[self.i][k])
        if k == 2:
            self.i += 1

    def totals_ms(self) -> tuple[float, float]:
        """Summed (physics, rest) milliseconds over the recorded steps."""
        ev = self.events[: self.i]
        phys = sum(wp.get_event_elapsed_time(e[0], e[1]) for e in ev)
        rest = sum(wp.get_event_elapsed_time(e[1], e[2]) for e in ev)
        return phys, rest


def measure(
    num_envs: int,
    steps: int,
    warmup: int,
    terrain: str,
    device: str | None,
    legs: bool = True,
    resolution: float | None = None,
    nconmax: int | None = None,
    njmax: int | None = None,
    compile_workers: int | None = None,
    hfield_guard: bool = True,
    project_hfield_collision: bool = True,
    repeats: int = 1,
) -> dict:
    """One row of the table."""
    t0 = time.perf_counter()
    cfg = env_config(
        num_envs,
        terrain,
        legs,
        resolution,
        nconmax,
        njmax,
        compile_workers,
        hfield_guard,
        project_hfield_collision,
    )
    env = Go2Env(cfg, device=device)
    build = time.perf_counter() - t0
    dev = env.wp_device
    t1 = time.perf_counter()
    env.compile()
    _sync(dev)
    first_step = time.perf_counter() - t1
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.empty((num_envs, 12), device=env.device)

    def torch_side():
        actions.uniform_(-1.0, 1.0, generator=gen)
        torch.clamp(actions, -100.0, 100.0, out=env._actions_t)

    def full_step():
        actions.uniform_(-1.0, 1.0, generator=gen)
        env.step(actions)

    for _ in range(warmup):
        full_step()
    # 1. The env step as a user runs it: wall clock over `steps` steps, `repeats` times (the median
    # is the figure).
    blocks = [_time(full_step, steps, dev) for _ in range(repeats)]
    env_step = statistics.median(blocks)
    load = machine_load(dev)  # right after the timed blocks
    env_contacts = float(env.d.nacon.numpy()[0]) / num_envs  # the env's own load, before any raw step
    env_rows = env.d.nefc.numpy()
    # 2. The same steps split in place: physics graph vs the rest (CUDA events), torch alone.
    if dev.is_cuda:
        env.stage_timer = StageTimer(steps, dev)
        for _ in range(steps):
            full_step()
        phys_ms, rest_ms = env.stage_timer.totals_ms()
        env.stage_timer = None
        physics, kernels = phys_ms / 1e3 / steps, rest_ms / 1e3 / steps
    else:
        with wp.ScopedDevice(dev):
            physics = _time(env._physics, steps, dev)
            kernels = _time(env._post_physics, steps, dev)
    torch_time = _time(torch_side, steps, dev)

    # 3. Raw physics ceiling: decimation x mujoco_warp.step alone (no PD kernel), replayed on the
    # env's own states (interleaved with env steps, which keep resetting fallen robots), so the
    # contact load is the one the env sees. MuJoCo Warp alone: the project's heightfield guard (its
    # contactfilter callback) is off while the ceiling runs or is captured; with the project's
    # heightfield collision the ceiling runs a model with all of MuJoCo Warp's collision instead.
    raw_m = env.put_physics_model(mujoco_warp_collision=True) if env.project_collided else env.m

    def raw():
        guard, raw_m.callback.contactfilter = raw_m.callback.contactfilter, None
        try:
            for _ in range(env.cfg.sim.decimation):
                mjw.step(raw_m, env.d)
        finally:
            raw_m.callback.contactfilter = guard

    with wp.ScopedDevice(dev):
        raw_fn = _graph_or_call(raw, dev)
        raw_total = 0.0
        for _ in range(steps):
            full_step()
            if dev.is_cuda:
                a, b = wp.Event(dev, enable_timing=True), wp.Event(dev, enable_timing=True)
                wp.record_event(a)
                raw_fn()
                wp.record_event(b)
                raw_total += wp.get_event_elapsed_time(a, b) / 1e3
            else:
                t = time.perf_counter()
                raw_fn()
                raw_total += time.perf_counter() - t
        raw_step = raw_total / steps
        raw_contacts = float(env.d.nacon.numpy()[0]) / num_envs  # the last raw replay's
    return {
        "num_envs": num_envs,
        "env_steps_per_s": num_envs / env_step,
        "raw_env_steps_per_s": num_envs / raw_step,
        "raw_physics_steps_per_s": num_envs * env.cfg.sim.decimation / raw_step,
        "share_of_raw": raw_step / env_step,
        "ms_env_step": 1e3 * env_step,
        "ms_env_step_blocks": [1e3 * b for b in blocks],
        **load,
        "ms_raw_physics": 1e3 * raw_step,
        "ms_physics": 1e3 * physics,
        "ms_kernels": 1e3 * kernels,
        "ms_torch": 1e3 * torch_time,
        "ms_remainder": 1e3 * (env_step - physics - kernels - torch_time),
        "s_terrain": env.startup_seconds["terrain"],
        "s_build": build,
        "s_first_step": first_step,
        "contacts_per_env": env_contacts,
        "raw_contacts_per_env": raw_contacts,
        "constraint_rows_per_env": float(env_rows.mean()),
        "max_constraint_rows": int(env_rows.max()),
        "nconmax": env.cfg.sim.nconmax,
        "njmax": env.cfg.sim.njmax,
    }


def _startup_subprocess(
    num_envs: int, terrain: str, device: str, cache: str, compile_workers: int | None = None
) -> dict:
    code = (
        "import json, time; t0 = time.perf_counter()\n"
        "import warp as wp; wp.config.quiet = True\n"
        "from gimwarp.bench import env_config\n"
        "from gimwarp.env import Go2Env\n"
        "imports = time.perf_counter() - t0\n"
        "import sys; sys.stderr.write('IMPORTS_DONE\\n'); sys.stderr.flush()\n"
        f"cfg = env_config({num_envs}, {terrain!r}, compile_workers={compile_workers!r})\n"
        f"env = Go2Env(cfg, device={device!r})\n"
        "t1 = time.perf_counter(); env.compile(); wp.synchronize_device(env.wp_device)\n"
        "t2 = time.perf_counter()\n"
        "slowest = sorted(env.compile_seconds.items(), key=lambda kv: -kv[1])[:5]\n"
        "print('STARTUP' + json.dumps({**env.startup_seconds, 'imports': imports, 'total': t2 - t0,\n"
        "    'first_step': t2 - t1, 'slowest_modules': slowest}))\n"
    )
    # Warp's kernel cache and the CUDA driver's JIT cache (PTX compiled for the card) both in `cache`
    env = {**os.environ, "WARP_CACHE_PATH": cache, "CUDA_CACHE_PATH": os.path.join(cache, "cuda")}
    # -X importtime: each import's own time on stderr, read up to the marker (the imports phase)
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code], env=env, capture_output=True, text=True, check=True
    )
    line = next(x for x in out.stdout.splitlines() if x.startswith("STARTUP"))
    result = json.loads(line[len("STARTUP") :])
    by_package = import_seconds_by_package(out.stderr.split("IMPORTS_DONE")[0])
    result["imports_by_package"] = sorted(by_package.items(), key=lambda kv: -kv[1])[:6]
    return result


def import_seconds_by_package(report: str) -> dict[str, float]:
    """`python -X importtime`'s report summed by top-level package: each module's own time (the
    report's "self" column, microseconds) goes to the package its name starts with, so the packages
    add up to the whole import time (the outermost lines' cumulative column). Other lines are skipped."""
    seconds: dict[str, float] = {}
    for row in report.splitlines():
        if not row.startswith("import time:"):
            continue
        own, _, name = row[len("import time:") :].split("|", 2)
        if not own.strip().isdigit():
            continue  # the header
        package = name.strip().split(".")[0]
        seconds[package] = seconds.get(package, 0.0) + int(own) * 1e-6
    return seconds


def _startup_line(name: str, num_envs: int, s: dict, workers: int | None) -> str:
    """One start-up's phases, summing to its total (the rest: Go2Env's own host work), and the
    parallel compile's slowest modules."""
    phases = [
        ("imports", s["imports"]),
        ("device", s["device"]),
        ("terrain", s["terrain"]),
        ("scene", s["scene"]),
        ("model", s["model"]),
        (
            f"parallel compile ({s.get('precompile_modules', 0)} modules, workers {workers or 'default'})",
            s.get("precompile", 0.0),
        ),
        ("first reset", s["first_reset"]),
        ("first steps (JIT, capture)", s["first_step"]),
    ]
    rest = s["total"] - sum(t for _, t in phases)
    line = (
        f"start-up ({name} Warp and CUDA caches, num_envs {num_envs}): {s['total']:.1f} s = "
        + " + ".join(f"{label} {t:.1f} s" for label, t in phases)
        + f" + rest {rest:.1f} s"
    )
    if s.get("imports_by_package"):
        line += "\n  imports by package: " + ", ".join(f"{m} {t:.1f} s" for m, t in s["imports_by_package"])
    if any(t >= 0.05 for _, t in s["slowest_modules"]):  # a warm cache loads in ms
        line += "\n  slowest modules: " + ", ".join(f"{m} {t:.1f} s" for m, t in s["slowest_modules"])
    return line


def check(cfg: BenchConfig) -> wp.Device:
    """Every value before the first measurement (a later env count would fail after the earlier ones
    ran); the device."""
    if not cfg.num_envs:
        raise invalid("--num-envs", cfg.num_envs, "one or more integers >= 1")
    for n in cfg.num_envs:
        check_int("--num-envs", n, 1)
    check_int("--steps", cfg.steps, 1)
    check_int("--warmup", cfg.warmup, 0)
    check_int("--repeats", cfg.repeats, 1)
    check_choice("--terrain", cfg.terrain, TERRAIN_KINDS)
    if cfg.resolution is not None:
        check_positive("--resolution", cfg.resolution)
    for flag, value, low in (
        ("--nconmax", cfg.nconmax, 4),
        ("--njmax", cfg.njmax, 16),
        ("--compile-workers", cfg.compile_workers, 1),
    ):
        if value is not None:
            check_int(flag, value, low)
    if cfg.startup:
        check_int("--startup-num-envs", cfg.startup_num_envs, 1)
    if not (cfg.throughput or cfg.startup):
        raise ValueError("--no-throughput with --no-startup measures nothing: allowed at most one of the two")
    return resolve_device(cfg.device)


def main(cfg: BenchConfig) -> list[dict]:
    device = check(cfg)
    print(
        f"gimwarp.bench  device {device} ({device.name})  warp {wp.__version__}  "
        f"mujoco_warp {mjw.__version__}  torch {torch.__version__}  terrain {cfg.terrain}  "
        f"steps {cfg.steps}  leg collisions {cfg.leg_collisions}  hfield guard {cfg.hfield_guard}  "
        f"project hfield collision {cfg.project_hfield_collision}  "
        f"resolution {cfg.resolution or 'default'}  "
        f"nconmax {cfg.nconmax or 'default'}  njmax {cfg.njmax or 'default'}"
    )
    rows = []
    for n in cfg.num_envs if cfg.throughput else ():
        row = measure(
            n,
            cfg.steps,
            cfg.warmup,
            cfg.terrain,
            str(device),
            cfg.leg_collisions,
            cfg.resolution,
            cfg.nconmax,
            cfg.njmax,
            cfg.compile_workers,
            cfg.hfield_guard,
            cfg.project_hfield_collision,
            cfg.repeats,
        )
        rows.append(row)
        print(
            f"num_envs {n:>6}  env {row['env_steps_per_s']:>12,.0f} steps/s   raw physics "
            f"{row['raw_env_steps_per_s']:>12,.0f} env steps/s "
            f"({row['raw_physics_steps_per_s']:,.0f} physics steps/s)   env/raw {row['share_of_raw']:.2f}\n"
            f"{'':16}per env step {row['ms_env_step']:.3f} ms: physics {row['ms_physics']:.3f} + "
            f"project kernels {row['ms_kernels']:.3f} (in place) + torch {row['ms_torch']:.3f} (alone) "
            f"+ remainder {row['ms_remainder']:.3f}; "
            f"raw mujoco_warp.step x decimation {row['ms_raw_physics']:.3f}\n"
            f"{'':16}env step per block of {cfg.steps} steps (the median above): "
            f"{', '.join(f'{b:.3f}' for b in row['ms_env_step_blocks'])} ms; then host load "
            f"{row['load_avg_1min']:.1f}, GPU SM clock {row['gpu_sm_clock_mhz'] or '-'} MHz\n"
            f"{'':16}build {row['s_build']:.1f} s (terrain {row['s_terrain']:.1f} s), "
            f"first steps {row['s_first_step']:.1f} s, contacts per env {row['contacts_per_env']:.1f} "
            f"(raw {row['raw_contacts_per_env']:.1f}) "
            f"(nconmax {row['nconmax']}), constraint rows per env {row['constraint_rows_per_env']:.1f}, "
            f"max {row['max_constraint_rows']} (njmax {row['njmax']})",
            flush=True,
        )
    result = {"device": device.name, "rows": rows}
    if cfg.startup:
        n = cfg.startup_num_envs if device.is_cuda else min(cfg.num_envs)
        with tempfile.TemporaryDirectory() as cache:
            cold = _startup_subprocess(n, cfg.terrain, str(device), cache, cfg.compile_workers)
            warm = _startup_subprocess(n, cfg.terrain, str(device), cache, cfg.compile_workers)
        result["startup"] = {"num_envs": n, "cold": cold, "warm": warm}
        for name, s in (("cold", cold), ("warm", warm)):
            print(_startup_line(name, n, s, cfg.compile_workers))
    if cfg.json_out:
        with open(cfg.json_out, "w") as f:
            json.dump(result, f, indent=1)
    return rows


if __name__ == "__main__":
    import tyro

    main(tyro.cli(BenchConfig))
