"""GIM observer: matrices against scipy, kernel against float64 numpy references (both forms), the
window kernels compiled for (dim, window) against the generic kernel (bit for bit).

Float32 tolerance used throughout (u = 2^-24, unit roundoff): for a window T the kernel computes a
T-term dot product with float32 weights, so |state - ref| <= (T + 2) u * (|W| |y|) elementwise,
where |W| |y| = sum_i |A^i B| |y_{t-i}| is the size of the summed terms. Window None runs a
recursion whose rounding errors are carried (and damped) by A; there the bound is 4 (dim + 2) u
times the same term-size sum over the whole history.
"""

import numpy as np
import pytest
import scipy.linalg as sl
import torch
import warp as wp

from kernels.gim import MAX_WINDOW, GIMObserver, encode_history_torch, gim_matrices, window_weights
from kernels.gim_update import (
    MAX_UNROLLED_LOOP,
    MAX_UNROLLED_TERMS,
    _encode_window_for,
    encode_window,
    encode_window_per_channel,
    unrolls,
)

U32 = 2.0**-24
DIMS = (1, 4, 10, 45)
WINDOWS = (1, 6, 20, None)


def _block_expm(F, g, dt):
    m = F.shape[0]
    M = np.zeros((m + 1, m + 1))
    M[:m, :m] = F * dt
    M[:m, m] = g * dt
    E = sl.expm(M)
    return E[:m, :m], E[:m, m]


# ------------------------------------------------------------------------------------------------
# Matrices


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("eigenvalue", [-0.3, -1.7])
def test_gramian_identity_and_eigenvalues(dim, eigenvalue):
    F, g, _, _ = gim_matrices(dim, eigenvalue)
    np.testing.assert_allclose(F + F.T + np.outer(g, g), 0.0, atol=1e-12)
    P = sl.solve_continuous_lyapunov(F, -np.outer(g, g))  # F P + P F^T + g g^T = 0
    np.testing.assert_allclose(P, np.eye(dim), atol=1e-12)
    # F is lower-triangular, so its eigenvalues are its diagonal (a numerical eigvals of this
    # Jordan-like matrix would only be accurate to eps^(1/dim)).
    assert np.array_equal(np.triu(F, 1), np.zeros((dim, dim)))
    np.testing.assert_allclose(np.diag(F), eigenvalue, rtol=1e-15)
    N = F - eigenvalue * np.eye(dim)
    np.testing.assert_allclose(np.linalg.matrix_power(N, dim), 0.0, atol=1e-12)


def test_reference_values():
    _, _, A, B = gim_matrices(10, -0.3, 1.0)
    assert A[0, 0] == pytest.approx(np.exp(-0.3), abs=1e-15)
    assert A[0, 0] == pytest.approx(0.740818, abs=1e-6)
    A6 = np.linalg.matrix_power(A, 6)
    assert A6[0, 0] == pytest.approx(np.exp(-1.8), abs=1e-15)
    assert A6[0, 0] == pytest.approx(0.165299, abs=1e-6)
    assert B[0] == pytest.approx(0.669204, abs=1e-6)
    assert B[9] == pytest.approx(-0.095875, abs=1e-6)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize(
    ("eigenvalue", "dt"), [(-0.3, 1.0), (-0.3, 0.02), (-0.3, 0.37), (-0.3, 5.0), (-2.0, 1.5)]
)
def test_discretisation_matches_scipy(dim, eigenvalue, dt):
    F, g, A, B = gim_matrices(dim, eigenvalue, dt)
    A_ref, B_ref = _block_expm(F, g, dt)
    np.testing.assert_allclose(A, A_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-12)
    # Holding y forever reaches the continuous steady state -F^{-1} g.
    np.testing.assert_allclose(np.linalg.solve(np.eye(dim) - A, B), np.linalg.solve(-F, g), atol=1e-10)


def test_window_weights():
    _, _, A, B = gim_matrices(10, -0.3, 1.0)
    W = window_weights(A, B, 6)
    assert W.shape == (10, 6)
    for i in range(6):
        np.testing.assert_allclose(W[:, i], np.linalg.matrix_power(A, i) @ B, atol=1e-15)


# ------------------------------------------------------------------------------------------------
# float64 references


def _padded(ys, pad, mode):
    """ys (steps, N, C) -> (pad + steps, N, C) with the reset-mode pre-history prepended."""
    fill = ys[:1] if mode == "hold" else np.zeros_like(ys[:1])
    return np.concatenate([np.repeat(fill, pad, axis=0), ys])


