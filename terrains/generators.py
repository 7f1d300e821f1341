"""Sub-terrain generators: one function per type, (difficulty, size, rng, cfg) -> Tile.

Difficulty d in [0, 1] maps to the legged_gym / HIMloco parameters (docs/RECIPE.md "Terrain grid").
Slopes are given as rise over run (tan of the angle), the way legged_gym's `pyramid_sloped_terrain`
uses `slope`: there the rise over the half tile is slope * half_width. legged_gym multiplies the
two axis ramps (xx * yy) which makes a saddle whose gradient is `slope` only at the edge midpoints;
here the pyramid has four planar faces, so the gradient is exactly `slope` on every ramp.
Slope, rough, stair and gap tiles meet their neighbours at z = 0 along the tile boundary. Discrete
blocks may reach it, and the stepping-stones pit lies at -depth there: where two tiles share an
edge sample the grid keeps the higher (terrains/grid.py), so a seam can be a step, as in legged_gym.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from terrains.tile import Tile, cells_mesh, lattice_interp, lattice_mesh, quads_mesh

if TYPE_CHECKING:
    import trimesh


def _lerp(a: float, b: float, d: float) -> float:
    return a + (b - a) * d


def _snap(v: float, q: float) -> float:
    return float(np.round(v / q) * q) if q > 0 else float(v)


@dataclass
class FlatConfig:
    """Flat ground at z = 0."""


@dataclass
class SlopeConfig:
    """Smooth pyramid slope (up: platform on top; down: platform at the bottom of a pit)."""

    slope_easy: float = 0.0
    """Slope (rise/run) at difficulty 0."""
    slope_hard: float = 0.4
    """Slope (rise/run) at difficulty 1 (RECIPE: 0.4 d, i.e. 21.8 deg)."""
    platform: float = 3.0
    """Side of the flat square platform at the tile centre (m)."""


@dataclass
class RoughSlopeConfig:
    """Pyramid slope plus uniform noise on a lattice (the mesh is that lattice triangulated)."""

    slope: SlopeConfig = field(default_factory=SlopeConfig)
    """The underlying pyramid."""
    down: bool = False
    """Pit instead of hill (legged_gym's rough slope goes up)."""
    noise_easy: float = 0.01
    """Noise half-range (m) at difficulty 0 (RECIPE: 0.01 + 0.07 d)."""
    noise_hard: float = 0.08
    """Noise half-range (m) at difficulty 1."""
    lattice: float = 0.1
    """Noise lattice spacing (m); cells split on the same diagonal as MuJoCo's heightfield."""


@dataclass
class StairsConfig:
    """Pyramid stairs: concentric square rings, one tread wide, around a flat centre platform."""

    step_easy: float = 0.05
    """Step height (m) at difficulty 0 (RECIPE: 0.05 + 0.18 d)."""
    step_hard: float = 0.23
    """Step height (m) at difficulty 1."""
    tread: float = 0.30
    """Tread depth (m)."""
    platform: float = 3.0
    """Minimum side of the centre platform (m); what is left after whole treads, here 3.2 m."""


@dataclass
class DiscreteConfig:
    """Random axis-aligned blocks raised or sunk, later blocks overwriting earlier ones."""

    count: int = 20
    """Number of rectangles."""
    size_min: float = 1.0
    """Smallest rectangle side (m)."""
    size_max: float = 2.0
    """Largest rectangle side (m)."""
    height_easy: float = 0.05
    """Obstacle height (m) at difficulty 0 (RECIPE/HIMloco: 0.05 + 0.1 d; legged_gym 0.2 d)."""
    height_hard: float = 0.15
    """Obstacle height (m) at difficulty 1."""
    snap: float = 0.1
    """Rectangle corners and sides are multiples of this (m), so they fall on heightfield samples."""
    platform: float = 3.0
    """Side of the flat platform at the tile centre (m)."""


@dataclass
class SteppingStonesConfig:
    """Square stones separated by gaps over a pit; a flat platform at the centre."""

    size_easy: float = 1.5
    """Stone side (m) at difficulty 0; it goes linearly to size_hard at difficulty 1 (legged_gym's
    1.5 (1.05 - d) gives 1.575 to 0.075 m). Stepping stones are not in the published grid."""
    size_hard: float = 0.3
    """Stone side (m) at difficulty 1."""
    gap_easy: float = 0.05
    """Gap between stones (m) at difficulty 0."""
    gap_hard: float = 0.2
    """Gap between stones (m) at difficulty 1."""
    depth: float = 1.0
    """Pit depth below the stones (m)."""
    snap: float = 0.05
    """Stone sizes, gaps and offsets are multiples of this (m)."""
    platform: float = 3.0
    """Side of the flat platform at the tile centre (m)."""


@dataclass
class GapsConfig:
    """A square trench ring around the centre platform."""

    gap_easy: float = 0.1
    """Trench width (m) at difficulty 0."""
    gap_hard: float = 1.0
    """Trench width (m) at difficulty 1 (legged_gym: 1.0 d)."""
    depth: float = 1.0
    """Trench depth (m)."""
    snap: float = 0.05
    """Trench width is a multiple of this (m)."""
    platform: float = 3.0
    """Side of the flat platform at the tile centre (m)."""


def flat(difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: FlatConfig) -> Tile:
    """Flat tile at z = 0."""
    hx, hy = size[0] / 2, size[1] / 2
    quad = np.array([[[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]]])
    return Tile(lambda: quads_mesh(quad), lambda x, y: np.zeros(np.broadcast(x, y).shape), 0.0, size)


def _pyramid(size: tuple[float, float], slope: float, platform: float):
    """Planar-faced pyramid of the given signed slope; returns (height fn, platform z, mesh builder)."""
    hx, hy = size[0] / 2, size[1] / 2
    reach = min(hx, hy) - platform / 2  # horizontal run from tile edge to platform edge
    top = slope * reach

    def height(x, y):
        dist = np.minimum(hx - np.abs(x), hy - np.abs(y))
        return slope * np.clip(dist, 0.0, reach)

    ix, iy = hx - reach, hy - reach
    o = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=float)
    i = np.array([[-ix, -iy, top], [ix, -iy, top], [ix, iy, top], [-ix, iy, top]], dtype=float)
    quads = [np.stack([o[k], o[(k + 1) % 4], i[(k + 1) % 4], i[k]]) for k in range(4)]
    quads.append(i)
    return height, top, lambda: quads_mesh(np.stack(quads))


