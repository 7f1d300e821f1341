"""Table I's definitions and files: the evaluation terrains and command ranges, the tracking
metric (pure), and the table as the paper lays it out. gimwarp/evaluate.py runs the rollouts;

    python -m gimwarp.table1 --reports results/table1_A results/table1_B --out-dir results/table1_AB

puts reports evaluated apart (same protocol) side by side."""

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
    if "columns" in s:  # merged from reports evaluated apart: each column's own card and commit
        seed_each = s["seed"] == "per column"
        where = "; ".join(
            f"{lab}: {c['card']}, commit {str(c['commit'])[:7]}"
            + (f", seed {c.get('seed')}" if seed_each else "")
            for lab, c in s["columns"].items()
        )
        where = f"num_envs {s['num_envs']}, seed {s['seed']}; {where}"
    else:
        where = f"card {s['card']}, num_envs {s['num_envs']}, seed {s['seed']}, commit {s['commit']}"
    footer = (
        f"{where}\n"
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
        column = s.get("columns", {}).get(c["label"], s)  # a merged report's columns differ in both
        extra = {
            "difficulty": s["difficulty"],
            "steps": s["steps"],
            "card": column["card"],
            "commit": column["commit"],
        }
        w.writerow({**{k: c[k] for k in fields}, **extra})
    atomic_write_text(paths[1], buf.getvalue())
    atomic_write_text(paths[2], format_table(report) + "\n")
    return paths


# ------------------------------------------------------------------------------------------------
# Side by side: reports evaluated apart (a checkpoint per session; older checkpoints are not kept)

PROTOCOL_KEYS = (
    "num_envs",
    "trials",
    "repeats",
    "steps",
    "command_interval",
    "difficulty",
    "seed",
    "grid_seeds",
    "spawn_range",
    "cols",
    "ranges",
    "terrains",
    "disturbances",
    "falls",
)
"""Settings that define the trials: reports put side by side must agree in all of them (the card,
commit and date of each column may differ)."""


SEED_KEYS = ("seed", "grid_seeds")
"""The protocol's random draws (robots, commands, spawn points, terrain noise): with
seeds_may_differ, the columns may differ in these alone, and each column keeps its own."""


def merge_reports(
    reports: list[dict], labels: list[str] | None = None, seeds_may_differ: bool = False
) -> dict:
    """One Table I of several gimwarp.evaluate reports, their columns side by side in order.

    The reports must share the protocol (PROTOCOL_KEYS): the same trials, terrains, ranges and
    seeds, so that each column saw the same robots, commands and spawn points. Each column keeps
    the card and commit of its own report. labels renames the columns (one per column over all
    reports); the merged labels must be unique. seeds_may_differ also admits reports that differ
    in SEED_KEYS only (one policy at several evaluation seeds: how far the columns move by the
    evaluation's own draws); each column then keeps its seed.
    """
    if not reports:
        raise ValueError("--reports is empty: allowed one or more table1.json reports")
    keys = [k for k in PROTOCOL_KEYS if not (seeds_may_differ and k in SEED_KEYS)]
    first = reports[0]["settings"]
    for i, report in enumerate(reports[1:], start=2):
        s = report["settings"]
        differ = [k for k in keys if s.get(k) != first.get(k)]
        if differ:
            shown = ", ".join(f"{k} {s.get(k)!r} (first: {first.get(k)!r})" for k in differ)
            hint = "" if seeds_may_differ else " (or in all but the seeds, with --seeds-may-differ)"
            raise ValueError(
                f"--reports: report {i} was evaluated under another protocol than the first: {shown}; "
                "allowed only reports that agree in " + ", ".join(keys) + hint
            )
    old = [(i, label) for i, r in enumerate(reports) for label in r["settings"]["labels"]]
    new = list(labels) if labels else [label for _, label in old]
    if len(new) != len(old):
        raise ValueError(f"--labels has {len(new)} labels: allowed one per column, {len(old)} here")
    duplicates = sorted({x for x in new if new.count(x) > 1})
    if duplicates:
        raise ValueError(
            f"--labels: the columns' labels {duplicates} repeat: allowed unique labels (pass --labels)"
        )
    rename = dict(zip(old, new, strict=True))
    results, checkpoints, columns = [], [], {}
    for i, report in enumerate(reports):
        s = report["settings"]
        for label, checkpoint in zip(s["labels"], s["checkpoints"], strict=True):
            checkpoints.append(checkpoint)
            # a merged report's columns keep theirs (those merged before seeds were kept get the report's)
            own = s.get("columns", {}).get(label) or {
                "card": s["card"],
                "commit": s["commit"],
                "date": s.get("date"),
            }
            columns[rename[(i, label)]] = {"seed": s.get("seed"), **own}
        results += [{**c, "label": rename[(i, c["label"])]} for c in report["results"]]
    settings = {k: first[k] for k in PROTOCOL_KEYS if k in first}
    if any(r["settings"].get(k) != first.get(k) for r in reports for k in SEED_KEYS):
        settings.update({k: "per column" for k in SEED_KEYS})
    one = {k: {c[k] for c in columns.values()} for k in ("card", "commit")}
    settings.update(
        labels=new,
        checkpoints=checkpoints,
        columns=columns,
        card=next(iter(one["card"])) if len(one["card"]) == 1 else "per column",
        commit=next(iter(one["commit"])) if len(one["commit"]) == 1 else "per column",
    )
    return {"settings": settings, "results": results}


def read_report(path: str) -> dict:
    """A table1.json, given as the file or the folder that holds it."""
    if os.path.isdir(path):
        path = os.path.join(path, "table1.json")
    if not os.path.isfile(path):
        raise ValueError(f"--reports: {path!r} is not a table1.json: allowed gimwarp.evaluate's reports")
    with open(path) as f:
        return json.load(f)


@dataclass
class MergeArgs:
    reports: tuple[str, ...]
    """table1.json files of gimwarp.evaluate (or their folders), one or more columns each."""
    labels: tuple[str, ...] | None = None
    """Column labels, one per column over all reports in order; None: the reports' own."""
    out_dir: str = "results/table1_merged"
    """Folder of the merged table1.json, table1.csv and table1.txt."""
    seeds_may_differ: bool = False
    """Also admit reports that differ in the evaluation seed alone (one policy at several seeds:
    the spread its own draws make); each column keeps its seed."""


def publish(report: dict, out_dir: str) -> dict:
    """Write the report's files into out_dir, print the table and the files written (the end of
    gimwarp.evaluate's and of the merge's CLI)."""
    paths = write_report(report, out_dir)
    print(format_table(report))
    for p in paths:
        print(f"wrote {p}")
    return report


def main(args: MergeArgs) -> dict:
    report = merge_reports(
        [read_report(p) for p in args.reports],
        list(args.labels) if args.labels else None,
        seeds_may_differ=args.seeds_may_differ,
    )
    return publish(report, args.out_dir)


if __name__ == "__main__":
    import tyro

    main(tyro.cli(MergeArgs))
