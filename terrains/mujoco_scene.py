"""Put a terrain grid into a MuJoCo scene as one heightfield geom, through mujoco.MjSpec.

MuJoCo collides a mesh as its convex hull, so the terrain's collision geom is a heightfield:
`size = (radius_x, radius_y, elevation_z, base_z)`, data in [0, 1] scaled by elevation_z (MuJoCo
renormalises user data to [0, 1] itself, so the data is given already normalised and the geom is
placed at the lowest height), nrow samples along y, ncol along x, row 0 at -y. MuJoCo splits every
cell (r, c) into the triangles (r,c)-(r,c+1)-(r+1,c+1) and (r,c)-(r+1,c+1)-(r+1,c), for collision
prisms (engine_collision_convex.c, MuJoCo Warp's collision_convex.py) and for rays alike;
`TerrainGrid.height_at` and kernels/heightfield.py use the same triangles.
"""

from __future__ import annotations

import mujoco
import numpy as np

from terrains.grid import TerrainGrid

# Elevation range given to MuJoCo for an all-flat terrain (it needs a positive range).
_MIN_ELEVATION = 1e-3


def _as_hfield(heights: np.ndarray, x0: float, y0: float, res: float):
    """(data in [0, 1], size, geom pos) of heights whose sample (r, c) lies at (x0 + c res, y0 + r res)."""
    h = heights.astype(np.float64)
    lo, hi = float(h.min()), float(h.max())
    elev = max(hi - lo, _MIN_ELEVATION)
    nrow, ncol = h.shape
    rx, ry = (ncol - 1) * res / 2, (nrow - 1) * res / 2
    size = np.array([rx, ry, elev, 0.0])
    pos = np.array([x0 + rx, y0 + ry, lo])
    return ((h - lo) / elev).astype(np.float32), size, pos


def hfield_arrays(terrain: TerrainGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The heightfield as MuJoCo wants it: (data (nrow, ncol) in [0, 1], size (4,), geom pos (3,))."""
    return _as_hfield(terrain.heights, terrain.x0, terrain.y0, terrain.resolution)


def hfield_window(
    terrain: TerrainGrid, x: float, y: float, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """hfield_arrays of a square of the terrain around (x, y): the samples within ``radius`` m
    (2 round(radius / res) + 1 a side, fewer where the field is smaller), centred on the sample
    nearest (x, y) and moved inside the field where it would cross the edge. The same samples at the
    same world positions, so the window's surface is the terrain's; its shape depends only on radius.
    Returns (data, size, pos, (row0, col0)), the last the window's first sample in the terrain."""
    if not radius > 0:
        raise ValueError(f"hfield_window: radius must be > 0 m, got {radius!r}")
    nrow, ncol = terrain.heights.shape
    res = terrain.resolution
    half = int(round(radius / res))
    n_r, n_c = min(2 * half + 1, nrow), min(2 * half + 1, ncol)
    r0 = int(np.clip(round((y - terrain.y0) / res) - half, 0, nrow - n_r))
    c0 = int(np.clip(round((x - terrain.x0) / res) - half, 0, ncol - n_c))
    heights = terrain.heights[r0 : r0 + n_r, c0 : c0 + n_c]
    return (*_as_hfield(heights, terrain.x0 + c0 * res, terrain.y0 + r0 * res, res), (r0, c0))


def add_terrain(
    spec: mujoco.MjSpec,
    terrain: TerrainGrid,
    name: str = "terrain",
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001),
    contype: int = 1,
    conaffinity: int = 1,
    condim: int = 3,
    base_thickness: float = 1.0,
    rgba: tuple[float, float, float, float] = (0.6, 0.65, 0.7, 1.0),
    remove_geom: str | None = None,
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> str:
    """Add the terrain heightfield (asset `name`) and a world geom `name`; returns the geom name.

    Args:
        spec: the scene to edit in place; nothing about its bodies is assumed.
        terrain: a built grid.
        name: name of the hfield asset and of the geom.
        friction: sliding, torsional, rolling friction of the geom.
        contype, conaffinity: collision bitmasks (a robot whose geoms are contype 0 / conaffinity 1
            collides with the default 1 / 1).
        condim: contact dimensionality.
        base_thickness: depth (m) of the solid box MuJoCo puts below the lowest point.
        rgba: colour.
        remove_geom: name of a geom to delete first (e.g. the scene's "floor" plane, which would
            otherwise cut through every tile that goes below z = 0).
        arrays: (data, size, pos) to place instead of the whole terrain's (hfield_window's first
            three, for drawing a part of it).
    """
    if remove_geom is not None:
        try:
            geom = spec.geom(remove_geom)
        except (KeyError, ValueError) as err:
            raise ValueError(f"add_terrain: remove_geom={remove_geom!r} is not a geom of this spec") from err
        if geom is None:
            raise ValueError(f"add_terrain: remove_geom={remove_geom!r} is not a geom of this spec")
        spec.delete(geom)
    data, size, pos = hfield_arrays(terrain) if arrays is None else [np.array(a) for a in arrays[:3]]
    size[3] = base_thickness
    nrow, ncol = data.shape
    spec.add_hfield(name=name, nrow=nrow, ncol=ncol, size=size.tolist(), userdata=data.ravel().tolist())
    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname=name,
        pos=pos.tolist(),
        friction=list(friction),
        contype=contype,
        conaffinity=conaffinity,
        condim=condim,
        rgba=list(rgba),
    )
    return name
