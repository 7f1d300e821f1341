"""Where a trained policy tracks poorly on the curriculum grid: the per-step linear tracking score
(NLTS's exp(-|v_xy - cmd_xy|^2 / 0.25)) and the falls, per terrain type and level, under the
training's commands, disturbances, randomisation and observation noise, with every robot held at
its assigned level (no terrain-level move, no command-range widening; a fallen robot restarts
there).

    python scripts/probe_tracking_map.py --policy results/training/gimloco_grid_s1_r3slow/policy.onnx \
        [--num-envs 400] [--steps 1000] [--device cpu] [--settle-s 1] [--resolution 0.025]

Three tables: the score and falls; over the walking steps, the speed along the command as a share
of the commanded speed and the RMS speed across it (is the score lost to a slow robot or to drift?);
and each reward term's weighted value per second with the share of steps whose total
only_positive_rewards clipped to 0, by type and level group (what the gait trades the tracking for).

Envs fill the grid's columns in legged_gym's blocks; within a block they cycle through the levels,
so each (column, level) holds num_envs / (columns x levels) robots. The score is counted over every
step, as the training's NLTS is (a fallen robot's restart included); falls are per robot and 20 s.
An indication of where the per-step tracking is lost, not a benchmark.
"""

import argparse
import time

import numpy as np
import torch
import warp as wp

from gimwarp.config import replace
from gimwarp.env import Go2Env
from gimwarp.export import load_policy
from kernels.rewards import REWARD_TERMS
from terrains.grid import column_types

MOVING = 0.2
"""m/s: a command faster than this is a walk (the split's steps); slower ones are stands and turns."""


