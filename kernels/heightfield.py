"""Terrain height under world points, read from a MuJoCo heightfield the way MuJoCo reads it.

MuJoCo does not interpolate a heightfield bilinearly: every cell (r, c) is two triangles,
(r,c)-(r,c+1)-(r+1,c+1) and (r,c)-(r+1,c+1)-(r+1,c) (the diagonal from the cell's -x,-y corner to
its +x,+y corner), both for collision prisms (mjc_ConvexHField) and for rays (mj_rayHfield). The
query below is that piecewise-linear surface, so the critic's height scan and the base-height
reward see exactly the surface the feet collide with. Layout: nrow samples along y, ncol along x,
row 0 at -y, data in [0, 1] scaled by size[2], geom frame at `geom_pos` (axis-aligned: the terrain
geom is never rotated). Points outside the field read its nearest edge.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})  # forward only: see kernels/__init__.py


@wp.func
def hfield_height(
    data: wp.array(dtype=float),
    adr: int,
    nrow: int,
    ncol: int,
    size: wp.vec4,
    geom_pos: wp.vec3,
    x: float,
    y: float,
) -> float:
    """World z of the heightfield surface at world (x, y); `adr` is the field's first datum."""
    dx = 2.0 * size[0] / float(ncol - 1)
    dy = 2.0 * size[1] / float(nrow - 1)
    u = wp.clamp((x - geom_pos[0] + size[0]) / dx, 0.0, float(ncol - 1))
    v = wp.clamp((y - geom_pos[1] + size[1]) / dy, 0.0, float(nrow - 1))
    c = wp.min(int(wp.floor(u)), ncol - 2)
    r = wp.min(int(wp.floor(v)), nrow - 2)
    fu = u - float(c)
    fv = v - float(r)
    h00 = data[adr + r * ncol + c]
    h10 = data[adr + r * ncol + c + 1]
    h01 = data[adr + (r + 1) * ncol + c]
    h11 = data[adr + (r + 1) * ncol + c + 1]
    lower = h00 + fu * (h10 - h00) + fv * (h11 - h10)  # triangle (r,c)-(r,c+1)-(r+1,c+1)
    upper = h00 + fv * (h01 - h00) + fu * (h11 - h01)  # triangle (r,c)-(r+1,c+1)-(r+1,c)
    h = wp.where(fu >= fv, lower, upper)
    return geom_pos[2] + h * size[2]


@wp.kernel
def _sample_heights(
    # in
    data: wp.array(dtype=float),
    adr: int,
    nrow: int,
    ncol: int,
    size: wp.vec4,
    geom_pos: wp.vec3,
    points: wp.array2d(dtype=wp.vec2),
    # out
    heights_out: wp.array2d(dtype=float),
):
    worldid, i = wp.tid()
    p = points[worldid, i]
    heights_out[worldid, i] = hfield_height(data, adr, nrow, ncol, size, geom_pos, p[0], p[1])


def sample_heights(
    data: wp.array,
    adr: int,
    nrow: int,
    ncol: int,
    size: wp.vec4,
    geom_pos: wp.vec3,
    points: wp.array,
    heights_out: wp.array,
):
    """Heightfield surface z under a batch of world xy points.

    Args:
      data: hfield data in [0, 1], all fields flattened (MuJoCo Warp's `m.hfield_data` works).
      adr: index in `data` of this field's row 0, column 0 (`m.hfield_adr[id]`).
      nrow, ncol: samples along y and along x.
      size: MuJoCo's hfield size (radius_x, radius_y, elevation_z, base_z).
      geom_pos: world position of the hfield geom (unrotated).
      points: (nworld, npoint) wp.vec2 world xy, e.g. the critic's 187 scan points per env.
      heights_out: (nworld, npoint) world z of the surface under each point.
    """
    wp.launch(
        _sample_heights,
        dim=points.shape,
        inputs=[data, adr, nrow, ncol, size, geom_pos, points],
        outputs=[heights_out],
    )
