"""Measurements behind the default resolution (`python -m terrains bench`): the riser error of a
heightfield, the physics cost of MuJoCo Warp stepping Go2-like bodies on stairs at each resolution
(and on exact box stairs), and grid build times. Results are quoted in terrains/__init__.py."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from terrains.generators import StairsConfig
from terrains.grid import GridConfig, build_grid
from terrains.mujoco_scene import add_terrain

RESOLUTIONS = (0.1, 0.05, 0.025)


def riser_error(step: float, tread: float, res: float) -> dict:
    """A riser on a sample becomes a ramp one sample wide on the lower tread."""
    return {
        "ramp_width_m": res,
        "ramp_angle_deg": float(np.degrees(np.arctan2(step, res))),
        "flat_tread_fraction": (tread - res) / tread,
        "area_error_m2_per_m": step * res / 2,
    }


def _go2_like(spec: mujoco.MjSpec, n: int = 1):
    """A free body with the Go2's collision primitives: base box, 4 foot spheres, 8 leg capsules."""
    body = spec.worldbody.add_body(name="robot", pos=[0, 0, 0.5])
    body.add_freejoint()
    kw = dict(contype=0, conaffinity=1, condim=3)
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.188, 0.047, 0.057], mass=7.0, **kw)
    for sx in (1, -1):
        for sy in (1, -1):
            x, y = 0.19 * sx, 0.14 * sy
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.022, 0, 0], pos=[x, y, -0.3], mass=0.2, **kw
            )
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0, 0], fromto=[x, y, -0.03, x, y, -0.17], **kw
            )
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[0.013, 0, 0],
                fromto=[x, y, -0.18, x, y, -0.27],
                **kw,
            )


def _box_stairs(spec: mujoco.MjSpec, cfg: StairsConfig, step: float, size: float = 8.0):
    """Exact stairs as nested boxes: step k is a square slab from z = 0 to k * step (8 geoms per tile)."""
    half = size / 2
    n = int(np.floor((half - cfg.platform / 2) / cfg.tread + 1e-9))
    for k in range(1, n + 1):
        inner, z = half - k * cfg.tread, k * step
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, z / 2],
            size=[inner, inner, z / 2],
            contype=1,
            conaffinity=0,
        )
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], contype=1, conaffinity=0)


def physics_rate(spec: mujoco.MjSpec, worlds: int, steps: int, xy_half: float, centre=(0.0, 0.0)) -> float:
    """Physics steps per second (all worlds) of MuJoCo Warp on the current Warp device."""
    import mujoco_warp as mjw
    import warp as wp

    mjm = spec.compile()
    mjd = mujoco.MjData(mjm)
    rng = np.random.default_rng(0)
    qpos = np.tile(mjm.qpos0, (worlds, 1))
    qpos[:, 0] = centre[0] + rng.uniform(-xy_half, xy_half, worlds)
    qpos[:, 1] = centre[1] + rng.uniform(-xy_half, xy_half, worlds)
    qpos[:, 2] = 2.3
    m = mjw.put_model(mjm)
    d = mjw.put_data(mjm, mjd, nworld=worlds, nconmax=64, njmax=256)
    wp.copy(d.qpos, wp.array(qpos.astype(np.float32), dtype=float))
    for _ in range(200):  # compile, then let the bodies land and settle on the steps
        mjw.step(m, d)
    wp.synchronize()
    t = time.perf_counter()
    for _ in range(steps):
        mjw.step(m, d)
    wp.synchronize()
    return worlds * steps / (time.perf_counter() - t)


def run(worlds: int = 64, steps: int = 200) -> None:
    cfg = StairsConfig()
    step = cfg.step_hard
    print(f"riser {step} m, tread {cfg.tread} m:")
    for res in RESOLUTIONS:
        print(f"  res {res}: {riser_error(step, cfg.tread, res)}")
    print(f"physics, {worlds} worlds, Go2-like body on stairs d = 1:")
    for res in RESOLUTIONS:
        grid = build_grid(
            GridConfig(rows=1, cols=1, border=1.0, resolution=res, proportions={"stairs_up": 1.0})
        )
        spec = mujoco.MjSpec()
        add_terrain(spec, grid, contype=1, conaffinity=0)
        _go2_like(spec)
        print(f"  hfield {res} m: {physics_rate(spec, worlds, steps, 3.5, (4.0, 4.0)):,.0f} steps/s")
    spec = mujoco.MjSpec()
    _box_stairs(spec, cfg, step)
    _go2_like(spec)
    print(f"  box stairs (one tile, 8 boxes + plane): {physics_rate(spec, worlds, steps, 3.5):,.0f} steps/s")
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], contype=1, conaffinity=0)
    _go2_like(spec)
    print(f"  flat plane: {physics_rate(spec, worlds, steps, 3.5):,.0f} steps/s")
    for res in RESOLUTIONS:
        g = build_grid(GridConfig(resolution=res))
        print(f"build 10 x 20 x 8 m grid at {res} m: {g.build_seconds:.2f} s, {g.heights.shape} samples")
