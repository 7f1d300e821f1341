"""The terrain grid: rows = difficulty levels, columns = types, sampled into one heightfield.

Layout (legged_gym's): tile (row i, col j) spans x in [i L, (i + 1) L], y in [j W, (j + 1) W]
(world metres, L x W the tile size), with a flat border at z = 0 around the tiled area. Heightfield
samples lie on the lattice x = -border + k * resolution (same in y), so tile edges are samples, and
stair risers (at whole treads from a tile edge) are samples whenever the resolution divides the
tread. A sample on a riser takes the top of the riser (see `Tile.sample`), so MuJoCo's one-sample
ramp sits on the lower tread. Row i has difficulty i / rows (legged_gym). Every tile draws from its
own generator seeded by (seed, row, col): a grid is deterministic for a seed, and one tile does not
change when another type's parameters do.
"""

from __future__ import annotations

import functools
import numbers
import time
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from terrains import generators as gen
from terrains.tile import Tile, lattice_mesh

if TYPE_CHECKING:  # imported by the mesh methods: building and sampling a grid needs no mesh
    import trimesh

TYPE_NAMES = (*gen.GENERATORS, "mesh")
"""Every tile type a grid may use, in type-index order."""

HIMLOCO_PROPORTIONS = {
    "slope_up": 0.05,
    "slope_down": 0.05,
    "rough_slope": 0.2,
    "stairs_up": 0.3,
    "stairs_down": 0.3,
    "discrete": 0.1,
}
"""HIMloco's mix (smooth slope 0.1 split half up / half down, as legged_gym does)."""

MAX_SLOPE = 1.732
"""Largest slope (rise/run) `validate` accepts: tan(60 deg). The paper's hardest is 0.4 (21.8 deg);
a foot holds on a slope only up to atan(friction), 51 deg at the env's highest randomised friction
(1.25), so a steeper ramp is a wall to fall off rather than terrain to learn; and a larger value is
most likely an angle in degrees (slope_hard=50 would build a 112 m pyramid on an 8 m tile)."""


@dataclass
class TypesConfig:
    """Parameters of each tile type."""

    flat: gen.FlatConfig = field(default_factory=gen.FlatConfig)
    """Flat tiles."""
    slope: gen.SlopeConfig = field(default_factory=gen.SlopeConfig)
    """slope_up and slope_down."""
    rough_slope: gen.RoughSlopeConfig = field(default_factory=gen.RoughSlopeConfig)
    """rough_slope."""
    stairs: gen.StairsConfig = field(default_factory=gen.StairsConfig)
    """stairs_up and stairs_down."""
    discrete: gen.DiscreteConfig = field(default_factory=gen.DiscreteConfig)
    """discrete obstacles."""
    stepping_stones: gen.SteppingStonesConfig = field(default_factory=gen.SteppingStonesConfig)
    """stepping_stones."""
    gaps: gen.GapsConfig = field(default_factory=gen.GapsConfig)
    """gaps."""
    mesh_path: str | None = None
    """Mesh file (OBJ/STL/PLY/GLB) for the "mesh" type; centred on the tile in xy, z kept."""


@dataclass
class GridConfig:
    """A terrain grid."""

    rows: int = 10
    """Difficulty levels; row i has difficulty i / rows."""
    cols: int = 20
    """Columns, assigned to types by `proportions`."""
    tile_size: tuple[float, float] = (8.0, 8.0)
    """Tile extent (x, y) in metres."""
    border: float = 25.0
    """Flat border (m) around the tiles. legged_gym's 25 m: it costs only heightfield memory (MuJoCo
    collides just the cells under each geom), and keeps a robot on an outer tile on the ground
    for 12 s of walking straight out at 2 m/s."""
    resolution: float = 0.05
    """Heightfield sample spacing (m); must divide the tile size, the border and (for stairs)
    not exceed the tread. See terrains/__init__.py for the measured choice."""
    proportions: dict[str, float] = field(default_factory=lambda: dict(HIMLOCO_PROPORTIONS))
    """Share of columns per type (names in TYPE_NAMES); normalised with a warning if the sum is not 1."""
    seed: int = 0
    """Seed of every tile's random generator."""
    types: TypesConfig = field(default_factory=TypesConfig)
    """Per-type parameters."""


