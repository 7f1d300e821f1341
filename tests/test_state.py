"""Robot state and contact flags from MuJoCo Warp data, against C MuJoCo on the same states."""

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import warp as wp

from assets import go2
from kernels.state import GEOM_ROLE_BASE, GEOM_ROLE_LEG, contact_flags, robot_state

NWORLD = 5


@pytest.fixture(scope="module")
def mjm() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(go2.GO2_XML))


def _random_states(mjm: mujoco.MjModel, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n random (qpos, qvel): base anywhere and in any orientation, joints within their limits."""
    qpos = np.zeros((n, mjm.nq))
    qpos[:, :3] = rng.uniform([-3, -3, 0.5], [3, 3, 2.0], (n, 3))  # in the air: no contacts
    quat = rng.normal(size=(n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    lo, hi = mjm.jnt_range[1:, 0], mjm.jnt_range[1:, 1]
    qpos[:, 7:] = rng.uniform(lo, hi, (n, 12))
    qvel = rng.uniform(-3, 3, (n, mjm.nv))
    # Round to float32 first: MuJoCo Warp holds float32, C MuJoCo then sees exactly the same state.
    return qpos.astype(np.float32).astype(np.float64), qvel.astype(np.float32).astype(np.float64)


def _warp_data(mjm, qpos, qvel):
    """MuJoCo Warp model and data with one of the given states per world, after forward()."""
    m = mjw.put_model(mjm)
    d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=len(qpos), nconmax=64, njmax=256)
    wp.copy(d.qpos, wp.array(qpos.astype(np.float32), dtype=float))
    wp.copy(d.qvel, wp.array(qvel.astype(np.float32), dtype=float))
    mjw.forward(m, d)
    return m, d


def _run_robot_state(mjm, d, n, max_speed=1e6, max_lin_speed=1e6):
    foot_body = wp.array([mjm.body(b).id for b in go2.FOOT_BODIES], dtype=int)
    z = wp.zeros
    out = {
        "base_pos": z(n, dtype=wp.vec3),
        "base_quat": z(n, dtype=wp.quat),
        "base_lin_vel": z(n, dtype=wp.vec3),
        "base_ang_vel": z(n, dtype=wp.vec3),
        "projected_gravity": z(n, dtype=wp.vec3),
        "heading": z(n, dtype=float),
        "joint_pos": z((n, 12), dtype=float),
        "joint_vel": z((n, 12), dtype=float),
        "foot_pos": z((n, 4), dtype=wp.vec3),
        "foot_vel": z((n, 4), dtype=wp.vec3),
        "foot_contact": wp.ones((n, 4), dtype=int),  # robot_state must clear these
        "base_contact": wp.ones(n, dtype=int),
        "leg_contact": wp.full(n, 255, dtype=int),
        "diverged": wp.full(n, 7, dtype=int),
    }
    robot_state(
        foot_body, max_speed, max_lin_speed, d.qpos, d.qvel, d.xpos, d.subtree_com, d.cvel, *out.values()
    )
    return out


def _mujoco_reference(mjm, qpos, qvel) -> dict[str, np.ndarray]:
    """The same quantities from C MuJoCo (float64), state by state."""
    mjd = mujoco.MjData(mjm)
    base = mjm.body(go2.BASE_BODY).id
    feet = [mjm.body(b).id for b in go2.FOOT_BODIES]
    keys = ("base_pos", "quat_wxyz", "lin_local", "ang_local", "lin_rot", "gravity", "heading")
    ref = {k: [] for k in (*keys, "foot_pos", "foot_vel")}
    res = np.zeros(6)
    for q, v in zip(qpos, qvel, strict=True):
        mjd.qpos[:], mjd.qvel[:] = q, v
        mujoco.mj_forward(mjm, mjd)
        rot = mjd.xmat[base].reshape(3, 3)  # body-to-world
        ref["base_pos"].append(mjd.xpos[base].copy())
        ref["quat_wxyz"].append(mjd.xquat[base].copy())
        ref["lin_rot"].append(rot.T @ mjd.qvel[:3])
        # (rot; lin) at the base body origin (mjOBJ_XBODY: mjOBJ_BODY is at the inertial frame), base frame
        mujoco.mj_objectVelocity(mjm, mjd, mujoco.mjtObj.mjOBJ_XBODY, base, res, 1)
        ref["ang_local"].append(res[:3].copy())
        ref["lin_local"].append(res[3:].copy())
        ref["gravity"].append(rot.T @ np.array([0.0, 0.0, -1.0]))
        ref["heading"].append(np.arctan2(rot[1, 0], rot[0, 0]))
        ref["foot_pos"].append(mjd.xpos[feet].copy())
        vel = []
        for f in feet:
            mujoco.mj_objectVelocity(mjm, mjd, mujoco.mjtObj.mjOBJ_XBODY, f, res, 0)
            vel.append(res[3:].copy())
        ref["foot_vel"].append(vel)
    return {k: np.array(x) for k, x in ref.items()}


def test_robot_state_matches_mujoco(mjm, device):
    rng = np.random.default_rng(0)
    qpos, qvel = _random_states(mjm, rng, NWORLD)
    ref = _mujoco_reference(mjm, qpos, qvel)
    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        out = {k: a.numpy() for k, a in _run_robot_state(mjm, d, NWORLD).items()}
        cvel_lin = d.cvel.numpy()[:, [mjm.body(b).id for b in go2.FOOT_BODIES], 3:]
    tol = {"rtol": 1e-4, "atol": 1e-4}
    np.testing.assert_allclose(out["base_pos"], ref["base_pos"], **tol)
    # Warp (x, y, z, w) against MuJoCo (w, x, y, z), same sign (both are the normalised qpos quaternion)
    np.testing.assert_allclose(out["base_quat"], ref["quat_wxyz"][:, [1, 2, 3, 0]], **tol)
    np.testing.assert_allclose(out["base_lin_vel"], ref["lin_rot"], **tol)
    np.testing.assert_allclose(out["base_lin_vel"], ref["lin_local"], **tol)
    np.testing.assert_allclose(out["base_ang_vel"], ref["ang_local"], **tol)
    np.testing.assert_allclose(out["projected_gravity"], ref["gravity"], **tol)
    np.testing.assert_allclose(np.linalg.norm(out["projected_gravity"], axis=1), 1.0, atol=1e-5)
    dh = np.angle(np.exp(1j * (out["heading"] - ref["heading"])))  # modulo 2 pi
    np.testing.assert_allclose(dh, 0.0, atol=1e-4)
    np.testing.assert_array_equal(out["joint_pos"], qpos[:, 7:].astype(np.float32))
    np.testing.assert_array_equal(out["joint_vel"], qvel[:, 6:].astype(np.float32))
    np.testing.assert_allclose(out["foot_pos"], ref["foot_pos"], **tol)
    # The cvel-based foot velocity (transported from the subtree COM to the foot) against MuJoCo's
    # own object velocity at the foot body's origin, world frame. Feet move at up to ~10 m/s here.
    assert np.abs(ref["foot_vel"]).max() > 3.0
    np.testing.assert_allclose(out["foot_vel"], ref["foot_vel"], rtol=1e-4, atol=5e-4)
    assert np.abs(cvel_lin - ref["foot_vel"]).max() > 0.5  # cvel's own linear part is not it
    # cleared flags
    assert not out["foot_contact"].any() and not out["base_contact"].any()
    assert not out["leg_contact"].any() and not out["diverged"].any()


def test_diverged_flag_only_in_its_world(mjm, device):
    rng = np.random.default_rng(1)
    qpos, qvel = _random_states(mjm, rng, 4)
    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        v = d.qvel.numpy()
        v[2, 9] = np.nan
        p = d.qpos.numpy()
        p[3, 1] = np.inf
        wp.copy(d.qvel, wp.array(v, dtype=float))
        wp.copy(d.qpos, wp.array(p, dtype=float))
        out = _run_robot_state(mjm, d, 4)
        np.testing.assert_array_equal(out["diverged"].numpy(), [0, 0, 1, 1])


def test_speed_beyond_the_bound_marks_the_world_diverged(mjm, device):
    """Exploding contacts give huge finite velocities: a |qvel| entry above max_speed is flagged,
    one at it is not (the bound is inclusive)."""
    rng = np.random.default_rng(2)
    qpos, qvel = _random_states(mjm, rng, 4)
    qvel[1, 3] = 50.0  # at the bound: fine
    qvel[2, 0] = -50.5  # base linear velocity
    qvel[3, 14] = 1e7  # a joint
    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        out = _run_robot_state(mjm, d, 4, max_speed=50.0)
        np.testing.assert_array_equal(out["diverged"].numpy(), [0, 0, 1, 1])


def test_base_linear_speed_beyond_its_bound_marks_the_world_diverged(mjm, device):
    """The base's linear speed has its own, tighter bound (the norm of the free joint's linear
    velocity: 3-4-0 is 5 m/s), inclusive like the other."""
    rng = np.random.default_rng(3)
    qpos, qvel = _random_states(mjm, rng, 4)
    qvel[:, :3] = [[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 0.1], [0.0, 0.0, -5.2]]
    qvel[:, 3:] = np.clip(qvel[:, 3:], -20.0, 20.0)
    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        out = _run_robot_state(mjm, d, 4, max_speed=50.0, max_lin_speed=5.0)
        np.testing.assert_array_equal(out["diverged"].numpy(), [0, 0, 1, 1])


def _geom_roles(mjm) -> np.ndarray:
    """The env's role table, written out from the asset's names."""
    role = np.full(mjm.ngeom, -1, dtype=np.int32)
    for i, g in enumerate(go2.FOOT_GEOMS):
        role[mjm.geom(g).id] = i
    role[mjm.geom(go2.BASE_GEOM).id] = int(GEOM_ROLE_BASE)
    for k, g in enumerate(go2.LEG_COLLISION_GEOMS):
        role[mjm.geom(g).id] = int(GEOM_ROLE_LEG) + k
    return role


def _contact_states(mjm) -> tuple[np.ndarray, np.ndarray]:
    """Worlds with known contacts against the floor plane (q0 unless said):
    0: in the air; 1: standing, four feet down; 2: lying flat, base box and every leg geom in the
    floor; 3: rolled onto its left side, left thighs and calves down, base box too; 4: tipped nose
    down with folded legs (front feet, base and the front calves); 5: FL and RR lifted, the FR foot down."""
    q0 = go2.DEFAULT_JOINT_POS
    qpos = np.zeros((6, mjm.nq))
    qpos[:, 3] = 1.0
    qpos[:, 7:] = q0
    qpos[:, 2] = [1.0, go2.SPAWN_HEIGHT - 0.03, 0.04, 0.05, 0.15, go2.SPAWN_HEIGHT - 0.01]
    roll = -0.95 * np.pi / 2  # about x: +y goes down
    qpos[3, 3:7] = [np.cos(roll / 2), np.sin(roll / 2), 0, 0]
    pitch = 0.6  # about y: +x goes down
    qpos[4, 3:7] = [np.cos(pitch / 2), 0, np.sin(pitch / 2), 0]
    qpos[4, 7:] = np.tile([0.0, 1.5, -2.6], 4)
    qpos[5, 7:] = q0 + np.array([0, 0.3, -0.3, 0, 0, 0, 0, 0, 0, 0, 0.3, -0.3])
    return qpos.astype(np.float32).astype(np.float64), np.zeros((len(qpos), mjm.nv))


def _reference_flags(num_worlds, role, contacts):
    """(feet, base, leg) flags in numpy from (world, geom 0, geom 1, dist) contacts: a contact at
    dist <= 0 flags the larger role of its two geoms."""
    feet = np.zeros((num_worlds, 4), np.int32)
    base = np.zeros(num_worlds, np.int32)
    leg = np.zeros(num_worlds, np.int32)
    for w, g0, g1, dist in contacts:
        if dist > 0:
            continue
        r = max(role[g0], role[g1])
        if 0 <= r < 4:
            feet[w, r] = 1
        elif r == int(GEOM_ROLE_BASE):
            base[w] = 1
        elif r >= int(GEOM_ROLE_LEG):
            leg[w] |= 1 << (r - int(GEOM_ROLE_LEG))
    return feet, base, leg


def _mujoco_flags(mjm, qpos, role):
    """The reference flags of C MuJoCo's contacts in each state, and every contact's dist."""
    mjd = mujoco.MjData(mjm)
    contacts = []
    for w, q in enumerate(qpos):
        mjd.qpos[:] = q
        mujoco.mj_forward(mjm, mjd)
        contacts += [(w, c.geom[0], c.geom[1], c.dist) for c in mjd.contact[: mjd.ncon]]
    dist = np.array([c[3] for c in contacts])
    return (*_reference_flags(len(qpos), role, contacts), dist)


def _launch_contact_flags(role, nacon, d, out) -> None:
    """contact_flags on MuJoCo Warp data `d`'s contacts, the first nacon of them, into `out`."""
    contact_flags(
        wp.array(role, dtype=int),
        nacon,
        d.contact.dist,
        d.contact.geom,
        d.contact.worldid,
        out["foot_contact"],
        out["base_contact"],
        out["leg_contact"],
    )


