"""The per-step GIM update on the device: Warp kernels and their typed launchers.

kernels/gim.py holds the math (matrices, index convention, reset modes) and the GIMObserver that
owns the arrays; this module advances them by one step, one launch each: the windowed direct sum
over a ring of the last T-1 observations (a kernel compiled per (dim, window), and the generic
kernel as its bit-for-bit reference), the plain recursion for window None, and the reset flags.
Array shapes and the control word are as GIMObserver documents them.
"""

import functools

import warp as wp

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

# The window update keeps a 16-bit control word per (env, channel): the low 15 bits are the ring
# head, the top bit is the pending-reset flag. Hence the window limit.
MAX_WINDOW = 0x7FFF
RESET_FLAG = 0x8000
_RESET_BIT = wp.constant(RESET_FLAG)
_HEAD_MASK = wp.constant(MAX_WINDOW)


# --------------------------------------------------------------------------------------------------
# Kernels
#
# Form chosen: the DIRECT window sum over a ring buffer of the last T-1 observations. Bytes per
# (env, channel) per step, float32, m = dim, T = window:
#   direct + ring:      read o_t 4, T-1 old obs 4(T-1), control word 2;
#                       write o_t into the ring 4, state 4m, control word 2       = 4T + 4m + 8
#   direct + shift reg: no head, but moves the whole window each step:         = 8T + 4m - 4
#   recursive (eta_T(t) = A eta_T(t-1) + B o_t - A^T B o_{t-T}, ring of obs):
#                       read o_t, state, o_{t-T}; write state, ring, control     = 8m + 16
#   recursive, GIM.md variant (running eta plus a ring of past eta):              ~ 16m + 8
# For the paper's m = 10, T = 6 the ring is 72 B against 84 (shift) and 96 (recursive); the ring
# beats the shift register for T > 3 and the recursion for T < m + 2. The recursive forms also
# subtract two large, nearly equal terms in float32 at every step, so their error drifts with the
# signal's magnitude, while the direct sum is a fresh T-term dot product each step (error below
# (T+1) eps |W| |y|) and makes resets trivial.
# Window None has no window, so it is the plain recursion eta(t) = A eta(t-1) + B o_t in place on
# the state (read 4m + 4 + 2, write 4m).
#
# Thread mapping: one thread per (env, channel), one launch per update. The thread owns its ring
# column and its control word (head | reset bit), so it can read the T-1 old observations, overwrite
# the oldest with o_t and advance the head in the same launch without racing any other thread; a
# single global step counter could not be read and advanced by one launch that way. The word is
# 2 bytes against ~70 moved, and it also holds the reset flag, which likewise must be cleared by the
# thread that consumes it.
#
# Why a kernel per (dim, window): the generic kernel (_encode_window_per_channel, runtime dim and
# window, kept as the reference) is instruction-bound: kernels/bench_gim.py measured 25.7 us on an
# H100 at 4096 envs (516 GB/s effective, NOTES.md). Counted along its no-reset path in its sm_90
# SASS (Warp 1.19 ahead-of-time build, NVRTC 13.4; m = 10, T = 6; nvdisasm, a script walking that
# path's branches), a thread runs 1853 instructions: 60 multiply-adds, 112 loads (60 weights,
# 50 ring values as each of the m outputs re-reads its T-1, obs, ctrl), 12 stores, and ~1670 of
# index arithmetic and control: Warp's negative-index wrap and 64-bit stride products on every
# access (~8-12 instructions each), the runtime loops, and the 2-D thread-index unravel.
# _encode_window_for(dim, window) compiles the same arithmetic with dim and window as constants:
# - the loops unroll: each ring value is read once, each age's slot computed once, and the weight
#   table is read once per thread at constant offsets from one address (a one-element matrix view
#   of ``weights``, so checkpoints that restore the array restore what the kernel uses);
# - the launch is 1-D over i = env * C + c, and the kernel takes 1-D views of the same arrays (obs
#   and ctrl (N*C,), ring (T-1, N*C), state (N*C,) m-vectors): no index unravel, one address per
#   array, the m state stores at constant offsets from it, and i (and each slot) clamped
#   non-negative so that the compiler can drop the negative-index wrap.
# Same count: 258 instructions (67 loads: 60 weights, 5 ring, obs, ctrl; 60 multiply-adds;
# 12 stores; 119 other), 7.2x fewer, ~38 registers. The weight loads are warp-uniform L1 hits but
# still 60 load instructions; passing the table by value (constant bank) counted ~225 instructions
# with 7 loads, at the price of the kernel no longer reading ``weights``.
# Each thread stores its m values at a stride of m floats (40 B), so a warp's store instruction
# touches 10 lines instead of 1; the warp's m stores together cover its 1280 contiguous bytes,
# which leave L2 as full lines.
#
# The unrolled kernel is bit-identical to the generic one: the same operations in the same order
# (W[j, 0] y, then + W[j, a] r_a for ages a = 1 .. T-1; the reset path alike) and, on the GPU, the
# same roundings: the generic kernel's SASS has FMUL W[j, 0] y, then FFMA W r + acc per age; the
# unrolled one, thanks to its ``zero`` argument, FFMA W[j, 0] y + (-0.0) (the same bits), then the
# same FFMAs (checked for dim x window 1 x 1, 1 x 2, 10 x 6, 4 x 20, 45 x 22). Beyond the
# unrolling bounds below (code size and registers grow as dim x window; MAX_WINDOW is 32767)
# encode_window runs the generic kernel, still one launch.

