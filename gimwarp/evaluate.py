"""Table I of the paper: velocity-tracking MSE under frequent command switching.

    python -m gimwarp.evaluate --checkpoint logs/gimloco/<run>/model_1999.pt \
        logs/himloco/<run>/model_1999.pt --device cuda --num-envs 4096 --trials 4096 \
        [--difficulty 0.5] [--steps 500] [--out-dir DIR]

Protocol (docs/EVAL.md, paper Table I), and the choices the paper leaves open:

- One env per (checkpoint, evaluation terrain, command range, repeat). The terrain is a grid of
  three rows at the fixed `difficulty` (recorded in the output), every robot on the middle row (so
  that one walking off its tile meets the same terrain, not the flat border: with one row, 10-13 %
  of the counted steps of the [-2, 2] ranges were on the border), whose columns hold only that
  terrain's tile types: slopes = slope_up / slope_down, rough slopes = rough_slope, stairs = stairs_up /
  stairs_down, discrete = discrete obstacles. The grid's row difficulty is i / rows, so the tile
  parameters are pinned instead: every "easy" and "hard" parameter of the type
  is set to its training value at `difficulty` (`types_at_difficulty`). Tile size, border and
  resolution are the checkpoint's training ones; the random parts of the tiles (discrete blocks,
  rough-slope noise) are drawn from the training grid's seed plus this tool's env seed, so every
  checkpoint sees the same tiles (recorded as `grid_seeds`).
- The env runs in eval_mode: no terrain or command curriculum, no randomised episode starts, heading
  mode off, commands resampled every 25 policy steps (0.5 s) uniformly from the range (vx and vy
  from [-a, a] each, wz from [-b, b]; the training rule that zeroes |cmd_xy| <= 0.2 is off). The
  episode limit is raised above `steps`, so no trial times out.
- Start from standstill: default joint pose (no joint-angle scaling), zero initial velocities and
  a random yaw, at a uniform point of the square of half-width `spawn_range` around the tile's
  centre. By default that square is the tile less 0.5 m at each edge (7 x 7 m of an 8 m tile), so
  the trials start on the evaluated terrain itself: with training's spawn (`spawn_range` 1.0, on
  the tile's flat 3 m centre platform) a perfect tracker of these commands would spend about 40 %
  (linear [-2, 2]) to 100 % (angular, xy command 0) of its steps on that platform, measuring flat
  ground. The spawn raises the base until every foot clears the terrain under it (as at training
  resets). `off_platform` in the output is the share of counted steps taken off the platform,
  `off_grid` the share taken past the tiles, on the flat border (about 3 % for the [-2, 2] ranges,
  from the outer columns; 10-13 % with one row of tiles).
- Disturbances OFF (no velocity pushes, no disturbance force): the table measures tracking of the
  commands, and a push would be an error the policy did not cause. The robot's randomisation
  (friction, payload, COM, Kp/Kd, motor strength, action delay) and the observation noise stay as in
  training: they model the robot and its sensors, not an external disturbance.
- Actions are the policy's deterministic (mean) output.
- Falls: a trial stops counting at its first termination (base contact, tilt, too low, diverged
  state (NaN or exploding speeds) or solver overflow): the step on which it terminates and every
  later step are excluded (the env resets that robot, and its later steps belong to another
  episode). The MSE is the pooled mean over every counted (trial, step) pair, and the fall rate
  (trials that terminated) is reported beside it.
- Every checkpoint sees the same robots and, up to falls, the same command sequence: the env seed is
  this tool's --seed (plus the repeat index), not the checkpoint's training seed.
- Trials: num_envs per repeat, repeats until `trials`; of the last repeat, envs evenly spread over
  its columns are kept (envs fill the columns in blocks, so its first envs would all be on the
  first columns' tile types).

Errors are measured on the base-frame velocities after each policy step against the command the
policy observed (and acted on) for that step: |v_xy - cmd_xy|^2 and (w_z - cmd_wz)^2.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
import time
from dataclasses import dataclass

import torch

from gimwarp.cli import check_int, resolve_device
from gimwarp.config import EnvConfig, mjcf_facts, replace
from gimwarp.config_io import git_commit
from gimwarp.table1 import (
    RANGES,
    TERRAINS,
    CommandRange,
    alive_mask,
    publish,
    tracking_mse,
)
from terrains import generators as gen
from terrains.grid import GridConfig, TypesConfig

# ------------------------------------------------------------------------------------------------
# The evaluation env


def _lerp(a: float, b: float, d: float) -> float:
    return a + (b - a) * d


def types_at_difficulty(types: TypesConfig, difficulty: float) -> TypesConfig:
    """Tile-type parameters whose every difficulty-dependent value (easy -> hard) is pinned at
    `difficulty`, so a grid row of any difficulty generates the tiles of `difficulty`."""
    d = difficulty
    r = dataclasses.replace

    def slope(s: gen.SlopeConfig) -> gen.SlopeConfig:
        v = _lerp(s.slope_easy, s.slope_hard, d)
        return r(s, slope_easy=v, slope_hard=v)

    rs = types.rough_slope
    noise = _lerp(rs.noise_easy, rs.noise_hard, d)
    st = types.stairs
    step = _lerp(st.step_easy, st.step_hard, d)
    di = types.discrete
    height = _lerp(di.height_easy, di.height_hard, d)
    ss = types.stepping_stones
    size, gap = _lerp(ss.size_easy, ss.size_hard, d), _lerp(ss.gap_easy, ss.gap_hard, d)
    ga = types.gaps
    trench = _lerp(ga.gap_easy, ga.gap_hard, d)
    return r(
        types,
        slope=slope(types.slope),
        rough_slope=r(rs, slope=slope(rs.slope), noise_easy=noise, noise_hard=noise),
        stairs=r(st, step_easy=step, step_hard=step),
        discrete=r(di, height_easy=height, height_hard=height),
        stepping_stones=r(ss, size_easy=size, size_hard=size, gap_easy=gap, gap_hard=gap),
        gaps=r(ga, gap_easy=trench, gap_hard=trench),
    )


def terrain_parameters(types: TypesConfig, terrain: str) -> dict[str, float]:
    """The pinned parameters of an evaluation terrain (for the record)."""
    if terrain == "slopes":
        return {"slope": types.slope.slope_easy}
    if terrain == "rough_slopes":
        return {"slope": types.rough_slope.slope.slope_easy, "noise": types.rough_slope.noise_easy}
    if terrain == "stairs":
        return {"step_height": types.stairs.step_easy, "tread": types.stairs.tread}
    if terrain == "discrete":
        return {"obstacle_height": types.discrete.height_easy}
    return {}


EVAL_ROWS = 3
"""Rows of an evaluation grid (all alike); the robots start on the middle one."""


def eval_grid(train_grid: GridConfig, terrain: str, difficulty: float, cols: int) -> GridConfig:
    """EVAL_ROWS rows at `difficulty`, `cols` columns of the terrain's types (training tile size
    etc.)."""
    return dataclasses.replace(
        train_grid,
        rows=EVAL_ROWS,
        cols=cols,
        proportions=dict(TERRAINS[terrain]),
        types=types_at_difficulty(train_grid.types, difficulty),
    )


def eval_env_config(
    train_env: EnvConfig,
    terrain: str,
    command_range: CommandRange,
    *,
    num_envs: int,
    steps: int,
    difficulty: float,
    seed: int,
    cols: int,
    grid: GridConfig | None = None,
    spawn_range: float | None = None,
) -> EnvConfig:
    """The checkpoint's env config turned into Table I's evaluation env (module docstring);
    spawn_range None: the tile less 0.5 m at each edge (`default_spawn_range`)."""
    grid_cfg = eval_grid(grid or train_env.terrain.grid, terrain, difficulty, cols)
    if spawn_range is None:
        spawn_range = default_spawn_range(grid_cfg)
    dt = train_env.sim.decimation * mjcf_facts()[0]  # go2.xml's physics timestep
    lin, ang = command_range.lin, command_range.ang
    return replace(
        train_env,
        **{
            "num_envs": num_envs,
            "seed": seed,
            "eval_mode": True,
            "eval_command_interval": 25,
            "episode_length_s": max(train_env.episode_length_s, (steps + 50) * dt),
            "terrain.kind": "grid",
            "terrain.grid": grid_cfg,
            "terrain.curriculum": False,
            "terrain.fixed_level": EVAL_ROWS // 2,
            "commands.lin_vel_x": (-lin, lin),
            "commands.lin_vel_y": (-lin, lin),
            "commands.ang_vel_z": (-ang, ang),
            "commands.max_lin_vel_x": max(train_env.commands.max_lin_vel_x, lin),
            "commands.small_command_threshold": 0.0,
            "commands.curriculum": False,
            "commands.heading_command": False,
            "domain_rand.push_interval_s": 0.0,
            "domain_rand.force_max": 0.0,
            "init.joint_pos_scale": (1.0, 1.0),
            "init.xy_range": spawn_range,
            "init.vel_range": 0.0,
            "init.random_episode_start": False,
        },
    )


def default_spawn_range(grid: GridConfig) -> float:
    """Half-width of the spawn square that covers a tile less 0.5 m at each edge, m."""
    return 0.5 * min(grid.tile_size) - 0.5


def kept_trials(num_envs: int, keep: int) -> torch.Tensor:
    """Indices of `keep` of `num_envs` envs, evenly spread: envs fill the grid's columns in
    consecutive blocks, so these keep the columns' shares of the tile types."""
    return torch.arange(keep) * num_envs // keep


