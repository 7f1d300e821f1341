"""USD round trip: the collision prim has the heightfield's vertices and bounds; CLI works."""

import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from terrains.grid import GridConfig, build_grid
from terrains.usd_export import add_trajectory, export_usd


@pytest.fixture(scope="module")
def grid():
    cfg = GridConfig(rows=2, cols=3, border=1.0, resolution=0.1,
                     proportions={"stairs_down": 1 / 3, "discrete": 1 / 3, "rough_slope": 1 / 3})  # fmt: skip
    return build_grid(cfg)


def test_round_trip(grid, tmp_path):
    path = tmp_path / "t.usd"
    stage = export_usd(grid, str(path))
    add_trajectory(stage, "robot", np.array([0.0, 0.5, 1.0]), np.tile([0.0, 0.0, 0.3], (3, 1)),
                   np.tile([1.0, 0, 0, 0], (3, 1)))  # fmt: skip
    stage.GetRootLayer().Save()
    s = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(s) == 1.0 and UsdGeom.GetStageUpAxis(s) == UsdGeom.Tokens.z
    col = UsdGeom.Mesh(s.GetPrimAtPath("/World/Collision"))
    pts = np.array(col.GetPointsAttr().Get())
    nrow, ncol = grid.heights.shape
    assert len(pts) == nrow * ncol
    xs, ys = grid.sample_xy()
    np.testing.assert_allclose(pts.min(0), [xs[0], ys[0], grid.heights.min()], atol=1e-5)
    np.testing.assert_allclose(pts.max(0), [xs[-1], ys[-1], grid.heights.max()], atol=1e-5)
    bound = UsdGeom.Imageable(col).ComputeLocalBound(Usd.TimeCode.Default(), "default").GetRange()
    np.testing.assert_allclose(np.array(bound.GetMin()), pts.min(0), atol=1e-5)
    nface = len(col.GetFaceVertexCountsAttr().Get())
    assert nface == 2 * (nrow - 1) * (ncol - 1)
    color = UsdGeom.PrimvarsAPI(col).GetPrimvar("displayColor")
    assert color.GetInterpolation() == UsdGeom.Tokens.uniform and len(color.Get()) == nface
    assert len(set(map(tuple, np.round(np.array(color.Get()), 4)))) == 4  # 3 types + border
    authored = UsdGeom.Mesh(s.GetPrimAtPath("/World/Authored"))
    assert len(authored.GetPointsAttr().Get()) == len(grid.authored_mesh.vertices)
    origins = np.array(UsdGeom.Points(s.GetPrimAtPath("/World/TileOrigins")).GetPointsAttr().Get())
    np.testing.assert_allclose(origins, grid.origins.reshape(-1, 3), atol=1e-5)
    robot = UsdGeom.Xformable(s.GetPrimAtPath("/World/robot"))
    m = robot.ComputeLocalToWorldTransform(Usd.TimeCode(25.0))  # t = 0.5 s at 50 codes/s
    assert m.ExtractTranslation()[2] == pytest.approx(0.3)


def test_collision_mesh_is_mujoco_surface(grid):
    """The exported triangles are the heightfield's: their ray-cast height equals height_at."""
    from terrains.raycast import heights_down

    rng = np.random.default_rng(0)
    x, y = rng.uniform(2, 14, 200), rng.uniform(2, 22, 200)
    sub = grid.collision_mesh()
    np.testing.assert_allclose(heights_down(sub, x, y), grid.height_at(x, y), atol=1e-5)


def test_cli(tmp_path):
    out = tmp_path / "cli.usda"
    cmd = [sys.executable, "-m", "terrains", "export", "--out", str(out), "--rows", "1", "--cols", "2",
           "--types", "flat", "gaps", "--resolution", "0.1", "--border", "1"]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, env={"CUDA_VISIBLE_DEVICES": "", "PATH": ""})
    s = Usd.Stage.Open(str(out))
    assert len(UsdGeom.Mesh(s.GetPrimAtPath("/World/Collision")).GetPointsAttr().Get()) == 101 * 181
