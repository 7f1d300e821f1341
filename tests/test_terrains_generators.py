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


@pytest.mark.parametrize("d", [0.0, 0.5, 1.0])
def test_discrete_obstacle_heights(d):
    tile = make("discrete", d)
    h = 0.05 + 0.1 * d
    levels = np.unique(np.round(tile.mesh.vertices[:, 2], 9))
    assert set(levels) <= {0.0, round(h, 9), round(-h, 9), round(h / 2, 9), round(-h / 2, 9)}
    assert len(levels) >= 3
    # every block side is within 1-2 m (before clipping at the tile edge), snapped to 0.1 m
    v = tile.mesh.vertices
    assert np.allclose(np.round(v[:, :2] / 0.1) * 0.1, v[:, :2], atol=1e-9)


def test_stepping_stones_and_gaps():
    stones = make("stepping_stones", 0.5)
    assert set(np.unique(np.round(stones.mesh.vertices[:, 2], 9))) == {0.0, -1.0}
    gaps = make("gaps", 0.5)
    # trench ring of width 0.1 + 0.9 * 0.5 = 0.55 (snapped to 0.05) outside the 3 m platform
    x = np.array([1.4, 1.6, 2.0, 2.1])
    np.testing.assert_allclose(gaps.height(x, np.zeros(4)), [0.0, -1.0, -1.0, 0.0])


def test_determinism_per_rng():
    a, b = make("discrete", 0.5, seed=3), make("discrete", 0.5, seed=3)
    c = make("discrete", 0.5, seed=4)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert not np.array_equal(a.mesh.vertices, c.mesh.vertices)
