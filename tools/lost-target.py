#!/usr/bin/env python3
"""How a teacher loses the target: on the nominal task and each scenario, the episodes that end
outside the distance band, whether they ended too close or too far, when, and how fast the target
moves there.

Usage: tools/lost-target.py CHECKPOINT [EPISODES]   (needs the `quadtrack` package: docs/python.md)

It flies the policy's mean action in 64 environments of the default task (every draw off, as
`quadtrack eval` judges a teacher) from the evaluation seed, until EPISODES episodes (1024 by
default) have ended.
"""
import sys

import numpy as np
import quadtrack

SCENARIOS = [None, "sparse-obstacles", "dense-obstacles", "fast-target", "perturbed-dynamics"]
VELOCITY, TARGET_POSITION, TARGET_VELOCITY = (
    slice(*quadtrack.STATE_LAYOUT[part]) for part in ("velocity", "target_position", "target_velocity")
)
# A lost target ended outside the reward's distance band (1 to 4 m): nearer than its middle is too
# close (under 1 m), further too far (over 4 m).
BAND_MIDDLE_M = 2.5


def episodes(policy, scenario, wanted):
    """(lost, distance at the end, step at the end) of each of the first `wanted` episodes, and
    the target's speed at every step."""
    options = {"scenario": f"configs/scenarios/{scenario}.toml"} if scenario else {}
    env = quadtrack.TrackingVectorEnv(64, "state", **options)
    obs, _ = env.reset(seed=1_000_003)
    steps, ended, speeds = np.zeros(64, int), [], []
    while len(ended) < wanted:
        # The target's velocity is its velocity relative to the tracker plus the tracker's own.
        speeds.append(np.linalg.norm(obs[:, TARGET_VELOCITY] + obs[:, VELOCITY], axis=1))
        obs, _, terminated, truncated, infos = env.step(policy.act(obs, deterministic=True))
        steps += 1
        for i in np.nonzero(terminated | truncated)[0]:
            lost = bool(infos["final_info"]["lost_target"][i])
            distance = float(np.linalg.norm(infos["final_obs"][i][TARGET_POSITION]))
            ended.append((lost, distance, int(steps[i])))
            steps[i] = 0
    return ended[:wanted], np.concatenate(speeds)


def main(checkpoint, wanted):
    policy = quadtrack.Policy.load(checkpoint)
    print("| task | episodes | lost the target | too close (< 1 m) | too far (> 4 m) | median step lost | mean target speed |")
    print("|---|---|---|---|---|---|---|")
    for scenario in SCENARIOS:
        ended, speeds = episodes(policy, scenario, wanted)
        lost = [(distance, step) for was_lost, distance, step in ended if was_lost]
        close = sum(1 for distance, _ in lost if distance < BAND_MIDDLE_M)
        median = int(np.median([step for _, step in lost])) if lost else "-"
        print(
            f"| {scenario or 'nominal'} | {len(ended)} | {len(lost)} | {close} | {len(lost) - close} | "
            f"{median} | {speeds.mean():.2f} m/s |"
        )


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit(next(line for line in __doc__.splitlines() if line.startswith("Usage:")))
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) == 3 else 1024)