def _print_by_level(kinds, kind: np.ndarray, level: np.ndarray, levels: int, cell) -> None:
    """A table with a row per terrain type and a column per level and over all: cell(env mask)."""
    print(f"{'type':>13} " + " ".join(f"{lv:>11}" for lv in range(levels)) + f" {'all':>11}")
    for k in kinds:
        masks = [(kind == k) & (level == lv) for lv in range(levels)] + [kind == k]
        print(f"{k:>13} " + " ".join(f"{cell(m):>11}" for m in masks))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="model_<it>.pt or policy.onnx (gim.json beside it)")
    parser.add_argument("--num-envs", type=int, default=400)
    parser.add_argument("--steps", type=int, default=1000, help="policy steps (50 Hz; 1000 = one episode)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--resolution", type=float, default=None, help="grid sample spacing, m (default: the policy config's)"
    )
    parser.add_argument(
        "--settle-s",
        type=float,
        default=0.0,
        help="split only steps whose command has held this long, s (not the transients after a switch)",
    )
    args = parser.parse_args()
    wp.config.quiet = True
    actor, cfg = load_policy(args.policy)
    env_cfg = replace(
        cfg.env,
        num_envs=args.num_envs,
        seed=args.seed,
        # the command range stays the base one: widening runs in the episode log, never called here
        **{"terrain.curriculum": False, "init.random_episode_start": False},
    )
    if args.resolution is not None:
        env_cfg = replace(env_cfg, **{"terrain.grid.resolution": args.resolution})
    env = Go2Env(env_cfg, device=args.device)
    actor.to(env.device)
    n, levels = env.num_envs, env.num_levels
    column = env.terrain_type.numpy()
    names = column_types(env_cfg.terrain.grid)
    first = np.searchsorted(column, column)  # each env's block start (blocks are contiguous)
    level = ((np.arange(n) - first) % levels).astype(np.int32)
    state = env.curriculum_state_dict()
    env.load_curriculum_state_dict({**state, "terrain_level": level})
    env.log_interval = 1 << 30
    cmd_t, lin_t = wp.to_torch(env.command), wp.to_torch(env.base_lin_vel)
    score = torch.zeros(n, dtype=torch.float64, device=env.device)
    falls = torch.zeros(n, dtype=torch.float64, device=env.device)
    # the error split along and across the command, over the steps whose command is a walk (|cmd| >
    # MOVING): is the score lost to a robot slower than its command, or to sideways drift?
    along, across, moving = (torch.zeros(n, dtype=torch.float64, device=env.device) for _ in range(3))
    speed_cmd = torch.zeros(n, dtype=torch.float64, device=env.device)
    settle = round(args.settle_s / env.dt)
    held = torch.zeros(n, dtype=torch.int64, device=env.device)  # steps since the command last changed
    prev = cmd_t[:, :2].clone()
    # each reward term's weighted value per second, from the env's episode sums (a step that ends an
    # episode clears them: left out), and the steps whose total only_positive_rewards clipped to 0
    sums_t = wp.to_torch(env.episode_sums)
    terms = torch.zeros_like(sums_t, dtype=torch.float64)
    term_steps, clipped, outside = (torch.zeros(n, dtype=torch.float64, device=env.device) for _ in range(3))
    q, q_lo, q_hi = wp.to_torch(env.joint_pos), wp.to_torch(env.soft_lower), wp.to_torch(env.soft_upper)
    obs, t0 = env.get_observations(), time.perf_counter()
    with torch.inference_mode():
        for _ in range(args.steps):
            cmd = cmd_t[:, :2].clone()  # the command in this step's observation
            before = sums_t.clone()
            obs, rew, done, extras = env.step(actor(obs))
            going = ~done.bool()
            terms += torch.where(going.unsqueeze(1), sums_t - before, 0.0).double()
            term_steps += going.double()
            clipped += (rew <= 0.0).double()
            outside += ((q < q_lo) | (q > q_hi)).any(dim=1).double()  # dof_pos_limits' steps
            v = lin_t[:, :2]
            err = ((v - cmd) ** 2).sum(dim=1)
            score += torch.exp(-err / 0.25).double()
            falls += (done.bool() & ~extras["time_outs"].bool()).double()
            held = torch.where((cmd != prev).any(dim=1), 0, held + 1)
            prev = cmd
            norm = cmd.norm(dim=1)
            walk = (norm > MOVING) & (held >= settle)
            unit = cmd / norm.clamp_min(1e-6).unsqueeze(1)
            v_along = (v * unit).sum(dim=1)
            v_across = v[:, 0] * unit[:, 1] - v[:, 1] * unit[:, 0]
            moving += walk.double()
            speed_cmd += torch.where(walk, norm, 0.0).double()
            along += torch.where(walk, v_along, 0.0).double()
            across += torch.where(walk, v_across**2, 0.0).double()
    score, falls = (score / args.steps).cpu().numpy(), (falls * 1000 / args.steps).cpu().numpy()
    kinds = list(dict.fromkeys(names))
    kind = np.array([names[c] for c in column])
    print(
        f"{args.policy}: {n} envs, {args.steps} steps, seed {args.seed}, device {args.device}, "
        f"{time.perf_counter() - t0:.0f} s"
    )
    print("per-step linear tracking score (falls per robot and 20 s) by terrain type and level")
    _print_by_level(
        kinds,
        kind,
        level,
        levels,
        lambda m: f"{score[m].mean():.3f} ({falls[m].mean():.1f})" if m.any() else "-",
    )
    overall = " ".join(f"{score[level == lv].mean():>11.3f}" for lv in range(levels))
    print(f"{'all types':>13} {overall} {score.mean():>11.3f}")
    along, across, moving, speed_cmd = (x.cpu().numpy() for x in (along, across, moving, speed_cmd))
    share = moving.sum() / (n * args.steps)
    print(
        f"over the steps with |cmd_xy| > {MOVING} m/s held >= {args.settle_s} s ({share:.0%} of all): speed "
        "along the command / commanded speed [RMS speed across it, m/s], by terrain type and level"
    )

    def split(m: np.ndarray) -> str:
        steps = moving[m].sum()
        if steps == 0:
            return "-"
        return f"{along[m].sum() / speed_cmd[m].sum():.2f} [{np.sqrt(across[m].sum() / steps):.2f}]"

    _print_by_level(kinds, kind, level, levels, split)

    terms, term_steps, clipped, outside = (x.cpu().numpy() for x in (terms, term_steps, clipped, outside))
    groups = [range(0, 3), range(3, 7), range(7, levels)]
    short = [t.replace("tracking_", "trk_").replace("dof_pos_limits", "pos_lim") for t in REWARD_TERMS]
    print("reward terms, weighted, per second; clipped: share of steps whose total was clipped to 0 (the")
    print(f"training's only_positive_rewards: {env_cfg.rewards.only_positive_rewards}); outside: share of")
    print("steps with a joint outside its soft range (where dof_pos_limits pays)")
    head = " ".join(f"{t[:8]:>8}" for t in short)
    print(f"{'type':>13} {'levels':>6} {head} {'clipped':>8} {'outside':>8}")
    for k in kinds:
        for g in groups:
            m = (kind == k) & np.isin(level, list(g))
            rate = terms[m].sum(axis=0) / (term_steps[m].sum() * env.dt)
            cells = " ".join(f"{v:>8.3f}" for v in rate)
            steps = m.sum() * args.steps
            print(
                f"{k:>13} {g.start}-{g.stop - 1:<4} {cells} {clipped[m].sum() / steps:>8.2f}"
                f" {outside[m].sum() / steps:>8.3f}"
            )


if __name__ == "__main__":
    main()