def reference_direct(ys, A, B, window, mode="hold"):
    """Direct form: state after step t = sum_{i<T} A^i B y_{t-i}, (steps, N, C*dim) float64.

    Window None: sum over the whole sequence plus the pre-history in closed form, A^{t+1} s y_0
    with the steady state s = (I - A)^{-1} B (hold) or 0 (zero)."""
    steps, n, c = ys.shape
    m = A.shape[0]
    out = np.empty((steps, n, c, m))
    if window is None:
        W = window_weights(A, B, steps)
        s = np.linalg.solve(np.eye(m) - A, B) if mode == "hold" else np.zeros(m)
        for t in range(steps):
            out[t] = np.einsum("inc,ji->ncj", ys[t::-1], W[:, : t + 1])
            out[t] += np.einsum("nc,j->ncj", ys[0], np.linalg.matrix_power(A, t + 1) @ s)
        return out.reshape(steps, n, -1)
    W = window_weights(A, B, window)
    yp = _padded(ys, window - 1, mode)
    for t in range(steps):
        out[t] = np.einsum("inc,ji->ncj", yp[t : t + window][::-1], W)
    return out.reshape(steps, n, -1)


def reference_recursive(ys, A, B, window, mode="hold"):
    """Recursive form: eta(t) = A eta(t-1) + B y_t, eta_T(t) = eta(t) - A^T eta(t-T).

    eta before the first step is the pre-history's state (stationary under hold, 0 under zero)."""
    steps, n, _ = ys.shape
    m = A.shape[0]
    s = np.linalg.solve(np.eye(m) - A, B) if mode == "hold" else np.zeros(m)
    etas = [np.einsum("nc,j->ncj", ys[0], s)]
    for t in range(steps):
        etas.append(etas[-1] @ A.T + np.einsum("nc,j->ncj", ys[t], B))
    if window is None:
        return np.stack(etas[1:]).reshape(steps, n, -1)
    AT = np.linalg.matrix_power(A, window)
    out = [etas[t + 1] - etas[max(t + 1 - window, 0)] @ AT.T for t in range(steps)]
    return np.stack(out).reshape(steps, n, -1)


def term_size(ys, A, B, window, pad_none=300):
    """sum_i |A^i B| |y_{t-i}| with the hold pre-history: the magnitude the float32 sums work on."""
    steps, n, _ = ys.shape
    pad = pad_none if window is None else window - 1
    yp = _padded(np.abs(ys), pad, "hold")
    T = pad + steps if window is None else window
    absW = np.abs(window_weights(A, B, T))
    out = []
    for t in range(steps):
        hist = yp[max(pad + t + 1 - T, 0) : pad + t + 1][::-1]
        out.append(np.einsum("inc,ji->ncj", hist, absW[:, : hist.shape[0]]))
    return np.stack(out).reshape(steps, n, -1)


def tolerance(window, dim):
    return (window + 2) * U32 if window is not None else 4 * (dim + 2) * U32


def run_observer(obs_seq, device, **kw):
    n, c = obs_seq.shape[1:]
    ob = GIMObserver(n, c, device=device, **kw)
    buf = torch.zeros((n, c), dtype=torch.float32, device=wp.device_to_torch(ob.device))
    states = []
    for t in range(obs_seq.shape[0]):
        buf.copy_(torch.from_numpy(obs_seq[t]))
        ob.update(buf)
        states.append(ob.state.cpu().numpy().copy())
    return ob, np.stack(states)


def _random_obs(rng, steps, n, c):
    # Channels of different scales and offsets, like a real observation vector.
    scale = rng.uniform(0.1, 10.0, size=c)
    offset = rng.uniform(-3.0, 3.0, size=c)
    return (offset + scale * rng.standard_normal((steps, n, c))).astype(np.float32)


# ------------------------------------------------------------------------------------------------
# Kernel against the references


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("channels", [1, 45])
def test_kernel_matches_both_references(device, window, dim, channels):
    rng = np.random.default_rng(1000 * dim + channels + (window or 0))
    steps = 30 if window is None else 2 * window + 5
    ys = _random_obs(rng, steps, 5, channels)
    _, _, A, B = gim_matrices(dim, -0.3, 1.0)
    y64 = ys.astype(np.float64)
    direct = reference_direct(y64, A, B, window)
    recursive = reference_recursive(y64, A, B, window)
    size = term_size(y64, A, B, window)
    # The two float64 forms agree to float64 rounding.
    assert np.all(np.abs(direct - recursive) <= 1e-12 * (1.0 + size))
    _, states = run_observer(ys, device, dim=dim, window=window)
    assert states.shape == direct.shape
    err = np.abs(states - direct)
    assert np.all(err <= tolerance(window, dim) * size), (err / size).max()


