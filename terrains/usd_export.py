"""USD export of a terrain grid (usd-core): metres, Z up, metersPerUnit 1.

/World/Collision      UsdGeom.Mesh: the heightfield exactly as MuJoCo triangulates it (one
                      vertex per sample), per-face displayColor by tile type (border grey)
/World/Authored       UsdGeom.Mesh: the generated tile meshes (risers as vertical faces)
/World/TileOrigins    UsdGeom.Points: spawn origin per tile
/World/<trajectory>   optional time-sampled robot base transforms (add_trajectory)
"""

from __future__ import annotations

import colorsys

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from terrains.grid import TYPE_NAMES, TerrainGrid

BORDER_COLOR = (0.55, 0.55, 0.55)


def type_colors() -> np.ndarray:
    """RGB per type index, (len(TYPE_NAMES), 3): evenly spaced hues."""
    n = len(TYPE_NAMES)
    return np.array([colorsys.hsv_to_rgb(k / n, 0.55, 0.85) for k in range(n)])


def _collision_face_types(terrain: TerrainGrid) -> np.ndarray:
    """Type index per heightfield cell (-1 in the border), in collision_mesh face order."""
    nrow, ncol = terrain.heights.shape
    xs, ys = terrain.sample_xy()
    cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
    lx, ly = terrain.config.tile_size
    i = np.floor(cx / lx).astype(int)
    j = np.floor(cy / ly).astype(int)
    rows, cols = terrain.type_index.shape
    ok_i, ok_j = (i >= 0) & (i < rows), (j >= 0) & (j < cols)
    cell = np.full((nrow - 1, ncol - 1), -1)  # [row along y, col along x]
    jj, ii = np.meshgrid(np.clip(j, 0, cols - 1), np.clip(i, 0, rows - 1), indexing="ij")
    inside = ok_j[:, None] & ok_i[None, :]
    cell[inside] = terrain.type_index[ii, jj][inside]
    # collision_mesh builds faces from a lattice indexed (y, x): all first triangles, then all second.
    flat = cell.ravel()
    return np.concatenate([flat, flat])


def _colors_for(types: np.ndarray) -> np.ndarray:
    table = np.vstack([type_colors(), BORDER_COLOR])
    return table[np.where(types < 0, len(TYPE_NAMES), types)]


def _write_mesh(stage: Usd.Stage, path: str, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(vertices.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
    color = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
    )
    color.Set(Vt.Vec3fArray.FromNumpy(colors.astype(np.float32)))
    return mesh


def export_usd(terrain: TerrainGrid, path: str, authored: bool = True) -> Usd.Stage:
    """Write the terrain to `path` (.usd/.usda/.usdc) and return the open stage."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    col = terrain.collision_mesh()
    _write_mesh(stage, "/World/Collision", np.asarray(col.vertices), np.asarray(col.faces),
                _colors_for(_collision_face_types(terrain)))  # fmt: skip
    if authored:
        am = terrain.authored_mesh
        _write_mesh(stage, "/World/Authored", np.asarray(am.vertices), np.asarray(am.faces),
                    _colors_for(terrain.tile_face_types()))  # fmt: skip
    pts = UsdGeom.Points.Define(stage, "/World/TileOrigins")
    pts.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(terrain.origins.reshape(-1, 3).astype(np.float32)))
    pts.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.full(terrain.origins[..., 0].size, 0.2, np.float32)))
    stage.GetRootLayer().Save()
    return stage


def add_trajectory(
    stage: Usd.Stage,
    name: str,
    times: np.ndarray,
    positions: np.ndarray,
    quats: np.ndarray,
    time_codes_per_second: float = 50.0,
) -> UsdGeom.Xform:
    """Add /World/<name> with time-sampled translate + orient (e.g. a robot base trajectory).

    Args:
        times: (T,) seconds. positions: (T, 3) metres. quats: (T, 4) MuJoCo order (w, x, y, z).
        time_codes_per_second: the stage's time-code rate; time code = time * rate.
    """
    times, positions, quats = np.asarray(times), np.asarray(positions), np.asarray(quats)
    if (
        not (len(times) == len(positions) == len(quats))
        or positions.shape[1:] != (3,)
        or quats.shape[1:] != (4,)
    ):
        raise ValueError("add_trajectory: need times (T,), positions (T, 3), quats (T, 4) of equal T")
    stage.SetTimeCodesPerSecond(time_codes_per_second)
    codes = times * time_codes_per_second
    stage.SetStartTimeCode(
        float(min(codes[0], stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange() else codes[0])
    )
    stage.SetEndTimeCode(
        float(max(codes[-1], stage.GetEndTimeCode()) if stage.HasAuthoredTimeCodeRange() else codes[-1])
    )
    xf = UsdGeom.Xform.Define(stage, f"/World/{name}")
    t_op = xf.AddTranslateOp()
    q_op = xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    for c, p, q in zip(codes, positions, quats, strict=True):
        t_op.Set(Gf.Vec3d(*p.tolist()), float(c))
        q_op.Set(Gf.Quatd(float(q[0]), Gf.Vec3d(*q[1:].tolist())), float(c))
    return xf
