"""Contacts of a sphere or a capsule with one convex prism: a triangle extruded straight down to a
base plane, the piece MuJoCo collides a heightfield cell's triangle as (mjc_ConvexHField). Exact
geometry in float32, for kernels/hfield_contacts.py; tests/test_hfield_contacts.py checks it
against C MuJoCo's contacts.

A contact here is a PrismContact: the penetration depth (negative: apart by that much), the unit
normal from the prism to the geom (the direction that separates them) and the point of the geom's
core (sphere centre, capsule axis) it acts at.
"""

import warp as wp


@wp.func
def closest_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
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
def _down(p: wp.vec3, zb: float) -> wp.vec3:
    return wp.vec3(p[0], p[1], zb)


@wp.func
def _closer(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, best: wp.vec3) -> wp.vec3:
    """Whichever of `best` and the point of triangle abc nearest to p is nearer to p."""
    q = closest_on_triangle(p, a, b, c)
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


@wp.struct
class PrismContact:
    """A geom's contact with one prism: depth (negative: apart by that much), unit normal from
    the prism to the geom, and the point of the geom's core (sphere centre, capsule axis) it is at."""

    normal: wp.vec3
    depth: float
    point: wp.vec3


@wp.func
def _contact(normal: wp.vec3, depth: float, point: wp.vec3) -> PrismContact:
    out = PrismContact()
    out.normal = normal
    out.depth = depth
    out.point = point
    return out


@wp.func
def _closest_on_prism(c: wp.vec3, a: wp.vec3, b: wp.vec3, e: wp.vec3, zb: float) -> wp.vec3:
    """Point of the prism (triangle abe extruded down to z = zb) nearest to c, for c outside it:
    the nearest over its top, bottom and three sides (two triangles each)."""
    ab = _down(a, zb)
    bb = _down(b, zb)
    eb = _down(e, zb)
    q = closest_on_triangle(c, a, b, e)
    q = _closer(c, ab, bb, eb, q)
    q = _closer(c, a, b, bb, q)
    q = _closer(c, a, bb, ab, q)
    q = _closer(c, b, e, eb, q)
    q = _closer(c, b, eb, bb, q)
    q = _closer(c, e, a, ab, q)
    q = _closer(c, e, ab, eb, q)
    return q


@wp.func
def _top_normal(a: wp.vec3, b: wp.vec3, e: wp.vec3) -> wp.vec3:
    up = wp.cross(b - a, e - a)
    if up[2] < 0.0:
        up = -up
    return wp.normalize(up)


@wp.func
def sphere_prism(c: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, e: wp.vec3, zb: float) -> PrismContact:
    """A sphere's contact with one prism (triangle abe extruded down to z = zb).

    The prism is convex: with the centre inside, the depth is radius + the distance to the nearest
    face plane, along that face's outward normal; outside, it is radius - the distance to the
    prism's nearest point."""
    inner = (a + b + e) / 3.0
    da = _side_distance(c, b, e, inner)
    db = _side_distance(c, e, a, inner)
    de = _side_distance(c, a, b, inner)
    up = _top_normal(a, b, e)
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
        return _contact(normal, radius + dist, c)
    q = _closest_on_prism(c, a, b, e, zb)
    dist = wp.length(c - q)
    normal = up
    if dist > 1.0e-9:
        normal = (c - q) / dist
    return _contact(normal, radius - dist, c)


@wp.func
def _closest_segment_params(p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3) -> wp.vec2:
    """Parameters (s, t) in [0, 1] of the nearest points p0 + s (p1 - p0), q0 + t (q1 - q0) of two
    segments."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    if a <= 1.0e-12 and e <= 1.0e-12:
        return wp.vec2(0.0, 0.0)
    if a <= 1.0e-12:
        return wp.vec2(0.0, wp.clamp(f / e, 0.0, 1.0))
    c = wp.dot(d1, r)
    if e <= 1.0e-12:
        return wp.vec2(wp.clamp(-c / a, 0.0, 1.0), 0.0)
    b = wp.dot(d1, d2)
    denom = a * e - b * b
    if denom > 1.0e-12:
        s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = wp.clamp(-c / a, 0.0, 1.0)
    elif t > 1.0:
        t = 1.0
        s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.vec2(s, t)


@wp.func
def _nearer_edge(
    p0: wp.vec3, p1: wp.vec3, q0: wp.vec3, q1: wp.vec3, best: PrismContact, radius: float
) -> PrismContact:
    """`best`, or the segment p0p1's contact with the prism edge q0q1 if that is nearer."""
    st = _closest_segment_params(p0, p1, q0, q1)
    on_axis = p0 + (p1 - p0) * st[0]
    on_edge = q0 + (q1 - q0) * st[1]
    dist = wp.length(on_axis - on_edge)
    if radius - dist > best.depth and dist > 1.0e-9:
        return _contact((on_axis - on_edge) / dist, radius - dist, on_axis)
    return best


@wp.func
def _axis(k: int, u: wp.vec3, a: wp.vec3, b: wp.vec3, e: wp.vec3, inner: wp.vec3) -> wp.vec3:
    """Candidate separating axis k (0..11, not normalised; zero when degenerate) of a segment with
    direction u and a prism: its 5 face normals, then u x each distinct edge direction."""
    if k == 0:
        return _top_normal(a, b, e)
    if k == 1:
        return wp.vec3(0.0, 0.0, -1.0)
    if k == 2:
        return _side_normal(b, e, inner)
    if k == 3:
        return _side_normal(e, a, inner)
    if k == 4:
        return _side_normal(a, b, inner)
    if k == 5:
        return wp.cross(u, b - a)
    if k == 6:
        return wp.cross(u, e - b)
    if k == 7:
        return wp.cross(u, a - e)
    if k == 8:
        return wp.cross(u, wp.vec3(b[0] - a[0], b[1] - a[1], 0.0))
    if k == 9:
        return wp.cross(u, wp.vec3(e[0] - b[0], e[1] - b[1], 0.0))
    if k == 10:
        return wp.cross(u, wp.vec3(a[0] - e[0], a[1] - e[1], 0.0))
    return wp.cross(u, wp.vec3(0.0, 0.0, 1.0))


