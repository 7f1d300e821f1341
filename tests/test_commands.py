"""Command timer, command sampling and heading tracking against numpy references."""

import numpy as np
import warp as wp

from kernels.commands import command_timer, heading_command, resample_commands

F = np.float32


def _wide_reference(n, frac):
    """Fibonacci-hash membership computed with Python integers."""
    h = (np.arange(n, dtype=np.uint64) * np.uint64(2654435769)) % np.uint64(2**32)
    return h.astype(np.float64) / 2.0**32 < frac


def _sample(
    device,
    n,
    mask,
    step=0,
    seed=7,
    heading_mode=1,
    wide_fraction=0.2,
    threshold=0.2,
    base_lin_x=(-1.0, 1.0),
    lin_y=(-1.0, 1.0),
    ang_z=(-1.0, 1.0),
    lin_x_range=(-1.0, 1.0),
    command0=None,
    heading0=None,
):
    with wp.ScopedDevice(device):
        command = wp.array(np.zeros((n, 3), F) if command0 is None else command0, dtype=wp.vec3)
        heading = wp.array(np.zeros(n, F) if heading0 is None else heading0, dtype=float)
        resample_commands(
            seed,
            heading_mode,
            wide_fraction,
            threshold,
            base_lin_x,
            lin_y,
            ang_z,
            wp.array([step], dtype=int),
            wp.array(np.asarray(mask, np.int32), dtype=int),
            wp.array(np.asarray(lin_x_range, F), dtype=float),
            command,
            heading,
        )
        return command.numpy(), heading.numpy()


def test_only_masked_envs_change(device):
    rng = np.random.default_rng(0)
    n = 257
    mask = (rng.uniform(size=n) < 0.3).astype(np.int32)
    command0 = rng.normal(size=(n, 3)).astype(F) * 5.0
    heading0 = rng.normal(size=n).astype(F) * 5.0
    for heading_mode in (0, 1):
        cmd, hdg = _sample(device, n, mask, heading_mode=heading_mode, command0=command0, heading0=heading0)
        keep = mask == 0
        assert np.array_equal(cmd[keep].view(np.uint32), command0[keep].view(np.uint32))
        assert np.array_equal(hdg[keep].view(np.uint32), heading0[keep].view(np.uint32))
        assert not np.any(cmd[~keep] == command0[~keep])
        if heading_mode:
            assert np.all(hdg[~keep] != heading0[~keep])
            assert np.all(cmd[~keep, 2] == 0.0), "heading mode leaves wz to heading_command"
        else:
            assert np.array_equal(hdg, heading0), "yaw-rate mode does not touch heading targets"


def test_ranges_and_wide_group(device):
    n = 4000
    frac = 0.2
    base, wide, lin_y, ang_z = (0.5, 1.0), (1.5, 2.0), (-0.8, -0.3), (0.3, 0.6)
    mask = np.ones(n, np.int32)
    cmd, _ = _sample(
        device, n, mask, heading_mode=0, wide_fraction=frac, base_lin_x=base, lin_y=lin_y, ang_z=ang_z,
        lin_x_range=wide,
    )  # fmt: skip
    in_wide = _wide_reference(n, frac)
    vx, vy, wz = cmd.T
    assert np.all((vx[in_wide] >= wide[0]) & (vx[in_wide] <= wide[1]))
    assert np.all((vx[~in_wide] >= base[0]) & (vx[~in_wide] <= base[1]))
    assert np.all((vy >= lin_y[0]) & (vy <= lin_y[1]))
    assert np.all((wz >= ang_z[0]) & (wz <= ang_z[1]))
    # the rule holds the fraction closely overall and in every block of consecutive envs (terrain
    # columns are such blocks)
    assert abs(in_wide.mean() - frac) < 2e-3
    for block in np.split(in_wide, 20):
        assert abs(block.mean() - frac) < 0.02
    # uniform draws: the means sit near the range centres
    assert abs(vx[~in_wide].mean() - 0.75) < 0.01 and abs(vx[in_wide].mean() - 1.75) < 0.02
    assert abs(vy.mean() + 0.55) < 0.01 and abs(wz.mean() - 0.45) < 0.01
    # wide_fraction 0: everyone draws from the base range
    cmd0, _ = _sample(device, n, mask, heading_mode=0, wide_fraction=0.0, base_lin_x=base, lin_x_range=wide)
    assert np.all(cmd0[:, 0] <= base[1])


