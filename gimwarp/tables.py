"""Tables II, III, IV and Fig. 4 of the paper from training logs (rsl-rl's TensorBoard scalars).

    python -m gimwarp.tables --runs logs/gimloco/run_seed1 logs/gimloco/run_seed2 logs/himloco/... \
        [--out-dir results/tables] [--last-fraction 0.1]

A path may also be a folder of runs (e.g. logs/): every folder below it holding TensorBoard event
files is a run. Each run's variant and seed come from its config.yaml (train.py writes it). Runs of
one variant whose configs differ in more than the seed and run length are kept apart, as a group
each, named by the settings that differ ("gimloco [estimator.learning_rate_scale=0.01]"): an A/B
of two settings is then two columns, not two "seeds" of one.

Scalars (tags as rsl-rl's logger writes the env's extras["log"] keys, which contain a "/"):
NLTS "Metrics/NLTS", NATS "Metrics/NATS", mean terrain level "Curriculum/terrain_level" (MRTL),
max velocity command "Curriculum/max_command_x" (MVC); timings "Perf/collection_time" and
"Perf/learning_time" (seconds per iteration).

- Table II / III: per run, the mean of each metric over the last `last_fraction` of its
  iterations (paper: iterations 1800-2000 of 2000); per variant, the mean and the sample standard
  deviation (ddof 1; NaN for a single seed) of those values over its runs (seeds). The paper says
  only "averaging data from the final stage ... across five random seeds": this std is the spread
  of the seeds' final means, not the time-average of Fig. 4's per-iteration band.
- Table IV: per run, the mean learning and collection time per iteration, skipping the first
  iteration (it includes compilation / graph capture); per variant, the mean over its runs.
- Time to a target (issue "Train on the GPU": NLTS >= 0.8 on flat ground, mean terrain level >= 5
  on the grid): per run, the first iteration whose value reaches the target and the training time
  until the end of it, the sum of collection + learning times of that iteration and every earlier
  one (start-up excluded; it adds up across resumed chunks, where wall-clock stamps would not).
- Fig. 4: four panels (NLTS, NATS, MRTL, MVC) against the iteration; per variant the mean over its
  runs and a +- one standard deviation band, over the iterations every run of the variant logged.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass

import numpy as np
import yaml

from gimwarp.config_io import atomic_write_text

METRICS = {
    "NLTS": "Metrics/NLTS",
    "NATS": "Metrics/NATS",
    "MRTL": "Curriculum/terrain_level",
    "MVC": "Curriculum/max_command_x",
}
"""Table II/III metric -> TensorBoard tag."""

METRIC_TITLES = {
    "NLTS": "Normalised linear tracking score",
    "NATS": "Normalised angular tracking score",
    "MRTL": "Mean reachable terrain level",
    "MVC": "Max velocity command (m/s)",
    "learning_time": "Learning time (s)",
    "collection_time": "Collection time (s)",
    "iteration_time": "Collection + learning (s)",
}

TIMES = {"learning_time": "Perf/learning_time", "collection_time": "Perf/collection_time"}
"""Table IV column -> TensorBoard tag (seconds per iteration)."""


@dataclass
class Run:
    """One training run's logged scalars and identity."""

    path: str
    """The run folder."""
    variant: str
    """From config.yaml (or the parent folder's name without one)."""
    seed: int | None
    """env.seed from config.yaml."""
    num_envs: int | None
    """env.num_envs from config.yaml."""
    scalars: dict[str, tuple[np.ndarray, np.ndarray]]
    """Tag -> (iterations, values), sorted by iteration, one value per iteration."""
    settings: dict = dataclasses.field(default_factory=dict)
    """config.yaml flattened to dotted keys ({} without one)."""
    resumes: list[int] = dataclasses.field(default_factory=list)
    """Iterations at which a part of the run began from a checkpoint (see resume_iterations)."""


NOT_A_SETTING = ("env.seed", "max_iterations", "save_interval", "logger", "log_project")
"""Config keys in which runs of one setting may differ (the seed, the run's length, logging)."""
MAX_LABEL_KEYS = 3
"""Differing settings named in a group's label; more are counted."""


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _fill_older(settings: dict) -> dict:
    """The settings of a config saved before some fields existed, completed as its run trained: a
    field added since takes today's default, or the value train_config's
    FIELD_VALUE_BEFORE_IT_EXISTED gives where the default changed. So two runs differ by what they
    ran with, not by when they were saved. ({} stays {}: a run without config.yaml.)"""
    from gimwarp.config_io import to_dict
    from gimwarp.train_config import FIELD_VALUE_BEFORE_IT_EXISTED, TrainConfig

    if not settings:
        return {}
    out = {**_flatten(to_dict(TrainConfig())), **settings}
    for (group, name), value in FIELD_VALUE_BEFORE_IT_EXISTED.items():
        if f"{group}.{name}" not in settings:
            out[f"{group}.{name}"] = value
    return out