def platform_half_width(types: TypesConfig, terrain: str) -> float:
    """Half the side of the flat centre platform of the terrain's tiles, m (stairs: the nominal
    minimum; the real one is up to one tread wider)."""
    platform = {
        "slopes": types.slope.platform,
        "rough_slopes": types.rough_slope.slope.platform,
        "stairs": types.stairs.platform,
        "discrete": types.discrete.platform,
    }[terrain]
    return 0.5 * platform


def rollout(env, actor, steps: int, platform_half: float = 0.0) -> dict[str, torch.Tensor]:
    """Run the deterministic policy for `steps` policy steps; the rollout log on the env's device.

    Besides the velocities, commands and terminations it records `off_platform`: whether the base
    is outside the flat centre platform of its tile (|dx| or |dy| > platform_half from its origin),
    i.e. whether the step was taken on the evaluated terrain; and `off_grid`: whether it is past
    the tiles, on the grid's flat border."""
    import warp as wp

    n, dev = env.num_envs, env.device
    cmd_t = wp.to_torch(env.command)
    lin_t = wp.to_torch(env.base_lin_vel)
    ang_t = wp.to_torch(env.base_ang_vel)
    pos_t = wp.to_torch(env.base_pos)
    origin_t = wp.to_torch(env.env_origin)
    tiles = torch.as_tensor(env.tile_origins.numpy().reshape(-1, 3)[:, :2], device=dev)
    half_tile = torch.as_tensor(env.cfg.terrain.grid.tile_size, device=dev) / 2
    grid_lo, grid_hi = tiles.amin(dim=0) - half_tile, tiles.amax(dim=0) + half_tile
    log = {
        "lin_vel_xy": torch.zeros((steps, n, 2), device=dev),
        "ang_vel_z": torch.zeros((steps, n), device=dev),
        "command": torch.zeros((steps, n, 3), device=dev),
        "terminated": torch.zeros((steps, n), dtype=torch.bool, device=dev),
        "time_out": torch.zeros((steps, n), dtype=torch.bool, device=dev),
        "off_platform": torch.zeros((steps, n), dtype=torch.bool, device=dev),
        "off_grid": torch.zeros((steps, n), dtype=torch.bool, device=dev),
    }
    env.log_interval = 1 << 30  # no episode logs needed
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(steps):
            log["command"][t] = cmd_t  # the command in this step's observation
            obs, _, done, extras = env.step(actor(obs))
            time_out = extras["time_outs"].bool()
            log["lin_vel_xy"][t] = lin_t[:, :2]
            log["ang_vel_z"][t] = ang_t[:, 2]
            log["terminated"][t] = done.bool() & ~time_out
            log["time_out"][t] = time_out
            xy = pos_t[:, :2]
            offset = (xy - origin_t[:, :2]).abs().amax(dim=1)
            log["off_platform"][t] = offset > platform_half
            log["off_grid"][t] = ((xy < grid_lo) | (xy > grid_hi)).any(dim=1)
    return log


