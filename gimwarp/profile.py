"""Where an env step's time goes: per kernel, per env stage, per source module, and start-up JIT.

    python -m gimwarp.profile --device cuda --num-envs 4096 --steps 20
    python -m gimwarp.profile --device cpu --num-envs 16 --steps 5
    nsys profile -t cuda,nvtx python -m gimwarp.profile --device cuda --num-envs 4096 --steps 20 --nvtx

The profiled steps are eager (no CUDA graph), so that every launch is visible. Each top-level stage
of the step (Go2Env._physics, _rewards_and_terminations, _reset_done, _observe, _advance) runs in
its own measurement window, synchronised at both ends:

- CUDA: Warp's activity timing (wp.timing_begin / timing_end with TIMING_KERNEL and the built-in
  kernels, memcpy and memset) records the GPU time of every launch, MuJoCo Warp's kernels included
  (they are Warp kernels). Shares are of the summed GPU activity time of the step. The step is also
  timed as training runs it (CUDA-graph replay), for reference.
- CPU: Warp's activity timing records CUDA activity only, so every wp.launch is timed on the host
  instead (CPU launches are synchronous: the wall time of the call is the kernel's run time plus
  Warp's launch overhead). The stage time no launch accounts for (Python, fills, copies) is its own
  row, so shares are of the summed stage wall time.

Kernel names are Warp's kernel keys; the source of a kernel is its Warp module: "mujoco_warp" for
the physics engine, "kernels.<file>" for the project's kernels. Start-up (env construction and the
first step) is reported separately with the time spent in Warp module loads (JIT compilation, or a
load from the kernel cache when it is warm). Launches are recorded by wrapping warp.launch (and the
function wp.launch_tiled calls) and Warp's Module.load, only while the profiler runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import re
import time
from collections import defaultdict

import mujoco_warp as mjw
import torch
import warp as wp
import warp._src.context as wp_context

from gimwarp.cli import check_choice, check_int, resolve_device
from gimwarp.config import TERRAIN_KINDS, EnvConfig
from gimwarp.env import Go2Env

STAGES = ("_physics", "_rewards_and_terminations", "_reset_done", "_observe", "_advance")
"""Go2Env's top-level stage methods, in step order."""

HOST_ROW = "(host, outside launches: Python, fills, copies)"
"""CPU rows, one per stage: the stage's wall time outside any kernel launch."""

_ACTIVITY_FILTER = wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMCPY | wp.TIMING_MEMSET
_HASH_SUFFIX = re.compile(r"_[0-9a-f]{8}$")


@dataclasses.dataclass
class ProfileConfig:
    device: str | None = None
    """Warp device; None: CUDA when present, else CPU."""
    num_envs: int = 4096
    """Parallel envs."""
    steps: int = 20
    """Profiled env steps (after the warm-up)."""
    warmup: int = 5
    """Untimed eager steps after the first one (resets spread out, caches warm)."""
    terrain: str = "grid"
    """"grid" (the curriculum grid) or "flat"."""
    nvtx: bool = False
    """Push NVTX ranges around each profiled step and its stages (for Nsight Systems; CUDA)."""
    top: int = 40
    """Kernel rows to print (the JSON has all)."""
    json_out: str | None = None
    """Write the report as JSON here too."""
    hfield_guard: bool = True
    """sim.guard_hfield_contacts (as gimwarp.bench's --no-hfield-guard)."""
    project_hfield_collision: bool = True
    """sim.project_hfield_collision (as gimwarp.bench's; --no-project-hfield-collision: MuJoCo
    Warp's collision, guarded unless --no-hfield-guard)."""


def kernel_name(key: str) -> str:
    """A kernel key without the hash suffix of kernels built per specialisation (MuJoCo Warp's)."""
    return _HASH_SUFFIX.sub("", key)