@pytest.mark.parametrize("window", [6, None])
def test_kernel_other_dt_and_eigenvalue(device, window):
    rng = np.random.default_rng(7)
    ys = _random_obs(rng, 25, 3, 4)
    _, _, A, B = gim_matrices(4, -0.8, 0.25)
    _, states = run_observer(ys, device, dim=4, eigenvalue=-0.8, dt=0.25, window=window)
    ref = reference_direct(ys.astype(np.float64), A, B, window)
    size = term_size(ys.astype(np.float64), A, B, window)
    assert np.all(np.abs(states - ref) <= tolerance(window, 4) * size)


@pytest.mark.parametrize("window", [1, 6])
def test_index_convention_impulse(device, window):
    """Zero history, an impulse in channel 1 at step 0: after update k the state of channel 1 is
    A^k B = W[:, k] for k < T (state covers o_t .. o_{t-T+1}) and 0 from k = T on."""
    dim, steps, c = 4, window + 3, 3
    ys = np.zeros((steps, 2, c), np.float32)
    ys[0, :, 1] = 1.0
    _, _, A, B = gim_matrices(dim, -0.3, 1.0)
    W = window_weights(A, B, window)
    _, states = run_observer(ys, device, dim=dim, window=window, reset_mode="zero")
    for k in range(steps):
        expected = np.zeros((2, c, dim))
        if k < window:
            expected[:, 1] = W[:, k]
        np.testing.assert_allclose(states[k].reshape(2, c, dim), expected, rtol=1e-6, atol=1e-7)


def test_zero_mode_first_step_is_B_y(device):
    ys = _random_obs(np.random.default_rng(3), 8, 4, 5)
    _, _, A, B = gim_matrices(10, -0.3, 1.0)
    for window in (6, None):
        _, states = run_observer(ys, device, window=window, reset_mode="zero")
        ref = reference_direct(ys.astype(np.float64), A, B, window, mode="zero")
        np.testing.assert_allclose(states[0], np.einsum("nc,j->ncj", ys[0], B).reshape(4, -1), rtol=1e-6)
        size = term_size(ys.astype(np.float64), A, B, window)
        assert np.all(np.abs(states - ref) <= tolerance(window, 10) * size)


# ------------------------------------------------------------------------------------------------
# Resets


@pytest.mark.parametrize("window", [6, None])
@pytest.mark.parametrize("mode", ["hold", "zero"])
def test_reset_mid_sequence(device, window, mode):
    rng = np.random.default_rng(11)
    n, c, dim, steps = 16, 6, 10, 30
    ys = _random_obs(rng, steps, n, c)
    resets = {9: rng.random(n) < 0.4, 17: rng.random(n) < 0.4}
    resets[17][0] = True  # an env reset twice
    _, plain = run_observer(ys, device, dim=dim, window=window, reset_mode=mode)

    ob = GIMObserver(n, c, dim=dim, window=window, device=device, reset_mode=mode)
    tdev = wp.device_to_torch(ob.device)
    buf = torch.zeros((n, c), device=tdev)
    states = []
    for t in range(steps):
        if t in resets:  # flagged after step t-1; applied by the update of step t
            mask = resets[t]
            if t == 9:
                ob.reset(torch.from_numpy(mask).to(tdev))  # torch bool
            else:
                ob.reset(wp.array(mask.astype(np.uint8), dtype=wp.uint8, device=ob.device))
        buf.copy_(torch.from_numpy(ys[t]))
        ob.update(buf)
        states.append(ob.state.cpu().numpy().copy())
    states = np.stack(states)

    last_reset = np.full(n, -1)
    for t in sorted(resets):
        last_reset[resets[t]] = t
    _, _, A, B = gim_matrices(dim, -0.3, 1.0)
    for e in range(n):
        if last_reset[e] < 0:  # never reset: bit-identical to the run without resets
            assert np.array_equal(states[:, e], plain[:, e])
            continue
        s = last_reset[e]
        # Before its (last) reset an env follows the plain run up to the earlier reset.
        first = min(t for t in resets if resets[t][e])
        assert np.array_equal(states[:first, e], plain[:first, e])
        # After it: a fresh observer started on y_s, bit for bit, and the float64 reference.
        sub = ys[s:, e : e + 1]
        _, fresh = run_observer(sub, device, dim=dim, window=window, reset_mode=mode)
        assert np.array_equal(states[s:, e], fresh[:, 0])
        ref = reference_direct(sub.astype(np.float64), A, B, window, mode=mode)
        size = term_size(sub.astype(np.float64), A, B, window)
        assert np.all(np.abs(states[s:, e] - ref[:, 0]) <= tolerance(window, dim) * size[:, 0])


