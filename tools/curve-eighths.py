#!/usr/bin/env python3
"""The training return of runs, averaged over each eighth of the run: whether it still rises.

Usage: tools/curve-eighths.py RUN_DIR [RUN_DIR...]

Reads each run's curve.csv (one row per update) and prints, per run, the mean of its
`mean_return` column (the episodes that ended in each update, on the training task) over each
eighth of its updates.
"""
import csv
import sys


def eighths(run):
    with open(f"{run}/curve.csv") as file:
        returns = [float(row["mean_return"]) for row in csv.DictReader(file) if row["mean_return"] not in ("", "nan")]
    n = len(returns)
    parts = [returns[n * k // 8 : n * (k + 1) // 8] for k in range(8)]
    return [sum(part) / len(part) for part in parts if part]


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(next(line for line in __doc__.splitlines() if line.startswith("Usage:")))
    for run in sys.argv[1:]:
        print(run, " ".join(f"{x:.2f}" for x in eighths(run)))
