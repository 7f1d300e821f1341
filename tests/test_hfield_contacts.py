"""kernels/hfield_contacts.py against C MuJoCo (the deepest prism contact, the rebuilt contacts),
against MuJoCo Warp (sound contacts left bit for bit) and against numpy (nearest triangle point).

The scene is a steep random heightfield (41 x 41 samples 5 cm apart, heights up to 0.2 m) with one
free sphere of the Go2 foot's radius per world, its centre a set distance under or over the
surface: MuJoCo Warp 4.0.0 returns contacts 0.1-0.2 m deep for many of them (the fault the guard
exists for), C MuJoCo the true 2-3 cm.
"""

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import warp as wp

from kernels import hfield_contacts as hc
from kernels import prism_contacts
from kernels.observations import HeightField

RADIUS = 0.022
HALF = 0.07  # capsules: about the Go2 calf's
SIZE, TOP, N = 2.0, 0.2, 41


GO2_SOLVER = '<option timestep="0.005" iterations="4" ls_iterations="8" solver="Newton" cone="pyramidal"/>'


def _scene(
    top: float, seed: int = 0, half: float = 0.0, mass: float | None = None, option: str = ""
) -> tuple[mujoco.MjModel, np.ndarray]:
    """The field and one free geom: a sphere, or with `half` > 0 a capsule of that half-length;
    `mass` (kg) instead of MuJoCo's default density, `option` an <option> element."""
    heights = np.random.default_rng(seed).uniform(0.0, top, (N, N))
    ball = f'type="capsule" size="{RADIUS} {half}"' if half > 0 else f'type="sphere" size="{RADIUS}"'
    if mass is not None:
        ball += f' mass="{mass}"'
    xml = f"""
<mujoco>
  {option}
  <asset><hfield name="terrain" nrow="{N}" ncol="{N}" size="{SIZE / 2} {SIZE / 2} {top} 0.5"/></asset>
  <worldbody>
    <geom name="terrain" type="hfield" hfield="terrain"/>
    <body name="ball" pos="0 0 1"><freejoint/><geom name="ball" {ball}/></body>
  </worldbody>
</mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    m.hfield_data[:] = (heights / top).ravel()
    return m, heights


def _surface(heights: np.ndarray, x: float, y: float) -> float:
    """The field's two-triangles-per-cell surface at (x, y), written out independently."""
    step = SIZE / (N - 1)
    u, v = (x + SIZE / 2) / step, (y + SIZE / 2) / step
    c, r = min(int(u), N - 2), min(int(v), N - 2)
    fu, fv = u - c, v - r
    h00, h10, h01, h11 = heights[r, c], heights[r, c + 1], heights[r + 1, c], heights[r + 1, c + 1]
    if fu >= fv:
        return h00 + fu * (h10 - h00) + fv * (h11 - h10)
    return h00 + fv * (h01 - h00) + fu * (h11 - h01)


def _states(heights: np.ndarray, below: float, count: int, seed: int = 1) -> np.ndarray:
    """Spheres at random xy, their centres `below` m under the surface."""
    xy = np.random.default_rng(seed).uniform(-0.8, 0.8, (count, 2))
    qpos = np.zeros((count, 7))
    qpos[:, :2] = xy
    qpos[:, 2] = [_surface(heights, x, y) - below for x, y in xy]
    qpos[:, 3] = 1.0
    return qpos


