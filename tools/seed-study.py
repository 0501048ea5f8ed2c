#!/usr/bin/env python3
"""Summarises teachers of the seed study, one row per run directory.

Usage: tools/seed-study.py [--threshold R] [--returns] LABEL=DIR [LABEL=DIR ...]

Each DIR is a run of `tools/seed-study.sh` (or of `quadtrack experiment`, whose final-eval.json
is read when DIR has no eval-nominal.json, or a checkpoint with its evaluations beside it). A row gives the training's speed and wall clock, the
runtime's policy lag and stale chunks (multi-process runs: runtime-summary.json; a serial run's
lag is 0), the first
evaluation during training at or above R (default -1.1; curve.csv's eval_return, the run's
`run.eval_episodes` each) in steps and seconds, and the final evaluation on 2048 episodes: the
nominal return with its standard error and the share of episodes that collide, then the share
that collide on each shipped scenario (and on 30-s episodes, where any run has
eval-long-episodes.json). With --returns the scenarios' cells give the return too,
and a last row gives the mean over the runs of every task's return and collision share.
"""
import csv
import json
import math
import os
import sys

SCENARIOS = ["sparse-obstacles", "dense-obstacles", "fast-target", "perturbed-dynamics"]
#: A task besides the shipped scenarios, given its column where any run has its evaluation
#: (eval-long-episodes.json: a scenario of `[episode] max_steps = 1500` alone, 30-s episodes).
LONG = "long-episodes"


def tasks(directories):
    """The scenarios of the table: the shipped ones, and 30-s episodes where any run has them."""
    long = any(os.path.isfile(os.path.join(d, f"eval-{LONG}.json")) for d in directories)
    return SCENARIOS + [LONG] if long else SCENARIOS


def load(path):
    with open(path) as file:
        return json.load(file)


def nominal_eval(directory):
    path = os.path.join(directory, "eval-nominal.json")
    if os.path.isfile(path):
        return load(path)
    return load(os.path.join(directory, "final-eval.json"))["eval"]


def first_at(directory, threshold):
    """The (steps, seconds) of the first evaluation during training at or above threshold."""
    with open(os.path.join(directory, "curve.csv")) as file:
        for row in csv.DictReader(file):
            value = row.get("eval_return", "")
            if value and float(value) >= threshold:
                return int(row["global_step"]), float(row["run_wall_s"] or row["wall_s"])
    return None


def runtime(directory):
    """Steps a second, stale chunks of those received, mean policy lag; None for serial runs."""
    path = os.path.join(directory, "runtime-summary.json")
    if not os.path.isfile(path):
        return None
    summary = load(path)
    learner = summary["learner"]
    lag = learner["lag_sum"] / max(learner["lag_count"], 1)
    return summary["mean_steps_per_s"], learner["chunks_stale"], learner["chunks_received"], lag, summary["wall_s"]


def task_evals(directory, scenarios):
    """The final evaluations (nominal first, then each scenario; None where missing)."""
    evals = [nominal_eval(directory)]
    for task in scenarios:
        path = os.path.join(directory, f"eval-{task}.json")
        evals.append(load(path) if os.path.isfile(path) else None)
    return evals


def mean_row(directories, scenarios):
    """Each task's mean return and collision share over the runs that have its evaluation."""
    cells = [f"mean of {len(directories)}"] + ["-"] * 5
    for index in range(1 + len(scenarios)):
        reports = [evals[index] for evals in (task_evals(d, scenarios) for d in directories) if evals[index]]
        if not reports:
            cells.append("-")
            continue
        mean_return = sum(r["mean_return"] for r in reports) / len(reports)
        collide = sum(r["collision_fraction"] for r in reports) / len(reports)
        cells.append(f"{mean_return:.2f}, {100 * collide:.1f}%")
    return "| " + " | ".join(cells) + " |"


def row(label, directory, threshold, returns, scenarios):
    report = nominal_eval(directory)
    error = report["std_return"] / math.sqrt(report["episodes"])
    cells = [label]
    speed = runtime(directory)
    final = os.path.join(directory, "final-eval.json")
    if speed:
        sps, stale, received, lag, wall = speed
        cells += [f"{sps / 1e3:.1f}k", f"{wall:.0f} s", f"{stale} of {received}", f"{lag:.2f}"]
    elif os.path.isfile(final):
        result = load(final)
        cells += [f"{result['steps'] / result['wall_s'] / 1e3:.1f}k", f"{result['wall_s']:.0f} s", "-", "0 (serial)"]
    else:
        # A checkpoint evaluated alone (a shipped model): no training to report.
        cells += ["-"] * 4
    reached = first_at(directory, threshold) if os.path.isfile(os.path.join(directory, "curve.csv")) else None
    cells.append(f"{reached[0] / 1e6:.1f}M, {reached[1]:.0f} s" if reached else "-")
    cells.append(f"{report['mean_return']:.2f} ± {error:.2f}, {100 * report['collision_fraction']:.1f}%")
    for report in task_evals(directory, scenarios)[1:]:
        if report is None:
            cells.append("-")
        elif returns:
            cells.append(f"{report['mean_return']:.2f}, {100 * report['collision_fraction']:.1f}%")
        else:
            cells.append(f"{100 * report['collision_fraction']:.1f}%")
    return "| " + " | ".join(cells) + " |"


def main(args):
    threshold = -1.1
    if args[:1] == ["--threshold"]:
        threshold, args = float(args[1]), args[2:]
    returns = args[:1] == ["--returns"]
    if returns:
        args = args[1:]
    if not args:
        sys.exit(next(line for line in __doc__.splitlines() if line.startswith("Usage:")))
    runs = [arg.split("=", 1) for arg in args]
    scenarios = tasks([directory for _, directory in runs])
    cell = "{}, collide" if returns else "{} collide"
    header = ["run", "steps/s", "wall", "stale chunks", "mean lag", f"first eval >= {threshold}",
              "nominal (2048), collide"] + [cell.format(t) for t in scenarios]
    print("| " + " | ".join(header) + " |")
    print("|---" * len(header) + "|")
    for label, directory in runs:
        print(row(label, directory, threshold, returns, scenarios))
    if returns:
        print(mean_row([directory for _, directory in runs], scenarios))


if __name__ == "__main__":
    main(sys.argv[1:])
