"""Tile generators: the formulas of docs/RECIPE.md, and the mesh equal to the analytic height."""

import numpy as np
import pytest

from terrains import generators as gen
from terrains.grid import TypesConfig
from terrains.raycast import heights_down

SIZE = (8.0, 8.0)
TYPES = TypesConfig()
ANALYTIC = list(gen.GENERATORS)


def make(name, d, seed=0):
    fn, cfg = gen.GENERATORS[name]
    return fn(d, SIZE, np.random.default_rng(seed), getattr(TYPES, cfg))


@pytest.mark.parametrize("name", ANALYTIC)
@pytest.mark.parametrize("d", [0.0, 0.5, 1.0])
def test_mesh_equals_analytic_height(name, d):
    """trimesh's own ray/triangle intersector on the mesh vs h(x, y), away from vertical edges.

    Tolerance 1e-9 m: both describe the same planes; only float rounding differs.
    """
    tile = make(name, d)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-3.99, 3.99, (2, 400))
    delta = 1e-4  # a point is "away from a vertical edge" if h does not jump within delta
    h = tile.height(x, y)
    near = np.zeros_like(x, bool)
    for dx, dy in [(delta, 0), (-delta, 0), (0, delta), (0, -delta)]:
        near |= np.abs(tile.height(x + dx, y + dy) - h) > 1e-3
    z = heights_down(tile.mesh, x[~near], y[~near])
    assert (~near).sum() > 300
    np.testing.assert_allclose(z, h[~near], atol=1e-9)


@pytest.mark.parametrize("name", ANALYTIC)
def test_origin_is_on_flat_platform(name):
    tile = make(name, 0.9)
    g = np.linspace(-1.0, 1.0, 21)
    x, y = np.meshgrid(g, g)
    np.testing.assert_allclose(tile.height(x, y), tile.origin_z, atol=1e-12)


@pytest.mark.parametrize("down", [False, True])
@pytest.mark.parametrize("d", [0.25, 1.0])
def test_slope_angle(down, d):
    tile = make("slope_down" if down else "slope_up", d)
    s = 0.4 * d  # RECIPE: slope = 0.4 d as rise over run
    x = np.linspace(-3.9, -1.6, 30)  # ramp from the -x edge to the platform (x = -1.5)
    h = tile.height(x, np.zeros_like(x))
    np.testing.assert_allclose(np.gradient(h, x), -s if down else s, atol=1e-9)
    assert tile.origin_z == pytest.approx((-s if down else s) * 2.5)
    # mesh ramp faces have the same inclination: arctan(s)
    normals = tile.mesh.face_normals
    tilted = np.abs(normals[:, 2]) < 1 - 1e-9
    np.testing.assert_allclose(np.degrees(np.arccos(np.abs(normals[tilted, 2]))), np.degrees(np.arctan(s)))


@pytest.mark.parametrize("d", [0.0, 0.5, 1.0])
def test_rough_noise_amplitude(d):
    tile = make("rough_slope", d)
    base = make("slope_up", d)
    v = tile.mesh.vertices
    dev = v[:, 2] - base.height(v[:, 0], v[:, 1])
    amp = 0.01 + 0.07 * d
    assert np.abs(dev).max() <= amp + 1e-12
    assert np.abs(dev).max() > 0.9 * amp  # noise actually reaches its range
    # the lattice is 0.1 m
    assert np.allclose(np.unique(np.round(v[:, 0], 9))[:3], [-4.0, -3.9, -3.8])