def source_of(module_name: str) -> str:
    """Group of a Warp module: "mujoco_warp", "kernels.<file>", or the module name itself."""
    if module_name.startswith("mujoco_warp"):
        return "mujoco_warp"
    if module_name.startswith("kernels."):
        return ".".join(module_name.split(".")[:2])
    return module_name


def _module_source(module) -> str:
    """source_of a Warp module, through the Python module of its kernels (MuJoCo Warp's per-kernel
    "unique" Warp modules are named after the kernel)."""
    for kernel in getattr(module, "kernels", {}).values():
        name = getattr(getattr(kernel, "func", None), "__module__", None)
        if name:
            return source_of(name)
    return source_of(module.name)


class _Recorder:
    """Wraps warp.launch / Module.load while active; every launch is attributed to the current stage."""

    def __init__(self, time_launches: bool):
        self.time_launches = time_launches
        """Time each launch on the host (CPU: launches are synchronous)."""
        self.stage: str | None = None
        self.launches: list[tuple[str | None, str, str, float]] = []
        """(stage, kernel key, source, host seconds) per launch."""
        self.mangled: dict[str, tuple[str, str]] = {}
        """CUDA function name (mangled kernel name) -> (key, source)."""
        self.by_key: dict[str, set[str]] = defaultdict(set)
        self.module_loads: list[tuple[str, float]] = []
        """(source, seconds) of every Warp module load (JIT compile or kernel-cache load)."""
        self._depth = 0
        self._saved: list[tuple[object, str, object]] = []

    def _note_kernel(self, kernel) -> tuple[str, str]:
        key = kernel_name(getattr(kernel, "key", str(kernel)))
        # The Python module that defined it: MuJoCo Warp puts many kernels in Warp modules of their own.
        module = getattr(getattr(kernel, "func", None), "__module__", None)
        source = source_of(module or getattr(getattr(kernel, "module", None), "name", "?"))
        self.by_key[key].add(source)
        for k in (kernel, *getattr(kernel, "overloads", {}).values()):
            with contextlib.suppress(Exception):  # no hash before its module is loaded
                self.mangled[k.get_mangled_name()] = (key, source)
        return key, source

    def _launch_wrapper(self, original):
        def launch(*args, **kwargs):
            if self._depth:  # wp.launch_tiled -> context.launch: count once
                return original(*args, **kwargs)
            kernel = args[0] if args else kwargs.get("kernel")
            self._depth += 1
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                self._depth -= 1
                key, source = self._note_kernel(kernel)
                self.launches.append((self.stage, key, source, dt if self.time_launches else 0.0))

        return launch

    def _load_wrapper(self, original):
        recorder = self

        def load(module, *args, **kwargs):
            before = len(module.execs)
            t0 = time.perf_counter()
            try:
                return original(module, *args, **kwargs)
            finally:
                if len(module.execs) != before:
                    recorder.module_loads.append((_module_source(module), time.perf_counter() - t0))

        return load

    def __enter__(self):
        targets = [(wp, "launch"), (wp_context, "launch")]
        for obj, name in targets:
            original = getattr(obj, name)
            self._saved.append((obj, name, original))
            setattr(obj, name, self._launch_wrapper(original))
        original_load = wp_context.Module.load
        self._saved.append((wp_context.Module, "load", original_load))
        wp_context.Module.load = self._load_wrapper(original_load)
        return self

    def __exit__(self, *exc):
        for obj, name, original in reversed(self._saved):
            setattr(obj, name, original)
        self._saved.clear()

    def resolve(self, activity_name: str) -> tuple[str, str]:
        """(kernel name, source) of a Warp timing result's name."""
        if activity_name.startswith(("forward kernel ", "backward kernel ")):
            mangled = activity_name.split(" ", 2)[2]
            if mangled in self.mangled:
                return self.mangled[mangled]
            key = kernel_name(kernel_name(mangled))  # the launch hash, then a per-specialisation one
            sources = self.by_key.get(key)
            return key, "|".join(sorted(sources)) if sources else "?"
        return activity_name, "warp (built-in)"


