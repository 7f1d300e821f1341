"""gimwarp.precompile: the recording pass names the modules a function launches without running
them, and an env built with parallel precompile steps exactly like one compiled lazily."""

import inspect
import textwrap
from typing import Any

import numpy as np
import torch
import warp as wp

from gimwarp import precompile
from gimwarp.config import replace
from gimwarp.env import Go2Env
from tests.test_env import small_cfg


@wp.kernel
def _add_one(x: wp.array(dtype=float)):
    i = wp.tid()
    x[i] = x[i] + 1.0


@wp.kernel
def _scale_any(x: wp.array(dtype=Any), s: float):
    i = wp.tid()
    x[i] = x[i] * x.dtype(s)


@wp.func
def _poly(x: float):
    y = x * x + 1.0
    y = y * x - 2.0
    return y * y


@wp.kernel(module="unique")
def _calls_poly(x: wp.array(dtype=float)):
    i = wp.tid()
    x[i] = _poly(x[i]) + _poly(2.0 * x[i])


@wp.kernel(module="unique")
def _sets_one(x: wp.array(dtype=float)):
    x[wp.tid()] = 1.0


def _source_chars(fn) -> int:
    return len(textwrap.dedent(inspect.getsource(fn)))


def test_the_pool_takes_the_largest_module_first(device):
    """code_size counts a module's kernels and the functions they call (each once); longest_first
    orders by it, launch order kept among equals."""
    big, small = _calls_poly.module, _sets_one.module
    assert precompile.code_size(big, 256) == _source_chars(_calls_poly.func) + _source_chars(_poly.func)
    assert precompile.code_size(small, 256) == _source_chars(_sets_one.func)
    dev = wp.get_device(device)
    entries = [(small, dev, 256), (big, dev, 256), (_add_one.module, dev, 256)]
    sizes = [precompile.code_size(m, b) for m, _, b in entries]
    assert sizes[1] > max(sizes[0], sizes[2])
    ordered = precompile.longest_first(entries)
    assert ordered[0] == entries[1]
    assert ordered[1:] == sorted([entries[0], entries[2]], key=lambda e: -precompile.code_size(e[0], 256))
    assert precompile.longest_first([entries[0], entries[0]]) == [entries[0], entries[0]]


def test_recording_runs_no_kernel_and_names_every_module(device):
    x = wp.zeros(4, dtype=float, device=device)
    y = wp.ones(4, dtype=wp.float64, device=device)
    flag = wp.ones(1, dtype=int, device=device)
    calls = []

    def body():
        calls.append("body")
        wp.launch(_add_one, dim=4, inputs=[x], device=device)

    def fn():
        wp.launch(_add_one, dim=0, inputs=[x], device=device)  # empty: loads nothing
        wp.launch(_scale_any, dim=4, inputs=[y, 2.0], device=device)  # generic: adds an overload
        # flag stays 1 since no kernel runs: a real loop would never end; the recording runs it once
        wp.capture_while(flag, while_body=body)
        wp.capture_if(flag, on_true=lambda: calls.append("true"), on_false=lambda: calls.append("false"))

    entries = precompile.launched_modules(fn)
    assert calls == ["body", "true", "false"]
    assert np.all(x.numpy() == 0.0) and np.all(y.numpy() == 1.0)  # nothing ran
    modules = {m.name for m, _, _ in entries}
    assert modules == {_add_one.module.name}  # both kernels live in this test module
    assert len(entries) == 1 and entries[0][1] == wp.get_device(device)
    assert wp.launch is not None and wp.capture_while.__module__.startswith("warp")  # restored
    seconds = precompile.compile_modules(entries, max_workers=2)
    assert set(seconds) == modules and all(t >= 0.0 for t in seconds.values())
    wp.launch(_scale_any, dim=4, inputs=[y, 2.0], device=device)
    assert np.all(y.numpy() == 2.0)


def _rollout(env: Go2Env, steps: int = 6) -> torch.Tensor:
    gen = torch.Generator().manual_seed(0)
    out = []
    for _ in range(steps):
        a = (torch.rand((env.num_envs, 12), generator=gen) * 2 - 1).to(env.device)
        obs, reward, done, _ = env.step(a)
        out.append(torch.cat([obs["policy"], obs["critic"], obs["gim"], reward[:, None], done[:, None]], 1))
    return torch.stack(out).cpu()


class _LoadLog:
    """Every Warp module load that creates an executable (a JIT build or a kernel-cache read; a
    call that finds the module already loaded adds nothing), tagged with the phase it fell in."""

    def __init__(self):
        self.phase = "build"
        self.loads: list[tuple[str, str]] = []


def _watch_module_loads(monkeypatch) -> _LoadLog:
    import warp._src.context as wctx

    log = _LoadLog()
    original_load = wctx.Module.load

    def load(module, *args, **kwargs):
        before = len(module.execs)
        out = original_load(module, *args, **kwargs)
        if len(module.execs) != before:
            log.loads.append((log.phase, module.name))  # list.append: safe from the pool's threads
        return out

    original_compile = precompile.compile_modules

    def compile_modules(*args, **kwargs):
        log.phase = "precompile"
        try:
            return original_compile(*args, **kwargs)
        finally:
            log.phase = "after"  # the env's first reset and its steps

    monkeypatch.setattr(wctx.Module, "load", load)
    monkeypatch.setattr(precompile, "compile_modules", compile_modules)
    return log


def test_env_with_parallel_precompile_steps_like_a_lazily_compiled_one(device, monkeypatch):
    # Earlier tests of this process have loaded the env's modules already, which would make every
    # load below a no-op: unload them all, so the precompile must load each one again and a module
    # it missed would be loaded (from the disk cache, or built) by the first reset or step.
    import warp._src.context as wctx

    for module in list(wctx.user_modules.values()):
        module.unload()
    log = _watch_module_loads(monkeypatch)
    eager = Go2Env(replace(small_cfg(4), **{"sim.compile_workers": 2}), device=device)
    eager_rollout = _rollout(eager)  # the first reset ran in the constructor; six steps here
    monkeypatch.undo()
    late = [name for phase, name in log.loads if phase == "after"]
    assert late == [], f"loaded after the parallel precompile: {sorted(set(late))}"
    # The model's own kernels (randomisation, set_const, the heightfield's block tops) wait for the
    # pool too, instead of compiling one at a time while the model is built.
    early = [name for phase, name in log.loads if phase == "build"]
    assert early == [], f"loaded before the parallel precompile: {sorted(set(early))}"
    precompiled = [name for phase, name in log.loads if phase == "precompile"]
    # The watch saw the pool load each recorded (module, device, block_dim) once.
    assert len(precompiled) == eager.startup_seconds["precompile_modules"]
    assert {"kernels.randomisation", "mujoco_warp._src.set_const"} <= set(precompiled)
    assert set(eager.compile_seconds) == set(precompiled)  # each pool load timed
    lazy = Go2Env(replace(small_cfg(4), **{"sim.compile_workers": 1}), device=device)
    assert "precompile" not in lazy.startup_seconds
    assert torch.equal(_rollout(lazy), eager_rollout)
