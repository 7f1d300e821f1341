"""kernels/hfield_collision.py against C MuJoCo (the contact set of a sphere or capsule with the
field, the dynamics of dropped balls) and against MuJoCo Warp (the contact parameters, each world's
randomised friction included), on the scenes of tests/test_hfield_contacts.py."""

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import torch
import warp as wp

from gimwarp.config import replace
from gimwarp.env import Go2Env
from kernels import hfield_collision as hcol
from kernels.observations import HeightField
from tests.test_env import quiet_flat_cfg
from tests.test_hfield_contacts import (
    HALF,
    RADIUS,
    TOP,
    _capsule_states,
    _hfield,
    _scene,
    _states,
    drops,
    mjw_drop_deepest,
)

_FIELDS = ("worldid", "geomcollisionid", "geom", "dist", "pos", "frame")
_PARAMS = ("type", "dim", "friction", "solref", "solreffriction", "solimp", "includemargin")


def _project_model(m: mujoco.MjModel, reject: bool = True) -> mjw.Model:
    """MuJoCo Warp's model of the scene with the ball out of its collision and collided by
    hfield_collision in the contactfilter callback instead; `reject` False: blocks of infinite
    height, so that no geom is cleared by block_max_heights."""
    ball = m.geom("ball").id
    saved = m.geom_contype[ball], m.geom_conaffinity[ball]
    m.geom_contype[ball] = m.geom_conaffinity[ball] = 0
    mm = mjw.put_model(m)
    m.geom_contype[ball], m.geom_conaffinity[ball] = saved
    size = np.zeros((m.ngeom, 2), np.float32)
    capsule = m.geom_type[ball] == mujoco.mjtGeom.mjGEOM_CAPSULE
    size[ball] = m.geom_size[ball, 0], m.geom_size[ball, 1] if capsule else 0.0
    size, hf = wp.array(size, dtype=wp.vec2), _hfield(m, mm.hfield_data)
    ball, none = wp.array([ball], dtype=int), wp.zeros(0, dtype=int)
    spheres, capsules = (none, ball) if capsule else (ball, none)
    top = hcol.block_max_heights(hf)
    if not reject:
        top.fill_(float("inf"))
    mm.callback.contactfilter = lambda _, d_: hcol.collide_hfield(_, d_, hf, top, 0, spheres, capsules, size)
    return mm


def _project_contacts(m: mujoco.MjModel, qpos: np.ndarray, reject: bool = True) -> dict:
    mm = _project_model(m, reject)
    d = mjw.put_data(m, mujoco.MjData(m), nworld=len(qpos), nconmax=16 * len(qpos), njmax=64)
    d.qpos.assign(qpos.astype(np.float32))
    mjw.forward(mm, d)
    n = int(d.nacon.numpy()[0])
    return {k: getattr(d.contact, k).numpy()[:n] for k in _FIELDS + _PARAMS}


def _first_per_world(c: dict) -> dict:
    """Each world's contact 0, by world."""
    first = np.flatnonzero(c["geomcollisionid"] == 0)
    first = first[np.argsort(c["worldid"][first])]
    return {k: v[first] for k, v in c.items()}


@pytest.mark.parametrize(
    ("top", "below", "capsule"),
    [
        (0.005, -0.01, False),  # gentle field, the ball 1.2 cm in
        (0.005, 0.01, False),  # its centre 1 cm under the surface: contacts on the prisms' sides
        (TOP, 0.005, False),  # steep field
        (TOP, 0.003, True),
        (0.02, -0.01, True),
    ],
)
def test_contacts_are_c_mujocos(top, below, capsule):
    """Per world: C MuJoCo's contacts (one per touching prism), or its MAX_PAIR_CONTACTS deepest,
    deepest first; depths to 2e-6 m, points to 3e-4 m, normals to 2e-4."""
    m, heights = _scene(top, half=HALF if capsule else 0.0)
    qpos = _capsule_states(heights, below, 60)[0] if capsule else _states(heights, below, 60)
    ours = _project_contacts(m, qpos)
    d = mujoco.MjData(m)
    more = 0
    for w, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        order = np.argsort(d.contact.dist[: d.ncon], kind="stable")[: hcol.MAX_PAIR_CONTACTS]
        more += d.ncon > hcol.MAX_PAIR_CONTACTS
        sel = ours["worldid"] == w
        k = np.argsort(ours["geomcollisionid"][sel])
        assert ours["geomcollisionid"][sel][k].tolist() == list(range(len(order)))
        np.testing.assert_allclose(ours["dist"][sel][k], d.contact.dist[order], atol=2e-6)
        np.testing.assert_allclose(ours["pos"][sel][k], d.contact.pos[order], atol=3e-4)
        np.testing.assert_allclose(ours["frame"][sel][k][:, 0], d.contact.frame[order, :3], atol=2e-4)
        assert (ours["geom"][sel] == [0, 1]).all()
    assert more > 0  # the cap is exercised