class _NVTX:
    def __init__(self, enabled: bool):
        self.push = self.pop = None
        if not enabled:
            return
        try:
            torch.cuda.nvtx.range_push("gimwarp.profile")
            torch.cuda.nvtx.range_pop()
            self.push, self.pop = torch.cuda.nvtx.range_push, torch.cuda.nvtx.range_pop
        except (RuntimeError, AttributeError):
            try:
                import nvtx
            except ImportError as err:
                raise RuntimeError(
                    "--nvtx needs a CUDA build of torch or the nvtx package (pip install nvtx)"
                ) from err
            self.push, self.pop = nvtx.push_range, nvtx.pop_range

    @contextlib.contextmanager
    def range(self, name: str):
        if self.push is None:
            yield
            return
        self.push(name)
        try:
            yield
        finally:
            self.pop()


def _table(rows: dict[str, dict], total_ms: float, steps: int) -> list[dict]:
    out = []
    for name, r in rows.items():
        ms = 1e3 * r["seconds"] / steps
        out.append(
            {
                "name": name,
                **{k: v for k, v in r.items() if k not in ("seconds", "launches", "stages")},
                "ms_per_step": ms,
                "share": ms / total_ms if total_ms > 0 else 0.0,
                "launches_per_step": r.get("launches", 0) / steps,
                **({"stages": sorted(r["stages"], key=STAGES.index)} if "stages" in r else {}),
            }
        )
    return sorted(out, key=lambda r: -r["ms_per_step"])