@dataclass(frozen=True)
class TerrainGrid:
    """A built grid: the heightfield the physics collides with and the curriculum's tile tables."""

    config: GridConfig
    """The config it was built from."""
    heights: np.ndarray
    """Surface height (m), (nrow, ncol) float32: row r at y = y0 + r res, column c at x = x0 + c res
    (MuJoCo's hfield layout: rows along y, row 0 at -y)."""
    x0: float
    """World x of column 0 (m)."""
    y0: float
    """World y of row 0 (m)."""
    origins: np.ndarray
    """Spawn origin per tile, (rows, cols, 3): tile centre, z = platform height."""
    type_index: np.ndarray
    """Index into TYPE_NAMES per tile, (rows, cols) int32."""
    difficulty: np.ndarray
    """Difficulty per tile, (rows, cols) float32."""
    tiles: tuple[tuple[Tile, ...], ...]
    """The generated tiles [row][col] (their authored meshes, tile-local)."""
    build_seconds: float
    """Wall time of `build_grid`."""

    @property
    def resolution(self) -> float:
        return self.config.resolution

    @property
    def type_names(self) -> tuple[str, ...]:
        return TYPE_NAMES

    def sample_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of the samples: xs (ncol,), ys (nrow,)."""
        nrow, ncol = self.heights.shape
        return self.x0 + self.resolution * np.arange(ncol), self.y0 + self.resolution * np.arange(nrow)

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Heightfield surface at world points, MuJoCo's triangles (numpy reference of the kernel)."""
        from terrains.tile import lattice_interp

        return lattice_interp(y, x, self.y0, self.x0, self.resolution, self.heights.astype(np.float64))

    def collision_mesh(self) -> trimesh.Trimesh:
        """The heightfield as the triangles MuJoCo collides with (world coordinates)."""
        xs, ys = self.sample_xy()
        m = lattice_mesh(ys, xs, self.heights.astype(np.float64))  # lattice axis 0 = y
        v = m.vertices[:, [1, 0, 2]]  # back to (x, y, z); swapping axes mirrors the winding
        import trimesh

        return trimesh.Trimesh(v, m.faces[:, ::-1], process=False)

    @functools.cached_property
    def authored_mesh(self) -> trimesh.Trimesh:
        """All authored tile meshes in world coordinates (built on first use: for USD only)."""
        parts = []
        for i, row in enumerate(self.tiles):
            for j, tile in enumerate(row):
                m = tile.mesh.copy()
                m.apply_translation([self.origins[i, j, 0], self.origins[i, j, 1], 0.0])
                parts.append(m)
        import trimesh

        return trimesh.util.concatenate(parts)

    def tile_face_types(self) -> np.ndarray:
        """Type index per face of `authored_mesh`, (nfaces,)."""
        return np.concatenate(
            [
                np.full(len(t.mesh.faces), self.type_index[i, j])
                for i, r in enumerate(self.tiles)
                for j, t in enumerate(r)
            ]
        )


def _fail(field_name: str, problem: str, allowed: str) -> ValueError:
    return ValueError(f"GridConfig.{field_name}: {problem} (allowed: {allowed})")


def _is_multiple(a: float, q: float) -> bool:
    return abs(a / q - round(a / q)) < 1e-6


def column_types(config: GridConfig) -> list[str]:
    """Type name per column: legged_gym's rule, column j takes the first type whose cumulative
    proportion exceeds j / cols + 0.001 (so 20 columns give exact shares of 0.05)."""
    props = _validated_proportions(config, warn=False)
    names, cum = list(props), np.cumsum(list(props.values()))
    out = []
    for j in range(config.cols):
        k = int(np.searchsorted(cum, j / config.cols + 0.001, side="right"))
        out.append(names[min(k, len(names) - 1)])
    missing = [n for n, p in props.items() if p > 0 and n not in out]
    if missing:
        warnings.warn(
            f"GridConfig.proportions: {missing} get no column with cols={config.cols}", stacklevel=2
        )
    return out


def _validated_proportions(config: GridConfig, warn: bool = True) -> dict[str, float]:
    props = config.proportions
    allowed = ", ".join(TYPE_NAMES)
    unknown = [k for k in props if k not in TYPE_NAMES]
    if unknown:
        raise _fail("proportions", f"unknown type(s) {unknown}", allowed)
    if any(not np.isfinite(v) or v < 0 for v in props.values()):
        raise _fail("proportions", f"negative or non-finite value in {props}", "finite values >= 0")
    total = sum(props.values())
    if total <= 0:
        raise _fail("proportions", "no positive value", "at least one value > 0")
    if warn and abs(total - 1.0) > 1e-6:
        warnings.warn(f"GridConfig.proportions sum to {total:g}, not 1: normalising", stacklevel=3)
    return {k: v / total for k, v in props.items() if v > 0}


