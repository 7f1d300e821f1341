"""Table I of the paper: velocity-tracking MSE under frequent command switching.

    python -m gimwarp.evaluate --checkpoint logs/gimloco/<run>/model_2000.pt \
        logs/himloco/<run>/model_2000.pt --device cuda --num-envs 4096 --trials 4096 \
        [--difficulty 0.5] [--steps 500] [--out-dir DIR]

Protocol (docs/EVAL.md, paper Table I), and the choices the paper leaves open:

- One env per (checkpoint, evaluation terrain, command range, repeat). The terrain is a grid of ONE
  row at the fixed `difficulty` (recorded in the output) whose columns hold only that terrain's tile
  types: slopes = slope_up / slope_down, rough slopes = rough_slope, stairs = stairs_up /
  stairs_down, discrete = discrete obstacles. The grid's row difficulty is always i / rows (0 for
  one row), so the tile parameters are pinned instead: every "easy" and "hard" parameter of the type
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
  resets). `off_platform` in the output is the share of counted steps taken off the platform.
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
import json
import math
import os
import time
from dataclasses import dataclass

import torch

from gimwarp.config import EnvConfig, mjcf_facts, replace
from gimwarp.config_io import atomic_write_text, git_commit
from terrains import generators as gen
from terrains.grid import GridConfig, TypesConfig

TERRAINS: dict[str, dict[str, float]] = {
    "slopes": {"slope_up": 0.5, "slope_down": 0.5},
    "rough_slopes": {"rough_slope": 1.0},
    "stairs": {"stairs_up": 0.5, "stairs_down": 0.5},
    "discrete": {"discrete": 1.0},
}
"""Evaluation terrains of Table I: tile-type mix of the grid's columns."""

TERRAIN_TITLES = {
    "slopes": "Slopes",
    "rough_slopes": "Rough Slopes",
    "stairs": "Stairs",
    "discrete": "Discrete",
}


@dataclass(frozen=True)
class CommandRange:
    """A Table I command range: vx, vy ~ U(-lin, lin), wz ~ U(-ang, ang)."""

    lin: float
    """Half-range of vx and vy, m/s."""
    ang: float
    """Half-range of wz, rad/s."""
    kind: str
    """"Linear", "Angular" or "Combined": which MSEs the paper reports for it."""
    label: str
    """The paper's range text."""


RANGES: dict[str, CommandRange] = {
    "linear": CommandRange(2.0, 0.0, "Linear", "[-2, 2] m/s"),
    "angular": CommandRange(0.0, 2.0, "Angular", "[-2, 2] rad/s"),
    "combined_1_1": CommandRange(1.0, 1.0, "Combined", "[-1, 1] m/s, [-1, 1] rad/s"),
    "combined_2_2": CommandRange(2.0, 2.0, "Combined", "[-2, 2] m/s, [-2, 2] rad/s"),
}
"""Command ranges of Table I."""


# ------------------------------------------------------------------------------------------------
# The metric (pure)


def alive_mask(terminated) -> torch.Tensor:
    """(T, N) bool: trial n still counts at step t, i.e. it did not terminate at any step <= t.

    `terminated[t, n]` is True when trial n's episode ended by a termination on step t."""
    terminated = torch.as_tensor(terminated, dtype=torch.bool)
    return torch.cumsum(terminated.to(torch.int32), dim=0) == 0


def tracking_mse(lin_vel_xy, ang_vel_z, command, alive) -> dict[str, float]:
    """Table I's metrics from a rollout log (torch tensors or numpy arrays).

    Args:
        lin_vel_xy: (T, N, 2) base-frame linear velocity (x, y) after each policy step, m/s.
        ang_vel_z: (T, N) base yaw rate after each step, rad/s.
        command: (T, N, 3) the (vx, vy, wz) command in force during each step.
        alive: (T, N) bool, which (step, trial) pairs count (`alive_mask`); once False for a trial
            it is expected to stay False.

    Returns:
        lin_mse: mean of |v_xy - cmd_xy|^2 over the counted pairs; ang_mse: mean of
        (w_z - cmd_wz)^2; fall_rate: fraction of trials with an uncounted last step (they fell);
        counted_steps, trials. The means are NaN when nothing counts.
    """
    v = torch.as_tensor(lin_vel_xy, dtype=torch.float64)
    w = torch.as_tensor(ang_vel_z, dtype=torch.float64)
    c = torch.as_tensor(command, dtype=torch.float64)
    a = torch.as_tensor(alive, dtype=torch.bool).to(v.device)
    if v.shape[:2] != a.shape or w.shape != a.shape or c.shape[:2] != a.shape:
        raise ValueError(
            f"tracking_mse: shapes v {tuple(v.shape)}, w {tuple(w.shape)}, cmd {tuple(c.shape)} and "
            f"alive {tuple(a.shape)} disagree (expected (T, N, 2), (T, N), (T, N, 3), (T, N))"
        )
    lin_err = ((v - c[..., :2]) ** 2).sum(-1)
    ang_err = (w - c[..., 2]) ** 2
    weight = a.to(torch.float64)
    counted = float(weight.sum())
    nan = float("nan")
    return {
        "lin_mse": float((lin_err * weight).sum()) / counted if counted else nan,
        "ang_mse": float((ang_err * weight).sum()) / counted if counted else nan,
        "fall_rate": float((~a[-1]).to(torch.float64).mean()) if a.numel() else nan,
        "counted_steps": int(counted),
        "trials": int(a.shape[1]),
    }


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