def test_block_max_heights_are_numpys():
    """Each block's highest sample (scaled as the prisms' tops), its boundary row and column
    included, on a field of uneven sample counts behind another field's data."""
    rng = np.random.default_rng(3)
    nrow, ncol, adr = 21, 30, 7
    data = rng.uniform(-1.0, 1.0, adr + nrow * ncol).astype(np.float32)
    hf = HeightField()
    hf.data, hf.adr, hf.nrow, hf.ncol = wp.array(data), adr, nrow, ncol
    hf.size, hf.pos = wp.vec4(1.5, 1.0, 0.3, 0.1), wp.vec3(0.0, 0.0, 0.0)
    got = hcol.block_max_heights(hf).numpy()
    z = data[adr:].reshape(nrow, ncol) * np.float32(0.3)
    b = hcol.BLOCK_CELLS
    want = np.array(
        [
            [z[i * b : (i + 1) * b + 1, j * b : (j + 1) * b + 1].max() for j in range(-(-(ncol - 1) // b))]
            for i in range(-(-(nrow - 1) // b))
        ]
    )
    assert got.shape == want.shape == (3, 4)
    np.testing.assert_array_equal(got, want)
    # into an array allocated beforehand (the env's, made before its kernels compile)
    assert hcol.block_max_shape(hf) == (3, 4)
    out = wp.zeros((3, 4), dtype=float)
    assert hcol.block_max_heights(hf, out=out) is out
    np.testing.assert_array_equal(out.numpy(), want)
    with pytest.raises(ValueError, match=r"out has shape \(4, 3\), the field's blocks \(3, 4\)"):
        hcol.block_max_heights(hf, out=wp.zeros((4, 3), dtype=float))


@pytest.mark.parametrize("capsule", [False, True])
def test_block_reject_changes_no_contact(capsule):
    """Geoms cleared by the blocks' heights are the ones no prism touches: the same contacts, bit
    for bit, as without the blocks, on states touching the field and states 0.3 m above it."""
    m, heights = _scene(TOP, half=HALF if capsule else 0.0)
    if capsule:
        qpos = np.concatenate([_capsule_states(heights, b, 30)[0] for b in (0.003, -0.3)])
    else:
        qpos = np.concatenate([_states(heights, b, 30) for b in (0.005, -0.3)])
    # the states above are all cleared by the blocks (their lowest point over every block's top)
    assert hcol.block_max_heights(_hfield(m, wp.array(m.hfield_data))).numpy().max() < 0.3 - RADIUS
    blocks, full = _project_contacts(m, qpos), _project_contacts(m, qpos, reject=False)
    order = [np.lexsort((c["geomcollisionid"], c["worldid"])) for c in (blocks, full)]
    for k in _FIELDS + _PARAMS:
        np.testing.assert_array_equal(blocks[k][order[0]], full[k][order[1]])
    assert set(blocks["worldid"]) <= set(range(30)) and len(set(blocks["worldid"])) > 20


def test_contact_parameters_are_mujoco_warps():
    """Gentle field (MuJoCo Warp's own contacts sound there): the same solver parameters, type and
    condim as MuJoCo Warp writes, per pair."""
    m, heights = _scene(0.005)
    m.geom_friction[1] = (1.3, 0.02, 0.001)  # the ball's: mixed with the field's (0.8 ...) by max
    m.geom_solref[1] = (0.03, 1.5)
    m.geom_solmix[1] = 3.0  # solref / solimp mixed 3 : 1
    qpos = _states(heights, -0.01, 40)
    mm = mjw.put_model(m)
    d = mjw.put_data(m, mujoco.MjData(m), nworld=len(qpos), nconmax=16 * len(qpos), njmax=64)
    d.qpos.assign(qpos.astype(np.float32))
    mjw.forward(mm, d)
    n = int(d.nacon.numpy()[0])
    theirs = _first_per_world({k: getattr(d.contact, k).numpy()[:n] for k in _FIELDS + _PARAMS})
    ours = _first_per_world(_project_contacts(m, qpos))
    assert ours["worldid"].tolist() == theirs["worldid"].tolist() == list(range(len(qpos)))
    for k in _PARAMS:
        np.testing.assert_array_equal(ours[k], theirs[k], err_msg=k)
    np.testing.assert_allclose(ours["dist"], theirs["dist"], atol=2e-6)


def _env(num_envs: int, project: bool) -> Go2Env:
    """Randomised robots (friction, payload, COM, gains) at rest on flat ground (a heightfield)."""
    cfg = replace(quiet_flat_cfg(num_envs, nominal=False), **{"sim.project_hfield_collision": project})
    return Go2Env(cfg, device="cpu")


def _pair_params(env: Go2Env) -> dict:
    """{(world, robot geom): (friction, solref, solimp, dim)} of each terrain pair's contact 0."""
    c, n = env.d.contact, int(env.d.nacon.numpy()[0])
    geom, world, k = c.geom.numpy()[:n], c.worldid.numpy()[:n], c.geomcollisionid.numpy()[:n]
    rows = zip(
        c.friction.numpy()[:n], c.solref.numpy()[:n], c.solimp.numpy()[:n], c.dim.numpy()[:n], strict=True
    )
    return {
        (int(w), int(g[1])): tuple(np.concatenate([np.ravel(x) for x in row]))
        for w, g, i, row in zip(world, geom, k, rows, strict=True)
        if i == 0 and g[0] == env.scene.terrain_geom
    }


def test_env_contacts_carry_each_worlds_friction():
    """8 randomised robots standing for 20 steps: every foot and leg contact
    with the terrain comes from hfield_collision (MuJoCo Warp makes none for those geoms), and
    each pair's parameters, its world's randomised friction included, are those MuJoCo Warp gives
    the same pair in the guarded env of the same seed."""
    params = {}
    for project in (False, True):
        env = _env(8, project)
        zero = torch.zeros((env.num_envs, 12))
        for _ in range(20):
            env.step(zero)
        params[project] = _pair_params(env)
    n = int(env.d.nacon.numpy()[0])
    geom = env.d.contact.geom.numpy()[:n]
    mine = np.isin(geom[:, 1], env.project_collided) & (geom[:, 0] == env.scene.terrain_geom)
    assert mine.sum() >= 4 * env.num_envs  # every foot on the ground
    assert not np.isin(geom[~mine], env.project_collided).any()
    both = set(params[True]) & set(params[False])
    assert len(both) >= 4 * env.num_envs
    for pair in both:
        assert params[True][pair] == params[False][pair], pair
    assert len({params[True][p][0] for p in both}) > 1  # the worlds' frictions differ


def test_env_robot_stands_on_project_contacts():
    """A zero-action rollout on the project's contacts keeps the randomised robots up, at the
    heights the guarded MuJoCo Warp contacts give (same seed)."""
    heights = {}
    for project in (False, True):
        env = _env(8, project)
        zero = torch.zeros((env.num_envs, 12))
        done_any = torch.zeros(env.num_envs, dtype=torch.bool)
        for _ in range(100):
            _, _, done, _ = env.step(zero)
            done_any |= done.bool()
        assert not done_any.any(), project
        heights[project] = env.base_pos.numpy()[:, 2] - env.terrain_height.numpy()
    np.testing.assert_allclose(heights[True], heights[False], atol=0.01)


def test_dropped_balls_penetrate_like_c_mujoco():
    """The guard's drop test (tests/test_hfield_contacts.py `drops`: 4 kg balls of the foot's
    radius at 1.5 m/s onto the steep field): the deepest penetration of each drop on the project's
    contacts follows C MuJoCo's."""
    m, qpos, qvel, c_deepest = drops()
    deepest = mjw_drop_deepest(m, _project_model(m), qpos, qvel)
    pct = (50, 90, 99)
    np.testing.assert_allclose(np.percentile(deepest, pct), np.percentile(c_deepest, pct), atol=1e-3)
    assert (np.abs(deepest - c_deepest) < 5e-3).mean() >= 0.95
