"""The GIM observer: finite-time Generic Internal Model states of the actor observation.

Math (docs/GIM.md, paper Sections III-B, IV-C, IV-D): every scalar channel ``y_j`` drives its own
filter ``d/dt eta_j = F eta_j + g y_j`` with the Laguerre pair

    F = -lambda I - 2 lambda S   (S: strictly lower-triangular ones),   g = sqrt(2 lambda) 1,

whose impulse responses ``e^{Ft} g`` are orthonormal in L2[0, inf) (controllability Gramian = I).
Time is counted in policy steps (``dt = 1`` per 50 Hz step) and the observation is held over a
step (zero-order hold): ``eta(k+1) = A eta(k) + B y(k)``, ``A = e^{F dt}``, ``B = int_0^dt e^{Fs} ds g``.

Index convention (used by every variant, tested in tests/test_gim.py): after ``update(o_t)`` the
state covers the current observation and the ``T - 1`` before it,

    state = eta_T(t) = sum_{i=0}^{T-1} A^i B o_{t-i}      (window T)
    state = eta(t)   = sum_{i>=0}    A^i B o_{t-i}      (window None: no window, plain recursion)

In GIM.md's indexing (``eta(k)`` driven by ``y(k-1)``) this is ``eta_T(t+1) = eta(t+1) - A^T eta(t+1-T)``.

What it encodes in gimwarp: all 45 channels of the one-step actor observation ``o_t`` (command 3,
base angular velocity 3, projected gravity 3, joint position - default 12, joint velocity 12,
previous action 12), after scaling and noise, i.e. exactly the vector the policy's one-step branch
sees. With ``num_channels = 45`` and ``dim = 10`` the state is the paper's 450-vector, laid out
channel-major: channel ``c`` occupies columns ``c*dim .. c*dim + dim - 1`` (eq. (4)).

Resets (GIM.md section 4) are flagged by ``reset(mask)`` and applied by the next ``update``:
``"hold"`` fills the history with the first observation ``y_0`` after the reset (state
``(sum_i A^i B) y_0``; for window None the steady state ``(I - A)^{-1} B y_0 = -F^{-1} g y_0``),
``"zero"`` starts from an empty history (state ``B y_0``). A new observer starts as if reset.
"""

import math

import numpy as np
import torch
import warp as wp

from kernels.gim_update import (
    MAX_WINDOW,
    RESET_FLAG,
    TILE_BLOCK,
    WindowLauncher,
    flag_reset,
    integrate_state,
    view_as,
)

RESET_MODES = ("hold", "zero")


# --------------------------------------------------------------------------------------------------
# Matrices (float64 numpy, host side, computed once)


def _check_filter_args(dim: int, eigenvalue: float, dt: float) -> None:
    if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
        raise ValueError(f"dim must be an integer >= 1, got {dim!r}")
    if not math.isfinite(eigenvalue) or eigenvalue >= 0.0:
        raise ValueError(f"eigenvalue must be a finite negative number (F Hurwitz), got {eigenvalue!r}")
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be a finite positive number, got {dt!r}")


def _expm_laguerre(lam: float, nilpotent: np.ndarray, t: float) -> np.ndarray:
    """expm((-lam I + N) t) for nilpotent N (N^m = 0): e^{-lam t} times a finite series.

    The series is exact, but its terms alternate in sign and grow like (|N| t)^k / k!, so for long
    steps or large m it would cancel catastrophically. Scale t down until the terms stay O(10)
    (the bound (x (m-1))^k / (k! (k-1)!) on the entries of (N t)^k / k!), then square back: A is a
    contraction (F + F^T <= 0), so squaring does not amplify the error.
    """
    m = nilpotent.shape[0]
    x = float(np.abs(nilpotent).max(initial=0.0)) * t * max(m - 1, 1)
    squarings = max(0, math.ceil(math.log2(x / 8.0))) if x > 8.0 else 0
    h = t / 2.0**squarings
    term = np.eye(m)
    series = np.eye(m)
    nh = nilpotent * h
    for k in range(1, m):  # N^m = 0: the series ends here exactly
        term = term @ nh / k
        series = series + term
    out = math.exp(-lam * h) * series
    for _ in range(squarings):
        out = out @ out
    return out


