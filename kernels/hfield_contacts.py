"""A guard on MuJoCo Warp's heightfield contacts: those deeper than the geometry allows are rebuilt.

MuJoCo, C and Warp alike, collides a geom with a heightfield prism by prism: each triangle of a
cell (two per cell, as kernels.heightfield reads them) extruded down to the field's base, a convex
prism, and one contact per touching prism at its penetration depth. MuJoCo Warp 4.0.0's GJK/EPA
often returns depths far past the true ones for a sphere or capsule near or under the surface:
0.1-0.2 m where C MuJoCo has 2.5 cm (scripts/repro_mjw_hfield_depth.py), metres on the terrain
grid (NOTES.md "spawn"). The constraint solver then fires the foot out of the ground and the env
diverges.

The guard computes, for every contact of a guarded geom (a sphere, or a capsule) with the field,
the exact contact C MuJoCo computes for the deepest prism under the geom's xy extent
(`deepest_prism_contact`, over kernels/prism_contacts.py's sphere- and capsule-prism contacts,
tested against C MuJoCo to 5e-6 m in tests/test_hfield_contacts.py). A contact deeper than that
by more than TOLERANCE is a fault. MuJoCo Warp writes a pair's deepest contact as its contact 0
(geomcollisionid 0), so a fault anywhere in a pair is a fault in its contact 0 too, and:

- contact 0 of a faulty pair becomes the deepest prism contact: its depth, its normal (from the
  field to the geom, as MuJoCo's frames point from geom[0] to geom[1]) and the point midway
  between the two surfaces;
- the pair's other faulty contacts are switched off (their ContactType.CONSTRAINT bit cleared),
  so one rebuilt contact stands for them instead of copies of it;
- every other contact is left bit for bit as MuJoCo Warp wrote it.

It runs as MuJoCo Warp's `contactfilter` callback (end of collision, before the constraints are
built), so it is part of every mujoco_warp.step and of the env's CUDA graph. The field must be
unrotated (the project's terrain geom always is), and the guarded geoms need zero margin and gap
(MuJoCo raises the prisms by the margin; the exact depths here assume none). Boxes (the Go2's
base) are passed through unchanged.
"""

import functools

import warp as wp

from kernels.observations import HeightField
from kernels.prism_contacts import PrismContact, capsule_prism, sphere_prism

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py

_CONSTRAINT = wp.constant(1)  # mujoco_warp.ContactType.CONSTRAINT
TOLERANCE = 1.0e-3
"""m by which a contact may exceed the deepest prism contact and still be left as it is. On
scripts/repro_mjw_hfield_depth.py's steep random field (400 sphere centres 3 mm under the surface)
half of MuJoCo Warp's 997 contacts are within 1e-8 m of it, 10 lie 0.1-1 mm past it, and 478
more than 1 mm (374 more than 1 cm, up to 0.17 m): the faults are far from EPA's rounding."""


@wp.func
def _sample_z(hfield: HeightField, r: int, c: int) -> float:
    """Height of sample (row r, column c) in the field's geom frame."""
    return hfield.data[hfield.adr + r * hfield.ncol + c] * hfield.size[2]


@wp.func
def _vertex(hfield: HeightField, r: int, c: int, dx: float, dy: float) -> wp.vec3:
    """Sample (row r, column c) of the field in its geom frame (origin at the field's centre)."""
    return wp.vec3(float(c) * dx - hfield.size[0], float(r) * dy - hfield.size[1], _sample_z(hfield, r, c))


@wp.func
def _contact_frame(n: wp.vec3) -> wp.mat33:
    """Rows: the normal n and two unit tangents completing a right-handed orthonormal frame."""
    a = wp.vec3(1.0, 0.0, 0.0)
    if wp.abs(n[0]) > 0.5:
        a = wp.vec3(0.0, 1.0, 0.0)
    t1 = wp.normalize(wp.cross(n, a))
    t2 = wp.cross(n, t1)
    return wp.mat33(n[0], n[1], n[2], t1[0], t1[1], t1[2], t2[0], t2[1], t2[2])


@wp.func
def _cell_prism(hfield: HeightField, r: int, c: int, t: int, dx: float, dy: float):
    """The top corners (a, b, e) of triangle t of cell (r, c): 0 is (r,c)-(r,c+1)-(r+1,c+1), 1 is
    (r,c)-(r+1,c+1)-(r+1,c) (the diagonal from (r, c) to (r+1, c+1), as kernels.heightfield reads
    the surface)."""
    a = _vertex(hfield, r, c, dx, dy)
    e = _vertex(hfield, r + 1, c + 1, dx, dy)
    if t == 0:
        return a, _vertex(hfield, r, c + 1, dx, dy), e
    return a, e, _vertex(hfield, r + 1, c, dx, dy)