def profile_env(
    cfg: EnvConfig, device: str | None = None, steps: int = 20, warmup: int = 5, nvtx: bool = False
) -> dict:
    """Build an env of `cfg` and profile `steps` eager env steps; returns the report (see main)."""
    wp_device = wp.get_device(device)
    on_cuda = wp_device.is_cuda
    nv = _NVTX(nvtx)
    with _Recorder(time_launches=not on_cuda) as rec:
        t0 = time.perf_counter()
        env = Go2Env(cfg, device=str(wp_device))
        build_s = time.perf_counter() - t0
        loads_build = len(rec.module_loads)
        env.use_graph = False  # eager steps: every launch visible to the timers
        env.log_interval = 1 << 30  # the per-rollout episode log stays out of the per-step numbers
        gen = torch.Generator(device=env.device).manual_seed(0)
        actions = torch.empty((env.num_envs, env.num_actions), device=env.device)

        def step():
            actions.uniform_(-1.0, 1.0, generator=gen)
            env.step(actions)

        t1 = time.perf_counter()
        step()
        wp.synchronize_device(wp_device)
        first_step_s = time.perf_counter() - t1
        loads_first = rec.module_loads[loads_build:]
        for _ in range(warmup):
            step()
        wp.synchronize_device(wp_device)

        # Profiled steps: each top-level stage in its own synchronised window.
        stage_wall = defaultdict(float)
        activities: list[tuple[str, str, float]] = []  # (stage, activity name, ms)
        originals = {name: getattr(env, name) for name in STAGES}

        def wrap(name, fn):
            def staged(*args, **kwargs):
                wp.synchronize_device(wp_device)
                if on_cuda:
                    wp.timing_begin(_ACTIVITY_FILTER, synchronize=False)
                rec.stage = name
                t = time.perf_counter()
                try:
                    with nv.range(name.lstrip("_")):
                        return fn(*args, **kwargs)
                finally:
                    wp.synchronize_device(wp_device)
                    stage_wall[name] += time.perf_counter() - t
                    rec.stage = None
                    if on_cuda:
                        activities.extend((name, r.name, r.elapsed) for r in wp.timing_end(synchronize=False))

            return staged

        for name, fn in originals.items():
            setattr(env, name, wrap(name, fn))
        first_profiled = len(rec.launches)
        try:
            t2 = time.perf_counter()
            for i in range(steps):
                with nv.range(f"env_step {i}"):
                    step()
            wp.synchronize_device(wp_device)
            eager_s = (time.perf_counter() - t2) / steps
        finally:
            for name in STAGES:
                delattr(env, name)  # back to the class's methods
        launches = rec.launches[first_profiled:]

    graph_s = None
    if on_cuda:  # the step as training runs it: both graphs replayed (captured on the first call)
        env.use_graph = True
        step()
        step()
        wp.synchronize_device(wp_device)
        t3 = time.perf_counter()
        for _ in range(steps):
            step()
        wp.synchronize_device(wp_device)
        graph_s = (time.perf_counter() - t3) / steps

    kernels: dict[str, dict] = {}
    stages = {name: {"seconds": 0.0, "wall_seconds": stage_wall[name], "launches": 0} for name in STAGES}
    sources: dict[str, dict] = {}

    def add(name: str, source: str, stage: str, seconds: float, count: int):
        k = kernels.setdefault(name, {"source": source, "seconds": 0.0, "launches": 0, "stages": set()})
        k["seconds"] += seconds
        k["launches"] += count
        k["stages"].add(stage)
        s = sources.setdefault(source, {"seconds": 0.0, "launches": 0})
        s["seconds"] += seconds
        s["launches"] += count
        stages[stage]["seconds"] += seconds
        stages[stage]["launches"] += count

    if on_cuda:
        for stage, activity, ms in activities:
            name, source = rec.resolve(activity)
            add(name, source, stage, ms / 1e3, 1)
        method = "GPU time per launch (Warp activity timing: TIMING_KERNEL + built-ins, memcpy, memset)"
    else:
        for stage, key, source, seconds in launches:
            add(key, source, stage or STAGES[0], seconds, 1)
        for name in STAGES:  # the rest of each stage's wall time: Python, array fills and copies
            host = max(stage_wall[name] - stages[name]["seconds"], 0.0)
            add(f"{HOST_ROW} {name.lstrip('_')}", "host", name, host, 0)
        method = (
            "host wall time per launch (Warp's activity timing records CUDA activity only; "
            "CPU launches are synchronous)"
        )
    total_s = sum(s["seconds"] for s in stages.values())
    total_ms = 1e3 * total_s / steps
    for s in stages.values():
        s["wall_seconds"] = s.pop("wall_seconds")
    stage_rows = _table(stages, total_ms, steps)
    for r in stage_rows:
        r["wall_ms_per_step"] = 1e3 * r.pop("wall_seconds") / steps
    stage_rows.sort(key=lambda r: STAGES.index(r["name"]))
    return {
        "device": str(wp_device),
        "device_name": wp_device.name,
        "num_envs": env.num_envs,
        "steps": steps,
        "warmup": warmup,
        "method": method,
        "ms_per_step": total_ms,
        "ms_eager_step_wall": 1e3 * eager_s,
        "ms_graph_step_wall": None if graph_s is None else 1e3 * graph_s,
        "startup": {
            "s_build": build_s,
            "s_terrain": env.startup_seconds["terrain"],
            "s_first_step": first_step_s,
            "s_module_loads_build": sum(t for _, t in rec.module_loads[:loads_build]),
            "s_module_loads_first_step": sum(t for _, t in loads_first),
            "modules_loaded": len(rec.module_loads),
            "module_loads": _merge_loads(rec.module_loads),
        },
        "stages": stage_rows,
        "sources": _table(sources, total_ms, steps),
        "kernels": _table(kernels, total_ms, steps),
    }


def _merge_loads(loads: list[tuple[str, float]]) -> list[dict]:
    by_source: dict[str, list] = {}
    for source, seconds in loads:
        entry = by_source.setdefault(source, [0, 0.0])
        entry[0] += 1
        entry[1] += seconds
    rows = [{"source": s, "modules": n, "seconds": t} for s, (n, t) in by_source.items()]
    return sorted(rows, key=lambda r: -r["seconds"])