def gim_matrices(
    dim: int = 10, eigenvalue: float = -0.3, dt: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Laguerre pair (F, g) and its zero-order-hold discretisation (A, B), float64.

    Returns F (dim, dim), g (dim,), A = e^{F dt} (dim, dim), B = F^{-1} (A - I) g (dim,).
    All eigenvalues of F equal ``eigenvalue`` (= -lambda); ``F + F^T + g g^T = 0``, so the
    controllability Gramian is the identity and ``e^{Ft} g`` is orthonormal.
    """
    _check_filter_args(dim, eigenvalue, dt)
    lam = -float(eigenvalue)
    strict_lower = np.tril(np.ones((dim, dim)), -1)
    nilpotent = -2.0 * lam * strict_lower
    F = -lam * np.eye(dim) + nilpotent
    g = np.full(dim, math.sqrt(2.0 * lam))
    A = _expm_laguerre(lam, nilpotent, float(dt))
    # F is Hurwitz, hence invertible; B = int_0^dt e^{Fs} ds g = F^{-1} (e^{F dt} - I) g. F^{-1} is
    # well conditioned here (entries bounded by 2 / lambda), so a plain solve is accurate.
    B = np.linalg.solve(F, (A - np.eye(dim)) @ g)
    return F, g, A, B


def window_weights(A: np.ndarray, B: np.ndarray, window: int) -> np.ndarray:
    """The direct-form weight table W (dim, window) with ``W[:, i] = A^i B`` (i = age in steps)."""
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")
    A = np.asarray(A, dtype=np.float64)
    col = np.asarray(B, dtype=np.float64).copy()
    W = np.empty((col.shape[0], window))
    for i in range(window):
        W[:, i] = col
        col = A @ col
    return W


def encode_history_torch(history: torch.Tensor, W: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Torch reference of the windowed encoding, differentiable (for the learning code and tests).

    history: (batch, window, channels), newest first (history[:, 0] = o_t).
    W: (dim, window) from ``window_weights``.
    Returns (batch, channels * dim), channel-major like ``GIMObserver.state``.
    """
    W = torch.as_tensor(W, dtype=history.dtype, device=history.device)
    if history.ndim != 3 or history.shape[1] != W.shape[1]:
        raise ValueError(
            f"history must be (batch, window={W.shape[1]}, channels), got {tuple(history.shape)}"
        )
    out = torch.einsum("bic,ji->bcj", history, W)
    return out.reshape(history.shape[0], -1)


# --------------------------------------------------------------------------------------------------
# Observer


def _as_warp(x, name: str, dtype, shape: tuple[int, ...], device: wp.Device) -> wp.array:
    """Wrap a torch tensor or check a wp.array without copying or synchronising (attribute checks)."""
    if isinstance(x, torch.Tensor):
        if x.dtype == torch.bool and dtype == wp.uint8:
            x = x.view(torch.uint8)  # same bytes; no copy
        torch_dtype = wp.dtype_to_torch(dtype)
        if x.dtype != torch_dtype:
            raise ValueError(f"{name} must have dtype {torch_dtype}, got {x.dtype}")
        if tuple(x.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(x.shape)}")
        if x.device != torch.device(wp.device_to_torch(device)):
            raise ValueError(f"{name} must be on the observer's device {device}, got {x.device}")
        if not x.is_contiguous():
            raise ValueError(f"{name} must be contiguous")
        return wp.from_torch(x, dtype=dtype)
    if isinstance(x, wp.array):
        if x.dtype == wp.bool and dtype == wp.uint8:
            x = view_as(x, wp.uint8, x.shape)  # same bytes; no copy
        if x.dtype != dtype:
            raise ValueError(f"{name} must have dtype {dtype.__name__}, got {x.dtype.__name__}")
        if tuple(x.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(x.shape)}")
        if x.device != device:
            raise ValueError(f"{name} must be on the observer's device {device}, got {x.device}")
        if not x.is_contiguous:
            raise ValueError(f"{name} must be contiguous")
        return x
    raise ValueError(f"{name} must be a torch.Tensor or wp.array, got {type(x).__name__}")


class GIMObserver:
    """Per-env, per-channel finite-time GIM states, updated in place on the device.

    ``state`` is a zero-copy torch view (num_envs, num_channels * dim), channel-major, equal to
    eta_T after the last ``update`` (convention in the module docstring). ``update`` and ``reset``
    are one fixed launch each, never synchronise or allocate, and keep all per-step state in device
    arrays, so both can be captured in a CUDA graph (capture with the obs / mask buffers you will
    reuse). Treat ``state`` as read-only: for window None it is also the recursion's memory.

    Its wp.array attributes are saved by name in env checkpoints: ``weights`` (dim, window),
    ``_reset_weights`` (dim,), ``_ring`` (max(window - 1, 1), num_envs, num_channels), ``_ctrl``
    (num_envs, num_channels) uint16, ``_state``, and ``A``, ``B`` for window None. Every window
    kernel gives them the same step-by-step contents, so checkpoints load and continue identically
    whichever kernel wrote them; the kernel's views of them live in ``_window``, which is not a
    wp.array and so is not saved.
    """

    def __init__(
        self,
        num_envs: int,
        num_channels: int,
        dim: int = 10,
        eigenvalue: float = -0.3,
        window: int | None = 6,
        dt: float = 1.0,
        device=None,
        reset_mode: str = "hold",
    ):
        for name, value in (("num_envs", num_envs), ("num_channels", num_channels)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if window is not None and (
            isinstance(window, bool)
            or not isinstance(window, int | np.integer)
            or not 1 <= window <= MAX_WINDOW
        ):
            raise ValueError(
                f"window must be None (no window) or an integer in [1, {MAX_WINDOW}], got {window!r}"
            )
        if reset_mode not in RESET_MODES:
            raise ValueError(f"reset_mode must be one of {RESET_MODES}, got {reset_mode!r}")
        F, g, A, B = gim_matrices(dim, eigenvalue, dt)

        self.num_envs = int(num_envs)
        self.num_channels = int(num_channels)
        self.dim = int(dim)
        self.window = None if window is None else int(window)
        self.reset_mode = reset_mode
        self.device = wp.get_device(device)
        shape = (self.num_envs, self.num_channels)

        with wp.ScopedDevice(self.device):
            if self.window is None:
                self.A = wp.array(A, dtype=wp.float32)
                self.B = wp.array(B, dtype=wp.float32)
                # Holding y_0 forever: eta = (I - A)^{-1} B y_0 = -F^{-1} g y_0 (continuous steady state).
                hold = np.linalg.solve(-F, g)
                self.weights = None
                self._ring = None
            else:
                W = window_weights(A, B, self.window)
                self.weights = wp.array(W, dtype=wp.float32)
                hold = W.sum(axis=1)
                self._ring = wp.zeros((max(self.window - 1, 1), *shape), dtype=wp.float32)
            reset_weights = hold if reset_mode == "hold" else B
            self._reset_weights = wp.array(reset_weights, dtype=wp.float32)
            self._reset_fill = 1.0 if reset_mode == "hold" else 0.0
            # Every env starts flagged: the first update applies the reset mode.
            self._ctrl = wp.full(shape, RESET_FLAG, dtype=wp.uint16)
            self._state = wp.zeros((self.num_envs, self.num_channels * self.dim), dtype=wp.float32)
        self.state = wp.to_torch(self._state)
        self._window = None
        if self.window is not None:
            self._set_window_kernel()
        self._obs_key = None
        self._obs_wp = None

    def _set_window_kernel(
        self, tiled: bool | None = None, block_dim: int = TILE_BLOCK, prefetch: bool | None = None
    ) -> None:
        """Run the window updates with another form of the kernel (WindowLauncher's arguments;
        the defaults are the observer's): the benchmark's and the tests' comparisons."""
        self._window = WindowLauncher(
            self.weights,
            self._reset_weights,
            self._reset_fill,
            self._ring,
            self._ctrl,
            self._state,
            tiled,
            block_dim,
            prefetch,
        )

    def _wrap_obs(self, obs) -> wp.array:
        # Reuse the wrapper while the caller feeds the same buffer (the usual case): saves the
        # Python cost of wp.from_torch on every step.
        if isinstance(obs, torch.Tensor):
            key = (obs.data_ptr(), tuple(obs.shape), obs.stride(), obs.dtype, obs.device)
            if key != self._obs_key:
                self._obs_wp = _as_warp(
                    obs, "obs", wp.float32, (self.num_envs, self.num_channels), self.device
                )
                self._obs_key = key
            return self._obs_wp
        return _as_warp(obs, "obs", wp.float32, (self.num_envs, self.num_channels), self.device)

    def update(self, obs) -> torch.Tensor:
        """Advance every env by one step with ``obs`` (num_envs, num_channels) float32; returns state."""
        o = self._wrap_obs(obs)
        if self.window is None:
            integrate_state(o, self.A, self.B, self._reset_weights, self._ctrl, self._state)
        else:
            self._window(o)
        return self.state

    def reset(self, mask) -> None:
        """Restart the envs in ``mask`` (num_envs,) bool/uint8/int32 at their next ``update``."""
        is_int = (isinstance(mask, torch.Tensor) and mask.dtype == torch.int32) or (
            isinstance(mask, wp.array) and mask.dtype == wp.int32
        )
        m = _as_warp(mask, "mask", wp.int32 if is_int else wp.uint8, (self.num_envs,), self.device)
        flag_reset(m, self._ctrl)