def test_contact_flags_match_mujoco_contacts(mjm, device):
    role = _geom_roles(mjm)
    qpos, qvel = _contact_states(mjm)
    feet, base, leg, dist = _mujoco_flags(mjm, qpos, role)
    # the states are far from touching thresholds, and exercise every kind of flag
    assert np.all(np.abs(dist) > 1e-4)
    np.testing.assert_array_equal(
        feet, [[0, 0, 0, 0], [1, 1, 1, 1], [1, 1, 1, 1], [1, 0, 1, 0], [1, 1, 0, 0], [0, 1, 0, 0]]
    )
    np.testing.assert_array_equal(base, [0, 0, 1, 1, 1, 0])
    left = [go2.LEG_COLLISION_GEOMS.index(g) for g in ("FL_thigh", "FL_calf", "RL_thigh", "RL_calf")]
    front_calves = [go2.LEG_COLLISION_GEOMS.index(g) for g in ("FL_calf", "FR_calf")]
    np.testing.assert_array_equal(
        leg, [0, 0, 0xFF, sum(1 << k for k in left), sum(1 << k for k in front_calves), 0]
    )
    n = len(qpos)
    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        out = _run_robot_state(mjm, d, n)
        _launch_contact_flags(role, d.nacon, d, out)
        assert d.nacon.numpy()[0] > 0
        np.testing.assert_array_equal(out["foot_contact"].numpy(), feet)
        np.testing.assert_array_equal(out["base_contact"].numpy(), base)
        np.testing.assert_array_equal(out["leg_contact"].numpy(), leg)


