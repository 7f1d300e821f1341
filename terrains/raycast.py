"""Heights of a triangle mesh seen from above: casting rays straight down (-z), topmost hit wins.

Two paths: `heights_down_lattice` rasterises triangles onto a uniform lattice, fully vectorised, for
sampling a user mesh into the heightfield; `heights_down` uses trimesh's pure-numpy ray/triangle
intersector for arbitrary points (test-sized queries). trimesh normally asks rtree for the broad
phase; `_BruteTree` stands in for it (every triangle whose box overlaps the ray's box) so no
spatial-index package is needed.
"""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh.ray.ray_triangle import ray_triangle_id

# Barycentric slack so a lattice point on a shared triangle edge is inside both triangles.
_BARY_TOL = 1e-9
# Pairs (triangle, lattice point) processed per chunk: bounds memory to ~100 MB.
_CHUNK_PAIRS = 2_000_000


class _BruteTree:
    """The two members of an rtree.Index that trimesh's ray_triangle_candidates uses."""

    def __init__(self, triangles: np.ndarray):
        self._lo = triangles.min(axis=1)
        self._hi = triangles.max(axis=1)
        self.bounds = np.concatenate([self._lo.min(axis=0), self._hi.max(axis=0)])

    def intersection(self, box):
        box = np.asarray(box)
        ok = np.all(self._lo <= box[3:], axis=1) & np.all(self._hi >= box[:3], axis=1)
        return np.nonzero(ok)[0]


def heights_down(mesh: trimesh.Trimesh, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Topmost surface z under each point (any shape), NaN where no triangle is hit."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    keep = np.abs(normals[:, 2]) > 1e-12  # vertical faces cannot be hit by a vertical ray
    tri, normals = tri[keep], normals[keep]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    top = tri[:, :, 2].max() + 1.0
    origins = np.stack([x.ravel(), y.ravel(), np.full(x.size, top)], -1)
    dirs = np.tile([0.0, 0.0, -1.0], (x.size, 1))
    _, ray, loc = ray_triangle_id(tri, origins, dirs, triangles_normal=normals, tree=_BruteTree(tri))
    out = np.full(x.size, -np.inf)
    np.maximum.at(out, ray, loc[:, 2])
    out[~np.isfinite(out)] = np.nan
    return out.reshape(x.shape)


def heights_down_lattice(mesh: trimesh.Trimesh, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Topmost surface z at lattice points (len(xs), len(ys)), NaN where nothing is below.

    Args:
        xs, ys: uniformly spaced, increasing lattice coordinates.
    """
    nx, ny = len(xs), len(ys)
    dx = (xs[-1] - xs[0]) / max(nx - 1, 1) or 1.0
    dy = (ys[-1] - ys[0]) / max(ny - 1, 1) or 1.0
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    keep = np.abs(det) > 1e-14
    tri, det = tri[keep], det[keep]
    lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    i0 = np.clip(np.ceil((lo[:, 0] - xs[0]) / dx - 1e-7), 0, nx).astype(np.int64)
    i1 = np.clip(np.floor((hi[:, 0] - xs[0]) / dx + 1e-7), -1, nx - 1).astype(np.int64)
    j0 = np.clip(np.ceil((lo[:, 1] - ys[0]) / dy - 1e-7), 0, ny).astype(np.int64)
    j1 = np.clip(np.floor((hi[:, 1] - ys[0]) / dy + 1e-7), -1, ny - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    counts = ni * nj
    out = np.full(nx * ny, -np.inf)
    ends = np.cumsum(counts)
    start = 0
    while start < len(tri):
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + _CHUNK_PAIRS, side="right")), start + 1)
        t = np.repeat(np.arange(start, stop), counts[start:stop])
        first = ends[start:stop] - counts[start:stop] - base  # chunk-local index of each first pair
        k = np.arange(len(t)) - np.repeat(first, counts[start:stop])
        i = i0[t] + k // nj[t]
        j = j0[t] + k % nj[t]
        px, py = xs[i], ys[j]
        ta = tri[t]
        w1 = (
            (px - ta[:, 0, 0]) * (ta[:, 2, 1] - ta[:, 0, 1])
            - (ta[:, 2, 0] - ta[:, 0, 0]) * (py - ta[:, 0, 1])
        ) / det[t]
        w2 = (
            (ta[:, 1, 0] - ta[:, 0, 0]) * (py - ta[:, 0, 1])
            - (px - ta[:, 0, 0]) * (ta[:, 1, 1] - ta[:, 0, 1])
        ) / det[t]
        w0 = 1.0 - w1 - w2
        inside = (w0 >= -_BARY_TOL) & (w1 >= -_BARY_TOL) & (w2 >= -_BARY_TOL)
        z = w0 * ta[:, 0, 2] + w1 * ta[:, 1, 2] + w2 * ta[:, 2, 2]
        np.maximum.at(out, (i * ny + j)[inside], z[inside])
        start = stop
    out[~np.isfinite(out)] = np.nan
    return out.reshape(nx, ny)