@wp.func
def _cell_range(lo: float, hi: float, half: float, step: float, nsample: int) -> wp.vec2i:
    """First and last cell (of nsample - 1) that the interval [lo, hi] overlaps."""
    first = int(wp.floor((lo + half) / step))
    last = int(wp.floor((hi + half) / step))
    return wp.vec2i(wp.clamp(first, 0, nsample - 2), wp.clamp(last, 0, nsample - 2))


@wp.func
def _cells_under(hfield: HeightField, p0: wp.vec3, p1: wp.vec3, radius: float):
    """(dx, dy, lo, hi, rows, cols) of a capsule with axis p0p1 (a sphere: p0 == p1; in the field's
    frame): the cell size, the capsule's box, and the first and last row and column of the cells
    under it (clamped to the field)."""
    dx = 2.0 * hfield.size[0] / float(hfield.ncol - 1)
    dy = 2.0 * hfield.size[1] / float(hfield.nrow - 1)
    lo = wp.min(p0, p1) - wp.vec3(radius)
    hi = wp.max(p0, p1) + wp.vec3(radius)
    cols = _cell_range(lo[0], hi[0], hfield.size[0], dx, hfield.ncol)
    rows = _cell_range(lo[1], hi[1], hfield.size[1], dy, hfield.nrow)
    return dx, dy, lo, hi, rows, cols


@wp.func
def _prism_contact(
    p0: wp.vec3, p1: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, e: wp.vec3, zb: float
) -> PrismContact:
    """The contact of the capsule p0p1 (a sphere: p0 == p1) with the prism abe down to zb."""
    if wp.length_sq(p1 - p0) == 0.0:
        return sphere_prism(p0, radius, a, b, e, zb)
    return capsule_prism(p0, p1, radius, a, b, e, zb)


@wp.func
def deepest_prism_contact(hfield: HeightField, p0: wp.vec3, p1: wp.vec3, radius: float) -> PrismContact:
    """C MuJoCo's deepest contact of a capsule with axis p0p1 (a sphere: p0 == p1; in the field's
    frame) against the field: the deepest of its contacts with the prisms of the cells under its
    xy extent; depth <= 0: no contact."""
    dx, dy, _lo, _hi, rows, cols = _cells_under(hfield, p0, p1, radius)
    zb = -hfield.size[3]
    best = PrismContact()
    best.normal = wp.vec3(0.0, 0.0, 1.0)
    best.depth = -1.0e10
    best.point = p0
    for r in range(rows[0], rows[1] + 1):
        for c in range(cols[0], cols[1] + 1):
            for t in range(2):
                a, b, e = _cell_prism(hfield, r, c, t, dx, dy)
                contact = _prism_contact(p0, p1, radius, a, b, e, zb)
                if contact.depth > best.depth:
                    best = contact
    return best


@wp.func
def _prism_under(hfield: HeightField, q: wp.vec3):
    """The corners (a, b, e) of the prism under the point q (its triangle's top vertices)."""
    dx = 2.0 * hfield.size[0] / float(hfield.ncol - 1)
    dy = 2.0 * hfield.size[1] / float(hfield.nrow - 1)
    u = wp.clamp((q[0] + hfield.size[0]) / dx, 0.0, float(hfield.ncol - 1))
    v = wp.clamp((q[1] + hfield.size[1]) / dy, 0.0, float(hfield.nrow - 1))
    c = wp.min(int(wp.floor(u)), hfield.ncol - 2)
    r = wp.min(int(wp.floor(v)), hfield.nrow - 2)
    return _cell_prism(hfield, r, c, wp.where(u - float(c) < v - float(r), 1, 0), dx, dy)


@wp.func
def _depth_under(hfield: HeightField, q: wp.vec3, p0: wp.vec3, p1: wp.vec3, radius: float) -> float:
    """Depth of the capsule p0p1 (a sphere: p0 == p1) into the one prism under the point q: a
    lower bound of the deepest prism contact, cheap enough to clear sound contacts without the
    full search."""
    a, b, e = _prism_under(hfield, q)
    return _prism_contact(p0, p1, radius, a, b, e, -hfield.size[3]).depth


