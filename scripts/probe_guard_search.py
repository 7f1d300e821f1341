"""How many of the heightfield guard's contacts need its full prism search (CPU; figures in
NOTES.md, "The heightfield contact guard").

    python scripts/probe_guard_search.py --checkpoint PATH [--num-envs 64] [--steps 100]
        [--max-init-level 9] [--action-noise 0.5]

The guard (kernels/hfield_contacts.py) clears a foot or leg contact with the terrain when it is no
deeper than the prism under the geom's centre (or a capsule's axis ends) allows, and only runs
the search over every prism under the geom for the rest: its GPU cost is set by that rest. This
probe runs the checkpoint's policy (mean + Gaussian noise, as PPO explores) with the guard on and,
before the guard in every physics substep, sorts MuJoCo Warp's contacts: guarded (a foot or leg
geom against the terrain), cleared by the bound, searched, and searched but sound (within the
tolerance of the deepest prism contact). Prints the counts per robot geom kind.
"""

import dataclasses

import numpy as np
import torch
import tyro
import warp as wp
from policy_probe import WARMUP_STEPS, PolicyProbeConfig, explore, load_probe, probe_env

from kernels.hfield_contacts import TOLERANCE, _depth_under, _guarded_axis, deepest_prism_contact
from kernels.observations import HeightField

_CONSTRAINT = 1  # MuJoCo Warp's ContactType.CONSTRAINT bit
# counts[geom, k]: k = 0 guarded, 1 cleared by the bound, 2 searched, 3 searched and sound
_KINDS = ("guarded", "cleared by the bound", "searched", "searched, sound")


@wp.kernel
def _sort_contacts(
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
    counts_out: wp.array2d(dtype=int),
    searched_out: wp.array(dtype=int),
):
    conid = wp.tid()
    searched_out[conid] = 0
    if conid >= nacon[0] or not (contact_type[conid] & _CONSTRAINT):
        return
    other, p0, p1, radius = _guarded_axis(
        hfield, hfield_geom, guard_size, geom_xpos, geom_xmat, contact_geom[conid], contact_worldid[conid]
    )
    if radius <= 0.0:
        return
    wp.atomic_add(counts_out, other, 0, 1)
    # the guard's test (kernels/hfield_contacts.py, _screen_kernel)
    bound = _depth_under(hfield, p0, p0, p1, radius)
    if guard_size[other][1] > 0.0:
        bound = wp.max(bound, _depth_under(hfield, p1, p0, p1, radius))
    if -contact_dist[conid] <= bound + tolerance:
        wp.atomic_add(counts_out, other, 1, 1)
        return
    wp.atomic_add(counts_out, other, 2, 1)
    searched_out[conid] = 1
    if -contact_dist[conid] <= deepest_prism_contact(hfield, p0, p1, radius).depth + tolerance:
        wp.atomic_add(counts_out, other, 3, 1)


@dataclasses.dataclass
class GuardSearchProbeConfig(PolicyProbeConfig):
    num_envs: int = 64
    """Parallel envs."""
    steps: int = 100
    """Env steps (policy steps) to run; the first WARMUP_STEPS are not counted."""
    random_actions: bool = False
    """Uniform actions in [-1, 1] (gimwarp.bench's load: flailing, falling robots) instead of the
    policy's."""


def main(cfg: GuardSearchProbeConfig) -> None:
    wp.config.quiet = True
    actor, tcfg = load_probe(cfg)
    env = probe_env(cfg, tcfg, **{"sim.guard_hfield_contacts": True, "sim.project_hfield_collision": False})
    env.log_interval = cfg.steps + 1  # one log interval: the guard's count covers the whole probe
    m, d = env.m, env.d
    guard = m.callback.contactfilter
    counts = wp.zeros((env.mjm.ngeom, len(_KINDS)), dtype=int, device=d.nacon.device)
    searched = wp.zeros(d.contact.dist.shape[0], dtype=int, device=d.nacon.device)
    counting = [False]
    warps = np.zeros(2, dtype=np.int64)  # warps of 32 contact threads: in all, running a search

    def sort_then_guard(m, d):
        if counting[0]:
            c = d.contact
            wp.launch(
                _sort_contacts,
                dim=c.dist.shape[0],
                inputs=[
                    env.hfield,
                    env.scene.terrain_geom,
                    env.hfield_guard_size,
                    TOLERANCE,
                    d.geom_xpos,
                    d.geom_xmat,
                    d.nacon,
                    c.geom,
                    c.worldid,
                    c.dist,
                    c.type,
                ],
                outputs=[counts, searched],
            )
            n = int(d.nacon.numpy()[0])
            flags = searched.numpy()[: -(-n // 32) * 32].reshape(-1, 32)
            warps[:] += flags.shape[0], int(flags.any(axis=1).sum())
        guard(m, d)

    m.callback.contactfilter = sort_then_guard
    gen = torch.Generator().manual_seed(cfg.seed)
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(cfg.steps):
            counting[0] = t >= WARMUP_STEPS
            if cfg.random_actions:
                action = torch.rand((cfg.num_envs, 12), generator=gen) * 2.0 - 1.0
            else:
                action = explore(actor, obs, cfg, gen)
            obs, _, _, _ = env.step(action)
    table = counts.numpy()
    substeps = (cfg.steps - WARMUP_STEPS) * tcfg.env.sim.decimation
    print(
        f"{cfg.num_envs} envs x {cfg.steps - WARMUP_STEPS} env steps ({substeps} physics substeps), "
        f"levels 0-{cfg.max_init_level}, action noise {cfg.action_noise}; "
        f"contacts rebuilt by the guard: {int(env.hfield_faults.numpy()[0])}"
    )
    kinds = {"feet": [], "legs": []}
    for g in np.flatnonzero(table[:, 0]):
        kinds["feet" if env.hfield_guard_size.numpy()[g, 1] == 0.0 else "legs"].append(g)
    print(f"{'geoms':>6} | " + " | ".join(f"{k:>20}" for k in _KINDS) + " | searched share")
    for label, geoms in (*kinds.items(), ("all", [g for v in kinds.values() for g in v])):
        row = table[geoms].sum(axis=0)
        share = row[2] / max(row[0], 1)
        print(f"{label:>6} | " + " | ".join(f"{v:>20}" for v in row) + f" | {100 * share:>13.2f} %")
    per_step = table[:, 0].sum() / substeps / cfg.num_envs
    print(f"guarded contacts per env per physics substep: {per_step:.2f}")
    print(
        f"warps of 32 contact threads (one launch per substep, a thread per contact slot up to the "
        f"count): {warps[0]}, of which {warps[1]} ({100 * warps[1] / max(warps[0], 1):.1f} %) run a search"
    )


if __name__ == "__main__":
    main(tyro.cli(GuardSearchProbeConfig))