def eval_grid(train_grid: GridConfig, terrain: str, difficulty: float, cols: int) -> GridConfig:
    """One row at `difficulty`, `cols` columns of the terrain's types (training tile size etc.)."""
    return dataclasses.replace(
        train_grid,
        rows=1,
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
    i.e. whether the step was taken on the evaluated terrain."""
    import warp as wp

    n, dev = env.num_envs, env.device
    cmd_t = wp.to_torch(env.command)
    lin_t = wp.to_torch(env.base_lin_vel)
    ang_t = wp.to_torch(env.base_ang_vel)
    pos_t = wp.to_torch(env.base_pos)
    origin_t = wp.to_torch(env.env_origin)
    log = {
        "lin_vel_xy": torch.zeros((steps, n, 2), device=dev),
        "ang_vel_z": torch.zeros((steps, n), device=dev),
        "command": torch.zeros((steps, n, 3), device=dev),
        "terminated": torch.zeros((steps, n), dtype=torch.bool, device=dev),
        "time_out": torch.zeros((steps, n), dtype=torch.bool, device=dev),
        "off_platform": torch.zeros((steps, n), dtype=torch.bool, device=dev),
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
            offset = (pos_t[:, :2] - origin_t[:, :2]).abs().amax(dim=1)
            log["off_platform"][t] = offset > platform_half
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

    trials = trials or num_envs
    for name in terrains:
        if name not in TERRAINS:
            raise ValueError(f"terrain {name!r} is invalid: allowed {list(TERRAINS)}")
    for name in ranges:
        if name not in RANGES:
            raise ValueError(f"command range {name!r} is invalid: allowed {list(RANGES)}")
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty {difficulty!r} is invalid: allowed [0, 1]")
    if num_envs < 1 or trials < 1 or steps < 1:
        raise ValueError("num_envs, trials and steps must be >= 1")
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
                        f"off platform {m['off_platform']:.2f}  ({time.perf_counter() - t_start:.0f} s)",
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


# ------------------------------------------------------------------------------------------------
# Output


def _cell_text(cell: dict, kind: str) -> str:
    lin, ang, falls = cell["lin_mse"], cell["ang_mse"], cell["fall_rate"]
    if kind == "Linear":
        text = f"{lin:.3f}"
    elif kind == "Angular":
        text = f"{ang:.3f}"
    else:
        text = f"{lin:.3f} / {ang:.3f}"
    return f"{text} ({100 * falls:.0f}%)"


def format_table(report: dict) -> str:
    """The results laid out like the paper's Table I (terrain, velocity type, range; one column per
    checkpoint); each cell: the MSE(s) the paper reports for that range, then the fall rate."""
    s, results = report["settings"], report["results"]
    labels = s["labels"]
    cells = {(c["label"], c["terrain"], c["range"]): c for c in results}
    terrains = list(dict.fromkeys(c["terrain"] for c in results))
    ranges = list(dict.fromkeys(c["range"] for c in results))
    head = ["Terrain Types", "Velocity Types", "Ranges", *labels]
    rows = []
    for terrain in terrains:
        for k, rname in enumerate(ranges):
            cr = RANGES[rname]
            row = [TERRAIN_TITLES[terrain] if k == 0 else "", cr.kind, cr.label]
            for label in labels:
                c = cells.get((label, terrain, rname))
                row.append(_cell_text(c, cr.kind) if c else "-")
            rows.append(row)
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(r):
        return "  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip()

    title = (
        f"TABLE I: tracking MSE (lower is better; in brackets: trials that fell) over {s['trials']} trials x "
        f"{s['steps']} steps, command resampled every {s['command_interval']} steps"
    )
    terrain_text = "; ".join(
        f"{t}: " + ", ".join(f"{k} {v:g}" for k, v in rec.items() if k not in ("types",))
        for t, rec in s["terrains"].items()
    )
    footer = (
        f"card {s['card']}, num_envs {s['num_envs']}, seed {s['seed']}, commit {s['commit']}\n"
        f"spawn: within +/-{s.get('spawn_range', 1.0)} m of the tile centre, from standstill\n"
        f"terrains: {terrain_text}\n"
        f"checkpoints: " + "; ".join(f"{lab} = {p}" for lab, p in zip(labels, s["checkpoints"], strict=True))
    )
    sep = "-" * len(line(head))
    return "\n".join([title, sep, line(head), sep, *(line(r) for r in rows), sep, footer])


def write_report(report: dict, out_dir: str) -> list[str]:
    """table1.json (settings + cells), table1.csv (one row per cell) and table1.txt (the table)."""
    import csv
    import io

    os.makedirs(out_dir, exist_ok=True)
    paths = [os.path.join(out_dir, f"table1.{ext}") for ext in ("json", "csv", "txt")]
    atomic_write_text(paths[0], json.dumps(report, indent=1))
    fields = ["label", "variant", "terrain", "range", "lin_range", "ang_range", "lin_mse", "ang_mse"]
    fields += ["fall_rate", "off_platform", "counted_steps", "trials", "checkpoint"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=[*fields, "difficulty", "steps", "card", "commit"])
    w.writeheader()
    s = report["settings"]
    for c in report["results"]:
        extra = {"difficulty": s["difficulty"], "steps": s["steps"], "card": s["card"], "commit": s["commit"]}
        w.writerow({**{k: c[k] for k in fields}, **extra})
    atomic_write_text(paths[1], buf.getvalue())
    atomic_write_text(paths[2], format_table(report) + "\n")
    return paths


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
    paths = write_report(report, args.out_dir)
    print(format_table(report))
    for p in paths:
        print(f"wrote {p}")
    return report


if __name__ == "__main__":
    import tyro

    main(tyro.cli(EvaluateArgs))
