#!/usr/bin/env python3
"""Summarises `quadtrack eval --json` reports of policies trained over seeds, one row per policy.

Usage: tools/seed-table.py DIR ARM:RUN[,RUN...] [ARM:RUN...]

Reads DIR/eval-RUN-TASK.json for every task (the nominal one and the four shipped scenarios) and
prints a markdown table: for each arm and task the mean return over its runs with each run's in
brackets, then the mean collision and target-loss rates over its runs.
"""
import json
import math
import sys

TASKS = ["nominal", "sparse-obstacles", "dense-obstacles", "fast-target", "perturbed-dynamics"]


def report(directory, run, task):
    with open(f"{directory}/eval-{run}-{task}.json") as file:
        return json.load(file)


def cell(reports):
    returns = [r["mean_return"] for r in reports]
    errors = [r["std_return"] / math.sqrt(r["episodes"]) for r in reports]
    collide = sum(r["collision_fraction"] for r in reports) / len(reports)
    lose = sum(r["distance_fraction"] for r in reports) / len(reports)
    each = ", ".join(f"{x:.2f}" for x in returns)
    return (
        f"{sum(returns) / len(returns):.2f} ({each}; s.e. {max(errors):.2f}), "
        f"{100 * collide:.1f}%, {100 * lose:.1f}%"
    )


def main(directory, arms):
    print("| arm: mean return (each run; largest s.e.), collide, lose the target | " + " | ".join(TASKS) + " |")
    print("|---" * (len(TASKS) + 1) + "|")
    for arm in arms:
        name, runs = arm.split(":", 1)
        row = [cell([report(directory, run, task) for run in runs.split(",")]) for task in TASKS]
        print(f"| {name} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(next(line for line in __doc__.splitlines() if line.startswith("Usage:")))
    main(sys.argv[1], sys.argv[2:])
