"""The compiled MuJoCo scene: the Go2 MJCF with the terrain heightfield in place of its floor."""

from __future__ import annotations

import dataclasses
import time

import mujoco
import numpy as np

from assets import go2
from gimwarp.config import EnvConfig
from terrains.grid import GridConfig, TerrainGrid, build_grid
from terrains.mujoco_scene import add_terrain

TERRAIN_GEOM = "terrain"


@dataclasses.dataclass
class Scene:
    """What the env needs from model building."""

    mjm: mujoco.MjModel
    """The compiled host model (robot + terrain heightfield)."""
    grid: TerrainGrid
    """The terrain grid the heightfield was sampled from."""
    tile_origins: np.ndarray
    """(rows, cols, 3) spawn origins per tile."""
    hfield_id: int
    """Id of the terrain heightfield."""
    terrain_geom: int
    """Id of the terrain geom."""
    terrain_seconds: float
    """Wall time of the terrain build."""


def flat_grid_config(seed: int) -> GridConfig:
    """One flat tile with a border wide enough for 20 s at 2 m/s in any direction (50 m)."""
    return GridConfig(rows=1, cols=1, border=50.0, resolution=0.1, proportions={"flat": 1.0}, seed=seed)


def grid_config(cfg: EnvConfig) -> GridConfig:
    """The terrain grid of an env config, seeded by terrain.grid.seed + seed (so a run's --seed
    changes its terrain layout too; train.py keeps the sum equal across distributed ranks)."""
    seed = cfg.terrain.grid.seed + cfg.seed
    if cfg.terrain.kind == "flat":
        return flat_grid_config(seed)
    return dataclasses.replace(cfg.terrain.grid, seed=seed)


def build_scene(cfg: EnvConfig) -> Scene:
    """Build the terrain, put it into the Go2 spec (the floor plane removed) and compile."""
    t0 = time.perf_counter()
    grid = build_grid(grid_config(cfg))
    terrain_seconds = time.perf_counter() - t0
    spec = mujoco.MjSpec.from_file(str(go2.GO2_XML))
    add_terrain(
        spec,
        grid,
        name=TERRAIN_GEOM,
        friction=(cfg.terrain.friction, 0.005, 0.0001),
        contype=1,
        conaffinity=0,
        remove_geom="floor",
    )
    if not cfg.sim.leg_collisions:
        for name in go2.LEG_COLLISION_GEOMS:
            g = spec.geom(name)
            g.contype, g.conaffinity = 0, 0
    mjm = spec.compile()
    return Scene(
        mjm=mjm,
        grid=grid,
        tile_origins=np.asarray(grid.origins, dtype=np.float64),
        hfield_id=mjm.hfield(TERRAIN_GEOM).id,
        terrain_geom=mjm.geom(TERRAIN_GEOM).id,
        terrain_seconds=terrain_seconds,
    )


HAZE_RGB = (0.78, 0.83, 0.88)
"""Colour of a window's haze and of its sky at the horizon."""


def window_scene(grid: TerrainGrid, window: tuple) -> mujoco.MjModel:
    """The Go2 on a window of `grid` (terrains.mujoco_scene.hfield_window's result), for drawing
    only: the same bodies, joints and visuals as build_scene's model (qpos carries over), under a
    sky whose horizon has the haze's colour, so that past the window's edge lies sky, not the
    renderer's black (the haze's distances are gimwarp.render.Recorder's)."""
    spec = mujoco.MjSpec.from_file(str(go2.GO2_XML))
    add_terrain(spec, grid, name=TERRAIN_GEOM, remove_geom="floor", arrays=window)
    spec.add_texture(
        name="window_sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.35, 0.5, 0.7],
        rgb2=list(HAZE_RGB),
        width=64,
        height=64,
    )
    mjm = spec.compile()
    mjm.vis.rgba.fog = (*HAZE_RGB, 1.0)
    return mjm
