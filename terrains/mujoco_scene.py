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


def hfield_arrays(terrain: TerrainGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The heightfield as MuJoCo wants it: (data (nrow, ncol) in [0, 1], size (4,), geom pos (3,))."""
    h = terrain.heights.astype(np.float64)
    lo, hi = float(h.min()), float(h.max())
    elev = max(hi - lo, _MIN_ELEVATION)
    data = (h - lo) / elev
    nrow, ncol = h.shape
    res = terrain.resolution
    rx, ry = (ncol - 1) * res / 2, (nrow - 1) * res / 2
    size = np.array([rx, ry, elev, 0.0])
    pos = np.array([terrain.x0 + rx, terrain.y0 + ry, lo])
    return data.astype(np.float32), size, pos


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
    """
    if remove_geom is not None:
        try:
            geom = spec.geom(remove_geom)
        except (KeyError, ValueError) as err:
            raise ValueError(f"add_terrain: remove_geom={remove_geom!r} is not a geom of this spec") from err
        if geom is None:
            raise ValueError(f"add_terrain: remove_geom={remove_geom!r} is not a geom of this spec")
        spec.delete(geom)
    data, size, pos = hfield_arrays(terrain)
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