def _capsule_states(heights: np.ndarray, below: float, count: int, seed: int = 1):
    """Capsules of half-length HALF at random xy and orientation, the axis end nearer the surface
    `below` m under it; with their axes' end points (p0, p1)."""
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(count, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    qpos = np.concatenate([np.zeros((count, 3)), quat], axis=1)
    qpos[:, :2] = rng.uniform(-0.7, 0.7, (count, 2))
    mat = np.zeros(9)
    p0, p1 = np.zeros((count, 3)), np.zeros((count, 3))
    for k in range(count):
        mujoco.mju_quat2Mat(mat, quat[k])
        half = mat.reshape(3, 3)[:, 2] * HALF
        low = min((half, -half), key=lambda h: h[2] - _surface(heights, *(qpos[k, :2] + h[:2])))
        qpos[k, 2] = _surface(heights, *(qpos[k, :2] + low[:2])) - below - low[2]
        p0[k], p1[k] = qpos[k, :3] - half, qpos[k, :3] + half
    return qpos, p0, p1


def _c_deepest(m: mujoco.MjModel, qpos: np.ndarray, with_pos: bool = False):
    """C MuJoCo's deepest contact per state: depth (0 without contact), normal (hfield -> ball)
    and, `with_pos`, its position."""
    d = mujoco.MjData(m)
    depth, normal, pos = np.zeros(len(qpos)), np.zeros((len(qpos), 3)), np.zeros((len(qpos), 3))
    for k, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        if d.ncon:
            i = int(np.argmin(d.contact.dist[: d.ncon]))
            assert d.contact.geom[i].tolist() == [0, 1]  # geom 0 is the field
            depth[k], normal[k], pos[k] = -d.contact.dist[i], d.contact.frame[i, :3], d.contact.pos[i]
    return (depth, normal, pos) if with_pos else (depth, normal)


@wp.kernel
def _deepest_kernel(
    hf: HeightField, p0: wp.array(dtype=wp.vec3), p1: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)
):
    i = wp.tid()
    c = hc.deepest_prism_contact(hf, p0[i], p1[i], RADIUS)
    out[i] = wp.vec4(c.normal[0], c.normal[1], c.normal[2], c.depth)