# ------------------------------------------------------------------------------------------------
# Torch reference, zero copy, graph capture


def test_torch_reference_agrees(device):
    rng = np.random.default_rng(5)
    n, c, window, steps = 8, 45, 6, 14
    ys = _random_obs(rng, steps, n, c)
    _, states = run_observer(ys, device, window=window)
    _, _, A, B = gim_matrices(10, -0.3, 1.0)
    W = window_weights(A, B, window)
    yp = _padded(ys, window - 1, "hold")
    size = term_size(ys.astype(np.float64), A, B, window)
    for t in range(steps):
        hist = torch.from_numpy(np.ascontiguousarray(yp[t : t + window][::-1].transpose(1, 0, 2)))
        hist.requires_grad_(True)
        out = encode_history_torch(hist, W)
        assert out.shape == (n, c * 10)
        assert np.all(np.abs(out.detach().numpy() - states[t]) <= 2 * tolerance(window, 10) * size[t])
    # Differentiable: d(sum of outputs)/d history[b, i, c] = sum_j W[j, i].
    out.sum().backward()
    expected = np.broadcast_to(W.sum(axis=0)[None, :, None], hist.shape)
    np.testing.assert_allclose(hist.grad.numpy(), expected, rtol=1e-5)


def test_state_is_zero_copy(device):
    ob = GIMObserver(4, 3, dim=5, window=6, device=device)
    view = ob.state
    assert view.data_ptr() == ob._state.ptr
    assert view.shape == (4, 15) and view.dtype == torch.float32
    obs = torch.ones((4, 3), device=view.device)
    ob.update(obs)
    first = view.clone()
    assert torch.count_nonzero(first) > 0
    ob.update(2 * obs)
    assert not torch.equal(view, first)  # the same view sees the new values
    assert ob.state.data_ptr() == view.data_ptr()
    np.testing.assert_array_equal(view.cpu().numpy(), ob._state.numpy())


# ------------------------------------------------------------------------------------------------
# Window kernels: compiled for (dim, window), against the generic kernel


def _step_per_channel(ob: GIMObserver, obs: torch.Tensor) -> None:
    encode_window_per_channel(
        ob._wrap_obs(obs), ob.weights, ob._reset_weights, ob._reset_fill, ob._ring, ob._ctrl, ob._state
    )


def _step_launcher(ob: GIMObserver, obs: torch.Tensor) -> None:
    # The public launcher, which makes its views on every call.
    encode_window(
        ob._wrap_obs(obs), ob.weights, ob._reset_weights, ob._reset_fill, ob._ring, ob._ctrl, ob._state
    )


def _bits(a: wp.array) -> np.ndarray:
    """The array's bytes: equality of these is bit for bit (signed zeros and NaN payloads too)."""
    return a.numpy().view(np.uint8)


def _tiled_observer(num_envs, channels, block_dim, tiled=True, prefetch=False, **kw) -> GIMObserver:
    """An observer whose updates run the tiled window kernel with blocks of block_dim threads
    (on the CPU too: the caller sets wp.config.enable_cpu_blocks), or the thread-store kernel
    (tiled=False); prefetch: the variant that loads the ring column before the control word."""
    ob = GIMObserver(num_envs, channels, **kw)
    ob._set_window_kernel(tiled, block_dim, prefetch)
    return ob