@wp.func
def _geom_axis(
    hfield: HeightField,
    guard_size: wp.array(dtype=wp.vec2),
    geom_xpos: wp.array2d(dtype=wp.vec3),
    geom_xmat: wp.array2d(dtype=wp.mat33),
    worldid: int,
    g: int,
):
    """(p0, p1, radius): the axis ends of sphere or capsule geom g (guard_size: radius,
    half-length along its local z) in the field's frame (unrotated, at its centre)."""
    size = guard_size[g]
    centre = geom_xpos[worldid, g] - hfield.pos
    rot = geom_xmat[worldid, g]
    half = wp.vec3(rot[0, 2], rot[1, 2], rot[2, 2]) * size[1]
    return centre - half, centre + half, size[0]


@wp.func
def _guarded_axis(
    hfield: HeightField,
    hfield_geom: int,
    guard_size: wp.array(dtype=wp.vec2),
    geom_xpos: wp.array2d(dtype=wp.vec3),
    geom_xmat: wp.array2d(dtype=wp.mat33),
    g: wp.vec2i,
    worldid: int,
):
    """(robot geom, axis ends p0 and p1 in the field's frame, radius) of a contact between geoms g;
    radius 0: not a guarded geom's contact with the field."""
    other = int(-1)
    if g[0] == hfield_geom:
        other = g[1]
    elif g[1] == hfield_geom:
        other = g[0]
    radius = float(0.0)
    p0 = wp.vec3()
    p1 = wp.vec3()
    if other >= 0:
        p0, p1, radius = _geom_axis(hfield, guard_size, geom_xpos, geom_xmat, worldid, other)
    return other, p0, p1, radius


@functools.cache
def _screen_kernel(capsules: bool) -> wp.Kernel:
    """The screen of the spheres' contacts or of the capsules', each its own kernel: compiled with
    both, every thread was allocated the capsule path's registers (252 on sm_90; spheres alone
    need far fewer) and a warp of foot contacts waited for the legs among it."""

    def _screen(
        # in
        hfield: HeightField,
        hfield_geom: int,
        guard_size: wp.array(dtype=wp.vec2),
        tolerance: float,
        geom_xpos: wp.array2d(dtype=wp.vec3),
        geom_xmat: wp.array2d(dtype=wp.mat33),
        nacon: wp.array(dtype=int),
        contact_geom: wp.array(dtype=wp.vec2i),
        contact_worldid: wp.array(dtype=int),
        contact_dist: wp.array(dtype=float),
        contact_type: wp.array(dtype=int),
        # out
        suspects_out: wp.array(dtype=int),
        nsuspect_out: wp.array(dtype=int),
    ):
        conid = wp.tid()
        if conid >= nacon[0]:
            return
        if not (contact_type[conid] & _CONSTRAINT):
            return
        other, p0, p1, radius = _guarded_axis(
            hfield, hfield_geom, guard_size, geom_xpos, geom_xmat, contact_geom[conid], contact_worldid[conid]
        )
        if radius <= 0.0 or (guard_size[other][1] > 0.0) != wp.static(capsules):
            return
        # no deeper than a prism under the geom (<= the deepest): sound, the same verdict as the search
        zb = -hfield.size[3]
        a, b, e = _prism_under(hfield, p0)
        bound = float(0.0)
        if wp.static(capsules):
            bound = capsule_prism(p0, p1, radius, a, b, e, zb).depth
            a, b, e = _prism_under(hfield, p1)
            bound = wp.max(bound, capsule_prism(p0, p1, radius, a, b, e, zb).depth)
        else:
            bound = sphere_prism(p0, radius, a, b, e, zb).depth
        if -contact_dist[conid] <= bound + tolerance:
            return
        suspects_out[wp.atomic_add(nsuspect_out, 0, 1)] = conid

    return wp.kernel(
        _screen,
        name="_screen_capsule_contacts" if capsules else "_screen_sphere_contacts",
        module="unique",
        enable_backward=False,
    )


