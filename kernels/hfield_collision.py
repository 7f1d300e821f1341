"""The project's own heightfield narrowphase for spheres and capsules: C MuJoCo's prism contacts,
in closed form, instead of MuJoCo Warp's GJK/EPA.

MuJoCo Warp's `ccd_hfield_kernel` collides a geom with every heightfield prism under it by GJK/EPA
(45 % of the Go2's physics step on the grid at 4096 envs, H100 profile in NOTES.md), and 4.0.0's
depths are often far too deep (kernels/hfield_contacts.py). C MuJoCo (mjc_ConvexHField) makes one
contact per touching prism, a cell triangle extruded to the field's base. This module computes
those contacts exactly (kernels/prism_contacts.py: the sphere- and capsule-prism contacts, tested
against C MuJoCo to 5e-6 m) and writes a pair's MAX_PAIR_CONTACTS deepest, deepest first (its
geomcollisionid 0 is the deepest, as in MuJoCo Warp): with that many touching prisms or fewer, the
contact set is C MuJoCo's (tests/test_hfield_collision.py). MuJoCo Warp keeps up to 4 per pair as
well, chosen for spread by a heuristic whose 1 mm cut-offs flip on rounding where the contact
points lie in a plane normal to contact 0 (a sphere sunk between prisms); the deepest are stable.

Contact parameters (friction with each world's randomised value, solref, solimp, condim) come from
MuJoCo Warp's own `contact_material_params`, and the contacts are written by its `write_contact`
(the contact counter, the capacity check, the constraint flags), so that the constraint builder
gets what MuJoCo Warp would have written. Run as MuJoCo Warp's contactfilter callback (end of
collision) on pairs the model keeps out of MuJoCo Warp's collision (gimwarp/env_setup.py zeroes
their contype and conaffinity for put_model). Margin and gap must be 0 and the field unrotated.

The env's default (sim.project_hfield_collision): on an H100 at 4096 envs (gimwarp.bench, 100 env
steps, commit 299cb5b, NOTES.md "H100 figures, session 9") the env ran 430 K env steps/s on these
contacts against 352 K with MuJoCo Warp's guarded ones (and 512 K on its unguarded, faulty ones),
before the block reject below.
"""

import functools

import warp as wp
from mujoco_warp._src.collision_core import contact_material_params, write_contact
from mujoco_warp._src.types import vec5

from kernels.hfield_contacts import _cell_prism, _cells_under, _contact_frame, _geom_axis, _sample_z
from kernels.observations import HeightField
from kernels.prism_contacts import capsule_prism, sphere_prism

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

MAX_PAIR_CONTACTS = 4
"""Contacts written per (geom, field) pair: the deepest prism contacts (MuJoCo Warp's cap too)."""

BLOCK_CELLS = 8
"""Cells per side of a block of block_max_heights: a Go2 leg capsule's box spans at most 2 x 2
blocks of the grid's 0.05 m cells, so one to four loads clear a geom above the terrain."""

_depths = wp.types.vector(length=MAX_PAIR_CONTACTS, dtype=wp.float32)
_rows = wp.types.matrix(shape=(MAX_PAIR_CONTACTS, 3), dtype=wp.float32)


@wp.func
def _row3(m: _rows, i: int) -> wp.vec3:
    return wp.vec3(m[i, 0], m[i, 1], m[i, 2])


@wp.kernel
def _fill_block_max(hfield: HeightField, block: int, out: wp.array2d(dtype=float)):
    br, bc = wp.tid()
    top = float(-1.0e30)
    for r in range(br * block, wp.min((br + 1) * block, hfield.nrow - 1) + 1):
        for c in range(bc * block, wp.min((bc + 1) * block, hfield.ncol - 1) + 1):
            top = wp.max(top, _sample_z(hfield, r, c))
    out[br, bc] = top


