#!/usr/bin/env python3
"""How far the teacher's obstacle slots reach: on the nominal task and the sparse and dense
scenarios, each slot's median centre distance and the share of states in which it lies beyond 10 m
and beyond 20 m (the ranges `[sim.state] obstacle_range_m` was tried with).

Usage: tools/slot-distances.py CHECKPOINT   (needs the `quadtrack` package: docs/python.md)

It flies the policy's mean action in 256 environments of the default task (every draw off) from
the evaluation seed for 500 steps, reading the slots of every state.
"""
import sys

import numpy as np
import quadtrack

SCENARIOS = [None, "sparse-obstacles", "dense-obstacles"]
OBSTACLES = slice(*quadtrack.STATE_LAYOUT["obstacles"])
SLOT_LEN = 4  # the centre's offset (3 floats) and the radius
ENVS, STEPS = 256, 500


def distances(policy, scenario):
    """The centre distance of every slot in every state flown, `[states, slots]`."""
    options = {"scenario": f"configs/scenarios/{scenario}.toml"} if scenario else {}
    env = quadtrack.TrackingVectorEnv(ENVS, "state", **options)
    obs, _ = env.reset(seed=quadtrack.EVAL_SEED)
    seen = []
    for _ in range(STEPS):
        obs, *_ = env.step(policy.act(obs))
        slots = obs[:, OBSTACLES].reshape(ENVS, -1, SLOT_LEN)
        seen.append(np.linalg.norm(slots[:, :, :3], axis=2))
    return np.concatenate(seen)


def joined(values, fmt):
    return ", ".join(fmt.format(x) for x in values)


def main(checkpoint):
    policy = quadtrack.Policy.load(checkpoint)
    print("| task | median centre distance, m (slots 1-8) | beyond 10 m | beyond 20 m |")
    print("|---|---|---|---|")
    for scenario in SCENARIOS:
        d = distances(policy, scenario)
        median = joined(np.median(d, axis=0), "{:.1f}")
        beyond = [joined(100 * (d > limit).mean(axis=0), "{:.0f}%") for limit in (10, 20)]
        print(f"| {scenario or 'nominal'} | {median} | {beyond[0]} | {beyond[1]} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(next(line for line in __doc__.splitlines() if line.startswith("Usage:")))
    main(sys.argv[1])