def device_name(device: str) -> str:
    """The card's name (as nvidia-smi prints it) or "CPU"."""
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    return "CPU"


def _labels(checkpoints: list[str], variants: list[str]) -> list[str]:
    """Column label per checkpoint: its variant, qualified by the run folder when repeated."""
    labels = []
    for path, v in zip(checkpoints, variants, strict=True):
        if variants.count(v) > 1:
            run = os.path.basename(os.path.dirname(os.path.abspath(path)))
            v = f"{v} ({run}/{os.path.basename(path)})"
        labels.append(v)
    return labels


def evaluate(
    checkpoints: list[str],
    *,
    device: str = "cpu",
    num_envs: int = 4096,
    trials: int | None = None,
    difficulty: float = 0.5,
    steps: int = 500,
    seed: int = 1,
    terrains: tuple[str, ...] = tuple(TERRAINS),
    ranges: tuple[str, ...] = tuple(RANGES),
    cols: int = 4,
    grid: GridConfig | None = None,
    spawn_range: float | None = None,
    verbose: bool = True,
) -> dict:
    """Table I for each checkpoint: {"settings": ..., "results": [one dict per cell]}."""
    from gimwarp.env import Go2Env
    from gimwarp.export import load_policy

    trials = num_envs if trials is None else trials
    for name in terrains:
        if name not in TERRAINS:
            raise ValueError(f"terrain {name!r} is invalid: allowed {list(TERRAINS)}")
    for name in ranges:
        if name not in RANGES:
            raise ValueError(f"command range {name!r} is invalid: allowed {list(RANGES)}")
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty {difficulty!r} is invalid: allowed [0, 1]")
    check_int("--num-envs", num_envs, 1)
    check_int("--trials", trials, 1)
    check_int("--steps", steps, 1)
    check_int("--cols", cols, 1)
    repeats = math.ceil(trials / num_envs)
    commit = git_commit()  # of the code that runs, not of the tree when the tables are written
    loaded = [(*load_policy(p), None) for p in checkpoints]
    variants = [cfg.variant for _, cfg, _ in loaded]
    grids = [grid or cfg.env.terrain.grid for _, cfg, _ in loaded]
    tile_half = min(0.5 * min(g.tile_size) for g in grids)
    if spawn_range is not None and not 0.0 <= spawn_range <= tile_half:
        raise ValueError(
            f"spawn_range {spawn_range!r} is invalid: allowed [0, {tile_half:g}] m (half a tile)"
        )
    spawn_ranges = sorted({spawn_range if spawn_range is not None else default_spawn_range(g) for g in grids})
    grid_seeds = sorted({g.seed + seed + rep for g in grids for rep in range(repeats)})
    labels = _labels(list(checkpoints), variants)
    results, terrain_record = [], {}
    t_start = time.perf_counter()
    for (actor, cfg, _), path, label in zip(loaded, checkpoints, labels, strict=True):
        for terrain in terrains:
            for rname in ranges:
                crange = RANGES[rname]
                logs = []
                for rep in range(repeats):
                    env_cfg = eval_env_config(
                        cfg.env,
                        terrain,
                        crange,
                        num_envs=num_envs,
                        steps=steps,
                        difficulty=difficulty,
                        seed=seed + rep,
                        cols=cols,
                        grid=grid,
                        spawn_range=spawn_range,
                    )
                    terrain_record[terrain] = {
                        "types": dict(TERRAINS[terrain]),
                        "difficulty": difficulty,
                        **terrain_parameters(env_cfg.terrain.grid.types, terrain),
                    }
                    env = Go2Env(env_cfg, device=device)
                    actor.to(env.device)
                    half = platform_half_width(env_cfg.terrain.grid.types, terrain)
                    log = rollout(env, actor, steps, half)
                    del env
                    if bool(log["time_out"].any()):
                        raise RuntimeError("a trial timed out: the episode limit should exceed --steps")
                    idx = kept_trials(num_envs, min(num_envs, trials - rep * num_envs)).to(
                        log["terminated"].device
                    )
                    logs.append({k: v[:, idx] for k, v in log.items()})
                cat = {k: torch.cat([lg[k] for lg in logs], dim=1) for k in logs[0]}
                alive = alive_mask(cat["terminated"])
                m = tracking_mse(cat["lin_vel_xy"], cat["ang_vel_z"], cat["command"], alive)
                counted = alive.sum().clamp(min=1)
                m["off_platform"] = float((cat["off_platform"] & alive).sum() / counted)
                m["off_grid"] = float((cat["off_grid"] & alive).sum() / counted)
                cell = {
                    "checkpoint": os.path.abspath(path),
                    "label": label,
                    "variant": cfg.variant,
                    "terrain": terrain,
                    "range": rname,
                    "lin_range": crange.lin,
                    "ang_range": crange.ang,
                    **m,
                }
                results.append(cell)
                if verbose:
                    print(
                        f"{label:>24} {terrain:>13} {rname:>13}: lin {m['lin_mse']:.4f}  "
                        f"ang {m['ang_mse']:.4f}  falls {m['fall_rate']:.3f}  "
                        f"off platform {m['off_platform']:.2f}  off grid {m['off_grid']:.3f}  "
                        f"({time.perf_counter() - t_start:.0f} s)",
                        flush=True,
                    )
    settings = {
        "card": device_name(device),
        "device": device,
        "commit": commit,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "num_envs": num_envs,
        "trials": trials,
        "repeats": repeats,
        "steps": steps,
        "command_interval": 25,
        "difficulty": difficulty,
        "seed": seed,
        "grid_seeds": grid_seeds,
        "spawn_range": spawn_ranges[0] if len(spawn_ranges) == 1 else spawn_ranges,
        "cols": cols,
        "terrains": terrain_record,
        "ranges": {k: dataclasses.asdict(RANGES[k]) for k in ranges},
        "checkpoints": [os.path.abspath(p) for p in checkpoints],
        "labels": labels,
        "disturbances": "pushes and disturbance force off; robot randomisation and observation noise "
        "as in training",
        "falls": "a trial stops counting at its first termination (that step excluded); fall_rate reported",
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    return {"settings": settings, "results": results}


@dataclass
class EvaluateArgs:
    checkpoint: list[str]
    """One or more model_<it>.pt written by train.py or exported policy.onnx files (gim.json beside
    each), each evaluated with its saved config/variant."""
    device: str = "cuda"
    """Warp / torch device: "cuda", "cuda:N" or "cpu"."""
    num_envs: int = 4096
    """Parallel envs (trials) per rollout."""
    trials: int | None = None
    """Trials per cell (rollouts of num_envs are repeated with the next seed until reached); None:
    num_envs."""
    difficulty: float = 0.5
    """Terrain difficulty in [0, 1] of every evaluation terrain (the training grid's row i has i/10)."""
    steps: int = 500
    """Policy steps per rollout (50 Hz: 500 = 10 s, 20 command switches)."""
    seed: int = 1
    """Env seed of the evaluation (robot randomisation, commands, terrain noise), the same for
    every checkpoint."""
    terrains: tuple[str, ...] = tuple(TERRAINS)
    """Evaluation terrains: any of slopes, rough_slopes, stairs, discrete."""
    ranges: tuple[str, ...] = tuple(RANGES)
    """Command ranges: any of linear, angular, combined_1_1, combined_2_2."""
    cols: int = 4
    """Grid columns of each evaluation terrain (envs are spread over them in blocks)."""
    spawn_range: float | None = None
    """Robots start at a uniform point of the square of this half-width (m) around their tile's
    centre; None: the tile less 0.5 m at each edge (on the evaluated terrain); 1.0: the training
    spawn, on the tile's flat centre platform."""
    out_dir: str = "results/table1"
    """Folder of table1.json, table1.csv and table1.txt."""


def main(args: EvaluateArgs) -> dict:
    resolve_device(args.device)
    report = evaluate(
        list(args.checkpoint),
        device=args.device,
        num_envs=args.num_envs,
        trials=args.trials,
        difficulty=args.difficulty,
        steps=args.steps,
        seed=args.seed,
        terrains=tuple(args.terrains),
        ranges=tuple(args.ranges),
        cols=args.cols,
        spawn_range=args.spawn_range,
    )
    return publish(report, args.out_dir)


if __name__ == "__main__":
    import tyro

    main(tyro.cli(EvaluateArgs))