def _margin_states(mjm) -> np.ndarray:
    """Two standing states, rolled 0.02 rad so the left feet sit ~7 mm above the right ones (the rear
    feet are ~1 cm higher than the front at q0): 0: the FR foot 2 mm into the floor, FL ~5 mm above
    it, the rear feet higher; 1: the same pose 6 mm lower, FL ~1 mm and FR 8 mm into the floor, RR
    still ~1.5 mm above it. Heights are set from C MuJoCo's kinematics (the FR sphere's bottom)."""
    roll = 0.02
    qpos = np.zeros((2, mjm.nq))
    qpos[:, 2] = 0.5
    qpos[:, 3:7] = [np.cos(roll / 2), np.sin(roll / 2), 0, 0]  # about x: +y (the left side) goes up
    qpos[:, 7:] = go2.DEFAULT_JOINT_POS
    mjd = mujoco.MjData(mjm)
    mjd.qpos[:] = qpos[0]
    mujoco.mj_kinematics(mjm, mjd)
    fr = mjm.geom("FR_foot").id
    qpos[:, 2] -= mjd.geom_xpos[fr, 2] - mjm.geom_size[fr, 0] + np.array([0.002, 0.008])
    return qpos.astype(np.float32).astype(np.float64)


def test_contact_inside_the_margin_is_not_a_touch(device):
    """MuJoCo reports a contact once two geoms are closer than their margin, with dist > 0 while they
    are still apart; the flags count a foot as touching only at dist <= 0. go2.xml's margins are all
    zero, so this copy widens the FL foot's to 1 cm: a foot hovering inside it must read 0, the same
    foot pressed into the floor 1, and the penetrating FR foot 1 in both."""
    mjm = mujoco.MjModel.from_xml_path(str(go2.GO2_XML))  # not the shared fixture: it is modified
    fl, fr = mjm.geom("FL_foot").id, mjm.geom("FR_foot").id
    floor = mjm.geom("floor").id
    mjm.geom_margin[fl] = 0.01
    role = _geom_roles(mjm)
    qpos = _margin_states(mjm)
    qvel = np.zeros((len(qpos), mjm.nv))
    # C MuJoCo: world 0 has the FL contact at its hover height, positive; world 1 has it negative
    mjd = mujoco.MjData(mjm)
    fl_dist = []
    for q in qpos:
        mjd.qpos[:] = q
        mujoco.mj_forward(mjm, mjd)
        bottom = mjd.geom_xpos[[fl, fr], 2] - mjm.geom_size[[fl, fr], 0]
        pairs = {tuple(sorted(c.geom)): c.dist for c in mjd.contact[: mjd.ncon]}
        assert pairs[(floor, fr)] < 0
        np.testing.assert_allclose([pairs[(floor, fl)], pairs[(floor, fr)]], bottom, atol=1e-6)
        fl_dist.append(pairs[(floor, fl)])
    assert 0.003 < fl_dist[0] < 0.008 and fl_dist[1] < -0.0005
    feet, _, _, _ = _mujoco_flags(mjm, qpos, role)
    np.testing.assert_array_equal(feet, [[0, 1, 0, 0], [1, 1, 0, 0]])
    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        out = _run_robot_state(mjm, d, len(qpos))
        _launch_contact_flags(role, d.nacon, d, out)
        # MuJoCo Warp's list holds the hovering contact too, so the kernel does meet a dist > 0 entry
        n = d.nacon.numpy()[0]
        geom, dist = np.sort(d.contact.geom.numpy()[:n], axis=1), d.contact.dist.numpy()[:n]
        hover = (d.contact.worldid.numpy()[:n] == 0) & (geom == sorted([floor, fl])).all(axis=1)
        assert hover.sum() == 1
        np.testing.assert_allclose(dist[hover], fl_dist[0], atol=1e-5)
        np.testing.assert_array_equal(out["foot_contact"].numpy(), feet)
        assert not out["base_contact"].numpy().any() and not out["leg_contact"].numpy().any()