@wp.kernel
def _correct_suspects(
    # in
    hfield: HeightField,
    hfield_geom: int,
    guard_size: wp.array(dtype=wp.vec2),
    tolerance: float,
    geom_xpos: wp.array2d(dtype=wp.vec3),
    geom_xmat: wp.array2d(dtype=wp.mat33),
    suspects: wp.array(dtype=int),
    nsuspect: wp.array(dtype=int),
    contact_geom: wp.array(dtype=wp.vec2i),
    contact_worldid: wp.array(dtype=int),
    contact_geomcollisionid: wp.array(dtype=int),
    # in-out
    contact_dist: wp.array(dtype=float),
    contact_pos: wp.array(dtype=wp.vec3),
    contact_frame: wp.array(dtype=wp.mat33),
    contact_type: wp.array(dtype=int),
    # out
    corrected_out: wp.array(dtype=int),
):
    k = wp.tid()
    if k >= nsuspect[0]:
        return
    conid = suspects[k]
    g = contact_geom[conid]
    _other, p0, p1, radius = _guarded_axis(
        hfield, hfield_geom, guard_size, geom_xpos, geom_xmat, g, contact_worldid[conid]
    )
    deepest = deepest_prism_contact(hfield, p0, p1, radius)
    depth = deepest.depth
    if -contact_dist[conid] <= depth + tolerance:
        return
    wp.atomic_add(corrected_out, 0, 1)
    if contact_geomcollisionid[conid] != 0 or depth <= 0.0:
        contact_type[conid] = contact_type[conid] & ~_CONSTRAINT
        return
    normal = deepest.normal
    contact_dist[conid] = -depth
    contact_pos[conid] = deepest.point + hfield.pos - normal * (radius - 0.5 * depth)
    if g[0] != hfield_geom:  # frames point from geom[0] to geom[1]
        normal = -normal
    contact_frame[conid] = _contact_frame(normal)


def correct_hfield_contacts(
    hfield: HeightField,
    hfield_geom: int,
    guard_size: wp.array,
    tolerance: float,
    geom_xpos: wp.array,
    geom_xmat: wp.array,
    nacon: wp.array,
    contact_geom: wp.array,
    contact_worldid: wp.array,
    contact_geomcollisionid: wp.array,
    contact_dist: wp.array,
    contact_pos: wp.array,
    contact_frame: wp.array,
    contact_type: wp.array,
    suspects: wp.array,
    nsuspect: wp.array,
    corrected_out: wp.array,
):
    """Rebuild the heightfield contacts of spheres and capsules that are deeper than any prism
    allows, in place.

    Three launches: every contact is screened against the prism under its geom (a lower bound of
    the deepest prism contact, enough to clear almost all of them), the spheres' and the capsules'
    in their own kernels, and the suspects, queued densely, get the full search. In one launch a
    warp of 32 contact threads waits for its slowest: at ~4 % suspects, 42-46 % of the warps ran a
    search (scripts/probe_guard_search.py); queued, a warp's threads all search.

    Args:
      hfield: the terrain heightfield (unrotated geom).
      hfield_geom: its geom id.
      guard_size: (ngeom,) wp.vec2 (radius, half-length) of each guarded geom: a sphere (half-length
        0) or a capsule along its local z; radius 0 for every other geom.
      tolerance: m a contact may exceed the deepest prism contact by before it counts as a fault.
      geom_xpos, geom_xmat: MuJoCo Warp's (nworld, ngeom) geom poses (this step's kinematics).
      nacon: MuJoCo Warp's (1,) contact count.
      contact_geom, contact_worldid, contact_geomcollisionid: d.contact's geom pair, world and
        index of the contact within its pair (0: the pair's deepest).
      contact_dist, contact_pos, contact_frame, contact_type: d.contact's fields, rewritten for the
        faulty contacts only (see the module docstring).
      suspects, nsuspect: scratch, (len(contact_dist),) and (1,) int: the queue of contacts for the
        full search and its length.
      corrected_out: (1,) counter, incremented once per faulty contact (rebuilt or switched off).
    """
    capacity = contact_dist.shape[0]
    if suspects.shape[0] < capacity or nsuspect.shape[0] != 1:
        raise ValueError(
            f"correct_hfield_contacts: suspects needs >= {capacity} entries and nsuspect 1 "
            f"(got {suspects.shape[0]} and {nsuspect.shape[0]})"
        )
    pose = [hfield, int(hfield_geom), guard_size, float(tolerance), geom_xpos, geom_xmat]
    nsuspect.zero_()
    for capsules in (False, True):
        wp.launch(
            _screen_kernel(capsules),
            dim=capacity,
            inputs=[*pose, nacon, contact_geom, contact_worldid, contact_dist, contact_type],
            outputs=[suspects, nsuspect],
        )
    wp.launch(
        _correct_suspects,
        dim=capacity,
        inputs=[*pose, suspects, nsuspect, contact_geom, contact_worldid, contact_geomcollisionid],
        outputs=[contact_dist, contact_pos, contact_frame, contact_type, corrected_out],
    )
