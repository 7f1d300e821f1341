"""A user's own mesh file (anything trimesh loads: OBJ, STL, PLY, GLB) as a tile or a whole terrain."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported when a file is loaded (terrains/__init__ imports this module)
    import trimesh


def load_mesh(path: str) -> trimesh.Trimesh:
    """Load a mesh file as one Trimesh (scenes are flattened), z up, metres."""
    import trimesh

    loaded = trimesh.load(path, force="mesh", process=False)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"mesh file {path!r}: no triangles found")
    return loaded


def load_tile_mesh(path: str, tile_size: tuple[float, float]) -> trimesh.Trimesh:
    """Load a mesh and centre it in xy on the tile (z untouched); it must cover the tile."""
    mesh = load_mesh(path)
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, 0.0])
    ext = hi[:2] - lo[:2]
    if ext[0] < tile_size[0] - 1e-6 or ext[1] < tile_size[1] - 1e-6:
        raise ValueError(
            f"GridConfig.types.mesh_path: {path!r} spans {ext[0]:.3f} x {ext[1]:.3f} m, smaller than "
            f"the tile {tile_size[0]} x {tile_size[1]} m "
            "(allowed: meshes covering the tile; larger ones are cropped)"
        )
    return mesh


def terrain_from_mesh(path: str, resolution: float = 0.05, border: float = 0.0, seed: int = 0):
    """A whole terrain from one mesh: a 1 x 1 grid whose tile is the mesh's xy extent, rounded down
    to whole samples (the mesh is centred and cropped to it). Returns a TerrainGrid."""
    from terrains.grid import GridConfig, TypesConfig, build_grid

    lo, hi = load_mesh(path).bounds
    size = tuple(math.floor((hi[k] - lo[k]) / resolution + 1e-6) * resolution for k in range(2))
    if min(size) <= 0:
        raise ValueError(f"terrain_from_mesh: {path!r} is smaller than one sample of {resolution} m")
    cfg = GridConfig(
        rows=1,
        cols=1,
        tile_size=size,
        border=border,
        resolution=resolution,
        proportions={"mesh": 1.0},
        seed=seed,
        types=dataclasses.replace(TypesConfig(), mesh_path=str(path)),
    )
    return build_grid(cfg)


__all__ = ["load_mesh", "load_tile_mesh", "terrain_from_mesh"]