def _deepest(m: mujoco.MjModel, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """deepest_prism_contact of the axes p0p1: (n, 4) normal and depth."""
    out = wp.zeros(len(p0), dtype=wp.vec4)
    ends = [wp.array(p.astype(np.float32), dtype=wp.vec3) for p in (p0, p1)]
    wp.launch(_deepest_kernel, dim=len(p0), inputs=[_hfield(m, wp.array(m.hfield_data)), *ends, out])
    return out.numpy()


def _hfield(m: mujoco.MjModel, data: wp.array) -> HeightField:
    hf = HeightField()
    hf.data, hf.adr, hf.nrow, hf.ncol = data, 0, N, N
    hf.size, hf.pos = wp.vec4(*m.hfield_size[0]), wp.vec3(0.0, 0.0, 0.0)
    return hf


def _guard(m: mujoco.MjModel, mm, counter: wp.array):
    size = np.zeros((m.ngeom, 2), np.float32)
    ball = m.geom("ball").id
    size[ball] = (
        m.geom_size[ball, 0],
        m.geom_size[ball, 1] if m.geom_type[ball] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0,
    )
    size = wp.array(size, dtype=wp.vec2)
    hf = _hfield(m, mm.hfield_data)
    queue = {}

    def run(_, d):
        c = d.contact
        if "suspects" not in queue:  # the guard's scratch, sized by the contact capacity
            queue["suspects"] = wp.zeros(c.dist.shape[0], dtype=int)
            queue["nsuspect"] = wp.zeros(1, dtype=int)
        hc.correct_hfield_contacts(
            hf, 0, size, hc.TOLERANCE, d.geom_xpos, d.geom_xmat, d.nacon, c.geom, c.worldid,
            c.geomcollisionid, c.dist, c.pos, c.frame, c.type, queue["suspects"], queue["nsuspect"],
            counter,
        )  # fmt: skip

    return run


_FIELDS = ("worldid", "geomcollisionid", "geom", "dist", "pos", "frame", "type")


def _mjw_contacts(m: mujoco.MjModel, qpos: np.ndarray, guard: bool) -> tuple[dict, int]:
    """MuJoCo Warp's contacts of the states (sorted by world, then index in the pair) and the
    guard's count."""
    mm = mjw.put_model(m)
    counter = wp.zeros(1, dtype=int)
    if guard:
        mm.callback.contactfilter = _guard(m, mm, counter)
    d = mjw.put_data(m, mujoco.MjData(m), nworld=len(qpos), nconmax=16 * len(qpos), njmax=64)
    d.qpos.assign(qpos.astype(np.float32))
    mjw.forward(mm, d)
    n = int(d.nacon.numpy()[0])
    out = {k: getattr(d.contact, k).numpy()[:n] for k in _FIELDS}
    order = np.lexsort((out["geomcollisionid"], out["worldid"]))
    return {k: v[order] for k, v in out.items()}, int(counter.numpy()[0])


@pytest.fixture(scope="module")
def steep():
    return _scene(TOP)


@pytest.mark.parametrize("below", [0.015, 0.003, -0.005])
def test_deepest_prism_contact_is_c_mujocos(steep, below):
    m, heights = steep
    qpos = _states(heights, below, 200)
    c_depth, c_normal = _c_deepest(m, qpos)

    out = _deepest(m, qpos[:, :3], qpos[:, :3])
    touching = c_depth > 0.0
    assert touching.sum() > 150
    np.testing.assert_allclose(out[touching, 3], c_depth[touching], atol=5e-6)
    np.testing.assert_allclose(out[touching, :3], c_normal[touching], atol=1e-4)
    assert (out[~touching, 3] <= 1e-6).all()


@pytest.mark.parametrize("below", [0.015, -0.005, -0.03])
def test_deepest_prism_contact_of_a_capsule_is_c_mujocos(below):
    m, heights = _scene(TOP, half=HALF)
    qpos, p0, p1 = _capsule_states(heights, below, 200)
    c_depth, c_normal = _c_deepest(m, qpos)
    out = _deepest(m, p0, p1)
    touching = c_depth > 0.0
    assert touching.sum() > 100
    np.testing.assert_allclose(out[touching, 3], c_depth[touching], atol=5e-6)
    np.testing.assert_allclose(out[touching, :3], c_normal[touching], atol=1e-4)
    assert (out[~touching, 3] <= 1e-6).all()


@pytest.mark.parametrize("shape", ["sphere", "capsule"])
def test_guard_rebuilds_mujoco_warps_faulty_contacts(steep, shape):
    if shape == "sphere":
        m, heights = steep
        qpos = _states(heights, 0.003, 200)
    else:
        m, heights = _scene(TOP, half=HALF)
        qpos = _capsule_states(heights, -0.005, 200)[0]
    c_depth, c_normal, c_pos = _c_deepest(m, qpos, with_pos=True)
    raw, none = _mjw_contacts(m, qpos, guard=False)
    fixed, count = _mjw_contacts(m, qpos, guard=True)
    assert none == 0
    # the fault is there without the guard: contacts several times C's deepest
    assert (-raw["dist"] > 0.1).sum() > 20 and c_depth.max() < 0.06
    # same contacts, same order; the guard changed only what it counted
    for k in ("worldid", "geomcollisionid", "geom"):
        np.testing.assert_array_equal(fixed[k], raw[k])
    w = raw["worldid"]
    faulty = -raw["dist"] > c_depth[w] + hc.TOLERANCE
    assert count == faulty.sum() > 20
    for k in ("dist", "pos", "frame", "type"):
        np.testing.assert_array_equal(fixed[k][~faulty], raw[k][~faulty])
    # contact 0 of a faulty pair is C MuJoCo's deepest contact, the pair's other faulty ones are off
    rebuilt = faulty & (raw["geomcollisionid"] == 0)
    np.testing.assert_allclose(-fixed["dist"][rebuilt], c_depth[w[rebuilt]], atol=5e-6)
    # (MuJoCo Warp's float32 kinematics: edge-on capsule normals move by up to 1.4e-4)
    np.testing.assert_allclose(fixed["frame"][rebuilt][:, 0], c_normal[w[rebuilt]], atol=5e-4)
    frames = fixed["frame"][rebuilt]
    np.testing.assert_allclose(
        frames @ frames.transpose(0, 2, 1), np.broadcast_to(np.eye(3), frames.shape), atol=1e-5
    )
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-5)
    np.testing.assert_allclose(fixed["pos"][rebuilt], c_pos[w[rebuilt]], atol=3e-4)
    assert (fixed["type"][faulty & ~rebuilt] & 1 == 0).all()
    # no active contact is deeper than C MuJoCo's deepest by more than the tolerance
    active = (fixed["type"] & 1) > 0
    assert (-fixed["dist"][active] <= c_depth[w][active] + hc.TOLERANCE).all()


