"""How much work kernels/hfield_collision.py's loops do per (world, geom) thread (CPU; figures in
NOTES.md, "Session 10").

    python scripts/probe_hfield_work.py [--num-envs 64] [--steps 60] [--device cpu]

Runs the env with the project's heightfield collision under gimwarp.bench's load (uniform random
actions) and after every env step (the first 10 not counted) counts, per thread of the collision
kernels: whether the blocks' highest samples clear the geom (block_max_heights: the kernel returns
at once), the prisms its box covers, those that pass the "geom above the prism's top" skip (where a
sphere- or capsule-prism contact is computed) and those it touches. Prints the means per geom.
"""

import dataclasses

import numpy as np
import torch
import tyro
import warp as wp

from gimwarp.bench import env_config
from gimwarp.env import Go2Env
from kernels.hfield_collision import _blocks_top, block_max_heights
from kernels.hfield_contacts import _cell_prism, _cells_under, _geom_axis
from kernels.observations import HeightField
from kernels.prism_contacts import capsule_prism, sphere_prism

_COLUMNS = ("cleared by blocks", "prisms covered", "past the top skip", "touching")


@wp.kernel
def _count(
    hfield: HeightField,
    block_max: wp.array2d(dtype=float),
    robot_geoms: wp.array(dtype=int),
    guard_size: wp.array(dtype=wp.vec2),
    geom_xpos: wp.array2d(dtype=wp.vec3),
    geom_xmat: wp.array2d(dtype=wp.mat33),
    counts_out: wp.array3d(dtype=int),
):
    worldid, k = wp.tid()
    g = robot_geoms[k]
    p0, p1, radius = _geom_axis(hfield, guard_size, geom_xpos, geom_xmat, worldid, g)
    dx, dy, lo, _hi, rows, cols = _cells_under(hfield, p0, p1, radius)
    if lo[2] > _blocks_top(block_max, rows, cols):
        counts_out[worldid, k, 0] = 1
    zb = -hfield.size[3]
    for r in range(rows[0], rows[1] + 1):
        for c in range(cols[0], cols[1] + 1):
            for t in range(2):
                a, b, e = _cell_prism(hfield, r, c, t, dx, dy)
                counts_out[worldid, k, 1] += 1
                if lo[2] > wp.max(wp.max(a[2], b[2]), e[2]):
                    continue
                counts_out[worldid, k, 2] += 1
                depth = float(0.0)
                if guard_size[g][1] > 0.0:
                    depth = capsule_prism(p0, p1, radius, a, b, e, zb).depth
                else:
                    depth = sphere_prism(p0, radius, a, b, e, zb).depth
                if depth > 0.0:
                    counts_out[worldid, k, 3] += 1


@dataclasses.dataclass
class HFieldWorkConfig:
    num_envs: int = 64
    """Parallel envs."""
    steps: int = 60
    """Env steps; the first 10 are not counted."""
    device: str = "cpu"
    """Warp device."""


def main(cfg: HFieldWorkConfig) -> None:
    env = Go2Env(env_config(cfg.num_envs, "grid", project_hfield_collision=True), device=cfg.device)
    geoms = env.project_collided
    size = env.hfield_guard_size
    half = size.numpy()[:, 1]
    block_max = block_max_heights(env.hfield)
    robot_geoms = wp.array(geoms, dtype=int, device=env.wp_device)
    gen = torch.Generator(device=env.device).manual_seed(0)
    totals, threads = np.zeros((len(geoms), len(_COLUMNS))), 0
    for step in range(cfg.steps):
        env.step(torch.empty((cfg.num_envs, 12), device=env.device).uniform_(-1.0, 1.0, generator=gen))
        if step < 10:
            continue
        counts = wp.zeros((cfg.num_envs, len(geoms), len(_COLUMNS)), dtype=int, device=env.wp_device)
        wp.launch(
            _count,
            dim=(cfg.num_envs, len(geoms)),
            inputs=[env.hfield, block_max, robot_geoms, size, env.d.geom_xpos, env.d.geom_xmat],
            outputs=[counts],
            device=env.wp_device,
        )
        totals += counts.numpy().sum(axis=0)
        threads += cfg.num_envs
    print(f"{cfg.num_envs} envs, {cfg.steps - 10} env steps of random actions; means per thread:")
    print(f"{'geom':>10} {'kind':>8} " + " ".join(f"{c:>18}" for c in _COLUMNS))
    for i, g in enumerate(geoms):
        kind = "capsule" if half[g] > 0 else "sphere"
        print(f"{env.mjm.geom(g).name:>10} {kind:>8} " + " ".join(f"{v:>18.2f}" for v in totals[i] / threads))


if __name__ == "__main__":
    main(tyro.cli(HFieldWorkConfig))