@wp.func
def _blocks_top(block_max: wp.array2d(dtype=float), rows: wp.vec2i, cols: wp.vec2i) -> float:
    """The highest sample over the blocks holding cells rows x cols (block_max_heights)."""
    top = float(-1.0e30)
    for br in range(rows[0] // BLOCK_CELLS, rows[1] // BLOCK_CELLS + 1):
        for bc in range(cols[0] // BLOCK_CELLS, cols[1] // BLOCK_CELLS + 1):
            top = wp.max(top, block_max[br, bc])
    return top


def block_max_shape(hfield: HeightField) -> tuple[int, int]:
    """The (rows, cols) of blocks block_max_heights fills for this field."""
    return (hfield.nrow - 2) // BLOCK_CELLS + 1, (hfield.ncol - 2) // BLOCK_CELLS + 1


def block_max_heights(hfield: HeightField, out: wp.array | None = None) -> wp.array:
    """The field's highest sample (in its frame, as the prisms' tops) over each block of BLOCK_CELLS
    x BLOCK_CELLS cells, boundary samples included: block (i, j) covers cells i*B..(i+1)*B - 1 and
    so samples i*B..(i+1)*B. Static terrain: build once and pass to collide_hfield. out: an array of
    block_max_shape(hfield) to fill (allocated before the kernel runs, as the env does), else a new one.
    """
    shape = block_max_shape(hfield)
    if out is None:
        out = wp.empty(shape, dtype=float, device=hfield.data.device)
    elif tuple(out.shape) != shape:
        raise ValueError(f"block_max_heights: out has shape {tuple(out.shape)}, the field's blocks {shape}")
    wp.launch(_fill_block_max, dim=shape, inputs=[hfield, BLOCK_CELLS], outputs=[out], device=out.device)
    return out


@functools.cache
def _collide_kernel(capsules: bool) -> wp.Kernel:
    """The narrowphase of spheres (feet) or of capsules (legs), each its own kernel: compiled with
    both contact types, every thread was allocated the capsule path's registers (255 on sm_90,
    one 256-thread block per SM) and a warp of feet waited for the legs among it."""

    def _collide(
        # model
        hfield: HeightField,
        block_max: wp.array2d(dtype=float),
        hfield_geom: int,
        robot_geoms: wp.array(dtype=int),
        guard_size: wp.array(dtype=wp.vec2),
        geom_condim: wp.array(dtype=int),
        geom_priority: wp.array(dtype=int),
        geom_solmix: wp.array2d(dtype=float),
        geom_solref: wp.array2d(dtype=wp.vec2),
        geom_solimp: wp.array2d(dtype=vec5),
        geom_friction: wp.array2d(dtype=wp.vec3),
        geom_adhesion: wp.array2d(dtype=float),
        pair_dim: wp.array(dtype=int),
        pair_solref: wp.array2d(dtype=wp.vec2),
        pair_solreffriction: wp.array2d(dtype=wp.vec2),
        pair_solimp: wp.array2d(dtype=vec5),
        pair_adhesion: wp.array2d(dtype=float),
        pair_friction: wp.array2d(dtype=vec5),
        # data in
        naconmax: int,
        geom_xpos: wp.array2d(dtype=wp.vec3),
        geom_xmat: wp.array2d(dtype=wp.mat33),
        # data out
        contact_dist: wp.array(dtype=float),
        contact_pos: wp.array(dtype=wp.vec3),
        contact_frame: wp.array(dtype=wp.mat33),
        contact_includemargin: wp.array(dtype=float),
        contact_friction: wp.array(dtype=vec5),
        contact_solref: wp.array(dtype=wp.vec2),
        contact_solreffriction: wp.array(dtype=wp.vec2),
        contact_solimp: wp.array(dtype=vec5),
        contact_dim: wp.array(dtype=int),
        contact_geom: wp.array(dtype=wp.vec2i),
        contact_efc_address: wp.array2d(dtype=int),
        contact_worldid: wp.array(dtype=int),
        contact_type: wp.array(dtype=int),
        contact_geomcollisionid: wp.array(dtype=int),
        contact_adhesion: wp.array(dtype=float),
        nacon: wp.array(dtype=int),
    ):
        worldid, k = wp.tid()
        g = robot_geoms[k]
        p0, p1, radius = _geom_axis(hfield, guard_size, geom_xpos, geom_xmat, worldid, g)
        dx, dy, lo, hi, rows, cols = _cells_under(hfield, p0, p1, radius)
        if (
            hi[0] < -hfield.size[0]
            or lo[0] > hfield.size[0]
            or hi[1] < -hfield.size[1]
            or lo[1] > hfield.size[1]
        ):
            return
        # most geoms (every leg but a few, the feet in swing) are clear of the terrain: the blocks'
        # highest samples show it in one to four loads, where the prisms take 6 per cell
        if lo[2] > _blocks_top(block_max, rows, cols):
            return
        zb = -hfield.size[3]

        # the MAX_PAIR_CONTACTS deepest so far, deepest first (ties: the prism visited first)
        depths = _depths()
        points = _rows()
        normals = _rows()
        count = int(0)
        for r in range(rows[0], rows[1] + 1):
            for c in range(cols[0], cols[1] + 1):
                for t in range(2):
                    a, b, e = _cell_prism(hfield, r, c, t, dx, dy)
                    if lo[2] > wp.max(wp.max(a[2], b[2]), e[2]):
                        continue  # the geom is above the prism's top
                    if wp.static(capsules):
                        contact = capsule_prism(p0, p1, radius, a, b, e, zb)
                    else:
                        contact = sphere_prism(p0, radius, a, b, e, zb)
                    depth = contact.depth
                    if depth <= 0.0:
                        continue
                    if count == MAX_PAIR_CONTACTS and depth <= depths[MAX_PAIR_CONTACTS - 1]:
                        continue
                    # insertion: shift the shallower ones down by one
                    at = wp.min(count, MAX_PAIR_CONTACTS - 1)
                    while at > 0 and depths[at - 1] < depth:
                        depths[at] = depths[at - 1]
                        for j in range(3):
                            points[at, j] = points[at - 1, j]
                            normals[at, j] = normals[at - 1, j]
                        at -= 1
                    q = contact.point - contact.normal * (radius - 0.5 * depth)  # midway between surfaces
                    depths[at] = depth
                    for j in range(3):
                        points[at, j] = q[j]
                        normals[at, j] = contact.normal[j]
                    count = wp.min(count + 1, MAX_PAIR_CONTACTS)
        if count == 0:
            return

        geoms = wp.vec2i(hfield_geom, g)  # MuJoCo Warp's pair order (field type < sphere, capsule)
        pairid = wp.vec2i(-1, -1)  # no explicit <pair>, no collision sensor
        condim, friction, solref, solreffriction, solimp, adhesion = contact_material_params(
            geom_condim,
            geom_priority,
            geom_solmix,
            geom_solref,
            geom_solimp,
            geom_friction,
            geom_adhesion,
            pair_dim,
            pair_solref,
            pair_solreffriction,
            pair_solimp,
            pair_adhesion,
            pair_friction,
            geoms,
            -1,
            worldid,
        )

        for i in range(count):
            write_contact(
                naconmax,
                i,
                -depths[i],
                _row3(points, i) + hfield.pos,
                _contact_frame(_row3(normals, i)),
                0.0,
                0.0,
                condim,
                friction,
                solref,
                solreffriction,
                solimp,
                adhesion,
                geoms,
                pairid,
                worldid,
                contact_dist,
                contact_pos,
                contact_frame,
                contact_includemargin,
                contact_friction,
                contact_solref,
                contact_solreffriction,
                contact_solimp,
                contact_dim,
                contact_geom,
                contact_efc_address,
                contact_worldid,
                contact_type,
                contact_geomcollisionid,
                contact_adhesion,
                nacon,
            )

    return wp.kernel(
        _collide,
        name="_collide_capsules" if capsules else "_collide_spheres",
        module="unique",
        enable_backward=False,
    )


def collide_hfield(
    m,
    d,
    hfield: HeightField,
    block_max: wp.array,
    hfield_geom: int,
    spheres: wp.array,
    capsules: wp.array,
    guard_size: wp.array,
):
    """Append the contacts of the sphere geoms and of the capsule geoms (each (radius, half-length)
    in guard_size) with the heightfield geom to MuJoCo Warp's d.contact, one thread per (world,
    geom), spheres and capsules in their own launches.

    Args:
      m, d: the MuJoCo Warp model and data (after collision: call from m.callback.contactfilter).
      hfield: the terrain heightfield (unrotated geom, margin and gap 0).
      block_max: block_max_heights(hfield).
      hfield_geom: its geom id.
      spheres, capsules: (K,) geom ids of each type collided here (excluded from MuJoCo Warp's own
        collision); either may be empty.
      guard_size: (ngeom,) wp.vec2 (radius, half-length) per geom (half-length 0: a sphere).
    """
    c = d.contact
    for is_capsule, geoms in ((False, spheres), (True, capsules)):
        if geoms.shape[0] == 0:
            continue
        wp.launch(
            _collide_kernel(is_capsule),
            dim=(d.nworld, geoms.shape[0]),
            inputs=[
                hfield,
                block_max,
                int(hfield_geom),
                geoms,
                guard_size,
                m.geom_condim,
                m.geom_priority,
                m.geom_solmix,
                m.geom_solref,
                m.geom_solimp,
                m.geom_friction,
                m.geom_adhesion,
                m.pair_dim,
                m.pair_solref,
                m.pair_solreffriction,
                m.pair_solimp,
                m.pair_adhesion,
                m.pair_friction,
                d.naconmax,
                d.geom_xpos,
                d.geom_xmat,
            ],
            outputs=[
                c.dist,
                c.pos,
                c.frame,
                c.includemargin,
                c.friction,
                c.solref,
                c.solreffriction,
                c.solimp,
                c.dim,
                c.geom,
                c.efc_address,
                c.worldid,
                c.type,
                c.geomcollisionid,
                c.adhesion,
                d.nacon,
            ],
        )
