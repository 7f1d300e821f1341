"""The grid: layout, validation, determinism, heightfield = surface, user meshes, full-size extent."""

import dataclasses
import warnings

import numpy as np
import pytest
import trimesh

from terrains.grid import MAX_SLOPE, TYPE_NAMES, GridConfig, build_grid, column_types, validate
from terrains.mesh_file import terrain_from_mesh

ALL = ["flat", "slope_up", "slope_down", "rough_slope", "stairs_up", "stairs_down", "discrete",
       "stepping_stones", "gaps"]  # fmt: skip


def small(**kw):
    base = dict(rows=3, cols=len(ALL), border=2.0, resolution=0.1, proportions={t: 1.0 for t in ALL})
    base.update(kw)
    return GridConfig(**base)


@pytest.fixture(scope="module")
def grid():
    with pytest.warns(UserWarning, match="normalising"):
        return build_grid(small())


def test_layout_and_tables(grid):
    assert grid.type_index.shape == grid.difficulty.shape == (3, len(ALL))
    assert [TYPE_NAMES[k] for k in grid.type_index[0]] == ALL
    np.testing.assert_allclose(grid.difficulty[:, 0], [0, 1 / 3, 2 / 3], rtol=1e-6)
    nrow, ncol = grid.heights.shape
    assert ncol == 3 * 80 + 2 * 20 + 1 and nrow == len(ALL) * 80 + 2 * 20 + 1
    np.testing.assert_allclose(grid.origins[1, 2, :2], [12.0, 20.0])


def test_himloco_columns():
    names = column_types(GridConfig())
    counts = {t: names.count(t) for t in set(names)}
    assert counts == {"slope_up": 1, "slope_down": 1, "rough_slope": 4, "stairs_up": 6, "stairs_down": 6,
                      "discrete": 2}  # fmt: skip


