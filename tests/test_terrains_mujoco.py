"""The heightfield in MuJoCo: mj_ray against numpy and the Warp query; a Go2 dropped on every type."""

import mujoco
import numpy as np
import pytest
import warp as wp

from assets import go2
from kernels.heightfield import sample_heights
from terrains.grid import GridConfig, build_grid
from terrains.mujoco_scene import add_terrain, hfield_arrays, hfield_window

ROW = 1  # d = 0.25 for the drop test: a PD hold at q0 (no policy) stands on 5.7 deg / 9.5 cm steps
TYPES = ["flat", "slope_up", "slope_down", "rough_slope", "stairs_up", "stairs_down", "discrete",
         "stepping_stones", "gaps"]  # fmt: skip


@pytest.fixture(scope="module")
def grid():
    # 4 rows (d = 0, 0.25, 0.5, 0.75) x 9 types at 0.1 m
    cfg = GridConfig(rows=4, cols=len(TYPES), border=1.0, resolution=0.1, seed=3,
                     proportions={t: 1.0 / len(TYPES) for t in TYPES})  # fmt: skip
    return build_grid(cfg)


@pytest.fixture(scope="module")
def model(grid):
    spec = mujoco.MjSpec()
    add_terrain(spec, grid)
    return spec.compile()


def _mj_ray_down(m, x, y):
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    gid = np.zeros(1, np.int32)
    top = 10.0
    return np.array(
        [
            top - mujoco.mj_ray(m, d, np.array([a, b, top]), np.array([0, 0, -1.0]), None, 1, -1, gid)
            for a, b in zip(x, y, strict=True)
        ]
    )