def slope_up(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: SlopeConfig
) -> Tile:
    """Smooth pyramid rising to the centre platform."""
    s = _lerp(cfg.slope_easy, cfg.slope_hard, difficulty)
    h, top, mesh = _pyramid(size, s, cfg.platform)
    return Tile(mesh, h, top, size)


def slope_down(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: SlopeConfig
) -> Tile:
    """Smooth inverted pyramid descending to the centre platform."""
    s = _lerp(cfg.slope_easy, cfg.slope_hard, difficulty)
    h, top, mesh = _pyramid(size, -s, cfg.platform)
    return Tile(mesh, h, top, size)


def rough_slope(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: RoughSlopeConfig
) -> Tile:
    """Pyramid plus uniform noise on a lattice; platform and tile boundary kept noise-free.

    The platform stays flat so the spawn origin is well defined (legged_gym adds noise there too);
    the boundary stays at z = 0 so neighbouring tiles meet without a seam step.
    """
    s = _lerp(cfg.slope.slope_easy, cfg.slope.slope_hard, difficulty) * (-1 if cfg.down else 1)
    base, top, _ = _pyramid(size, s, cfg.slope.platform)
    amp = _lerp(cfg.noise_easy, cfg.noise_hard, difficulty)
    nx = max(1, round(size[0] / cfg.lattice))
    ny = max(1, round(size[1] / cfg.lattice))
    xs = np.linspace(-size[0] / 2, size[0] / 2, nx + 1)
    ys = np.linspace(-size[1] / 2, size[1] / 2, ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    z = base(gx, gy) + rng.uniform(-amp, amp, gx.shape)
    half_p = cfg.slope.platform / 2 + 1e-9
    keep = (np.abs(gx) <= half_p) & (np.abs(gy) <= half_p)
    z[keep] = top
    z[[0, -1], :] = 0.0
    z[:, [0, -1]] = 0.0
    step_x, step_y = xs[1] - xs[0], ys[1] - ys[0]
    if abs(step_x - step_y) > 1e-12:
        raise ValueError(f"rough_slope: tile size {size} is not a whole number of lattice={cfg.lattice}")

    def height(x, y):
        return lattice_interp(x, y, xs[0], ys[0], step_x, z)

    return Tile(lambda: lattice_mesh(xs, ys, z), height, float(top), size)


def _cells_tile(size, xs_breaks, ys_breaks, height, origin_z) -> Tile:
    """Tile whose surface is constant between the given x / y breaks (blocks, stairs, pits)."""
    hx, hy = size[0] / 2, size[1] / 2
    xs = np.unique(np.clip(np.round(np.concatenate([xs_breaks, [-hx, hx]]), 9), -hx, hx))
    ys = np.unique(np.clip(np.round(np.concatenate([ys_breaks, [-hy, hy]]), 9), -hy, hy))
    cx, cy = np.meshgrid((xs[1:] + xs[:-1]) / 2, (ys[1:] + ys[:-1]) / 2, indexing="ij")
    return Tile(lambda: cells_mesh(xs, ys, height(cx, cy)), height, float(origin_z), size)


def _stairs(size, cfg: StairsConfig, step: float) -> Tile:
    hx, hy = size[0] / 2, size[1] / 2
    t = cfg.tread
    n = int(np.floor((min(hx, hy) - cfg.platform / 2) / t + 1e-9))

    def height(x, y):
        dist = np.minimum(hx - np.abs(x), hy - np.abs(y))
        return step * np.clip(np.floor(dist / t + 1e-9), 0, n)

    k = np.arange(n + 1) * t
    xb = np.concatenate([-hx + k, hx - k])
    yb = np.concatenate([-hy + k, hy - k])
    return _cells_tile(size, xb, yb, height, step * n)


def stairs_up(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: StairsConfig
) -> Tile:
    """Pyramid stairs climbing to the centre platform; the outermost tread is at z = 0."""
    return _stairs(size, cfg, _lerp(cfg.step_easy, cfg.step_hard, difficulty))


def stairs_down(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: StairsConfig
) -> Tile:
    """Pyramid stairs descending into a pit whose floor is the centre platform."""
    return _stairs(size, cfg, -_lerp(cfg.step_easy, cfg.step_hard, difficulty))


def _rects_height(rects: np.ndarray, values: np.ndarray, background: float, platform: float):
    """Height fn: later rectangles (n, 4: x0, x1, y0, y1) overwrite earlier; platform at 0."""
    half_p = platform / 2

    def height(x, y):
        h = np.full(np.broadcast(x, y).shape, background, dtype=float)
        for (x0, x1, y0, y1), v in zip(rects, values, strict=True):
            h = np.where((x >= x0) & (x < x1) & (y >= y0) & (y < y1), v, h)
        inside = (x >= -half_p) & (x < half_p) & (y >= -half_p) & (y < half_p)
        return np.where(inside, 0.0, h)

    return height


def discrete(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: DiscreteConfig
) -> Tile:
    """Random raised/sunk rectangles of height in {-h, -h/2, h/2, h} (as legged_gym)."""
    hx, hy = size[0] / 2, size[1] / 2
    h = _lerp(cfg.height_easy, cfg.height_hard, difficulty)
    q = cfg.snap
    w = np.array([_snap(v, q) for v in rng.uniform(cfg.size_min, cfg.size_max, cfg.count)])
    ln = np.array([_snap(v, q) for v in rng.uniform(cfg.size_min, cfg.size_max, cfg.count)])
    x0 = np.array([_snap(v, q) for v in rng.uniform(-hx, hx - w)])
    y0 = np.array([_snap(v, q) for v in rng.uniform(-hy, hy - ln)])
    rects = np.stack([x0, np.minimum(x0 + w, hx), y0, np.minimum(y0 + ln, hy)], -1)
    values = rng.choice(np.array([-h, -h / 2, h / 2, h]), cfg.count)
    height = _rects_height(rects, values, 0.0, cfg.platform)
    p = cfg.platform / 2
    return _cells_tile(
        size, np.r_[rects[:, 0], rects[:, 1], -p, p], np.r_[rects[:, 2], rects[:, 3], -p, p], height, 0.0
    )


def stepping_stones(
    difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: SteppingStonesConfig
) -> Tile:
    """Columns of square stones at z = 0 over a pit, each column with a random phase."""
    hx, hy = size[0] / 2, size[1] / 2
    q = cfg.snap
    stone = max(q, _snap(_lerp(cfg.size_easy, cfg.size_hard, difficulty), q))
    gap = max(q, _snap(_lerp(cfg.gap_easy, cfg.gap_hard, difficulty), q))
    pitch = stone + gap
    rects = []
    for y0 in np.arange(-hy, hy, pitch):
        phase = _snap(rng.uniform(0, stone), q)
        for x0 in np.arange(-hx + phase - pitch, hx, pitch):
            rects.append([max(x0, -hx), min(x0 + stone, hx), y0, min(y0 + stone, hy)])
    rects = np.array([r for r in rects if r[1] > r[0] + 1e-9])
    height = _rects_height(rects, np.zeros(len(rects)), -cfg.depth, cfg.platform)
    p = cfg.platform / 2
    return _cells_tile(
        size, np.r_[rects[:, 0], rects[:, 1], -p, p], np.r_[rects[:, 2], rects[:, 3], -p, p], height, 0.0
    )


def gaps(difficulty: float, size: tuple[float, float], rng: np.random.Generator, cfg: GapsConfig) -> Tile:
    """A trench ring of width g around the platform; ground outside at z = 0."""
    g = max(cfg.snap, _snap(_lerp(cfg.gap_easy, cfg.gap_hard, difficulty), cfg.snap))
    p = cfg.platform / 2
    outer = np.array([[-p - g, p + g, -p - g, p + g]])
    height = _rects_height(outer, np.array([-cfg.depth]), 0.0, cfg.platform)
    b = np.array([-p - g, -p, p, p + g])
    return _cells_tile(size, b, b, height, 0.0)


def mesh_tile(mesh: trimesh.Trimesh, size: tuple[float, float]) -> Tile:
    """A user's mesh as a tile (no analytic height: sampled by casting rays down)."""
    from terrains.raycast import heights_down

    z0 = float(heights_down(mesh, np.zeros(1), np.zeros(1))[0])
    if not np.isfinite(z0):
        raise ValueError("mesh tile: the mesh has no surface above the tile centre (0, 0)")
    return Tile(lambda: mesh, None, z0, size)


GENERATORS = {
    "flat": (flat, "flat"),
    "slope_up": (slope_up, "slope"),
    "slope_down": (slope_down, "slope"),
    "rough_slope": (rough_slope, "rough_slope"),
    "stairs_up": (stairs_up, "stairs"),
    "stairs_down": (stairs_down, "stairs"),
    "discrete": (discrete, "discrete"),
    "stepping_stones": (stepping_stones, "stepping_stones"),
    "gaps": (gaps, "gaps"),
}
"""Type name -> (generator, name of its config field in `TypesConfig`)."""