@pytest.mark.parametrize("down", [False, True])
@pytest.mark.parametrize("d", [0.0, 0.5, 1.0])
def test_stairs_heights_treads_and_risers(down, d):
    tile = make("stairs_down" if down else "stairs_up", d)
    step = (0.05 + 0.18 * d) * (-1 if down else 1)
    tread = 0.3
    # tread centres along y = 0 from the -x edge: heights 0, step, 2 step, ... up to 8 steps
    k = np.arange(8)
    x = -4 + (k + 0.5) * tread
    np.testing.assert_allclose(tile.height(x, np.zeros_like(x)), k * step, atol=1e-12)
    assert tile.origin_z == pytest.approx(8 * step)
    # vertical risers in the mesh: faces with horizontal normals, each spanning exactly |step|
    m = tile.mesh
    vert = np.abs(m.face_normals[:, 2]) < 1e-12
    tri = m.triangles[vert]
    spans = np.ptp(tri[:, :, 2], axis=1)
    np.testing.assert_allclose(spans, abs(step), atol=1e-12)
    # risers on the -x side sit at x = -4 + k * tread, k = 1..8
    riser_x = np.unique(np.round(tri[:, :, 0][(np.abs(m.face_normals[vert, 0]) > 0.5)], 9))
    left = riser_x[riser_x < 0]
    np.testing.assert_allclose(left, -4 + np.arange(1, 9) * tread, atol=1e-9)


