"""What one gimwarp.play tile costs to draw, by the radius of the terrain window it draws: the
evidence behind PlayConfig.render_radius.

    python scripts/probe_render_cost.py [--radii 10 12 20 0] [--width 480] [--height 360] [--frames 3]

A radius of 0 draws the whole field (the model gimwarp.play used before the window). The grid is
the default one (GridConfig()); the robot stands at the middle tile's origin, the camera as play's
defaults. Printed per radius: the window's samples, the renderer's set-up and the mean of `frames`
renders after one untimed, with the scene's shadows (the default) and without.
"""

import argparse
import time

import numpy as np

from gimwarp import play, render
from gimwarp.scene import window_scene
from terrains.grid import GridConfig, build_grid
from terrains.mujoco_scene import hfield_window


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--radii", type=float, nargs="+", default=[10.0, 12.0, 20.0, 0.0])
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--frames", type=int, default=3)
    args = parser.parse_args()
    print(f"OpenGL backend: {render.choose_gl_backend()}")
    import mujoco

    grid = build_grid(GridConfig())
    rows, cols = grid.origins.shape[:2]
    x, y = grid.origins[rows // 2, cols // 2, :2]
    cfg = play.PlayConfig(checkpoint="")
    camera = dict(distance=cfg.camera_distance, azimuth=cfg.camera_azimuth, elevation=cfg.camera_elevation)
    print("radius m | samples | set-up s | s per tile, shadows | s per tile, no shadows")
    for radius in args.radii:
        whole = max(grid.heights.shape) * grid.resolution
        mjm = window_scene(grid, hfield_window(grid, x, y, radius if radius > 0 else whole))
        data = mujoco.MjData(mjm)
        mujoco.mj_resetData(mjm, data)
        qpos = data.qpos.copy()
        qpos[:2] = x, y
        qpos[2] = float(grid.height_at(np.array([x]), np.array([y]))[0]) + 0.33
        t = time.perf_counter()
        rec = render.Recorder(mjm, args.width, args.height, **camera)
        setup = time.perf_counter() - t
        per_tile = []
        for shadow in (True, False):
            rec.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadow
            rec.render(qpos, qpos[:3])
            t = time.perf_counter()
            for _ in range(args.frames):
                rec.render(qpos, qpos[:3])
            per_tile.append((time.perf_counter() - t) / args.frames)
        rec.close()
        samples = int(mjm.hfield_nrow[0]) * int(mjm.hfield_ncol[0])
        name = f"{radius:g}" if radius > 0 else "whole"
        print(f"{name:>8} | {samples:>9,} | {setup:8.2f} | {per_tile[0]:19.3f} | {per_tile[1]:22.3f}")


if __name__ == "__main__":
    main()
