"""Compile the Warp modules of a function in parallel before its first real run.

Warp compiles a module on its first launch, one module at a time; MuJoCo Warp's step launches
kernels from some 65 modules (most generated for the model: collision pairs, solver variants), so a
cold kernel cache makes the env's first step the bulk of start-up (110 s on an H100, 30 s on the
2-core CPU). `launched_modules` runs the function once with every launch recorded instead of
executed, which names every (module, device, block_dim) the real run will load; `compile_modules`
then compiles them on a thread pool, largest first: Warp generates each module's code under one
lock, and NVRTC or its CPU compiler then runs outside the GIL, in parallel.

The recording pass executes everything except kernels: memcpy/memset calls (`wp.copy`, `zero_`)
and host code still run on the unchanged data, so callers restore the state they care about
afterwards (Go2Env saves and restores its state_dict). Loops that wait on device values
(`wp.capture_while`) run their body once, and both branches of `wp.capture_if` run once.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import warp as wp
import warp._src.context as _wctx


def launched_modules(fn: Callable[[], object]) -> list[tuple[_wctx.Module, _wctx.Device, int]]:
    """Run fn() with Warp kernel launches recorded, not run; return the (module, device, block_dim)
    triples they would load, in first-launch order."""
    seen: dict[tuple[str, str, int], tuple] = {}

    def record(
        kernel,
        dim=None,
        inputs=(),
        outputs=(),
        adj_inputs=(),
        adj_outputs=(),
        device=None,
        stream=None,
        *args,
        block_dim=None,
        **kwargs,
    ):
        if math.prod(dim if isinstance(dim, Sequence) else (dim,)) == 0:
            return  # an empty launch loads nothing
        dev = stream.device if stream is not None else _wctx.runtime.get_device(device)
        if kernel.is_generic:
            # The launch adds the overload to the module (changing what it compiles): do the same.
            kernel = kernel._add_normalized_overload(kernel.infer_argument_types([*inputs, *outputs]))
        resolved = _wctx._resolve_launch_block_dim(dev, block_dim)
        seen.setdefault((kernel.module.name, dev.alias, resolved), (kernel.module, dev, resolved))

    def loop_once(condition, while_body, stream=None, **kwargs):
        # The condition lives on the device and no kernel updates it here: one pass records the body.
        while_body(**kwargs)

    def both_branches(condition, on_true=None, on_false=None, stream=None, **kwargs):
        for branch in (on_true, on_false):
            if callable(branch):
                branch(**kwargs)

    # mujoco_warp and this project call wp.launch; wp.launch_tiled calls the context's launch.
    saved = (wp.launch, _wctx.launch, wp.capture_while, wp.capture_if)
    wp.launch = _wctx.launch = record
    wp.capture_while, wp.capture_if = loop_once, both_branches
    try:
        fn()
    finally:
        wp.launch, _wctx.launch, wp.capture_while, wp.capture_if = saved
    return list(seen.values())


def code_size(module: _wctx.Module, block_dim: int) -> int:
    """Characters of Python source the module's build generates code from: its kernels and every
    function they reach (Warp's module hasher walks that call graph; the hash is computed and kept
    for the load anyway). A proxy for the native compile's cost, 0 where Warp's internals differ."""
    try:
        module.get_module_hash(block_dim)
        hasher = module.hashers[block_dim]
        funcs = [*hasher.unique_kernels.values(), *hasher.function_hashes]
    except (AttributeError, KeyError, TypeError):
        return 0
    return sum(len(getattr(getattr(f, "adj", None), "source", None) or "") for f in funcs)


def longest_first(entries: list[tuple]) -> list[tuple]:
    """The entries by code_size, largest first (launch order among equals). The pool's wall time is
    that of the module that ends last: in launch order MuJoCo Warp's heightfield CCD module, the
    second largest, was submitted 17th, and its load alone took 46 of the pool's 59 s (an H200, 16
    workers)."""
    sizes = [code_size(m, b) for m, _, b in entries]
    order = sorted(range(len(entries)), key=lambda i: -sizes[i])
    return [entries[i] for i in order]


def compile_modules(entries: list[tuple], max_workers: int | None = None) -> dict[str, float]:
    """Load (compile, or fetch from the kernel cache) every (module, device, block_dim) on a thread
    pool, largest first (longest_first). max_workers None: one per CPU core. Returns each module's
    load time in seconds (its thread's wall clock, summed over its entries): the slowest bounds the
    pool's."""
    workers = max_workers or os.cpu_count() or 1

    def load(module, device, block_dim) -> tuple[str, float]:
        t0 = time.perf_counter()
        module.load(device, block_dim)
        return module.name, time.perf_counter() - t0

    if workers <= 1 or len(entries) <= 1:
        timed = [load(*e) for e in entries]
    else:
        with ThreadPoolExecutor(max_workers=min(workers, len(entries))) as pool:
            timed = [f.result() for f in [pool.submit(load, *e) for e in longest_first(entries)]]
    seconds: dict[str, float] = {}
    for name, t in timed:
        seconds[name] = seconds.get(name, 0.0) + t
    return seconds