def test_guard_leaves_sound_contacts_bit_for_bit():
    m, heights = _scene(0.005)  # gentle: MuJoCo Warp's contacts are sound
    qpos = _states(heights, -0.01, 100)
    raw, _ = _mjw_contacts(m, qpos, guard=False)
    fixed, count = _mjw_contacts(m, qpos, guard=True)
    assert count == 0 and len(raw["dist"]) >= 100
    for k in _FIELDS:
        np.testing.assert_array_equal(fixed[k], raw[k])


def test_injected_faults_either_order_of_the_pair(steep):
    """Every contact made metres deep: contact 0 of each pair becomes C's deepest (normal flipped
    when the sphere is geom 0), the others are switched off, each is counted."""
    m, heights = steep
    qpos = _states(heights, -0.005, 64)
    c_depth, c_normal = _c_deepest(m, qpos)
    mm = mjw.put_model(m)
    d = mjw.put_data(m, mujoco.MjData(m), nworld=len(qpos), nconmax=16 * len(qpos), njmax=64)
    d.qpos.assign(qpos.astype(np.float32))
    mjw.forward(mm, d)
    n = int(d.nacon.numpy()[0])
    c = d.contact
    geom = c.geom.numpy()
    geom[: n // 2] = geom[: n // 2, ::-1]  # the first half as (sphere, field)
    c.geom.assign(geom)
    c.dist.assign(np.full(c.dist.shape, -3.0, np.float32))
    counter = wp.zeros(1, dtype=int)
    _guard(m, mm, counter)(mm, d)
    w, k = c.worldid.numpy()[:n], c.geomcollisionid.numpy()[:n]
    dist, frame, kind = c.dist.numpy()[:n], c.frame.numpy()[:n], c.type.numpy()[:n]
    assert int(counter.numpy()[0]) == n and (k > 0).any()
    first = k == 0
    np.testing.assert_allclose(-dist[first], c_depth[w[first]], atol=5e-6)
    sign = np.where(np.arange(n) < n // 2, -1.0, 1.0)[first, None]
    np.testing.assert_allclose(frame[first, 0], sign * c_normal[w[first]], atol=1e-4)
    assert (kind[first] & 1 == 1).all() and (kind[~first] & 1 == 0).all()


def test_guard_queue_must_hold_every_contact(steep):
    m, _ = steep
    mm = mjw.put_model(m)
    d = mjw.put_data(m, mujoco.MjData(m), nworld=2, nconmax=32, njmax=64)
    c, hf = d.contact, _hfield(m, mm.hfield_data)
    size, counter = wp.zeros(m.ngeom, dtype=wp.vec2), wp.zeros(1, dtype=int)
    for suspects, nsuspect in ((c.dist.shape[0] - 1, 1), (c.dist.shape[0], 2)):
        with pytest.raises(ValueError, match=f"suspects needs >= {c.dist.shape[0]} entries and nsuspect 1"):
            hc.correct_hfield_contacts(
                hf, 0, size, hc.TOLERANCE, d.geom_xpos, d.geom_xmat, d.nacon, c.geom, c.worldid,
                c.geomcollisionid, c.dist, c.pos, c.frame, c.type, wp.zeros(suspects, dtype=int),
                wp.zeros(nsuspect, dtype=int), counter,
            )  # fmt: skip


def _nearest_on_triangle_np(p, a, b, c):
    """Nearest point by projection onto the plane, or else the nearest of the three edges."""
    n = np.cross(b - a, c - a)
    q = p - np.dot(p - a, n) / np.dot(n, n) * n
    m = np.stack([b - a, c - a], axis=1)
    s, t = np.linalg.lstsq(m, q - a, rcond=None)[0]
    if s >= 0 and t >= 0 and s + t <= 1:
        return q
    best = None
    for u, v in ((a, b), (b, c), (c, a)):
        h = np.clip(np.dot(p - u, v - u) / np.dot(v - u, v - u), 0.0, 1.0)
        e = u + h * (v - u)
        if best is None or np.linalg.norm(p - e) < np.linalg.norm(p - best):
            best = e
    return best


def test_closest_on_triangle_against_numpy():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(500, 3, 3)).astype(np.float32)
    p = (rng.normal(size=(500, 3)) * 2.0).astype(np.float32)

    @wp.kernel
    def nearest(p: wp.array(dtype=wp.vec3), tri: wp.array2d(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        out[i] = prism_contacts.closest_on_triangle(p[i], tri[i, 0], tri[i, 1], tri[i, 2])

    out = wp.zeros(500, dtype=wp.vec3)
    wp.launch(
        nearest, dim=500, inputs=[wp.array(p, dtype=wp.vec3), wp.array(tri, dtype=wp.vec3)], outputs=[out]
    )
    p64, tri64 = p.astype(np.float64), tri.astype(np.float64)
    expected = np.stack([_nearest_on_triangle_np(q, *t) for q, t in zip(p64, tri64, strict=True)])
    np.testing.assert_allclose(out.numpy(), expected, atol=2e-5)


DROP_STEPS = 40


def drops() -> tuple[mujoco.MjModel, np.ndarray, np.ndarray, np.ndarray]:
    """The drop scene: 100 balls of the foot's radius and 4 kg, their bottoms 8 mm over the steep
    field, falling at 1.5 m/s, with the Go2's solver settings; (model, qpos, qvel, C MuJoCo's
    deepest penetration of each drop over DROP_STEPS steps of 5 ms)."""
    m, heights = _scene(TOP, mass=4.0, option=GO2_SOLVER)
    qpos = _states(heights, -0.03, 100)
    qvel = np.zeros((len(qpos), 6))
    qvel[:, 2] = -1.5
    d = mujoco.MjData(m)
    c_deepest = np.zeros(len(qpos))
    for k in range(len(qpos)):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos[k], qvel[k]
        for _ in range(DROP_STEPS):
            mujoco.mj_step(m, d)
            c_deepest[k] = max(c_deepest[k], -d.contact.dist[: d.ncon].min(initial=0.0))
    return m, qpos, qvel, c_deepest


def mjw_drop_deepest(m: mujoco.MjModel, mm, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """The deepest active contact of each drop in MuJoCo Warp with the model mm."""
    mm.opt.warn_overflow = 0  # 4 Newton iterations are the Go2's deliberate budget
    dw = mjw.put_data(m, mujoco.MjData(m), nworld=len(qpos), nconmax=16 * len(qpos), njmax=64)
    dw.qpos.assign(qpos.astype(np.float32))
    dw.qvel.assign(qvel.astype(np.float32))
    deepest = np.zeros(len(qpos))
    for _ in range(DROP_STEPS):
        mjw.step(mm, dw)
        n = int(dw.nacon.numpy()[0])
        on = (dw.contact.type.numpy()[:n] & 1) > 0
        np.maximum.at(deepest, dw.contact.worldid.numpy()[:n][on], -dw.contact.dist.numpy()[:n][on])
    return deepest


def test_guarded_drops_penetrate_like_c_mujoco():
    """Dynamics, not only geometry: the drops (`drops`) with the guard follow C MuJoCo's deepest
    penetration; without it MuJoCo Warp's contacts say centimetres deeper (the solver pushes on a
    depth the balls never had)."""
    m, qpos, qvel, c_deepest = drops()

    def mjw_deepest(guard: bool) -> np.ndarray:
        mm = mjw.put_model(m)
        if guard:
            mm.callback.contactfilter = _guard(m, mm, wp.zeros(1, dtype=int))
        return mjw_drop_deepest(m, mm, qpos, qvel)

    pct = (50, 90, 99)
    raw, fixed = mjw_deepest(False), mjw_deepest(True)
    assert (np.percentile(raw, 90) - np.percentile(c_deepest, 90)) > 0.01
    np.testing.assert_allclose(np.percentile(fixed, pct), np.percentile(c_deepest, pct), atol=1e-3)
    assert (np.abs(fixed - c_deepest) < 5e-3).mean() >= 0.95