# Unrolling bounds of the window update (see above): dim and window each up to 64, and dim x window
# up to 1024 (dim 10: window up to 64; dim 45: up to 22).
MAX_UNROLLED_LOOP = 64
MAX_UNROLLED_TERMS = 1024


def unrolls(dim: int, window: int) -> bool:
    """Whether encode_window runs a kernel compiled for (dim, window), not the generic one."""
    return max(dim, window) <= MAX_UNROLLED_LOOP and dim * window <= MAX_UNROLLED_TERMS


@functools.cache
def _window_types(dim: int, window: int) -> tuple[type, type]:
    """(column, table): the dim-vector of a channel's state and the (dim, window) weight table."""
    column = wp.types.vector(length=dim, dtype=wp.float32)
    return column, wp.types.matrix(shape=(dim, window), dtype=wp.float32)


# Threads per block of the tiled window kernel on CUDA (its state tile is dim x this, in shared memory).
TILE_BLOCK = 128


@functools.cache
def _encode_window_for(dim: int, window: int, tiled: bool = False, prefetch: bool = False) -> wp.Kernel:
    """The window update compiled for one (dim, window): its own small Warp module (built once per
    process, then served by the kernel cache). Closure constants make the loops unroll.

    ``tiled``: the block's states go out through a shared-memory tile (launch with
    wp.launch_tiled). A thread's state is dim consecutive floats, so thread-per-row stores leave
    each store instruction of a warp scattered over 32 * dim floats (dim partial writes per line);
    the tile's store writes the block's rows as one contiguous run instead. Same math, same bits.

    ``prefetch``: load the whole ring column (the T-1 slots, all of which the update reads) before
    the control word is known, and pick each age's slot from registers. The default loads slot
    ``head - a`` for age a, an address that waits for the control word's load: two memory round
    trips per thread, one with the prefetch, for T-1 selects per age. Same values, same bits.
    """
    nhist = window - 1
    column, table = _window_types(dim, window)
    ring_column = wp.types.vector(length=max(nhist, 1), dtype=wp.float32)

    @wp.func
    def load_ring(ring_out: wp.array2d(dtype=wp.float32), i: int) -> ring_column:
        """The ring column of (env, channel) i, slot by slot (prefetch), or nothing."""
        raw = ring_column()
        if wp.static(prefetch and nhist > 0):
            for s in range(nhist):
                raw[s] = ring_out[s, i]
        return raw

    @wp.func
    def ring_value(ring_out: wp.array2d(dtype=wp.float32), i: int, raw: ring_column, slot: int) -> wp.float32:
        """Slot ``slot`` of the ring column: from the prefetched registers, or loaded now."""
        if wp.static(prefetch):
            r = raw[0]
            for s in range(1, nhist):
                if slot == s:
                    r = raw[s]
            return r
        # The clamp is a no-op that lets the compiler drop the negative-index wrap.
        return ring_out[wp.max(slot, 0), i]

    @wp.func
    def window_sum(
        y: wp.float32,
        W: table,
        zero: wp.float32,
        head: int,
        ring_out: wp.array2d(dtype=wp.float32),
        i: int,
        raw: ring_column,
    ) -> column:
        """sum_a W[:, a] o_{t-a} for o_t = y and the ring column's older observations."""
        acc = column()
        for j in range(dim):
            acc[j] = W[j, 0] * y + zero
        slot = head
        for a in range(1, window):
            slot -= 1
            if slot < 0:
                slot += nhist
            r = ring_value(ring_out, i, raw, slot)
            for j in range(dim):
                acc[j] = acc[j] + W[j, a] * r
        return acc

    @wp.func
    def advance(
        i: int,
        obs: wp.array(dtype=wp.float32),
        weights: wp.array(dtype=table),
        reset_weights: wp.array(dtype=column),
        reset_fill: wp.float32,
        zero: wp.float32,
        ring_out: wp.array2d(dtype=wp.float32),
        ctrl_out: wp.array(dtype=wp.uint16),
    ) -> column:
        """One step of (env, channel) ``i``: updates its ring and control word, returns its state."""
        raw = load_ring(ring_out, i)
        y = obs[i]
        word = int(ctrl_out[i])
        head = word & _HEAD_MASK
        acc = column()
        if wp.static(prefetch):
            # The sum runs on the reset path too and is dropped there: were it only on the other
            # path, the compiler would sink the prefetch loads behind the control word's branch.
            acc = window_sum(y, weights[0], zero, head, ring_out, i, raw)
        if word & _RESET_BIT:
            fill = y * reset_fill
            for a in range(nhist):
                ring_out[a, i] = fill
            acc = reset_weights[0] * y
        elif wp.static(not prefetch):
            acc = window_sum(y, weights[0], zero, head, ring_out, i, raw)
        if nhist > 0:
            # The oldest observation has just been used for the last time: o_t takes its slot.
            ring_out[head, i] = y
            head += 1
            if head == nhist:
                head = 0
        ctrl_out[i] = wp.uint16(head)
        return acc

    def _encode_window(
        # in
        obs: wp.array(dtype=wp.float32),
        weights: wp.array(dtype=table),
        reset_weights: wp.array(dtype=column),
        reset_fill: wp.float32,
        zero: wp.float32,
        # out
        ring_out: wp.array2d(dtype=wp.float32),
        ctrl_out: wp.array(dtype=wp.uint16),
        state_out: wp.array(dtype=column),
    ):
        """One step for (env, channel) ``i = env * C + c``, on 1-D views of the observer arrays.

        obs: (N*C,). weights: (1,), the (dim, window) table W[:, a] = A^a B. reset_weights: (1,),
        the state per unit of y_0 on reset. ring_out: (max(T-1, 1), N*C), slot ``head - a``
        (mod T-1) holds the observation of age a (slot ``head`` the oldest, age T-1).
        ctrl_out: (N*C,) head | reset bit. state_out: (N*C,) m-vectors, i.e. state[env, c*m + j].
        ring_out and ctrl_out are read-modify-write.
        zero: -0.0, the sum's start. x + -0.0 is x, bit for bit, for every float32 x, but as a
        runtime value the compiler cannot fold it away: the GPU compiler then rounds W[j, 0] y on
        its own (fma(W, y, -0.0)) and fuses each later W[j, a] r_a into fma(W, r, acc), exactly
        as in the generic kernel, whose first product is computed before its age loop. Without it
        the compiler may fuse W[j, 0] y into the age-1 add instead (sm_90 SASS for dim 1, window 2:
        fma(y, W0, W1 r1)), one rounding off the generic kernel.
        """
        i = wp.max(wp.tid(), 0)  # provably non-negative: no negative-index wrap on any access
        state_out[i] = advance(i, obs, weights, reset_weights, reset_fill, zero, ring_out, ctrl_out)

    def _encode_window_tiled(
        # in
        obs: wp.array(dtype=wp.float32),
        weights: wp.array(dtype=table),
        reset_weights: wp.array(dtype=column),
        reset_fill: wp.float32,
        zero: wp.float32,
        size: int,
        # out
        ring_out: wp.array2d(dtype=wp.float32),
        ctrl_out: wp.array(dtype=wp.uint16),
        state_out: wp.array2d(dtype=wp.float32),
    ):
        """_encode_window with the block's states stored as one tile; state_out is (N*C, dim) and
        ``size`` is N*C (the last block's extra threads only take part in the tile store, whose
        bounds check drops their rows)."""
        block, lane = wp.tid()
        first = wp.max(block, 0) * wp.block_dim()
        i = first + lane
        acc = column()
        if i < size:
            acc = advance(i, obs, weights, reset_weights, reset_fill, zero, ring_out, ctrl_out)
        # (dim, block) -> (block, dim): row r is the state of (env, channel) first + r
        wp.tile_store(state_out, wp.tile_transpose(wp.tile(acc)), offset=(first, 0))

    return wp.kernel(
        _encode_window_tiled if tiled else _encode_window,
        # the key the profiler reports; the module is named after its hash
        name="_encode_window_tiled" if tiled else "_encode_window",
        module="unique",
        module_options={"max_unroll": MAX_UNROLLED_LOOP},
        enable_backward=False,
        grid_stride=False,  # one thread per (env, channel): no grid-stride loop
    )