def validate(config: GridConfig) -> None:
    """Raise ValueError naming the field and what is allowed, for any inconsistent setting."""
    if not isinstance(config.rows, int) or config.rows < 1:
        raise _fail("rows", f"got {config.rows!r}", "an integer >= 1")
    if not isinstance(config.cols, int) or config.cols < 1:
        raise _fail("cols", f"got {config.cols!r}", "an integer >= 1")
    res = config.resolution
    if not res > 0:
        raise _fail("resolution", f"got {res!r}", "a spacing > 0 in metres")
    if len(config.tile_size) != 2 or not all(s > 0 and _is_multiple(s, res) for s in config.tile_size):
        raise _fail(
            "tile_size", f"{config.tile_size} with resolution {res}", "two sizes > 0, multiples of resolution"
        )
    if config.border < 0 or not _is_multiple(config.border, res):
        raise _fail("border", f"{config.border} with resolution {res}", "0 or more, a multiple of resolution")
    props = _validated_proportions(config)
    _validate_types(config, props)
    tread = config.types.stairs.tread
    if ("stairs_up" in props or "stairs_down" in props) and res > tread + 1e-12:
        raise _fail(
            "resolution", f"{res} m is larger than the stairs tread {tread} m", f"resolution <= {tread}"
        )
    if "mesh" in props and not config.types.mesh_path:
        raise _fail(
            "types.mesh_path", "type 'mesh' has a share but no mesh file", "a path to OBJ/STL/PLY/GLB"
        )