def group_by_settings(runs: list[Run]) -> list[Run]:
    """The runs with `variant` renamed where runs of one variant differ in a setting (a config key
    other than NOT_A_SETTING): "variant [key=value, ...]" with the keys that differ within the
    variant, the same name for runs of the same setting (seeds of one group)."""
    out = []
    for v in dict.fromkeys(r.variant for r in runs):
        mine = [r for r in runs if r.variant == v]
        filled = [_fill_older(r.settings) for r in mine]
        keys = sorted({k for f in filled for k in f} - set(NOT_A_SETTING))
        differing = [
            k for k in keys if len({json.dumps(f.get(k, "<absent>"), default=str) for f in filled}) > 1
        ]
        for r, f in zip(mine, filled, strict=True):
            if not differing:
                out.append(r)
                continue
            named = [f"{k}={f.get(k, '<absent>')}" for k in differing[:MAX_LABEL_KEYS]]
            if len(differing) > MAX_LABEL_KEYS:
                # the unnamed keys' values as a short hash: two settings that agree on the named
                # keys must not share a label (they would be averaged as seeds of one)
                rest = json.dumps([f.get(k, "<absent>") for k in differing[MAX_LABEL_KEYS:]], default=str)
                digest = hashlib.sha1(rest.encode()).hexdigest()[:6]
                named.append(f"+{len(differing) - MAX_LABEL_KEYS} more #{digest}")
            out.append(dataclasses.replace(r, variant=f"{v} [{', '.join(named)}]"))
    return out


def _has_events(folder: str) -> bool:
    return any(n.startswith("events.out.tfevents") for n in os.listdir(folder))


def discover_runs(paths: list[str]) -> list[str]:
    """Run folders: each path that holds event files, else every folder below it that does."""
    found = []
    for p in paths:
        if not os.path.isdir(p):
            raise ValueError(f"--runs {p!r} is invalid: allowed existing run folders (or folders of runs)")
        if _has_events(p):
            found.append(p)
            continue
        below = sorted(root for root, _, _ in os.walk(p) if _has_events(root))
        if not below:
            raise ValueError(f"--runs {p!r}: no TensorBoard event files in it or below it")
        found.extend(below)
    return list(dict.fromkeys(os.path.normpath(f) for f in found))