def _runs(line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maximal runs of equal values along a 1-D array: (value of each run, its length in samples)."""
    starts = np.r_[0, np.flatnonzero(np.diff(line) != 0) + 1]
    return line[starts], np.diff(np.r_[starts, len(line)])


# Cell-centre samples of a 0.1 m lattice over the 8 m tile: discrete blocks have corners and sides on
# multiples of 0.1 m (DiscreteConfig.snap), so no sample lies on a block edge and a block of side s
# covers exactly s / 0.1 samples along that axis.
_CELL = 0.1
_CENTRES = -SIZE[0] / 2 + _CELL * (np.arange(round(SIZE[0] / _CELL)) + 0.5)


@pytest.mark.parametrize("d", [0.0, 0.5, 1.0])
def test_discrete_obstacle_heights(d):
    """Block heights follow RECIPE's 0.05 + 0.1 d (levels +-h, +-h/2), and every block that can be
    measured whole has both sides within DiscreteConfig's [size_min, size_max] = [1, 2] m.

    Later blocks overwrite earlier ones and may overlap, abut or be cut by the tile edge or the centre
    platform, so a raised region is in general not one block. A connected region of one height that
    fills its bounding box, touches neither the tile edge nor the platform and has only bare ground
    (z = 0) around it is made only of blocks lying wholly inside it (a block reaching past it would
    cover a neighbour sample). Its sides are therefore at least size_min; they exceed size_max only if
    equal-height blocks happened to tile a longer rectangle, which these seeds do not produce. Twenty
    seeds give enough such blocks that the bound is not checked on a handful.
    """
    from scipy import ndimage

    cfg = TYPES.discrete
    h = 0.05 + 0.1 * d
    v = make("discrete", d).mesh.vertices
    levels = np.unique(np.round(v[:, 2], 9))
    assert set(levels) <= {0.0, round(h, 9), round(-h, 9), round(h / 2, 9), round(-h / 2, 9)}
    assert len(levels) >= 3
    # mesh corners on the 0.1 m snap lattice
    assert np.allclose(np.round(v[:, :2] / 0.1) * 0.1, v[:, :2], atol=1e-9)

    x, y = np.meshgrid(_CENTRES, _CENTRES, indexing="ij")
    platform = (np.abs(x) < cfg.platform / 2) & (np.abs(y) < cfg.platform / 2)
    n = len(_CENTRES)
    sides, seen = [], set()
    for seed in range(20):
        z = make("discrete", d, seed=seed).height(x, y)
        np.testing.assert_array_equal(z[platform], 0.0)
        heights = np.unique(z[z != 0])
        seen.update(np.round(heights, 9))
        for u in heights:
            labels, _ = ndimage.label(z == u)  # 4-connected: diagonal neighbours are separate
            for k, box in enumerate(ndimage.find_objects(labels), start=1):
                region = labels == k
                if not region[box].all():  # not a rectangle: overlapped or cut by another block
                    continue
                if box[0].start == 0 or box[1].start == 0 or box[0].stop == n or box[1].stop == n:
                    continue  # clipped at the tile edge
                ring = ndimage.binary_dilation(region) & ~region
                if (z[ring] != 0).any() or platform[ring].any():
                    continue  # touches another block, or the platform may have cut it
                sides.extend(np.array(region[box].shape) * _CELL)
    assert seen == {round(u, 9) for u in (-h, -h / 2, h / 2, h)}  # all four levels occur
    assert len(sides) >= 2 * 10, f"only {len(sides) // 2} measurable blocks"
    sides = np.array(sides)
    assert sides.min() >= cfg.size_min - 1e-9 and sides.max() <= cfg.size_max + 1e-9, sides
    assert np.ptp(sides) >= 0.5  # the sizes spread over the range, not one repeated block


@pytest.mark.parametrize(
    ("d", "stone", "gap"),
    # SteppingStonesConfig: stone 1.5 + (0.3 - 1.5) d, gap 0.05 + (0.2 - 0.05) d, both to the nearest
    # 0.05 m. Difficulties chosen away from rounding ties (d = 0.5 gives a gap of exactly 0.125).
    [(0.25, 1.2, 0.1), (0.75, 0.6, 0.15), (1.0, 0.3, 0.2)],
)
def test_stepping_stone_sizes_and_gaps(d, stone, gap):
    """Sampled on a 1 cm lattice (cell centres: stone edges are multiples of 0.05 m, so none lies on
    a sample), outside the centre platform: along x, every stone run and every gap run between two
    others is the configured stone side and gap; along y, every stone run is the stone side and every
    gap run is the gap plus a whole number of stone pitches (each strip has its own phase, so at a
    given x some strips have a gap where their neighbours have a stone)."""
    cfg = TYPES.stepping_stones
    res = 0.01
    c = -SIZE[0] / 2 + res * (np.arange(round(SIZE[0] / res)) + 0.5)
    x, y = np.meshgrid(c, c, indexing="ij")
    z = make("stepping_stones", d).height(x, y)
    out = np.abs(c) > cfg.platform / 2
    assert set(np.unique(z[out][:, out])) == {0.0, -cfg.depth}
    pitch = stone + gap
    row_stone, row_gap, col_stone, col_gap = [], [], [], []
    for k in np.flatnonzero(out):
        # z[:, k]: along x at y = c[k]; z[k, :]: along y at x = c[k]
        for line, stone_runs, gap_runs in ((z[:, k], row_stone, row_gap), (z[k, :], col_stone, col_gap)):
            value, length = _runs(line)
            value, length = value[1:-1], length[1:-1] * res  # the end runs are cut by the tile edge
            stone_runs.extend(length[value == 0.0])
            gap_runs.extend(length[value == -cfg.depth])
    assert len(row_stone) > 100 and len(row_gap) > 100 and len(col_stone) > 100
    np.testing.assert_allclose(row_stone, stone, atol=res / 2)
    np.testing.assert_allclose(row_gap, gap, atol=res / 2)
    np.testing.assert_allclose(col_stone, stone, atol=res / 2)
    m = (np.array(col_gap) - gap) / pitch
    np.testing.assert_allclose(m, np.round(m), atol=res / 2 / pitch)
    assert min(col_gap) == pytest.approx(gap, abs=res / 2)  # adjacent strips with stones side by side


def test_gaps_trench():
    gaps = make("gaps", 0.5)
    # trench ring of width 0.1 + 0.9 * 0.5 = 0.55 (snapped to 0.05) outside the 3 m platform
    x = np.array([1.4, 1.6, 2.0, 2.1])
    np.testing.assert_allclose(gaps.height(x, np.zeros(4)), [0.0, -1.0, -1.0, 0.0])


def test_determinism_per_rng():
    a, b = make("discrete", 0.5, seed=3), make("discrete", 0.5, seed=3)
    c = make("discrete", 0.5, seed=4)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert not np.array_equal(a.mesh.vertices, c.mesh.vertices)