def test_heading_targets_in_range(device):
    n = 4000
    _, hdg = _sample(device, n, np.ones(n, np.int32), heading_mode=1)
    assert np.all((hdg >= -np.pi) & (hdg <= np.pi))
    assert abs(hdg.mean()) < 0.1 and hdg.min() < -3.0 and hdg.max() > 3.0


def test_small_commands_zeroed(device):
    n = 4000
    r = (-0.3, 0.3)
    cmd, _ = _sample(device, n, np.ones(n, np.int32), base_lin_x=r, lin_y=r, lin_x_range=r, threshold=0.2)
    norm = np.hypot(cmd[:, 0], cmd[:, 1])
    zero = norm == 0.0
    assert np.all(norm[~zero] > 0.2)
    # P(|xy| <= 0.2) for xy uniform on a 0.6 x 0.6 square = pi 0.2^2 / 0.36
    assert abs(zero.mean() - np.pi * 0.04 / 0.36) < 0.03


def test_determinism_and_fresh_draws(device):
    n = 64
    mask = np.ones(n, np.int32)
    a, ha = _sample(device, n, mask, step=5, seed=3)
    b, hb = _sample(device, n, mask, step=5, seed=3)
    assert np.array_equal(a, b) and np.array_equal(ha, hb)
    c, hc = _sample(device, n, mask, step=6, seed=3)
    d, hd = _sample(device, n, mask, step=5, seed=4)
    for other, hother in ((c, hc), (d, hd)):
        assert np.mean(other[:, 0] != a[:, 0]) > 0.9
        assert np.mean(hother != ha) > 0.9
    # an env's draw does not depend on which other envs resample, nor on num_envs
    half = np.zeros(n, np.int32)
    half[::2] = 1
    e, he = _sample(device, n, half, step=5, seed=3)
    assert np.array_equal(e[::2], a[::2]) and np.array_equal(he[::2], ha[::2])
    f, hf = _sample(device, 2 * n, np.ones(2 * n, np.int32), step=5, seed=3)
    assert np.array_equal(f[:n], a) and np.array_equal(hf[:n], ha)


def _wrap_reference(x):
    return np.arctan2(np.sin(x), np.cos(x))


def test_heading_command_wraps_and_clips(device):
    rng = np.random.default_rng(1)
    n = 500
    heading = rng.uniform(-np.pi, np.pi, n).astype(F)
    target = rng.uniform(-np.pi, np.pi, n).astype(F)
    # across the +/-pi seam: targets near +pi, headings near -pi (short way round is small)
    heading[:100] = rng.uniform(-np.pi, -np.pi + 0.2, 100)
    target[:100] = rng.uniform(np.pi - 0.2, np.pi, 100)
    heading[100:150] = rng.uniform(np.pi - 0.2, np.pi, 50)
    target[100:150] = rng.uniform(-np.pi, -np.pi + 0.2, 50)
    command0 = rng.normal(size=(n, 3)).astype(F)
    with wp.ScopedDevice(device):
        command = wp.array(command0, dtype=wp.vec3)
        heading_command(0.5, 0.8, wp.array(heading), wp.array(target), command)
        cmd = command.numpy()
    err = _wrap_reference(target.astype(np.float64) - heading.astype(np.float64))
    ref = np.clip(0.5 * err, -0.8, 0.8)
    np.testing.assert_allclose(cmd[:, 2], ref, atol=2e-6)
    assert np.array_equal(cmd[:, :2], command0[:, :2])
    assert np.all(np.abs(cmd[:150, 2]) < 0.21), "the seam cases turn the short way"
    assert np.any(np.abs(ref) == 0.8), "test inputs should exercise the clipping"


def test_command_timer(device):
    rng = np.random.default_rng(2)
    n = 300
    episode_step = rng.integers(0, 1001, n).astype(np.int32)
    episode_step[:5] = [0, 500, 1000, 499, 25]
    reset = (rng.uniform(size=n) < 0.1).astype(np.int32)
    for interval in (500, 25):
        with wp.ScopedDevice(device):
            out = wp.full(n, 7, dtype=int)
            command_timer(interval, wp.array(episode_step), wp.array(reset), out)
            got = out.numpy()
        ref = ((reset != 0) | (episode_step % interval == 0)).astype(np.int32)
        assert np.array_equal(got, ref)
    assert got[4] == 1 and got[3] == reset[3]