def test_types_without_a_column_are_named():
    """Three columns of HIMloco's six types (cumulative 0.05, 0.10, 0.30, 0.60, 0.90, 1.0): columns
    0, 1, 2 take the first type past 0.001, 0.334, 0.668, and the three others are named."""
    with pytest.warns(UserWarning, match="get no column with cols=3") as record:
        names = column_types(GridConfig(cols=3))
    assert names == ["slope_up", "stairs_up", "stairs_down"]
    assert "['slope_down', 'rough_slope', 'discrete']" in str(record[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the default 20 columns hold every type
        column_types(GridConfig())


def test_heightfield_equals_surface_away_from_edges(grid):
    """Every sample equals its tile's analytic height (exactly: float32 rounding, 1e-6 m) wherever
    the surface has no vertical edge within 1e-4 m; on an edge it is the upper side."""
    xs, ys = grid.sample_xy()
    lx, ly = grid.config.tile_size
    for i in range(grid.config.rows):
        for j in range(grid.config.cols):
            tile = grid.tiles[i][j]
            ci = np.nonzero((xs > i * lx + 1e-9) & (xs < (i + 1) * lx - 1e-9))[0]
            rj = np.nonzero((ys > j * ly + 1e-9) & (ys < (j + 1) * ly - 1e-9))[0]
            gx, gy = np.meshgrid(xs[ci] - (i + 0.5) * lx, ys[rj] - (j + 0.5) * ly)
            h = grid.heights[np.ix_(rj, ci)]
            exact = tile.height(gx, gy)
            jump = np.zeros_like(h, bool)
            for d in [(a, b) for a in (-1e-4, 0, 1e-4) for b in (-1e-4, 0, 1e-4)]:
                jump |= np.abs(tile.height(gx + d[0], gy + d[1]) - exact) > 1e-3
            np.testing.assert_allclose(h[~jump], exact[~jump], atol=1e-6)
            upper = np.maximum.reduce(
                [tile.height(gx + a, gy + b) for a in (-1e-4, 1e-4) for b in (-1e-4, 1e-4)]
            )
            np.testing.assert_allclose(h[jump], upper[jump], atol=1e-6)


def test_stair_risers_on_samples(grid):
    """With resolution 0.1 dividing the 0.3 m tread, each riser is one sample step of exactly the
    step height, and every tread keeps tread / resolution samples."""
    i, j = 2, ALL.index("stairs_up")
    step = 0.05 + 0.18 * grid.difficulty[i, j]
    xs, ys = grid.sample_xy()
    r = int(np.argmin(np.abs(ys - grid.origins[i, j, 1])))
    c0 = int(np.argmin(np.abs(xs - i * 8.0)))
    line = grid.heights[r, c0 : c0 + 41].astype(np.float64)  # tile edge to centre
    jumps = np.diff(line)
    np.testing.assert_allclose(jumps[np.abs(jumps) > 1e-6], step, rtol=1e-5)
    assert (np.abs(jumps) > 1e-6).sum() == 8
    # riser k (at x = k * 0.3 from the edge) is the sample k * 3: its value is the upper tread
    for k in range(1, 9):
        assert line[3 * k] == pytest.approx(k * step, abs=1e-5)
        assert line[3 * k - 1] == pytest.approx((k - 1) * step, abs=1e-5)


def test_origins_on_flat_platforms(grid):
    for i in range(3):
        for j in range(len(ALL)):
            ox, oy, oz = grid.origins[i, j]
            g = np.linspace(-1.0, 1.0, 9)
            x, y = np.meshgrid(ox + g, oy + g)
            np.testing.assert_allclose(grid.height_at(x, y), oz, atol=1e-5)


def test_determinism():
    cfg = small(rows=2, proportions={"discrete": 0.5, "rough_slope": 0.5}, cols=2)
    a, b = build_grid(cfg), build_grid(cfg)
    c = build_grid(dataclasses.replace(cfg, seed=1))
    assert np.array_equal(a.heights, b.heights) and np.array_equal(a.origins, b.origins)
    assert not np.array_equal(a.heights, c.heights)


@pytest.mark.parametrize(
    ("kw", "field", "allowed"),
    [
        (dict(proportions={"stairs_up": -0.1, "flat": 1.0}), "proportions", ">= 0"),
        (dict(proportions={"flat": 0.0}), "proportions", "at least one value > 0"),
        (dict(proportions={"lava": 1.0}), "proportions", "stairs_up"),
        (dict(rows=0), "rows", ">= 1"),
        (dict(cols=0), "cols", ">= 1"),
        (dict(resolution=0.4, tile_size=(8.0, 8.0), border=4.0), "resolution", "<= 0.3"),
        (dict(resolution=0.03), "tile_size", "multiples of resolution"),
        (dict(resolution=-0.1), "resolution", "> 0"),
        (dict(border=2.05), "border", "multiple of resolution"),
        (dict(proportions={"mesh": 1.0}), "types.mesh_path", "OBJ"),
    ],
)
def test_bad_inputs(kw, field, allowed):
    kw.setdefault("proportions", {"stairs_up": 1.0})
    with pytest.raises(ValueError, match=rf"GridConfig\.{field}.*allowed:.*{allowed}"):
        build_grid(small(**kw))


def _with_type_value(cfg: GridConfig, path: str, value) -> GridConfig:
    """cfg with types.<path> (dotted below TypesConfig) set to value, on fresh sub-configs."""
    *heads, last = path.split(".")
    types = dataclasses.replace(cfg.types)
    node = types
    for head in heads:
        child = dataclasses.replace(getattr(node, head))
        setattr(node, head, child)
        node = child
    setattr(node, last, value)
    return dataclasses.replace(cfg, types=types)


@pytest.mark.parametrize(
    ("tile_type", "path", "value", "allowed"),
    [
        ("stairs_up", "stairs.tread", 0.0, r"a depth in \(0, 8.0\]"),
        ("stairs_down", "stairs.tread", -0.3, r"a depth in \(0, 8.0\]"),
        ("stairs_up", "stairs.platform", 10.0, r"\[0, 8.0\] m"),
        ("stairs_up", "stairs.step_hard", -0.1, ">= 0"),
        ("discrete", "discrete.count", -1, "an integer >= 0"),
        ("discrete", "discrete.size_min", 0.0, r"\(0, 8.0\]"),
        ("discrete", "discrete.size_max", 0.5, "size_min=1.0"),
        ("discrete", "discrete.height_hard", float("nan"), "finite"),
        ("slope_up", "slope.slope_hard", 50.0, r"rise/run \(not degrees\) in \[0, 1.732\]"),
        ("slope_down", "slope.slope_easy", -0.1, r"\[0, 1.732\]"),
        ("slope_up", "slope.platform", 9.0, r"\[0, 8.0\] m"),
        ("rough_slope", "rough_slope.slope.slope_hard", 2.0, r"\[0, 1.732\]"),
        ("rough_slope", "rough_slope.noise_hard", -0.01, ">= 0"),
        ("rough_slope", "rough_slope.lattice", 0.0, r"\(0, 8.0\]"),
        ("gaps", "gaps.platform", -1.0, r"\[0, 8.0\] m"),
        ("stepping_stones", "stepping_stones.platform", 8.5, r"\[0, 8.0\] m"),
    ],
)
def test_bad_type_parameters(tile_type, path, value, allowed):
    cfg = _with_type_value(small(proportions={tile_type: 1.0}), path, value)
    with pytest.raises(ValueError, match=rf"GridConfig\.types\.{path}: got .*allowed:.*{allowed}"):
        build_grid(cfg)


def test_unused_type_parameters_are_not_checked():
    cfg = _with_type_value(small(proportions={"flat": 1.0}), "stairs.tread", 0.0)
    validate(_with_type_value(cfg, "slope.slope_hard", 50.0))


def test_steepest_slope_and_widest_platform_build():
    cfg = _with_type_value(small(rows=2, cols=2, proportions={"slope_up": 0.5, "stairs_up": 0.5}),
                           "slope.slope_hard", MAX_SLOPE)  # fmt: skip
    g = build_grid(_with_type_value(cfg, "stairs.platform", 8.0))  # one platform: a flat tile
    assert g.heights.max() == pytest.approx(MAX_SLOPE / 2 * 2.5, rel=1e-5)  # row 1: difficulty 1/2
    assert g.tiles[1][1].origin_z == 0.0


def test_proportions_normalised_with_warning():
    with pytest.warns(UserWarning, match="sum to 3"):
        g = build_grid(small(rows=1, cols=3, proportions={"flat": 1.0, "gaps": 2.0}))
    assert [TYPE_NAMES[k] for k in g.type_index[0]] == ["flat", "gaps", "gaps"]


def _bumpy_mesh(size=8.0):
    """A user-style mesh: a stepped block on a slab, with vertical walls."""
    slab = trimesh.creation.box([size, size, 0.2])
    slab.apply_translation([0, 0, -0.1])
    block = trimesh.creation.box([2.0, 1.0, 0.3])
    block.apply_translation([2.0, 1.0, 0.15])
    return trimesh.util.concatenate([slab, block])


@pytest.mark.parametrize("ext", ["stl", "ply", "obj", "glb"])
def test_user_mesh_tile(tmp_path, ext):
    path = tmp_path / f"bump.{ext}"
    _bumpy_mesh().export(path)
    cfg = small(rows=1, cols=2, proportions={"mesh": 0.5, "flat": 0.5})
    cfg.types.mesh_path = str(path)
    g = build_grid(cfg)
    assert TYPE_NAMES[g.type_index[0, 0]] == "mesh" and g.origins[0, 0, 2] == pytest.approx(0.0)
    # block top at 0.3 m over x in [1, 3], y in [0.5, 1.5] relative to the tile centre (4, 4)
    assert g.height_at(np.array([4 + 2.0]), np.array([4 + 1.0]))[0] == pytest.approx(0.3, abs=1e-6)
    assert g.height_at(np.array([4 - 2.0]), np.array([4 - 2.0]))[0] == pytest.approx(0.0, abs=1e-6)


def test_user_mesh_as_whole_terrain(tmp_path):
    path = tmp_path / "world.stl"
    _bumpy_mesh(6.0).export(path)
    g = terrain_from_mesh(str(path), resolution=0.1)
    assert g.heights.shape == (61, 61)
    assert g.heights.max() == pytest.approx(0.3, abs=1e-6)


def test_mesh_too_small(tmp_path):
    path = tmp_path / "small.stl"
    _bumpy_mesh(4.0).export(path)
    cfg = small(rows=1, cols=1, proportions={"mesh": 1.0})
    cfg.types.mesh_path = str(path)
    with pytest.raises(ValueError, match="mesh_path"):
        build_grid(cfg)


def test_full_default_grid_extent():
    """The default grid at RECIPE's 0.1 m scale (build speed is `python -m terrains bench`'s business):
    10 x 20 tiles of 8 m inside a 25 m border, samples every resolution from -border to the far
    border in both axes, the border flat at z = 0, and each tile's origin at its centre."""
    cfg = GridConfig(resolution=0.1)
    assert (cfg.rows, cfg.cols, cfg.tile_size, cfg.border) == (10, 20, (8.0, 8.0), 25.0)  # RECIPE
    g = build_grid(cfg)
    (lx, ly), b, res = cfg.tile_size, cfg.border, cfg.resolution
    tiles_x, tiles_y = cfg.rows * lx, cfg.cols * ly  # the tiles span [0, rows L] x [0, cols W]
    # rows along y, columns along x (MuJoCo's hfield layout); both ends are samples
    shape = (round((tiles_y + 2 * b) / res) + 1, round((tiles_x + 2 * b) / res) + 1)
    assert g.heights.shape == shape == (2101, 1301)
    assert g.heights.dtype == np.float32
    xs, ys = g.sample_xy()
    assert (g.x0, g.y0) == (-b, -b)
    np.testing.assert_allclose([xs[-1], ys[-1]], [tiles_x + b, tiles_y + b], atol=1e-9)
    np.testing.assert_allclose(np.diff(xs), res, atol=1e-9)
    np.testing.assert_allclose(np.diff(ys), res, atol=1e-9)
    inside = (ys[:, None] > -1e-9) & (ys[:, None] < tiles_y + 1e-9)
    inside = inside & (xs[None, :] > -1e-9) & (xs[None, :] < tiles_x + 1e-9)
    assert not g.heights[~inside].any()  # flat border
    assert np.abs(g.heights[inside]).max() > 0.1  # and terrain within the tiles
    assert g.origins.shape == (cfg.rows, cfg.cols, 3)
    assert g.type_index.shape == g.difficulty.shape == (cfg.rows, cfg.cols)
    i, j = np.meshgrid(np.arange(cfg.rows), np.arange(cfg.cols), indexing="ij")
    np.testing.assert_allclose(g.origins[..., 0], (i + 0.5) * lx)
    np.testing.assert_allclose(g.origins[..., 1], (j + 0.5) * ly)
    np.testing.assert_allclose(g.difficulty, i / cfg.rows, rtol=1e-6)
    # the sample at each tile centre carries that tile's platform height: tiles sit where the origins say
    c = np.rint((g.origins[..., 0] - g.x0) / res).astype(int)
    r = np.rint((g.origins[..., 1] - g.y0) / res).astype(int)
    np.testing.assert_allclose(g.heights[r, c], g.origins[..., 2], atol=1e-5)
    assert np.abs(g.origins[..., 2]).max() > 1.0  # hardest stairs: 8 steps of 0.05 + 0.18 * 0.9 m


def test_building_the_envs_terrain_imports_no_mesh_library():
    """Training builds and samples the grid without a mesh: trimesh (with the scipy and networkx it
    imports: 1.1 s of the start-up's 6 s of imports on the 2-core CPU) loads only when a tile's mesh
    is asked for, which builds it once."""
    import os
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import gimwarp.env\n"
        "from terrains.grid import GridConfig, build_grid\n"
        "g = build_grid(GridConfig(rows=2, border=1.0, resolution=0.1))\n"
        "print('before', 'trimesh' in sys.modules)\n"
        "tile = g.tiles[1][2]\n"
        "mesh = tile.mesh\n"
        "print('after', 'trimesh' in sys.modules, tile.mesh is mesh, len(mesh.faces) > 0)\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root)
    assert "before False" in out.stdout and "after True True True" in out.stdout, out.stdout + out.stderr