def test_mj_ray_equals_numpy_and_warp(grid, model, device):
    """mj_ray on the compiled model is the independent reference: numpy (float64) within 1e-6 m;
    the Warp kernel (float32) within 1e-5 m + 3 ulp(x) x the local slope: its arithmetic on world
    coordinates up to 75 m (ulp 7.6e-6 m) shifts the point, which on a riser ramp of slope ~2 is
    ~3e-5 m of height. The points are rounded to float32 first, as the kernel receives them."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.9, 4 * 8 + 0.9, 600).astype(np.float32).astype(np.float64)
    y = rng.uniform(-0.9, len(TYPES) * 8 + 0.9, 600).astype(np.float32).astype(np.float64)
    ray = _mj_ray_down(model, x, y)
    np.testing.assert_allclose(grid.height_at(x, y), ray, atol=1e-6)
    with wp.ScopedDevice(device):
        pts = wp.array(np.stack([x, y], -1).reshape(6, 100, 2).astype(np.float32), dtype=wp.vec2)
        out = wp.zeros((6, 100), dtype=float)
        sample_heights(
            wp.array(model.hfield_data, dtype=float),
            int(model.hfield_adr[0]),
            int(model.hfield_nrow[0]),
            int(model.hfield_ncol[0]),
            wp.vec4(*model.hfield_size[0]),
            wp.vec3(*model.geom_pos[0]),
            pts,
            out,
        )
        err = np.abs(out.numpy().ravel() - ray)
    e = 1e-3
    slope = np.hypot(
        *(grid.height_at(x + a, y + b) - grid.height_at(x - a, y - b) for a, b in [(e, 0), (0, e)])
    ) / (2 * e)
    ulp = np.spacing(np.maximum(np.abs(x), np.abs(y)).astype(np.float32)).astype(np.float64)
    assert np.all(err <= 1e-5 + 3 * ulp * np.maximum(slope, 1.0)), err.max()
    assert np.median(err) < 1e-6


def test_mj_ray_uses_the_cell_diagonal():
    """A single non-planar cell: only the (r,c)-(r+1,c+1) split gives these ray heights."""
    spec = mujoco.MjSpec()
    spec.add_hfield(name="h", nrow=2, ncol=2, size=[0.5, 0.5, 1.0, 0.1], userdata=[0.0, 0.0, 1.0, 0.0])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="h")
    m = spec.compile()
    # data[r=1, c=0] = 1 (the -x,+y corner); split along (0,0)-(1,1): the lower-right triangle is flat
    z = _mj_ray_down(m, np.array([0.3, -0.3]), np.array([-0.3, 0.3]))
    np.testing.assert_allclose(z, [0.0, 0.6], atol=1e-6)


def test_a_window_of_the_terrain_is_the_terrain_there(grid):
    """gimwarp.play draws a window of the terrain: C MuJoCo's rays on a model of the window alone
    meet the terrain's own surface inside it (float32 data renormalised to the window's range:
    1e-5 m), its samples sit on the terrain's, and it stays inside the field at the edges."""
    res = grid.resolution
    nrow, ncol = grid.heights.shape
    x, y = grid.x0 + 20.04, grid.y0 + 41.97  # a stairs tile, near its edge
    data, size, pos, (r0, c0) = hfield_window(grid, x, y, radius=2.0)
    assert data.shape == (41, 41)
    assert (r0, c0) == (round((y - grid.y0) / res) - 20, round((x - grid.x0) / res) - 20)
    np.testing.assert_allclose(pos[:2] - size[:2], [grid.x0 + c0 * res, grid.y0 + r0 * res], atol=1e-9)
    spec = mujoco.MjSpec()
    add_terrain(spec, grid, arrays=(data, size, pos))
    m = spec.compile()
    rng = np.random.default_rng(1)
    px = rng.uniform(pos[0] - size[0] + 1e-3, pos[0] + size[0] - 1e-3, 400)
    py = rng.uniform(pos[1] - size[1] + 1e-3, pos[1] + size[1] - 1e-3, 400)
    np.testing.assert_allclose(_mj_ray_down(m, px, py), grid.height_at(px, py), atol=1e-5)
    # at the edges the window moves inside the field; larger than the field it is the whole field
    assert hfield_window(grid, grid.x0 - 5.0, grid.y0 - 5.0, 2.0)[3] == (0, 0)
    assert hfield_window(grid, 1e3, 1e3, 2.0)[3] == (nrow - 41, ncol - 41)
    whole = hfield_window(grid, 0.0, 0.0, 1e3)
    for got, want in zip(whole[:3], hfield_arrays(grid), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
    with pytest.raises(ValueError, match="radius"):
        hfield_window(grid, 0.0, 0.0, 0.0)


def test_add_terrain_into_go2_scene(grid):
    spec = mujoco.MjSpec.from_file(str(go2.GO2_XML))
    name = add_terrain(spec, grid, contype=1, conaffinity=0, remove_geom="floor")
    m = spec.compile()
    assert m.geom(name).type == mujoco.mjtGeom.mjGEOM_HFIELD
    assert "floor" not in [m.geom(i).name for i in range(m.ngeom)]
    with pytest.raises(ValueError, match="remove_geom"):
        add_terrain(mujoco.MjSpec.from_file(str(go2.GO2_XML)), grid, remove_geom="ground")


def test_go2_settles_on_every_type(grid, device):
    """One Go2 per tile type (row d = 0.5), dropped off-centre onto the type's features, PD hold at
    q0 (Kp 20, Kd 0.5) for 1 s in MuJoCo Warp: it stands on the surface, not through it."""
    import mujoco_warp as mjw

    spec = mujoco.MjSpec.from_file(str(go2.GO2_XML))
    add_terrain(spec, grid, contype=1, conaffinity=0, remove_geom="floor")
    mjm = spec.compile()
    n = len(TYPES)
    # spawn 2.3 m from the centre (on the ramps / stairs / obstacles); stones and gaps on the platform
    offset = {"stepping_stones": (0.0, 0.0), "gaps": (0.0, 0.0)}
    qpos = np.tile(mjm.key("home").qpos, (n, 1))
    for w, t in enumerate(TYPES):
        ox, oy, _ = grid.origins[ROW, w]
        x, y = ox + offset.get(t, (2.3, 0.4))[0], oy + offset.get(t, (2.3, 0.4))[1]
        # face uphill (a PD hold without a policy tips over facing downhill), base pitched to the
        # ground under the front and rear feet, feet just above it
        g = np.linspace(-0.06, 0.06, 5)[:, None]
        side = 0.15 * np.array([-1, 1])
        plus = grid.height_at(x + 0.19 + g, y + side).max()
        minus = grid.height_at(x - 0.19 + g, y + side).max()
        yaw = 0.0 if plus >= minus else np.pi
        front, rear = (plus, minus) if yaw == 0.0 else (minus, plus)
        pitch = -np.arctan2(front - rear, 0.387)
        quat = np.zeros(4)
        q_yaw = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        mujoco.mju_mulQuat(quat, q_yaw, np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0]))
        qpos[w, :3] = (x, y, (front + rear) / 2 + go2.SPAWN_HEIGHT + 0.02)
        qpos[w, 3:7] = quat
    mjd = mujoco.MjData(mjm)
    with wp.ScopedDevice(device):
        m = mjw.put_model(mjm)
        m.opt.warn_overflow &= ~(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
        d = mjw.put_data(mjm, mjd, nworld=n, nconmax=48, njmax=160)
        wp.copy(d.qpos, wp.array(qpos.astype(np.float32), dtype=float))
        q0 = go2.DEFAULT_JOINT_POS
        for _ in range(200):  # 1 s; the PD law on the host keeps the test free of other kernels
            q, qd = d.qpos.numpy()[:, 7:], d.qvel.numpy()[:, 6:]
            tau = np.clip(go2.KP * (q0 - q) - go2.KD * qd, -go2.TORQUE_LIMITS, go2.TORQUE_LIMITS)
            wp.copy(d.ctrl, wp.array(tau.astype(np.float32), dtype=float))
            mjw.step(m, d)
        base = d.qpos.numpy()[:, :3]
        quat = d.qpos.numpy()[:, 3:7]
        feet = d.xpos.numpy()[:, [mjm.body(f).id for f in go2.FOOT_BODIES]]
    for w, t in enumerate(TYPES):
        ground = grid.height_at(feet[w, :, 0], feet[w, :, 1])
        # feet on the surface (sphere r 0.022 minus contact penetration), never below it
        assert np.all(feet[w, :, 2] - ground > 0.0), (t, feet[w, :, 2] - ground)
        assert np.all(feet[w, :, 2] - ground < 0.06), (t, feet[w, :, 2] - ground)
        # base at standing height above its feet' ground (nominal 0.265 m on flat ground)
        clearance = base[w, 2] - ground.mean()
        assert 0.18 < clearance < 0.36, (t, clearance)
        # upright: base z axis within 45 deg of vertical (pitched along stairs ~30; fallen over ~90)
        tilt = np.degrees(np.arccos(1 - 2 * (quat[w, 1] ** 2 + quat[w, 2] ** 2)))
        assert tilt < 45.0, (t, tilt)
