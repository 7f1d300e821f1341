"""Which divergence bound a policy's rollouts trip, and whether the contacts were sound then (CPU;
figures in NOTES.md, "Diverged resets while learning to walk").

    python scripts/probe_diverged.py --checkpoint PATH [--num-envs 256] [--steps 200]
        [--max-init-level 1] [--action-noise 0.68]

Runs the checkpoint's policy mean plus Gaussian noise (PPO's exploration at the run's action std)
with the divergence bounds lifted (so that no env is reset for its speed), and records after
every env step, for every env: the largest joint speed, the base's linear speed and the deepest
contact of the step's last physics substep (MuJoCo's contact distance, negative = penetration).
Then, for the env steps past termination.diverged_speed or diverged_lin_speed of the checkpoint's
config, it prints which bound they pass and how deep their contacts were, beside the healthy steps'.
"""

import dataclasses

import numpy as np
import torch
import tyro
import warp as wp
from policy_probe import WARMUP_STEPS, PolicyProbeConfig, explore, load_probe, probe_env


@dataclasses.dataclass
class ProbeConfig(PolicyProbeConfig):
    max_init_level: int = 1
    """Start levels drawn from 0..this (the CPU grid run's levels)."""
    action_noise: float = 0.68
    """Std of the Gaussian noise added to the policy's mean action (the run's action std)."""
    substeps_factor: int = 1
    """Run K times the physics substeps at 1/K the MJCF's timestep (same 50 Hz policy step). The
    env's own dt-derived values (episode length, reward dt) are then K times off: a probe of the
    contact fault's rate against the physics step, not a training setting."""
    guard_hfield_contacts: bool = True
    """The env's heightfield contact guard (sim.guard_hfield_contacts); off: MuJoCo Warp's contacts
    as they come."""


def _pct(x: np.ndarray) -> str:
    if x.size == 0:
        return "-"
    return " / ".join(f"{np.percentile(x, p):.3f}" for p in (0.1, 1, 50)) + f" / min {x.min():.3f}"


def main(cfg: ProbeConfig) -> None:
    wp.config.quiet = True
    actor, tcfg = load_probe(cfg)
    bounds = tcfg.env.termination
    joint_bound, lin_bound = bounds.diverged_speed, bounds.diverged_lin_speed
    env = probe_env(
        cfg,
        tcfg,
        **{
            "termination.diverged_speed": 1e9,
            "termination.diverged_lin_speed": 1e9,
            "sim.decimation": tcfg.env.sim.decimation * cfg.substeps_factor,
            "sim.guard_hfield_contacts": cfg.guard_hfield_contacts,
            "sim.project_hfield_collision": False,  # the probe is of MuJoCo Warp's collision
        },
    )
    env.log_interval = cfg.steps + 1  # one log interval: the guard's count covers the whole probe
    if cfg.substeps_factor != 1:
        env.m.opt.timestep.fill_(float(env.mjm.opt.timestep) / cfg.substeps_factor)
    d = env.d
    qvel = wp.to_torch(d.qvel)
    gen = torch.Generator().manual_seed(cfg.seed)
    obs = env.get_observations()
    joint, lin, depth = [], [], []
    deep_geoms: dict[int, int] = {}
    with torch.inference_mode():
        for t in range(cfg.steps):
            obs, _, _, _ = env.step(explore(actor, obs, cfg, gen))
            if t < WARMUP_STEPS:
                continue
            # contacts of the step's last substep (before any reset of this step) that the
            # constraint solver saw (the guard switches faulty ones off)
            n = int(d.nacon.numpy()[0])
            active = (d.contact.type.numpy()[:n] & 1) > 0
            dist = d.contact.dist.numpy()[:n][active]
            world = d.contact.worldid.numpy()[:n][active]
            pair = d.contact.geom.numpy()[:n][active]
            robot_geom = np.where(pair[:, 0] == env.scene.terrain_geom, pair[:, 1], pair[:, 0])
            deepest = np.full(cfg.num_envs, np.inf)
            np.minimum.at(deepest, world, dist)
            depth.append(deepest)
            for g in robot_geom[dist < -0.05]:
                deep_geoms[g] = deep_geoms.get(g, 0) + 1
            joint.append(qvel[:, 6:].abs().amax(dim=1).numpy().copy())
            lin.append(qvel[:, :3].norm(dim=1).numpy().copy())
    # (steps, envs) arrays, flattened step-major below
    joint, lin, depth = np.stack(joint), np.stack(lin), np.stack(depth)
    over_j, over_l = joint > joint_bound, lin > lin_bound
    past = over_j | over_l
    # the first step past a bound, not the explosion's aftermath
    tripped = past & ~np.vstack([np.zeros((1, cfg.num_envs), bool), past[:-1]])
    joint, lin, depth, past, tripped = (x.ravel() for x in (joint, lin, depth, past, tripped))
    over_j, over_l = over_j.ravel() & tripped, over_l.ravel() & tripped
    print(
        f"{cfg.num_envs} envs x {cfg.steps - WARMUP_STEPS} steps, levels 0-{cfg.max_init_level}, "
        f"action noise {cfg.action_noise}, physics step {env.m.opt.timestep.numpy()[0]:g} s; "
        f"bounds {joint_bound:g} rad/s (joints) / {lin_bound:g} m/s (base); heightfield guard "
        + (
            f"on, {int(env.hfield_faults.numpy()[0])} contacts rebuilt"
            if cfg.guard_hfield_contacts
            else "off"
        )
    )
    print(
        f"env steps that first pass a bound: {tripped.sum()} ({100 * tripped.mean():.3f} %): joints only "
        f"{(over_j & ~over_l).sum()}, base only {(over_l & ~over_j).sum()}, both {(over_j & over_l).sum()}"
    )
    touching = np.isfinite(depth)
    print(f"deepest contact m, percentiles 0.1 / 1 / 50: other steps {_pct(depth[~tripped & touching])}")
    print(f"                                     first past a bound {_pct(depth[tripped & touching])}")
    deep = depth < -0.05  # more than two foot radii (0.022 m) into the ground
    print(
        f"contacts deeper than 0.05 m: {(deep & tripped).sum()} of {tripped.sum()} first-past-a-bound steps, "
        f"{(deep & ~tripped).sum()} other steps, of which {(deep & ~past).sum()} "
        "within both bounds"
    )
    names = {g: env.mjm.geom(g).name or f"geom {g}" for g in deep_geoms}
    print(
        "contacts deeper than 0.05 m (all substeps' last, all steps) by robot geom: "
        + (", ".join(f"{names[g]} {k}" for g, k in sorted(deep_geoms.items())) or "none")
    )
    if tripped.any():
        order = np.argsort(depth[tripped])
        rows = np.stack([joint[tripped], lin[tripped], depth[tripped]], axis=1)[order]
        print("past a bound, deepest first (joint rad/s, base m/s, deepest contact m):")
        for j, v, c in rows[:25]:
            print(f"  {j:8.1f} {v:7.2f} {c:8.3f}")
    print(
        f"within both bounds: joint speed rad/s 99.9th percentile {np.percentile(joint[~past], 99.9):.1f}, "
        f"base m/s {np.percentile(lin[~past], 99.9):.2f}"
    )


if __name__ == "__main__":
    main(tyro.cli(ProbeConfig))
