"""One sub-terrain tile: its authored mesh and its exact height function, plus the mesh builders.

Every tile lives in tile-local coordinates: x in [-size_x/2, size_x/2], y in [-size_y/2, size_y/2],
z up, metres. The analytic height function and the mesh describe the same surface; the function is
what the grid samples (fast, exact), the mesh is what USD shows (and what a user mesh tile has alone).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # trimesh is imported where a mesh is built: training samples heights alone
    import trimesh

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""h(x, y) -> z, vectorised over arrays of any (equal) shape, tile-local metres."""

# Offset used to read both one-sided limits of a height function at a vertical edge; far below any
# sample spacing (>= 1e-3 m), far above float64 rounding of tile coordinates (~1e-15 m).
_EDGE_EPS = 1e-7


@dataclass(frozen=True)
class Tile:
    """A generated tile."""

    make_mesh: Callable[[], trimesh.Trimesh]
    """Builds `mesh`, on its first use (USD export, the authored mesh, a user mesh's ray casts).
    Training samples `height` alone, so it never imports trimesh (1.1 s of a 6 s start-up's imports
    on the 2-core CPU)."""
    height: HeightFn | None
    """Exact analytic surface height; None for a user mesh (sampled by casting rays down)."""
    origin_z: float
    """Height of the spawn platform at the tile centre (m)."""
    size: tuple[float, float]
    """Tile extent (size_x, size_y) in metres."""

    @functools.cached_property
    def mesh(self) -> trimesh.Trimesh:
        """Top surface with vertical risers as real vertical faces, tile-local coordinates."""
        return self.make_mesh()

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Surface height at points (any shape), taking the upper side at a vertical edge.

        Taking the upper side means a heightfield vertex that lies exactly on a riser carries the
        top of the riser, so the one-sample ramp MuJoCo draws between vertices sits on the lower
        tread and the upper tread keeps its full width (the surface is never below the truth at a
        sample).
        """
        if self.height is None:
            from terrains.raycast import heights_down

            return heights_down(self.mesh, x, y)
        e = _EDGE_EPS
        h = self.height(x, y)
        for dx, dy in ((e, e), (e, -e), (-e, e), (-e, -e)):
            h = np.maximum(h, self.height(x + dx, y + dy))
        return h


def cells_mesh(xs: np.ndarray, ys: np.ndarray, z: np.ndarray) -> trimesh.Trimesh:
    """Mesh of a piecewise-constant surface on a rectilinear grid, with vertical walls.

    Args:
        xs: cell edges along x, (nx + 1,), increasing.
        ys: cell edges along y, (ny + 1,), increasing.
        z: cell heights, (nx, ny).
    """
    nx, ny = z.shape
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    x0, x1, y0, y1, zc = xs[ix], xs[ix + 1], ys[iy], ys[iy + 1], z[ix, iy]
    top = np.stack(
        [np.stack([x0, y0, zc], -1), np.stack([x1, y0, zc], -1), np.stack([x1, y1, zc], -1),
         np.stack([x0, y1, zc], -1)], axis=1)  # fmt: skip
    quads = [top]
    # Walls between x-neighbours: a quad in the plane x = xs[i + 1], wound so its normal faces the
    # lower side (outward from the higher block).
    a, b = z[:-1, :], z[1:, :]
    wi, wj = np.nonzero(a != b)
    if len(wi):
        xw, ya, yb = xs[wi + 1], ys[wj], ys[wj + 1]
        za, zb = a[wi, wj], b[wi, wj]
        lo, hi = np.minimum(za, zb), np.maximum(za, zb)
        q = np.stack(
            [np.stack([xw, ya, lo], -1), np.stack([xw, yb, lo], -1), np.stack([xw, yb, hi], -1),
             np.stack([xw, ya, hi], -1)], axis=1)  # fmt: skip
        flip = za > zb  # normal must point +x
        q[flip] = q[flip][:, ::-1]
        quads.append(q)
    a, b = z[:, :-1], z[:, 1:]
    wi, wj = np.nonzero(a != b)
    if len(wi):
        yw, xa, xb = ys[wj + 1], xs[wi], xs[wi + 1]
        za, zb = a[wi, wj], b[wi, wj]
        lo, hi = np.minimum(za, zb), np.maximum(za, zb)
        q = np.stack(
            [np.stack([xa, yw, lo], -1), np.stack([xa, yw, hi], -1), np.stack([xb, yw, hi], -1),
             np.stack([xb, yw, lo], -1)], axis=1)  # fmt: skip
        flip = za > zb  # normal must point +y
        q[flip] = q[flip][:, ::-1]
        quads.append(q)
    return quads_mesh(np.concatenate(quads, axis=0))


def quads_mesh(quads: np.ndarray) -> trimesh.Trimesh:
    """Mesh from planar quads (n, 4, 3), each split along its 0-2 diagonal."""
    n = len(quads)
    verts = quads.reshape(-1, 3)
    base = 4 * np.arange(n)[:, None]
    faces = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])], axis=0)
    import trimesh

    return trimesh.Trimesh(verts, faces, process=False)


def lattice_mesh(xs: np.ndarray, ys: np.ndarray, z: np.ndarray) -> trimesh.Trimesh:
    """Mesh of heights on a lattice, each cell split along its (i, j)-(i+1, j+1) diagonal.

    That diagonal is the one MuJoCo uses for heightfield cells, so a lattice that coincides with
    the heightfield samples is reproduced exactly.

    Args:
        xs: lattice x, (nx,). ys: lattice y, (ny,). z: heights, (nx, ny).
    """
    nx, ny = z.shape
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    verts = np.stack([gx.ravel(), gy.ravel(), z.ravel()], -1)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    v00 = (i * ny + j).ravel()
    v10, v01, v11 = v00 + ny, v00 + 1, v00 + ny + 1
    faces = np.concatenate([np.stack([v00, v10, v11], -1), np.stack([v00, v11, v01], -1)])
    import trimesh

    return trimesh.Trimesh(verts, faces, process=False)


def lattice_interp(
    x: np.ndarray, y: np.ndarray, x0: float, y0: float, step: float, z: np.ndarray
) -> np.ndarray:
    """Piecewise-linear height on a uniform lattice, same triangles as `lattice_mesh`.

    Args:
        x, y: query points (any shape). x0, y0: lattice origin. step: spacing.
        z: lattice heights (nx, ny). Points outside are clamped to the lattice.
    """
    nx, ny = z.shape
    u = np.clip((x - x0) / step, 0.0, nx - 1.0)
    v = np.clip((y - y0) / step, 0.0, ny - 1.0)
    i = np.minimum(u.astype(np.int64), nx - 2)
    j = np.minimum(v.astype(np.int64), ny - 2)
    fu, fv = u - i, v - j
    z00, z10, z01, z11 = z[i, j], z[i + 1, j], z[i, j + 1], z[i + 1, j + 1]
    lower = fu >= fv  # triangle (00, 10, 11)
    return np.where(
        lower, z00 + fu * (z10 - z00) + fv * (z11 - z10), z00 + fv * (z01 - z00) + fu * (z11 - z01)
    )