def read_scalars(run_dir: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every scalar of a run's event files (all files of the folder, e.g. after a resume); where an
    iteration was logged twice the later value wins."""
    from tensorboard.backend.event_processing.event_accumulator import SCALARS, EventAccumulator

    gz = [n for n in os.listdir(run_dir) if n.startswith("events.out.tfevents") and n.endswith(".gz")]
    with tempfile.TemporaryDirectory() as plain:
        if gz:  # results/ keeps its logs gzipped (4x smaller); TensorBoard reads plain files only
            for n in os.listdir(run_dir):
                if n.startswith("events.out.tfevents") and not n.endswith(".gz"):
                    shutil.copy(os.path.join(run_dir, n), plain)
            for n in gz:
                with gzip.open(os.path.join(run_dir, n), "rb") as src:
                    with open(os.path.join(plain, n[:-3]), "wb") as dst:
                        shutil.copyfileobj(src, dst)
        acc = EventAccumulator(plain if gz else run_dir, size_guidance={SCALARS: 0})
        acc.Reload()
    out = {}
    for tag in acc.Tags()[SCALARS]:
        last: dict[int, float] = {}
        for e in acc.Scalars(tag):
            last[int(e.step)] = float(e.value)
        steps = np.array(sorted(last), dtype=np.int64)
        out[tag] = (steps, np.array([last[s] for s in steps], dtype=np.float64))
    return out


def resume_iterations(run_dir: str, last_iteration: int) -> list[int]:
    """The first iteration of every part of a run that began from a checkpoint: N + 1 for each
    earlier part's record run_info_to_N[_k].json (train.py keeps it on a resume in the same
    folder; scripts/collect_chunk.sh writes one per device chunk, the last one included, hence
    N < last_iteration). A resumed part's first iterations end episodes that began part-way, so
    its scores jump there: the curves mark these iterations."""
    ends = set()
    for n in os.listdir(run_dir):
        stem = n.removeprefix("run_info_to_").removesuffix(".json").split("_")[0]
        if n.startswith("run_info_to_") and n.endswith(".json") and stem.isdigit():
            ends.add(int(stem))
    return [n + 1 for n in sorted(ends) if n < last_iteration]


def load_run(run_dir: str) -> Run:
    cfg_path = os.path.join(run_dir, "config.yaml")
    variant, seed, num_envs = os.path.basename(os.path.dirname(os.path.abspath(run_dir))), None, None
    cfg = {}
    if os.path.isfile(cfg_path):
        with open(cfg_path) as f:
            cfg = yaml.safe_load(f) or {}
        variant = cfg.get("variant", variant)
        env = cfg.get("env", {}) or {}
        seed, num_envs = env.get("seed"), env.get("num_envs")
    scalars = _finite(read_scalars(run_dir))
    last = max((int(steps[-1]) for steps, _ in scalars.values() if len(steps)), default=-1)
    resumes = resume_iterations(run_dir, last)
    return Run(os.path.normpath(run_dir), variant, seed, num_envs, scalars, _flatten(cfg), resumes)


def _finite(scalars: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Drop NaN/inf values: runs logged before commit bf5a3c0 have NaN NLTS/NATS in every interval in
    which an env diverged (its NaN reward reached the episode sums)."""
    out = {}
    for tag, (steps, values) in scalars.items():
        ok = np.isfinite(values)
        out[tag] = (steps[ok], values[ok])
    return out


def up_to(run: Run, last_iteration: int) -> Run:
    """The run cut after `last_iteration` (kept): runs of different lengths compared at one iteration."""
    cut = {t: (s[s <= last_iteration], v[s <= last_iteration]) for t, (s, v) in run.scalars.items()}
    return dataclasses.replace(run, scalars=cut)


# ------------------------------------------------------------------------------------------------
# Reductions (pure)


def final_value(steps: np.ndarray, values: np.ndarray, last_fraction: float) -> float:
    """Mean of the values logged in the last `last_fraction` of the iterations (0.1 of 2000:
    iterations 1800-1999), at least the last value; NaN if there are none. The window is one of
    iterations, not of logged values, so values dropped as non-finite do not move it earlier."""
    if len(values) == 0:
        return float("nan")
    last = int(steps[-1])
    first = last + 1 - max(1, round(last_fraction * (last + 1)))
    return float(np.mean(values[steps >= first]))


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; NaN for fewer than two values)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return float("nan"), float("nan")
    std = float(v.std(ddof=1)) if len(v) > 1 else float("nan")
    return float(v.mean()), std


def per_iteration_time(values: np.ndarray) -> float:
    """Mean over the iterations after the first (all of them when only one was logged)."""
    if len(values) == 0:
        return float("nan")
    return float(np.mean(values[1:] if len(values) > 1 else values))


def training_minutes(run: Run, iteration: int) -> float:
    """Collection + learning time logged up to and including `iteration`, in minutes (NaN when the
    run logged no times)."""
    seconds = 0.0
    for tag in TIMES.values():
        if tag not in run.scalars:
            return float("nan")
        steps, values = run.scalars[tag]
        seconds += float(values[steps <= iteration].sum())
    return seconds / 60.0


def time_to_reach(run: Run, tag: str, target: float) -> tuple[int | None, float]:
    """(First iteration whose `tag` value is >= target, training minutes to the end of it); (None,
    NaN) when it is never reached."""
    if tag not in run.scalars:
        return None, float("nan")
    steps, values = run.scalars[tag]
    hit = np.flatnonzero(values >= target)
    if len(hit) == 0:
        return None, float("nan")
    it = int(steps[hit[0]])
    return it, training_minutes(run, it)


DEFAULT_TARGETS = {"NLTS": 0.8, "MRTL": 5.0}
"""Targets whose first crossing is reported (issue "Train on the GPU")."""