@wp.kernel
def _encode_window_per_channel(
    # in
    obs: wp.array2d(dtype=wp.float32),
    weights: wp.array2d(dtype=wp.float32),
    reset_weights: wp.array(dtype=wp.float32),
    reset_fill: wp.float32,
    dim: int,
    window: int,
    # out
    ring_out: wp.array3d(dtype=wp.float32),
    ctrl_out: wp.array2d(dtype=wp.uint16),
    state_out: wp.array2d(dtype=wp.float32),
):
    """The generic window update (runtime dim and window): one step for env ``worldid``, channel ``c``.

    The reference that _encode_window_for's kernels must match bit for bit (tests/test_gim.py), the
    benchmark's comparison row, and the update for windows beyond the unrolling bounds.
    obs: (num_envs, C). weights: (dim, window), W[:, i] = A^i B. reset_weights: (dim,), the state
    per unit of y_0 on reset. ring_out: (max(window - 1, 1), num_envs, C), slot ``head - a``
    (mod T-1) holds the observation of age a; a flagged (env, channel) first gets every slot set
    to ``reset_fill * y_0``. ctrl_out: (num_envs, C) head | reset bit. ring_out and ctrl_out are
    read-modify-write. state_out: (num_envs, C * dim).
    """
    worldid, c = wp.tid()
    y = obs[worldid, c]
    word = int(ctrl_out[worldid, c])
    head = word & _HEAD_MASK
    nhist = window - 1
    base = c * dim

    if word & _RESET_BIT:
        fill = y * reset_fill
        for a in range(nhist):
            ring_out[a, worldid, c] = fill
        for j in range(dim):
            state_out[worldid, base + j] = reset_weights[j] * y
    else:
        for j in range(dim):
            acc = weights[j, 0] * y
            slot = head
            for a in range(1, window):
                slot -= 1
                if slot < 0:
                    slot += nhist
                acc += weights[j, a] * ring_out[slot, worldid, c]
            state_out[worldid, base + j] = acc

    if nhist > 0:
        # The oldest observation has just been used for the last time: o_t takes its slot.
        ring_out[head, worldid, c] = y
        head += 1
        if head == nhist:
            head = 0
    ctrl_out[worldid, c] = wp.uint16(head)


