"""Procedural terrain for quadruped training: tiles -> grid -> one MuJoCo heightfield (+ USD).

Knows nothing of the env, the robot or kernels/.

    grid = build_grid(GridConfig(...))            # heights, origins, type_index, difficulty
    add_terrain(spec, grid, remove_geom="floor")  # hfield asset + geom "terrain" in an MjSpec
    export_usd(grid, "terrain.usd")               # or: python -m terrains export --out terrain.usd

Resolution (default 0.05 m), measured with `python -m terrains bench` (2-core CPU, Warp CPU device):

    riser 0.23 m (d = 1), tread 0.30 m; a riser on a sample becomes a ramp one sample wide
    resolution   ramp angle   flat tread   physics (64 worlds, Go2-like body on stairs)
    0.100 m      66.5 deg     67 %         6,822 steps/s
    0.050 m      77.7 deg     83 %         6,464 steps/s
    0.025 m      83.8 deg     92 %         6,198 steps/s
    exact box stairs, one tile (8 nested boxes + plane): 7,543 steps/s;  flat plane: 13,783 steps/s

On CPU the heightfield's cost barely depends on resolution (-5 % per halving: MuJoCo collides only
the prisms under each geom's box), so resolution is chosen on fidelity and memory: at 0.1 m a third
of every tread is ramp (DESIGN.md's caveat); 0.05 m keeps 83 % of the tread flat and makes the
riser 78 deg, for 10.9 M samples (44 MB float32, shared by all worlds) on the default grid; 0.025 m
would add 4x memory (175 MB), 4x build time and 44 M-vertex USD exports for a further 8 % of tread.
Exact box stairs are not used: one tile costs about what the heightfield does, but a 10 x 20 grid
with 60 % stairs is ~1000 static boxes that every world's broad phase must consider, stairs would
then be a second collision path beside the heightfield, and the height scan would need both.
GPU cost is still to be measured (the foot sphere, r 0.022 m, spans 1-2 cells at 0.05 m).

Build time of the default 10 x 20 grid of 8 m tiles with the 25 m border (same machine):
0.19 s at 0.1 m, 0.51 s at 0.05 m, 2.2 s at 0.025 m. Tile meshes are built on first use
(`Tile.mesh`), and so is the concatenated grid mesh (`TerrainGrid.authored_mesh`, for USD): training
samples the height functions alone and never imports trimesh.
"""

from terrains.generators import (
    DiscreteConfig,
    FlatConfig,
    GapsConfig,
    RoughSlopeConfig,
    SlopeConfig,
    StairsConfig,
    SteppingStonesConfig,
)
from terrains.grid import TYPE_NAMES, GridConfig, TerrainGrid, TypesConfig, build_grid, column_types, validate
from terrains.mesh_file import terrain_from_mesh
from terrains.mujoco_scene import add_terrain, hfield_arrays
from terrains.tile import Tile

__all__ = [
    "TYPE_NAMES",
    "DiscreteConfig",
    "FlatConfig",
    "GapsConfig",
    "GridConfig",
    "RoughSlopeConfig",
    "SlopeConfig",
    "StairsConfig",
    "SteppingStonesConfig",
    "TerrainGrid",
    "Tile",
    "TypesConfig",
    "add_terrain",
    "build_grid",
    "column_types",
    "hfield_arrays",
    "terrain_from_mesh",
    "validate",
]