def summarise(runs: list[Run], last_fraction: float = 0.1, targets: dict[str, float] | None = None) -> dict:
    """{"runs": per-run finals, times and times to targets, "variants": per-variant means / stds /
    times}."""
    targets = DEFAULT_TARGETS if targets is None else targets
    per_run = []
    for r in runs:
        row = {"run": r.path, "variant": r.variant, "seed": r.seed, "num_envs": r.num_envs}
        steps = [len(s) for s, _ in r.scalars.values()]
        row["iterations"] = max(steps) if steps else 0
        for name, tag in METRICS.items():
            row[name] = final_value(*r.scalars[tag], last_fraction) if tag in r.scalars else float("nan")
        for name, tag in TIMES.items():
            row[name] = per_iteration_time(r.scalars[tag][1]) if tag in r.scalars else float("nan")
        row["iteration_time"] = row["learning_time"] + row["collection_time"]
        for name, target in targets.items():
            row[f"{name}>={target:g} iteration"], row[f"{name}>={target:g} minutes"] = time_to_reach(
                r, METRICS[name], target
            )
        per_run.append(row)
    variants = {}
    for v in dict.fromkeys(r["variant"] for r in per_run):
        rows = [r for r in per_run if r["variant"] == v]
        seeds = [r["seed"] for r in rows]
        if len(set(seeds)) < len(seeds):
            warnings.warn(f"variant {v}: several runs share a seed {seeds}", stacklevel=2)
        entry = {
            "runs": len(rows),
            "seeds": seeds,
            # the distinct values over the variant's runs (runs.csv pairs them per run); unknown last
            "num_envs": sorted({r["num_envs"] for r in rows}, key=lambda n: (n is None, n or 0)),
        }
        entry["iterations"] = sorted({r["iterations"] for r in rows})
        for name in (*METRICS, *TIMES, "iteration_time"):
            entry[f"{name}_mean"], entry[f"{name}_std"] = mean_std([r[name] for r in rows])
        variants[v] = entry
    return {"last_fraction": last_fraction, "targets": targets, "runs": per_run, "variants": variants}


def curves(runs: list[Run], tag: str) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per variant: (iterations every run logged, mean over runs, std over runs (ddof 0 band))."""
    out = {}
    for v in dict.fromkeys(r.variant for r in runs):
        series = [r.scalars[tag] for r in runs if r.variant == v and tag in r.scalars]
        if not series:
            continue
        common = series[0][0]
        for s, _ in series[1:]:
            common = np.intersect1d(common, s)
        stack = np.stack([vals[np.searchsorted(s, common)] for s, vals in series])
        out[v] = (common, stack.mean(0), stack.std(0))
    return out


# ------------------------------------------------------------------------------------------------
# Output


def _fmt(x: float, digits: int = 4) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def format_tables(summary: dict) -> str:
    variants = summary["variants"]
    names = list(variants)
    w = max(12, *(len(n) for n in names))
    pct = round(100 * summary["last_fraction"])

    def table(title: str, cols: list[str], key: str, digits: int) -> list[str]:
        heads = [f"{METRIC_TITLES[c]} ({c})" if c in METRICS else METRIC_TITLES[c] for c in cols]
        lw = max(len(h) for h in heads) + 2
        lines = [title, "Metric".ljust(lw) + "".join(n.rjust(w + 2) for n in names)]
        for c, h in zip(cols, heads, strict=True):
            vals = "".join(_fmt(variants[n][f"{c}_{key}"], digits).rjust(w + 2) for n in names)
            lines.append(h.ljust(lw) + vals)
        return lines

    lines = table(
        f"TABLE II: final mean scores over seeds (last {pct} % of iterations)", list(METRICS), "mean", 4
    )
    lines.append("")
    lines += table("TABLE III: final standard deviations over seeds (ddof 1)", list(METRICS), "std", 4)
    lines.append("")
    lines += table(
        "TABLE IV: time per learning iteration, s (mean over iterations after the first, then over runs)",
        [*TIMES, "iteration_time"],
        "mean",
        3,
    )
    lines += ["", "runs:"]
    for n in names:
        e = variants[n]
        lines.append(
            f"  {n}: {e['runs']} run(s), seeds {e['seeds']}, num_envs {e['num_envs']}, "
            f"iterations {e['iterations']}"
        )
    if summary.get("targets"):
        lines += ["", "time to target (first iteration reaching it; training minutes to its end):"]
        for r in summary["runs"]:
            parts = []
            for name, target in summary["targets"].items():
                it, minutes = r[f"{name}>={target:g} iteration"], r[f"{name}>={target:g} minutes"]
                parts.append(
                    f"{name} >= {target:g}: "
                    + ("not reached" if it is None else f"it {it}, {_fmt(minutes, 1)} min")
                )
            lines.append(f"  {r['run']} (seed {r['seed']}): " + "; ".join(parts))
    return "\n".join(lines)


def plot_curves(runs: list[Run], path: str) -> None:
    """Fig. 4: NLTS, NATS, MRTL and MVC against the iteration, mean +- std band per variant; a
    dotted line in the variant's colour where one of its runs resumed from a checkpoint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    for ax, (name, tag) in zip(axes.flat, METRICS.items(), strict=True):
        for v, (it, mean, std) in curves(runs, tag).items():
            n = sum(1 for r in runs if r.variant == v and tag in r.scalars)
            (line,) = ax.plot(it, mean, label=f"{v} ({n} seed{'s' if n != 1 else ''})", lw=1.2)
            ax.fill_between(it, mean - std, mean + std, color=line.get_color(), alpha=0.25, lw=0)
            for r in sorted({i for run in runs if run.variant == v for i in run.resumes}):
                ax.axvline(r, color=line.get_color(), ls=":", lw=0.8, alpha=0.7)
        ax.set_title(f"{METRIC_TITLES[name]} ({name})")
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    if any(r.resumes for r in runs):
        axes.flat[0].plot([], [], color="grey", ls=":", lw=0.8, label="resumed from a checkpoint")
    axes.flat[0].legend(fontsize=8)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, ".tmp-" + os.path.basename(path))
    fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    os.replace(tmp, path)