@wp.kernel
def _integrate_state(
    # in
    obs: wp.array2d(dtype=wp.float32),
    A: wp.array2d(dtype=wp.float32),
    B: wp.array(dtype=wp.float32),
    reset_weights: wp.array(dtype=wp.float32),
    dim: int,
    # out
    ctrl_out: wp.array2d(dtype=wp.uint16),
    state_out: wp.array2d(dtype=wp.float32),
):
    """One step of the infinite-horizon recursion eta(t) = A eta(t-1) + B o_t, in place.

    obs: (num_envs, C). A: (dim, dim) lower-triangular. B, reset_weights: (dim,).
    ctrl_out: (num_envs, C), reset bit, cleared here. state_out: (num_envs, C * dim), read-modify-write.
    """
    worldid, c = wp.tid()
    y = obs[worldid, c]
    base = c * dim
    if int(ctrl_out[worldid, c]) & _RESET_BIT:
        for j in range(dim):
            state_out[worldid, base + j] = reset_weights[j] * y
        ctrl_out[worldid, c] = wp.uint16(0)
        return
    # A is lower-triangular: row j needs only entries k <= j, so going from the last row up lets
    # the update overwrite the state in place without a scratch copy.
    for jj in range(dim):
        j = dim - 1 - jj
        acc = B[j] * y
        for k in range(j + 1):
            acc += A[j, k] * state_out[worldid, base + k]
        state_out[worldid, base + j] = acc