@wp.func
def _edge_start(k: int, a: wp.vec3, b: wp.vec3, e: wp.vec3, ab: wp.vec3, bb: wp.vec3, eb: wp.vec3) -> wp.vec3:
    """First end of the prism edge behind edge axis k (5..11 of _axis; 11: the vertical edge at a,
    one of three parallel ones, from which the caller picks)."""
    if k == 5 or k == 11:
        return a
    if k == 6:
        return b
    if k == 7:
        return e
    if k == 8:
        return ab
    if k == 9:
        return bb
    return eb


@wp.func
def _edge_end(k: int, a: wp.vec3, b: wp.vec3, e: wp.vec3, ab: wp.vec3, bb: wp.vec3, eb: wp.vec3) -> wp.vec3:
    if k == 5:
        return b
    if k == 6:
        return e
    if k == 7:
        return a
    if k == 8:
        return bb
    if k == 9:
        return eb
    if k == 10:
        return ab
    return ab  # k == 11: a down to ab


@wp.func
def capsule_prism(
    p0: wp.vec3, p1: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, e: wp.vec3, zb: float
) -> PrismContact:
    """A capsule's (axis p0p1) contact with one prism (triangle abe extruded down to z = zb).

    Axis and prism overlapping: the depth is radius + the axis's penetration depth, the smallest
    overlap over the separating axes of a segment and a convex polyhedron (the prism's face
    normals and the segment direction crossed with each prism edge), along that axis. Apart: radius
    - their distance, the nearest of the endpoints to the prism and of the axis to the 9 edges."""
    inner = (a + b + e) / 3.0
    ab = _down(a, zb)
    bb = _down(b, zb)
    eb = _down(e, zb)
    u = p1 - p0
    overlap = float(1.0e10)
    normal = wp.vec3(0.0, 0.0, 1.0)
    axis = int(0)
    apart = bool(False)
    for k in range(12):
        n = _axis(k, u, a, b, e, inner)
        size = wp.length(n)
        if size < 1.0e-9:
            continue
        n = n / size
        pmax = wp.max(wp.max(wp.dot(n, a), wp.dot(n, b)), wp.max(wp.dot(n, e), wp.dot(n, ab)))
        pmax = wp.max(pmax, wp.max(wp.dot(n, bb), wp.dot(n, eb)))
        pmin = wp.min(wp.min(wp.dot(n, a), wp.dot(n, b)), wp.min(wp.dot(n, e), wp.dot(n, ab)))
        pmin = wp.min(pmin, wp.min(wp.dot(n, bb), wp.dot(n, eb)))
        smin = wp.min(wp.dot(n, p0), wp.dot(n, p1))
        smax = wp.max(wp.dot(n, p0), wp.dot(n, p1))
        up = pmax - smin  # move the axis along +n by this to clear the prism
        down = smax - pmin  # or along -n by this
        if up < 0.0 or down < 0.0:
            apart = True
        if up < overlap:
            overlap = up
            normal = n
            axis = k
        if down < overlap:
            overlap = down
            normal = -n
            axis = k
    if not apart:
        # the contact sits at the axis's deepest point: against a face, the end deeper along the
        # normal (the middle when level with it); against an edge, the point nearest that edge
        d0 = wp.dot(normal, p0)
        d1 = wp.dot(normal, p1)
        point = (p0 + p1) * 0.5
        if d0 < d1 - 1.0e-6:
            point = p0
        elif d1 < d0 - 1.0e-6:
            point = p1
        if axis >= 5:
            q0 = _edge_start(axis, a, b, e, ab, bb, eb)
            q1 = _edge_end(axis, a, b, e, ab, bb, eb)
            if axis == 11:  # of the three vertical edges, the prism's extreme along the normal
                if wp.dot(normal, b) > wp.dot(normal, q0):
                    q0 = b
                    q1 = bb
                if wp.dot(normal, e) > wp.dot(normal, q0):
                    q0 = e
                    q1 = eb
            point = p0 + u * _closest_segment_params(p0, p1, q0, q1)[0]
        return _contact(normal, radius + overlap, point)
    best = _contact(wp.vec3(0.0, 0.0, 1.0), -1.0e10, p0)
    for j in range(2):
        c = p0
        if j == 1:
            c = p1
        q = _closest_on_prism(c, a, b, e, zb)
        dist = wp.length(c - q)
        if radius - dist > best.depth and dist > 1.0e-9:
            best = _contact((c - q) / dist, radius - dist, c)
    best = _nearer_edge(p0, p1, a, b, best, radius)
    best = _nearer_edge(p0, p1, b, e, best, radius)
    best = _nearer_edge(p0, p1, e, a, best, radius)
    best = _nearer_edge(p0, p1, ab, bb, best, radius)
    best = _nearer_edge(p0, p1, bb, eb, best, radius)
    best = _nearer_edge(p0, p1, eb, ab, best, radius)
    best = _nearer_edge(p0, p1, a, ab, best, radius)
    best = _nearer_edge(p0, p1, b, bb, best, radius)
    best = _nearer_edge(p0, p1, e, eb, best, radius)
    return best
