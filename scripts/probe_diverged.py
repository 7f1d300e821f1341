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


@dataclasses.dataclass
class ProbeConfig:
    checkpoint: str
    """A training checkpoint (model_N.pt)."""
    num_envs: int = 256
    """Envs on the CPU."""
    steps: int = 200
    """Policy steps (the first 20 are dropped: start transients)."""
    max_init_level: int = 1
    """Start levels drawn from 0..this."""
    action_noise: float = 0.68
    """Std of the Gaussian noise added to the policy's mean action."""
    seed: int = 0
    """Seed of the action noise."""
    substeps_factor: int = 1
    """Run K times the physics substeps at 1/K the MJCF's timestep (same 50 Hz policy step). The
    env's own dt-derived values (episode length, reward dt) are then K times off: a probe of the
    contact fault's rate against the physics step, not a training setting."""


def _pct(x: np.ndarray) -> str:
    if x.size == 0:
        return "-"
    return " / ".join(f"{np.percentile(x, p):.3f}" for p in (0.1, 1, 50)) + f" / min {x.min():.3f}"


def main(cfg: ProbeConfig) -> None:
    wp.config.quiet = True
    from gimwarp.config import replace
    from gimwarp.env import Go2Env
    from gimwarp.export import load_actor

    actor, tcfg, _ = load_actor(cfg.checkpoint)
    bounds = tcfg.env.termination
    joint_bound, lin_bound = bounds.diverged_speed, bounds.diverged_lin_speed
    env_cfg = replace(
        tcfg.env,
        num_envs=cfg.num_envs,
        **{
            "terrain.max_init_level": cfg.max_init_level,
            "termination.diverged_speed": 1e9,
            "termination.diverged_lin_speed": 1e9,
            "sim.decimation": tcfg.env.sim.decimation * cfg.substeps_factor,
        },
    )
    env = Go2Env(env_cfg, device="cpu")
    if cfg.substeps_factor != 1:
        env.m.opt.timestep.fill_(float(env.mjm.opt.timestep) / cfg.substeps_factor)
    d = env.d
    qvel = wp.to_torch(d.qvel)
    gen = torch.Generator().manual_seed(cfg.seed)
    obs = env.get_observations()
    joint, lin, depth, onset = [], [], [], []
    prev = np.zeros(cfg.num_envs, dtype=bool)
    with torch.inference_mode():
        for t in range(cfg.steps):
            action = actor(obs) + cfg.action_noise * torch.randn((cfg.num_envs, 12), generator=gen)
            obs, _, _, _ = env.step(action)
            if t < 20:
                continue
            # contacts of the step's last substep (before any reset of this step)
            n = int(d.nacon.numpy()[0])
            dist = d.contact.dist.numpy()[:n]
            world = d.contact.worldid.numpy()[:n]
            deepest = np.full(cfg.num_envs, np.inf)
            np.minimum.at(deepest, world, dist)
            depth.append(deepest)
            joint.append(qvel[:, 6:].abs().amax(dim=1).numpy().copy())
            lin.append(qvel[:, :3].norm(dim=1).numpy().copy())
            now = (joint[-1] > joint_bound) | (lin[-1] > lin_bound)
            onset.append(now & ~prev)  # the first step past a bound, not the explosion's aftermath
            prev = now
    joint, lin, depth = np.concatenate(joint), np.concatenate(lin), np.concatenate(depth)
    over_j, over_l = joint > joint_bound, lin > lin_bound
    tripped = np.concatenate(onset)
    over_j, over_l = over_j & tripped, over_l & tripped
    print(
        f"{cfg.num_envs} envs x {cfg.steps - 20} steps, levels 0-{cfg.max_init_level}, action noise "
        f"{cfg.action_noise}, physics step {env.m.opt.timestep.numpy()[0]:g} s; "
        f"bounds {joint_bound:g} rad/s (joints) / {lin_bound:g} m/s (base)"
    )
    print(
        f"env steps that first pass a bound: {tripped.sum()} ({100 * tripped.mean():.3f} %): joints only "
        f"{(over_j & ~over_l).sum()}, base only {(over_l & ~over_j).sum()}, both {(over_j & over_l).sum()}"
    )
    touching = np.isfinite(depth)
    print(f"deepest contact m, percentiles 0.1 / 1 / 50: other steps {_pct(depth[~tripped & touching])}")
    print(f"                                     first past a bound {_pct(depth[tripped & touching])}")
    deep = depth < -0.05  # more than two foot radii (0.022 m) into the ground
    within = ~(joint > joint_bound) & ~(lin > lin_bound)
    print(
        f"contacts deeper than 0.05 m: {(deep & tripped).sum()} of {tripped.sum()} first-past-a-bound steps, "
        f"{(deep & ~tripped).sum()} other steps, of which {(deep & within).sum()} "
        "within both bounds"
    )
    if tripped.any():
        order = np.argsort(depth[tripped])
        rows = np.stack([joint[tripped], lin[tripped], depth[tripped]], axis=1)[order]
        print("past a bound, deepest first (joint rad/s, base m/s, deepest contact m):")
        for j, v, c in rows[:25]:
            print(f"  {j:8.1f} {v:7.2f} {c:8.3f}")
    healthy = ~((joint > joint_bound) | (lin > lin_bound))
    print(
        f"within both bounds: joint speed rad/s 99.9th percentile {np.percentile(joint[healthy], 99.9):.1f}, "
        f"base m/s {np.percentile(lin[healthy], 99.9):.2f}"
    )


if __name__ == "__main__":
    main(tyro.cli(ProbeConfig))