def format_report(rep: dict, top: int | None = None) -> str:
    su = rep["startup"]
    lines = [
        f"gimwarp.profile  device {rep['device']} ({rep['device_name']})  num_envs {rep['num_envs']}  "
        f"{rep['steps']} eager steps after {rep['warmup']} warm-up  warp {wp.__version__}  "
        f"mujoco_warp {mjw.__version__}",
        f"timing: {rep['method']}",
        f"start-up: env build {su['s_build']:.2f} s (terrain {su['s_terrain']:.2f} s), first step "
        f"{su['s_first_step']:.2f} s; Warp module loads in this process (JIT compile or kernel-cache load): "
        f"{su['s_module_loads_build']:.2f} s during the build + {su['s_module_loads_first_step']:.2f} s "
        f"in the first step, {su['modules_loaded']} modules ("
        + ", ".join(f"{r['source']} {r['modules']}: {r['seconds']:.2f} s" for r in su["module_loads"][:6])
        + ")",
        f"step: {rep['ms_per_step']:.3f} ms profiled per env step; eager step wall "
        f"{rep['ms_eager_step_wall']:.3f} ms (synchronised stage windows)"
        + (
            f"; CUDA-graph step wall {rep['ms_graph_step_wall']:.3f} ms"
            if rep["ms_graph_step_wall"] is not None
            else ""
        ),
        "",
        f"{'per stage':<44}{'ms/step':>10}{'share':>8}{'launches':>10}{'wall ms':>10}",
    ]
    for r in rep["stages"]:
        lines.append(
            f"  {r['name'].lstrip('_'):<42}{r['ms_per_step']:>10.3f}{100 * r['share']:>7.1f}%"
            f"{r['launches_per_step']:>10.1f}{r['wall_ms_per_step']:>10.3f}"
        )
    lines += ["", f"{'per source (Warp module)':<44}{'ms/step':>10}{'share':>8}{'launches':>10}"]
    for r in rep["sources"]:
        n = r["launches_per_step"]
        lines.append(f"  {r['name']:<42}{r['ms_per_step']:>10.3f}{100 * r['share']:>7.1f}%{n:>10.1f}")
    rows = rep["kernels"] if top is None else rep["kernels"][:top]
    lines += [
        "",
        f"per kernel ({len(rows)} of {len(rep['kernels'])})",
        f"  {'ms/step':>9}{'share':>8}{'launches':>10}{'us/launch':>11}  {'source':<22}kernel  [stages]",
    ]
    for r in rows:
        n = r["launches_per_step"]
        per = 1e3 * r["ms_per_step"] / n if n else float("nan")
        stages = ",".join(s.lstrip("_") for s in r["stages"])
        lines.append(
            f"  {r['ms_per_step']:>9.3f}{100 * r['share']:>7.1f}%{n:>10.1f}{per:>11.1f}  "
            f"{r['source']:<22}{r['name']}  [{stages}]"
        )
    return "\n".join(lines)


def main(cfg: ProfileConfig) -> dict:
    from gimwarp.bench import env_config

    check_int("--num-envs", cfg.num_envs, 1)
    check_int("--steps", cfg.steps, 1)
    check_int("--warmup", cfg.warmup, 0)
    check_int("--top", cfg.top, 0)
    check_choice("--terrain", cfg.terrain, TERRAIN_KINDS)
    resolve_device(cfg.device)
    env_cfg = env_config(
        cfg.num_envs,
        cfg.terrain,
        hfield_guard=cfg.hfield_guard,
        project_hfield_collision=cfg.project_hfield_collision,
    )
    rep = profile_env(env_cfg, cfg.device, cfg.steps, cfg.warmup, cfg.nvtx)
    print(format_report(rep, cfg.top), flush=True)
    if cfg.json_out:
        with open(cfg.json_out, "w") as f:
            json.dump(rep, f, indent=1)
    return rep


if __name__ == "__main__":
    import tyro

    main(tyro.cli(ProfileConfig))