@wp.kernel
def _flag_reset(
    # in
    mask: wp.array(dtype=wp.uint8),
    # out
    ctrl_out: wp.array2d(dtype=wp.uint16),
):
    """Mark every channel of the masked envs; the next update restarts them. mask: (num_envs,)."""
    worldid, c = wp.tid()
    if mask[worldid] != wp.uint8(0):
        ctrl_out[worldid, c] = wp.uint16(int(ctrl_out[worldid, c]) | _RESET_BIT)


@wp.kernel
def _flag_reset_int(
    # in
    mask: wp.array(dtype=wp.int32),
    # out
    ctrl_out: wp.array2d(dtype=wp.uint16),
):
    """_flag_reset for an int32 mask (the env's done flags)."""
    worldid, c = wp.tid()
    if mask[worldid] != 0:
        ctrl_out[worldid, c] = wp.uint16(int(ctrl_out[worldid, c]) | _RESET_BIT)


# --------------------------------------------------------------------------------------------------
# Public launchers


def view_as(a: wp.array, dtype, shape: tuple[int, ...]) -> wp.array:
    """The memory of contiguous ``a`` as another dtype and shape: no copy (``a`` must outlive it)."""
    return wp.array(ptr=a.ptr, dtype=dtype, shape=shape, device=a.device)


