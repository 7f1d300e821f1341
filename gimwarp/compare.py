"""Training runs side by side at the same iterations: an A/B read per iteration, with the training
minutes each run had spent by then (its own collection + learning time), so that runs on different
cards or of different speeds can also be read per minute.

    python -m gimwarp.compare --runs results/training/gimloco_grid_s1_r2 \
        results/training/gimloco_grid_s1_r3slow --iterations 250 500 1000 2000 3000 3974 --window 50

Each value is the mean over the `window` logged iterations ending at the row's iteration (the learning
rate: their geometric mean), so one noisy iteration does not decide a row. A run that stops before a
row's iteration shows "-" there.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from gimwarp.tables import Run, discover_runs, load_run, training_minutes

METRICS = {
    "minutes": "training minutes (collection + learning, to this iteration)",
    "Curriculum/terrain_level": "mean terrain level",
    "Metrics/NLTS": "NLTS",
    "Metrics/NATS": "NATS",
    "Curriculum/max_command_x": "max velocity command (m/s)",
    "Curriculum/command_score": "command curriculum score (widens above 0.8)",
    "Curriculum/command_score_reset_step": "that score as legged_gym samples it (one step per episode)",
    "Loss/learning_rate": "PPO learning rate (geometric mean)",
    "Loss/kl_update": "whole-update KL",
    "Loss/estimator_velocity": "estimator velocity loss",
}
"""Row block -> its title; keys other than "minutes" are TensorBoard tags."""


def window_value(run: Run, tag: str, iteration: int, window: int) -> float:
    """Mean of `tag` over the last `window` logged iterations <= `iteration` (geometric mean for the
    learning rate); NaN when the run has no such tag or stops before `iteration`."""
    # the run's own last iteration decides "stopped before", not the tag's (a tag may miss its last
    # iterations: values dropped as non-finite, or not logged every iteration)
    last = max((int(s[-1]) for s, _ in run.scalars.values() if len(s)), default=-1)
    if last < iteration:
        return float("nan")
    if tag == "minutes":
        return training_minutes(run, iteration)
    if tag not in run.scalars:
        return float("nan")
    steps, values = run.scalars[tag]
    picked = values[steps <= iteration][-window:]
    if len(picked) == 0:
        return float("nan")
    if tag == "Loss/learning_rate":
        return float(np.exp(np.mean(np.log(np.maximum(picked, 1e-30)))))
    return float(np.mean(picked))


def compare(runs: list[Run], iterations: list[int], window: int) -> dict[str, list[list[float]]]:
    """Metric -> rows (one per iteration) of values (one per run)."""
    return {tag: [[window_value(r, tag, it, window) for r in runs] for it in iterations] for tag in METRICS}


def _fmt(x: float) -> str:
    if math.isnan(x):
        return "-"
    if x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e4):
        return f"{x:.2e}"
    return f"{x:.3f}"


def format_markdown(runs: list[Run], iterations: list[int], table: dict[str, list[list[float]]]) -> str:
    names = [os.path.basename(os.path.normpath(r.path)) for r in runs]
    if len(set(names)) < len(names):  # same folder names under different parents
        names = [os.path.join(*os.path.normpath(r.path).split(os.sep)[-2:]) for r in runs]
    lines = []
    for tag, title in METRICS.items():
        lines.append(f"{title}:\n")
        lines.append("| iteration | " + " | ".join(names) + " |")
        lines.append("|---" * (len(names) + 1) + "|")
        for it, row in zip(iterations, table[tag], strict=True):
            lines.append(f"| {it} | " + " | ".join(_fmt(v) for v in row) + " |")
        lines.append("")
    return "\n".join(lines)


@dataclass
class CompareArgs:
    runs: list[str]
    """Run folders of train.py (TensorBoard event files, plain or gzipped), or folders of them."""
    iterations: list[int] = field(default_factory=lambda: [250, 500, 1000, 2000, 3000])
    """Iterations of the rows (each >= 0)."""
    window: int = 50
    """Logged iterations averaged per value, ending at the row's iteration (>= 1)."""


def main(args: CompareArgs) -> dict[str, list[list[float]]]:
    if args.window < 1:
        raise ValueError(f"--window {args.window!r} is invalid: allowed integers >= 1")
    if not args.iterations or min(args.iterations) < 0:
        raise ValueError(f"--iterations {args.iterations!r} is invalid: allowed one or more integers >= 0")
    runs = [load_run(p) for p in discover_runs(list(args.runs))]
    table = compare(runs, list(args.iterations), args.window)
    print(format_markdown(runs, list(args.iterations), table))
    return table


if __name__ == "__main__":
    import tyro

    main(tyro.cli(CompareArgs))
