"""Videos of a shipped policy the usual Gymnasium way: `gymnasium.wrappers.RecordVideo` around
`gymnasium.make("quadtrack/Tracking-v0", render_mode="rgb_array")`, the policy run by
`quadtrack.Policy` (ONNX), one MP4 per episode (moviepy, with the ffmpeg its wheel brings).

    pip install './python[policy,video]'
    python python/examples/record_video.py --checkpoint models/student \\
        --scenario configs/scenarios/dense-obstacles.toml --episodes 2 --out runs/videos
"""

from __future__ import annotations

import argparse
import os

import gymnasium
from gymnasium.wrappers import RecordVideo

import quadtrack


def record(checkpoint: str, scenario: str | None, episodes: int, out: str, seed: int) -> list[str]:
    """Records `episodes` episodes of `checkpoint`'s policy (mean actions) into `out`; returns
    the videos written."""
    policy = quadtrack.Policy.load(checkpoint)
    env = gymnasium.make(
        "quadtrack/Tracking-v0",
        observation=policy.observation,
        config=os.path.join(checkpoint, "config.toml"),
        scenario=scenario,
        render_mode="rgb_array",
    )
    env = RecordVideo(env, out, episode_trigger=lambda _: True, name_prefix=os.path.basename(checkpoint.rstrip("/")))
    batch = (lambda obs: obs[None]) if policy.observation == "state" else (lambda obs: {k: v[None] for k, v in obs.items()})
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(policy.act(batch(obs))[0])
            done = terminated or truncated
    env.close()
    return sorted(os.path.join(out, name) for name in os.listdir(out) if name.endswith(".mp4"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="models/student", help="a checkpoint directory with policy.safetensors")
    parser.add_argument("--scenario", help="a scenario file (configs/scenarios/)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes to record, one video each")
    parser.add_argument("--out", default="runs/videos", help="the directory of the videos")
    parser.add_argument("--seed", type=int, default=quadtrack.EVAL_SEED, help="the first episode's seed")
    args = parser.parse_args()
    for path in record(args.checkpoint, args.scenario, args.episodes, args.out, args.seed):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