class WindowLauncher:
    """The window update for one set of observer arrays (shapes as GIMObserver documents): the
    kernel for their (dim, window) and its zero-copy views of them, made once (each view costs a
    few us of Python); each call is one launch. Beyond the unrolling bounds it runs the generic
    kernel on the arrays themselves.

    ``tiled``: store the states through a shared-memory tile (_encode_window_for); None: on CUDA,
    where it makes the stores contiguous, not on the CPU, whose blocks are one thread unless
    ``wp.config.enable_cpu_blocks`` is set (the tests set it to run the tiled kernel there).
    ``block_dim``: threads per block of the tiled kernel (one on the CPU without CPU blocks).
    ``prefetch``: load the ring column before the control word (_encode_window_for); None: on
    CUDA (H100, 4096 / 16384 / 65536 envs: 8.8 / 28.1 / 99.3 us against 8.1 / 31.5 / 115.3 without,
    NOTES.md), not on the CPU.
    """

    def __init__(
        self,
        weights: wp.array,
        reset_weights: wp.array,
        reset_fill: float,
        ring_out: wp.array,
        ctrl_out: wp.array,
        state_out: wp.array,
        tiled: bool | None = None,
        block_dim: int = TILE_BLOCK,
        prefetch: bool | None = None,
    ):
        dim, window = weights.shape
        device = state_out.device
        self.arrays = (weights, reset_weights, float(reset_fill), ring_out, ctrl_out, state_out)
        self.tiled = device.is_cuda if tiled is None else bool(tiled)
        if device.is_cpu and not wp.config.enable_cpu_blocks:
            block_dim = 1
        self.prefetch = device.is_cuda if prefetch is None else bool(prefetch)
        self.kernel = (
            _encode_window_for(dim, window, self.tiled, self.prefetch) if unrolls(dim, window) else None
        )
        if self.kernel is not None:
            column, table = _window_types(dim, window)
            size = ctrl_out.size  # num_envs * num_channels
            self.inputs = [
                view_as(weights, table, (1,)),
                view_as(reset_weights, column, (1,)),
                float(reset_fill),
                -0.0,  # the sum's start (see _encode_window)
            ]
            if self.tiled:
                state = view_as(state_out, wp.float32, (size, dim))
            else:
                state = view_as(state_out, column, (size,))
            self.outputs = [
                view_as(ring_out, wp.float32, (ring_out.shape[0], size)),
                view_as(ctrl_out, wp.uint16, (size,)),
                state,
            ]
            if self.tiled:
                self.inputs.append(size)
                # wp.launch with the lane as the last dimension is what wp.launch_tiled makes
                self.launch_dim = ((size + block_dim - 1) // block_dim, block_dim)
                self.block_dim = block_dim
            else:
                self.launch_dim = (size,)
                self.block_dim = 256  # wp.launch's default
        self._obs = self._obs_flat = None

    def __call__(self, obs: wp.array) -> None:
        """Advance every (env, channel) by one step with obs (num_envs, num_channels)."""
        if self.kernel is None:
            encode_window_per_channel(obs, *self.arrays)
            return
        if obs is not self._obs:  # GIMObserver passes the same wrapper while the buffer is the same
            self._obs, self._obs_flat = obs, view_as(obs, wp.float32, (obs.size,))
        wp.launch(
            self.kernel,
            dim=self.launch_dim,
            inputs=[self._obs_flat, *self.inputs],
            outputs=self.outputs,
            device=obs.device,
            block_dim=self.block_dim,
        )


def encode_window(
    obs: wp.array,
    weights: wp.array,
    reset_weights: wp.array,
    reset_fill: float,
    ring_out: wp.array,
    ctrl_out: wp.array,
    state_out: wp.array,
) -> None:
    """Advance the windowed GIM state of every (env, channel) by one step (one launch).

    The kernel compiled for (dim, window) where ``unrolls`` allows, else the generic one: same
    results, bit for bit. Makes its views on every call; GIMObserver makes them once.
    """
    WindowLauncher(weights, reset_weights, reset_fill, ring_out, ctrl_out, state_out)(obs)


def encode_window_per_channel(
    obs: wp.array,
    weights: wp.array,
    reset_weights: wp.array,
    reset_fill: float,
    ring_out: wp.array,
    ctrl_out: wp.array,
    state_out: wp.array,
) -> None:
    """encode_window with the generic kernel (runtime dim and window; one launch).

    Same arguments and results, bit for bit; the reference for tests and the benchmark, and the
    update for windows beyond the unrolling bounds.
    """
    dim, window = weights.shape
    wp.launch(
        _encode_window_per_channel,
        dim=obs.shape,
        inputs=[obs, weights, reset_weights, float(reset_fill), dim, window],
        outputs=[ring_out, ctrl_out, state_out],
        device=obs.device,
    )


def integrate_state(
    obs: wp.array, A: wp.array, B: wp.array, reset_weights: wp.array, ctrl_out: wp.array, state_out: wp.array
) -> None:
    """Advance the infinite-horizon GIM state of every (env, channel) by one step (one launch)."""
    wp.launch(
        _integrate_state,
        dim=obs.shape,
        inputs=[obs, A, B, reset_weights, A.shape[0]],
        outputs=[ctrl_out, state_out],
        device=obs.device,
    )


def flag_reset(mask: wp.array, ctrl_out: wp.array) -> None:
    """Flag the envs in ``mask`` (num_envs,) uint8 or int32 for restart at the next update (one launch)."""
    kernel = _flag_reset_int if mask.dtype == wp.int32 else _flag_reset
    wp.launch(kernel, dim=ctrl_out.shape, inputs=[mask], outputs=[ctrl_out], device=ctrl_out.device)