def _check_number(field_name: str, value, low: float, high: float, allowed: str, open_low=False) -> None:
    """`value` a finite number in [low, high] ((low, high] with open_low), else _fail."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and np.isfinite(value)
    if not (ok and (value > low if open_low else value >= low) and value <= high):
        raise _fail(field_name, f"got {value!r}", allowed)


def _validate_types(config: GridConfig, props: dict[str, float]) -> None:
    """The parameters of every tile type that gets a share (an unused type's are never read)."""
    t, side = config.types, min(config.tile_size)
    inf = float("inf")
    platforms = {"slope_up": "slope", "slope_down": "slope", "rough_slope": "rough_slope.slope",
                 "stairs_up": "stairs", "stairs_down": "stairs", "discrete": "discrete",
                 "stepping_stones": "stepping_stones", "gaps": "gaps"}  # fmt: skip
    for name in sorted({platforms[n] for n in props if n in platforms}):
        cfg = t.rough_slope.slope if name == "rough_slope.slope" else getattr(t, name)
        # A platform wider than the tile leaves a negative run: negative stairs, an inverted pyramid.
        allowed = f"a side in [0, {side}] m (the smaller tile_size)"
        _check_number(f"types.{name}.platform", cfg.platform, 0.0, side, allowed)
    slopes = [("slope", t.slope)] if {"slope_up", "slope_down"} & set(props) else []
    if "rough_slope" in props:
        slopes.append(("rough_slope.slope", t.rough_slope.slope))
        rs = t.rough_slope
        for f in ("noise_easy", "noise_hard"):
            _check_number(f"types.rough_slope.{f}", getattr(rs, f), 0.0, inf, "a half-range >= 0 in metres")
        _check_number("types.rough_slope.lattice", rs.lattice, 0.0, side, f"a spacing in (0, {side}] m", True)
    for name, s in slopes:
        for f in ("slope_easy", "slope_hard"):
            allowed = f"a rise/run (not degrees) in [0, {MAX_SLOPE}] (MAX_SLOPE: 60 deg); slope_down descends"
            _check_number(f"types.{name}.{f}", getattr(s, f), 0.0, MAX_SLOPE, allowed)
    if {"stairs_up", "stairs_down"} & set(props):
        st = t.stairs
        _check_number("types.stairs.tread", st.tread, 0.0, side, f"a depth in (0, {side}] m", True)
        for f in ("step_easy", "step_hard"):
            allowed = "a height >= 0 in metres (stairs_down descends)"
            _check_number(f"types.stairs.{f}", getattr(st, f), 0.0, inf, allowed)
    if "discrete" in props:
        di = t.discrete
        if isinstance(di.count, bool) or not isinstance(di.count, int) or di.count < 0:
            raise _fail("types.discrete.count", f"got {di.count!r}", "an integer >= 0")
        _check_number("types.discrete.size_min", di.size_min, 0.0, side, f"a side in (0, {side}] m", True)
        allowed = f"a side in [size_min={di.size_min}, {side}] m"
        _check_number("types.discrete.size_max", di.size_max, di.size_min, side, allowed)
        for f in ("height_easy", "height_hard"):
            _check_number(f"types.discrete.{f}", getattr(di, f), -inf, inf, "a finite height in metres")
        _check_number("types.discrete.snap", di.snap, 0.0, side, f"a spacing in [0, {side}] m (0: none)")


def _make_tile(name: str, difficulty: float, size, rng, types: TypesConfig, user_mesh) -> Tile:
    if name == "mesh":
        return gen.mesh_tile(user_mesh, size)
    fn, cfg_name = gen.GENERATORS[name]
    return fn(difficulty, size, rng, getattr(types, cfg_name))


def build_grid(config: GridConfig) -> TerrainGrid:
    """Generate every tile and sample the grid into a heightfield (see module docstring)."""
    t_start = time.perf_counter()
    validate(config)
    col_types = column_types(config)
    user_mesh = None
    if "mesh" in col_types:
        from terrains.mesh_file import load_tile_mesh

        user_mesh = load_tile_mesh(config.types.mesh_path, config.tile_size)
    res, (lx, ly), b = config.resolution, config.tile_size, config.border
    n_tx, n_ty = round(lx / res), round(ly / res)  # sample intervals per tile
    n_b = round(b / res)
    ncol = config.rows * n_tx + 2 * n_b + 1
    nrow = config.cols * n_ty + 2 * n_b + 1
    heights = np.zeros((nrow, ncol), np.float32)
    origins = np.zeros((config.rows, config.cols, 3))
    type_index = np.zeros((config.rows, config.cols), np.int32)
    difficulty = np.zeros((config.rows, config.cols), np.float32)
    # Tile-local sample coordinates are the same for every tile: compute once.
    lx_s = -lx / 2 + res * np.arange(n_tx + 1)
    ly_s = -ly / 2 + res * np.arange(n_ty + 1)
    gx, gy = np.meshgrid(lx_s, ly_s)  # (n_ty + 1, n_tx + 1): rows along y
    tiles = []
    for i in range(config.rows):
        d = i / config.rows
        row_tiles = []
        for j, name in enumerate(col_types):
            rng = np.random.default_rng([config.seed, i, j])
            tile = _make_tile(name, d, config.tile_size, rng, config.types, user_mesh)
            if tile.height is None:
                from terrains.raycast import heights_down_lattice

                h = heights_down_lattice(tile.mesh, lx_s, ly_s).T
                if np.isnan(h).any():
                    raise ValueError(
                        f"mesh tile ({i}, {j}): the mesh does not cover the whole {lx} x {ly} m tile"
                    )
            else:
                h = tile.sample(gx, gy)
            r0, c0 = n_b + j * n_ty, n_b + i * n_tx
            block = heights[r0 : r0 + n_ty + 1, c0 : c0 + n_tx + 1]
            # Edge samples shared with an earlier tile keep the higher side (as at a riser).
            np.copyto(block, np.where(_edge_mask(block.shape, i, j), np.maximum(block, h), h))
            origins[i, j] = ((i + 0.5) * lx, (j + 0.5) * ly, tile.origin_z)
            type_index[i, j] = TYPE_NAMES.index(name)
            difficulty[i, j] = d
            row_tiles.append(tile)
        tiles.append(tuple(row_tiles))
    return TerrainGrid(
        config=config,
        heights=heights,
        x0=-b,
        y0=-b,
        origins=origins,
        type_index=type_index,
        difficulty=difficulty,
        tiles=tuple(tiles),
        build_seconds=time.perf_counter() - t_start,
    )


@functools.cache
def _edge_mask_cached(shape: tuple[int, int], low_row: bool, low_col: bool) -> np.ndarray:
    m = np.zeros(shape, bool)
    if low_row:
        m[0, :] = True
    if low_col:
        m[:, 0] = True
    return m


def _edge_mask(shape, i: int, j: int) -> np.ndarray:
    """Samples of a tile block already written by an earlier tile (its -x / -y edges)."""
    return _edge_mask_cached(tuple(shape), j > 0, i > 0)
