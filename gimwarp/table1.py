"""Table I's definitions and files: the evaluation terrains and command ranges, the tracking
metric (pure), and the table as the paper lays it out. gimwarp/evaluate.py runs the rollouts."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import torch

from gimwarp.config_io import atomic_write_text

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
    fields += ["fall_rate", "off_platform", "off_grid", "counted_steps", "trials", "checkpoint"]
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