def test_only_the_first_nacon_contacts_count(mjm, device):
    """The contact buffer holds naconmax entries of which only the first nacon are this step's; the
    rest are left over from earlier steps. Lowering nacon by hand puts real contacts past it in their
    place: the flags must be those of the first nacon entries alone (a numpy replay of the flag rule),
    not of the whole buffer, and nacon = 0 flags nothing."""
    role = _geom_roles(mjm)
    qpos, qvel = _contact_states(mjm)
    n = len(qpos)

    def replay(geom, dist, world):
        return _reference_flags(n, role, zip(world, geom[:, 0], geom[:, 1], dist, strict=True))

    with wp.ScopedDevice(device):
        _, d = _warp_data(mjm, qpos, qvel)
        total = int(d.nacon.numpy()[0])
        geom, dist, world = d.contact.geom.numpy(), d.contact.dist.numpy(), d.contact.worldid.numpy()
        full = replay(geom[:total], dist[:total], world[:total])
        for count in (0, total // 2):
            part = replay(geom[:count], dist[:count], world[:count])
            # the entries from count to total would raise flags the first count do not
            assert any((a != b).any() for a, b in zip(part, full, strict=True))
            out = _run_robot_state(mjm, d, n)
            _launch_contact_flags(role, wp.array([count], dtype=int), d, out)
            for got, want in zip(("foot_contact", "base_contact", "leg_contact"), part, strict=True):
                np.testing.assert_array_equal(out[got].numpy(), want)
