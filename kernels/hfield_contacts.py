"""A guard on MuJoCo Warp's sphere-heightfield contacts: the ones no geometry allows are rebuilt.

MuJoCo Warp (4.0.0) collides a geom with a heightfield prism by prism (each cell triangle extruded
down to the field's base) with GJK/EPA, and for a sphere whose centre is near or under the surface
it can return a contact metres deep (scripts/repro_mjw_hfield_depth.py; NOTES.md "spawn"). The
constraint solver then fires the foot out of the ground and the env diverges.

No prism can be that deep. Lifting the sphere by r + z_top - z_centre, with z_top the highest
heightfield sample under its footprint (the cells its xy disc touches, the same cells MuJoCo Warp
collides it with), puts it above every prism it touches; so the penetration depth against any of
them, the minimum translation that separates the two, is at most that lift. A contact deeper than
the lift (plus `tolerance`) is a fault, and since MuJoCo Warp writes the pair's deepest contact as
its contact 0 (geomcollisionid 0), a fault in any contact of a pair is a fault in contact 0. So:

- contact 0 of a faulty pair is replaced by the sphere's exact contact against the heightfield's
  surface (the two triangles per cell of kernels.heightfield): the nearest surface point q to the
  centre c; depth r - |c - q| with the centre above the surface, r + |c - q| below it; the normal
  along c - q (or q - c below), from the heightfield to the sphere as MuJoCo's frames point; the
  point midway between the two surfaces. A centre above the surface sees the same depth as C
  MuJoCo's deepest prism contact (the union of the prisms is the region under the surface, and
  its nearest boundary point is on a top triangle), which tests/test_hfield_contacts.py checks;
- the pair's other faulty contacts are switched off (their ContactType.CONSTRAINT bit cleared), so
  one rebuilt contact stands for them instead of copies of it;
- every other contact is left bit for bit as MuJoCo Warp wrote it.

It runs as MuJoCo Warp's `contactfilter` callback (end of collision, before the constraints are
built), so it is part of every mujoco_warp.step and of the env's CUDA graph. Only spheres are
guarded (the Go2's feet); capsule contacts are passed through unchanged. The field must be
unrotated (the project's terrain geom always is) and the guarded geoms need zero margin and gap.
"""

import warp as wp

from kernels.observations import HeightField

_CONSTRAINT = wp.constant(1)  # mujoco_warp.ContactType.CONSTRAINT
TOLERANCE = 1.0e-3
"""m by which a contact may exceed the deepest prism contact and still be left as it is: MuJoCo
Warp's EPA is that close to the exact depth where it does not fail (on the repro's random field,
10 of its 997 contacts lie 0.1-1 mm past it; the faulty ones 1 cm to 0.17 m)."""


