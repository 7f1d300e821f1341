"""The Go2 MJCF against docs/GO2.md, and standing under the PD law in C MuJoCo and MuJoCo Warp."""

import itertools

import mujoco
import numpy as np
import pytest

from assets import go2

# Independent copy of docs/GO2.md's joint table: (lower, upper) per joint kind.
HIP = (-1.0472, 1.0472)
FRONT_THIGH = (-1.5708, 3.4907)
REAR_THIGH = (-0.5236, 4.5379)
CALF = (-2.7227, -0.83776)
EXPECTED_RANGES = [HIP, FRONT_THIGH, CALF] * 2 + [HIP, REAR_THIGH, CALF] * 2


@pytest.fixture(scope="module")
def mjm():
    return mujoco.MjModel.from_xml_path(str(go2.GO2_XML))


def test_counts_and_names(mjm):
    assert mjm.nbody == 1 + 1 + 4 * 4  # world, base, 4 x (hip, thigh, calf, foot)
    assert mjm.njnt == 13 and mjm.nq == 19 and mjm.nv == 18 and mjm.nu == 12
    assert mjm.joint(0).type == mujoco.mjtJoint.mjJNT_FREE
    names = tuple(mjm.joint(i).name for i in range(1, mjm.njnt))
    assert names == go2.JOINT_NAMES
    assert tuple(mjm.actuator(i).name for i in range(mjm.nu)) == go2.ACTUATOR_NAMES
    # actuator i drives joint i+1, so ctrl order == qpos[7:] order == policy order
    assert list(mjm.actuator_trnid[:, 0]) == list(range(1, 13))
    for i in range(1, mjm.njnt):
        assert mjm.jnt_qposadr[i] == 6 + i and mjm.jnt_dofadr[i] == 5 + i


def test_mass_ranges_and_actuation(mjm):
    assert mjm.body_subtreemass[mjm.body("base").id] == pytest.approx(15.0, abs=0.05)
    assert mjm.body_subtreemass[mjm.body("base").id] == pytest.approx(go2.TOTAL_MASS, abs=1e-6)
    np.testing.assert_allclose(mjm.jnt_range[1:], np.array(EXPECTED_RANGES), atol=1e-6)
    np.testing.assert_allclose(go2.JOINT_RANGES, mjm.jnt_range[1:], atol=1e-6)
    assert all(mjm.jnt_limited[1:])
    # torque motors: gear 1, no bias, ctrlrange = torque limits
    np.testing.assert_allclose(mjm.actuator_gear[:, 0], 1.0)
    np.testing.assert_allclose(mjm.actuator_biasprm, 0.0)
    np.testing.assert_allclose(mjm.actuator_ctrlrange[:, 1], go2.TORQUE_LIMITS)
    np.testing.assert_allclose(mjm.actuator_ctrlrange[:, 0], -go2.TORQUE_LIMITS)
    np.testing.assert_allclose(mjm.dof_armature[6:], 0.01)
    assert mjm.opt.timestep == pytest.approx(0.005)


def test_collision_geoms(mjm):
    for name in go2.FOOT_GEOMS:
        g = mjm.geom(name)
        assert g.type == mujoco.mjtGeom.mjGEOM_SPHERE and g.size[0] == pytest.approx(0.022)
    base = mjm.geom(go2.BASE_GEOM)
    assert base.type == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(base.size, [0.1881, 0.04675, 0.057])
    floor = mjm.geom("floor").id
    robot = [i for i in range(mjm.ngeom) if mjm.geom_bodyid[i] != 0]
    assert {mjm.geom(i).name for i in robot} == set(
        go2.FOOT_GEOMS + go2.LEG_COLLISION_GEOMS + (go2.BASE_GEOM,)
    )

    def collide(a, b):
        return bool(mjm.geom_contype[a] & mjm.geom_conaffinity[b]) or bool(
            mjm.geom_contype[b] & mjm.geom_conaffinity[a]
        )

    assert all(collide(g, floor) for g in robot)
    assert not any(collide(a, b) for a, b in itertools.combinations(robot, 2))
    assert all(mjm.geom_type[i] != mujoco.mjtGeom.mjGEOM_MESH for i in range(mjm.ngeom))


def _pd(q, qd):
    tau = go2.KP * (go2.DEFAULT_JOINT_POS - q) - go2.KD * qd
    return np.clip(tau, -go2.TORQUE_LIMITS, go2.TORQUE_LIMITS)


def _tilt_deg(quat):
    x, y = quat[1], quat[2]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def _stand_c_mujoco(mjm, steps):
    d = mujoco.MjData(mjm)
    mujoco.mj_resetDataKeyframe(mjm, d, mjm.key("home").id)
    heights = []
    for _ in range(steps):
        d.ctrl[:] = _pd(d.qpos[7:], d.qvel[6:])
        mujoco.mj_step(mjm, d)
        heights.append(d.qpos[2])
    return np.array(heights), d


def test_stands_in_c_mujoco(mjm):
    heights, d = _stand_c_mujoco(mjm, 1000)  # 5 s
    settled = heights[200:]  # after 1 s
    assert np.all(np.abs(settled - go2.NOMINAL_BASE_HEIGHT) < 0.01), (settled.min(), settled.max())
    assert _tilt_deg(d.qpos[3:7]) < 2.0
    assert np.abs(d.qvel).max() < 0.05  # at rest


def test_stands_in_mujoco_warp_and_agrees_with_c(mjm, device):
    from gimwarp.stand import StandingGo2

    sim = StandingGo2(num_envs=2, device=device)
    sim.run(policy_steps=50, decimation=4)  # 1 s
    h_warp_1s = sim.base_height()
    heights_c, _ = _stand_c_mujoco(mjm, 200)
    np.testing.assert_allclose(h_warp_1s, heights_c[-1], atol=0.005)
    sim.run(policy_steps=200, decimation=4)  # to 5 s
    assert np.all(np.abs(sim.base_height() - go2.NOMINAL_BASE_HEIGHT) < 0.01)
    assert np.all(sim.base_tilt_deg() < 2.0)