def _compare_with_generic(device, num_envs, dim, window, mode, steps, channels=5, block_dim=8):
    """Run the observer, encode_window, the tiled kernel (blocks of block_dim threads: the last
    one partly past the arrays unless block_dim divides num_envs * channels), both stores with the
    ring prefetch, and the generic kernel side by side on random obs and resets (all envs at once
    half-way, random envs right after, some restarted twice in a row, and at random steps),
    checking the saved arrays bit for bit after every step."""
    rng = np.random.default_rng(100 * window + 10 * dim + num_envs)
    ys = _random_obs(rng, steps, num_envs, channels)
    kw = {"dim": dim, "window": window, "device": device, "reset_mode": mode}
    new, launcher, ref = (GIMObserver(num_envs, channels, **kw) for _ in range(3))
    tiled = _tiled_observer(num_envs, channels, block_dim, **kw)
    prefetched = [_tiled_observer(num_envs, channels, block_dim, t, True, **kw) for t in (True, False)]
    kernels = (new, launcher, tiled, *prefetched)
    tdev = wp.device_to_torch(new.device)
    buf = torch.zeros((num_envs, channels), device=tdev)
    for t in range(steps):
        if t == steps // 2:
            mask = np.ones(num_envs, dtype=bool)
        elif t == steps // 2 + 1 or (t > 0 and rng.random() < 0.4):
            mask = rng.random(num_envs) < 0.3
        else:
            mask = None
        if mask is not None:
            for ob in (*kernels, ref):
                ob.reset(torch.from_numpy(mask).to(tdev))
        buf.copy_(torch.from_numpy(ys[t]))
        for ob in kernels:
            if ob is launcher:
                _step_launcher(launcher, buf)
            else:
                ob.update(buf)
        _step_per_channel(ref, buf)
        for name in ("_state", "_ring", "_ctrl"):
            expected = _bits(getattr(ref, name))
            for k, ob in enumerate(kernels):
                assert np.array_equal(_bits(getattr(ob, name)), expected), (name, t, k)
    return ys, new