def _csv(rows: list[dict], fields: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: (json.dumps(v) if isinstance(v, list) else v) for k, v in r.items()})
    return buf.getvalue()


def write_outputs(runs: list[Run], summary: dict, out_dir: str) -> list[str]:
    """tables.json, tables.csv (per variant), runs.csv (per run), tables.txt and fig4.png."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {k: os.path.join(out_dir, k) for k in ("tables.json", "tables.csv", "runs.csv", "tables.txt")}
    atomic_write_text(paths["tables.json"], json.dumps(summary, indent=1))
    stats = [f"{m}_{s}" for m in (*METRICS, *TIMES, "iteration_time") for s in ("mean", "std")]
    rows = [{"variant": v, **e} for v, e in summary["variants"].items()]
    fields = ["variant", "runs", "seeds", "num_envs", "iterations", *stats]
    atomic_write_text(paths["tables.csv"], _csv(rows, fields))
    run_fields = ["run", "variant", "seed", "num_envs", "iterations", *METRICS, *TIMES, "iteration_time"]
    run_fields += [k for k in summary["runs"][0] if ">=" in k] if summary["runs"] else []
    atomic_write_text(paths["runs.csv"], _csv(summary["runs"], run_fields))
    atomic_write_text(paths["tables.txt"], format_tables(summary) + "\n")
    fig = os.path.join(out_dir, "fig4.png")
    plot_curves(runs, fig)
    return [*paths.values(), fig]


@dataclass
class TablesArgs:
    runs: list[str]
    """Run folders of train.py (config.yaml + TensorBoard event files), or folders of them."""
    out_dir: str = "results/tables"
    """Folder of tables.json, tables.csv, runs.csv, tables.txt and fig4.png."""
    last_fraction: float = 0.1
    """Share of each run's last iterations averaged for Tables II/III (paper: 200 of 2000)."""
    up_to_iteration: int | None = None
    """Cut every run after this iteration first, to compare runs of different lengths at the same
    iteration (None: each run to its end)."""


def main(args: TablesArgs) -> dict:
    if not 0.0 < args.last_fraction <= 1.0:
        raise ValueError(f"--last-fraction {args.last_fraction!r} is invalid: allowed (0, 1]")
    if args.up_to_iteration is not None and args.up_to_iteration < 0:
        raise ValueError(f"--up-to-iteration {args.up_to_iteration!r} is invalid: allowed None or >= 0")
    runs = group_by_settings([load_run(p) for p in discover_runs(list(args.runs))])
    if args.up_to_iteration is not None:
        runs = [up_to(r, args.up_to_iteration) for r in runs]
    summary = summarise(runs, args.last_fraction)
    paths = write_outputs(runs, summary, args.out_dir)
    print(format_tables(summary))
    for p in paths:
        print(f"wrote {p}")
    return summary


if __name__ == "__main__":
    import tyro

    main(tyro.cli(TablesArgs))