@wp.func
def _closest_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """Point of triangle abc nearest to p (the Voronoi regions of its vertices, edges and face)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def _vertex(hfield: HeightField, r: int, c: int, dx: float, dy: float) -> wp.vec3:
    """Sample (row r, column c) of the field in its geom frame (origin at the field's centre)."""
    z = hfield.data[hfield.adr + r * hfield.ncol + c] * hfield.size[2]
    return wp.vec3(float(c) * dx - hfield.size[0], float(r) * dy - hfield.size[1], z)


@wp.func
def _down(p: wp.vec3, zb: float) -> wp.vec3:
    return wp.vec3(p[0], p[1], zb)


@wp.func
def _closer(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, best: wp.vec3) -> wp.vec3:
    """Whichever of `best` and the point of triangle abc nearest to p is nearer to p."""
    q = _closest_on_triangle(p, a, b, c)
    if wp.length_sq(p - q) < wp.length_sq(p - best):
        return q
    return best


@wp.func
def _side_distance(c: wp.vec3, p: wp.vec3, q: wp.vec3, inner: wp.vec3) -> float:
    """Distance in xy from c to the line pq, positive on the side of `inner` (a triangle's centre)."""
    t = wp.vec2(q[0] - p[0], q[1] - p[1])
    m = wp.normalize(wp.vec2(t[1], -t[0]))
    s = wp.dot(m, wp.vec2(inner[0] - p[0], inner[1] - p[1]))
    if s < 0.0:
        m = -m
    return wp.dot(m, wp.vec2(c[0] - p[0], c[1] - p[1]))


@wp.func
def _side_normal(p: wp.vec3, q: wp.vec3, inner: wp.vec3) -> wp.vec3:
    """Outward horizontal unit normal of the prism side over the edge pq."""
    t = wp.vec2(q[0] - p[0], q[1] - p[1])
    m = wp.normalize(wp.vec2(t[1], -t[0]))
    if wp.dot(m, wp.vec2(inner[0] - p[0], inner[1] - p[1])) > 0.0:
        m = -m
    return wp.vec3(m[0], m[1], 0.0)


@wp.func
def _sphere_prism(c: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, e: wp.vec3, zb: float) -> wp.vec4:
    """Penetration depth of a sphere into one prism (triangle abe extruded down to z = zb) and the
    unit direction that separates them, from the prism to the sphere, as (nx, ny, nz, depth).

    The prism is convex: with the centre inside, the depth is radius + the distance to the nearest
    face plane, along that face's outward normal; outside, it is radius - the distance to the
    prism's nearest point (negative: apart)."""
    inner = (a + b + e) / 3.0
    da = _side_distance(c, b, e, inner)
    db = _side_distance(c, e, a, inner)
    de = _side_distance(c, a, b, inner)
    up = wp.cross(b - a, e - a)
    if up[2] < 0.0:
        up = -up
    up = wp.normalize(up)
    top = (wp.dot(up, a) - wp.dot(up, c)) / up[2] + c[2]  # the top plane's z above c's xy
    if da >= 0.0 and db >= 0.0 and de >= 0.0 and c[2] <= top and c[2] >= zb:
        dist = (top - c[2]) * up[2]
        normal = up
        if da < dist:
            dist = da
            normal = _side_normal(b, e, inner)
        if db < dist:
            dist = db
            normal = _side_normal(e, a, inner)
        if de < dist:
            dist = de
            normal = _side_normal(a, b, inner)
        if c[2] - zb < dist:
            dist = c[2] - zb
            normal = wp.vec3(0.0, 0.0, -1.0)
        return wp.vec4(normal[0], normal[1], normal[2], radius + dist)
    # outside: the nearest point over the top, the bottom and the three sides (two triangles each)
    ab = _down(a, zb)
    bb = _down(b, zb)
    eb = _down(e, zb)
    q = _closest_on_triangle(c, a, b, e)
    q = _closer(c, ab, bb, eb, q)
    q = _closer(c, a, b, bb, q)
    q = _closer(c, a, bb, ab, q)
    q = _closer(c, b, e, eb, q)
    q = _closer(c, b, eb, bb, q)
    q = _closer(c, e, a, ab, q)
    q = _closer(c, e, ab, eb, q)
    dist = wp.length(c - q)
    normal = up
    if dist > 1.0e-9:
        normal = (c - q) / dist
    return wp.vec4(normal[0], normal[1], normal[2], radius - dist)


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
def _cell_range(x: float, half: float, radius: float, step: float, nsample: int) -> wp.vec2i:
    """First and last cell (of nsample - 1) that the interval x +- radius overlaps."""
    lo = int(wp.floor((x - radius + half) / step))
    hi = int(wp.floor((x + radius + half) / step))
    return wp.vec2i(wp.clamp(lo, 0, nsample - 2), wp.clamp(hi, 0, nsample - 2))


@wp.func
def deepest_prism_contact(hfield: HeightField, centre: wp.vec3, radius: float) -> wp.vec4:
    """C MuJoCo's deepest contact of a sphere (centre in the field's frame) against the field:
    the deepest of its contacts with the prisms of the cells under the sphere's xy disc, as
    (nx, ny, nz, depth), normal from the field to the sphere; depth <= 0: no contact."""
    dx = 2.0 * hfield.size[0] / float(hfield.ncol - 1)
    dy = 2.0 * hfield.size[1] / float(hfield.nrow - 1)
    cols = _cell_range(centre[0], hfield.size[0], radius, dx, hfield.ncol)
    rows = _cell_range(centre[1], hfield.size[1], radius, dy, hfield.nrow)
    zb = -hfield.size[3]
    best = wp.vec4(0.0, 0.0, 1.0, -1.0e10)
    for r in range(rows[0], rows[1] + 1):
        for c in range(cols[0], cols[1] + 1):
            p00 = _vertex(hfield, r, c, dx, dy)
            p10 = _vertex(hfield, r, c + 1, dx, dy)
            p01 = _vertex(hfield, r + 1, c, dx, dy)
            p11 = _vertex(hfield, r + 1, c + 1, dx, dy)
            lower = _sphere_prism(centre, radius, p00, p10, p11, zb)  # (r,c)-(r,c+1)-(r+1,c+1)
            if lower[3] > best[3]:
                best = lower
            upper = _sphere_prism(centre, radius, p00, p11, p01, zb)  # (r,c)-(r+1,c+1)-(r+1,c)
            if upper[3] > best[3]:
                best = upper
    return best


@wp.kernel
def _correct_sphere_contacts(
    # in
    hfield: HeightField,
    hfield_geom: int,
    sphere_radius: wp.array(dtype=float),
    tolerance: float,
    geom_xpos: wp.array2d(dtype=wp.vec3),
    nacon: wp.array(dtype=int),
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
    conid = wp.tid()
    if conid >= nacon[0]:
        return
    if not (contact_type[conid] & _CONSTRAINT):
        return
    g = contact_geom[conid]
    sphere = int(-1)
    if g[0] == hfield_geom:
        sphere = g[1]
    elif g[1] == hfield_geom:
        sphere = g[0]
    if sphere < 0:
        return
    radius = sphere_radius[sphere]
    if radius <= 0.0:
        return
    worldid = contact_worldid[conid]
    centre = geom_xpos[worldid, sphere] - hfield.pos  # the field's frame: unrotated, at its centre
    deepest = deepest_prism_contact(hfield, centre, radius)
    depth = deepest[3]
    if -contact_dist[conid] <= depth + tolerance:
        return
    wp.atomic_add(corrected_out, 0, 1)
    if contact_geomcollisionid[conid] != 0 or depth <= 0.0:
        contact_type[conid] = contact_type[conid] & ~_CONSTRAINT
        return
    normal = wp.vec3(deepest[0], deepest[1], deepest[2])
    contact_dist[conid] = -depth
    contact_pos[conid] = geom_xpos[worldid, sphere] - normal * (radius - 0.5 * depth)
    if g[0] != hfield_geom:  # frames point from geom[0] to geom[1]
        normal = -normal
    contact_frame[conid] = _contact_frame(normal)


def correct_hfield_contacts(
    hfield: HeightField,
    hfield_geom: int,
    sphere_radius: wp.array,
    tolerance: float,
    geom_xpos: wp.array,
    nacon: wp.array,
    contact_geom: wp.array,
    contact_worldid: wp.array,
    contact_geomcollisionid: wp.array,
    contact_dist: wp.array,
    contact_pos: wp.array,
    contact_frame: wp.array,
    contact_type: wp.array,
    corrected_out: wp.array,
):
    """Rebuild the sphere-heightfield contacts deeper than any prism allows, in place.

    Args:
      hfield: the terrain heightfield (unrotated geom).
      hfield_geom: its geom id.
      sphere_radius: (ngeom,) radius of each sphere geom to guard; 0 for every other geom.
      tolerance: m a contact may exceed the lift bound by before it counts as a fault.
      geom_xpos: MuJoCo Warp's (nworld, ngeom) geom positions (this step's kinematics).
      nacon: MuJoCo Warp's (1,) contact count.
      contact_geom, contact_worldid, contact_geomcollisionid: d.contact's geom pair, world and
        index of the contact within its pair (0: the pair's deepest).
      contact_dist, contact_pos, contact_frame, contact_type: d.contact's fields, rewritten for the
        faulty contacts only (see the module docstring).
      corrected_out: (1,) counter, incremented once per faulty contact (rebuilt or switched off).
    """
    wp.launch(
        _correct_sphere_contacts,
        dim=contact_dist.shape[0],
        inputs=[
            hfield,
            int(hfield_geom),
            sphere_radius,
            float(tolerance),
            geom_xpos,
            nacon,
            contact_geom,
            contact_worldid,
            contact_geomcollisionid,
        ],
        outputs=[contact_dist, contact_pos, contact_frame, contact_type, corrected_out],
    )