@pytest.fixture
def cpu_blocks(monkeypatch):
    """Blocks of several threads on Warp's CPU device (cooperative fibers), so that the tiled
    kernel's transpose and store run across lanes there as on CUDA."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)


@pytest.mark.parametrize("num_envs", [1, 3, 8, 21])
@pytest.mark.parametrize("dim", [1, 4, 10])
@pytest.mark.parametrize("window", [1, 2, 6, 20])
@pytest.mark.parametrize("mode", ["hold", "zero"])
def test_update_matches_generic_kernel_bit_for_bit(device, cpu_blocks, num_envs, dim, window, mode):
    assert unrolls(dim, window)
    _compare_with_generic(device, num_envs, dim, window, mode, steps=2 * window + 12)


@pytest.mark.parametrize("block_dim", [1, 5, 15, 16, 64])
def test_tiled_kernel_any_block_size(device, cpu_blocks, block_dim):
    """The tiled kernel over 3 envs x 5 channels: blocks that divide the 15 rows (1, 5, 15), one
    row short of a block (16) and a lone block mostly past the arrays (64), bit for bit."""
    _compare_with_generic(device, 3, 10, 6, "hold", steps=16, block_dim=block_dim)


def test_tiled_prefetching_kernel_is_the_cuda_default(device):
    ob = GIMObserver(4, 3, dim=4, window=6, device=device)
    assert ob._window.tiled == ob._window.prefetch == ob.device.is_cuda
    assert ob._window.kernel.key == ("_encode_window_tiled" if ob.device.is_cuda else "_encode_window")


@pytest.mark.parametrize(
    ("dim", "window", "unrolled"),
    [
        (2, MAX_UNROLLED_LOOP, True),  # the longest unrolled window
        (2, MAX_UNROLLED_LOOP + 1, False),  # one past it: generic
        (MAX_UNROLLED_LOOP + 1, 1, False),  # dim past the loop bound: generic
        (45, MAX_UNROLLED_TERMS // 45, True),  # the largest unrolled dim-45 table (window 22)
        (45, MAX_UNROLLED_TERMS // 45 + 1, False),  # one past it: generic
    ],
)
def test_unrolling_bounds_and_fallback(device, cpu_blocks, dim, window, unrolled):
    """Each side of the unrolling bounds: bit for bit against the generic kernel, float64 reference."""
    assert unrolls(dim, window) == unrolled
    ys, ob = _compare_with_generic(device, 3, dim, window, "hold", steps=window + 4, channels=2)
    assert (ob._window.kernel is not None) == unrolled
    # Compare with float64 from a fresh start (the helper's run has resets).
    _, states = run_observer(ys, device, dim=dim, window=window)
    _, _, A, B = gim_matrices(dim, -0.3, 1.0)
    y64 = ys.astype(np.float64)
    size = term_size(y64, A, B, window)
    assert np.all(np.abs(states - reference_direct(y64, A, B, window)) <= tolerance(window, dim) * size)


def test_max_window(device):
    """MAX_WINDOW runs (generic kernel); the impulse leaves the window after exactly T updates."""
    with pytest.raises(ValueError, match="window"):
        GIMObserver(2, 3, window=MAX_WINDOW + 1, device=device)
    ob = GIMObserver(1, 2, dim=1, window=MAX_WINDOW, device=device, reset_mode="zero")
    assert ob._ring.shape == (MAX_WINDOW - 1, 1, 2) and ob._window.kernel is None
    W = window_weights(*gim_matrices(1, -0.3, 1.0)[2:], 3)
    impulse = torch.tensor([[1.0, 0.0]], device=wp.device_to_torch(ob.device))
    for k, obs in enumerate((impulse, 0 * impulse, 0 * impulse)):
        ob.update(obs)
        np.testing.assert_allclose(ob.state.cpu().numpy(), [[W[0, k], 0.0]], rtol=1e-6)
    assert int(ob._ctrl.numpy()[0, 0]) == 3  # the head, advanced once per update


def test_kernels_are_compiled_once_per_dim_and_window(device):
    """Observers of one (dim, window) share one kernel and module; another (dim, window) has its own."""
    a = GIMObserver(2, 3, dim=4, window=6, device=device)
    b = GIMObserver(5, 7, dim=4, window=6, device=device, reset_mode="zero")
    c = GIMObserver(2, 3, dim=4, window=5, device=device)
    assert a._window.kernel is b._window.kernel is _encode_window_for(4, 6)
    assert a._window.kernel.module is b._window.kernel.module
    assert c._window.kernel.module is not a._window.kernel.module
    assert a._window.kernel.key == c._window.kernel.key == "_encode_window"  # as the profiler lists it


def test_checkpointed_arrays_are_unchanged(device):
    """Env checkpoints save an observer's wp.array attributes by name: the kernel's views must not
    add any (the names and shapes the previous kernels gave them)."""
    for window, names in (
        (6, {"weights", "_reset_weights", "_ring", "_ctrl", "_state"}),
        (None, {"A", "B", "_reset_weights", "_ctrl", "_state"}),
    ):
        ob = GIMObserver(4, 3, dim=5, window=window, device=device)
        ob.update(torch.zeros((4, 3), device=wp.device_to_torch(ob.device)))
        arrays = {k: v.shape for k, v in vars(ob).items() if isinstance(v, wp.array)}
        assert set(arrays) == names | {"_obs_wp"}  # _obs_wp: the caller's obs buffer, wrapped
        assert arrays["_state"] == (4, 15) and arrays["_ctrl"] == (4, 3)
        if window is not None:
            assert arrays["weights"] == (5, 6) and arrays["_ring"] == (5, 4, 3)


@pytest.mark.parametrize(
    ("window", "kernel"),
    [
        (6, "window"),
        (None, "_integrate_state"),
        (MAX_UNROLLED_LOOP + 1, "_encode_window_per_channel"),
    ],
)
def test_update_is_one_fixed_launch_and_allocation_free(device, monkeypatch, window, kernel):
    """Graph capture needs every update to make the same launch on the same device buffers, with
    no allocation and no host synchronisation (the real capture is in gpu_tests/); issue 4 asks for
    one launch per update."""
    n, c = 19, 5
    ob = GIMObserver(n, c, dim=4, window=window, device=device)
    obs = torch.randn((n, c), device=wp.device_to_torch(ob.device))
    ob.update(obs)  # the first call wraps the caller's buffer
    launches = []
    real_launch = wp.launch

    def record(kernel, dim, inputs=(), outputs=(), device=None, **kwargs):
        args = [*inputs, *outputs]
        arrays = tuple(a.ptr for a in args if isinstance(a, wp.array))
        scalars = tuple(a for a in args if not isinstance(a, wp.array))
        launches.append((kernel.key, tuple(np.atleast_1d(dim)), arrays, scalars))
        return real_launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=device, **kwargs)

    def forbidden(*args, **kwargs):
        raise AssertionError("GIMObserver.update allocated or synchronised")

    if kernel == "window":
        kernel = ob._window.kernel.key
    monkeypatch.setattr(wp, "launch", record)
    for name in ("empty", "zeros", "full", "clone", "copy", "from_torch", "synchronize"):
        monkeypatch.setattr(wp, name, forbidden)
    monkeypatch.setattr(wp, "synchronize_device", forbidden)
    monkeypatch.setattr(wp.array, "numpy", forbidden)
    ob.update(obs)
    ob.update(obs)
    assert [launch[0] for launch in launches] == [kernel, kernel]
    assert launches[0] == launches[1]
    if kernel == "_encode_window_tiled":  # (blocks, lanes): a thread per (env, channel) and a tail
        block = ob._window.block_dim
        assert launches[0][1] == (-(-n * c // block), block)
    else:  # thread per (env, channel)
        assert launches[0][1] == ((n * c,) if kernel == "_encode_window" else (n, c))
    owned = [v for v in vars(ob).values() if isinstance(v, wp.array)]  # what checkpoints save
    buffers = {obs.data_ptr()} | {a.ptr for a in owned}
    assert set(launches[0][2]) <= buffers


# ------------------------------------------------------------------------------------------------
# Bad arguments


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"dim": 0}, "dim"),
        ({"dim": 2.5}, "dim"),
        ({"eigenvalue": 0.0}, "eigenvalue"),
        ({"eigenvalue": 0.3}, "eigenvalue"),
        ({"window": 0}, "window"),
        ({"window": -3}, "window"),
        ({"reset_mode": "keep"}, "reset_mode"),
        ({"num_envs": 0}, "num_envs"),
        ({"num_channels": 0}, "num_channels"),
        ({"dt": 0.0}, "dt"),
    ],
)
def test_bad_constructor_arguments(device, kwargs, name):
    args = {"num_envs": 2, "num_channels": 3, "device": device, **kwargs}
    with pytest.raises(ValueError, match=name):
        GIMObserver(**args)


def test_bad_matrix_arguments():
    with pytest.raises(ValueError, match="dim"):
        gim_matrices(0)
    with pytest.raises(ValueError, match="eigenvalue"):
        gim_matrices(10, 0.1)
    with pytest.raises(ValueError, match="window"):
        window_weights(np.eye(2), np.ones(2), 0)


def test_bad_update_and_reset_arguments(device):
    ob = GIMObserver(2, 3, device=device)
    tdev = wp.device_to_torch(ob.device)
    with pytest.raises(ValueError, match=r"obs must have shape \(2, 3\)"):
        ob.update(torch.zeros((3, 2), device=tdev))
    with pytest.raises(ValueError, match="obs must have dtype"):
        ob.update(torch.zeros((2, 3), dtype=torch.float64, device=tdev))
    with pytest.raises(ValueError, match="obs must be contiguous"):
        ob.update(torch.zeros((3, 2), device=tdev).T)
    other = "meta" if tdev == "cpu" else "cpu"
    with pytest.raises(ValueError, match="obs must be on the observer's device"):
        ob.update(torch.zeros((2, 3), device=other))
    with pytest.raises(ValueError, match="obs must have dtype"):
        ob.update(wp.zeros((2, 3), dtype=wp.float64, device=ob.device))
    with pytest.raises(ValueError, match=r"obs must be a torch\.Tensor or wp\.array"):
        ob.update(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match=r"mask must have shape \(2,\)"):
        ob.reset(torch.zeros(3, dtype=torch.bool, device=tdev))
    with pytest.raises(ValueError, match="mask must have dtype"):
        ob.reset(torch.zeros(2, dtype=torch.float32, device=tdev))


def test_warp_array_inputs(device):
    """obs as a wp.array and the mask as a wp bool array behave like their torch counterparts."""
    ys = _random_obs(np.random.default_rng(4), 6, 3, 2)
    _, ref = run_observer(ys, device, dim=3, window=4)
    ob = GIMObserver(3, 2, dim=3, window=4, device=device)
    for t in range(6):
        ob.update(wp.array(ys[t], dtype=wp.float32, device=ob.device))
        assert np.array_equal(ob.state.cpu().numpy(), ref[t])
    ob.reset(wp.array([False, True, False], dtype=wp.bool, device=ob.device))
    ob.update(wp.array(ys[0], dtype=wp.float32, device=ob.device))
    state = ob.state.cpu().numpy()
    assert np.array_equal(state[1], ref[0][1])  # restarted on ys[0]
    assert not np.array_equal(state[0], ref[0][0])
