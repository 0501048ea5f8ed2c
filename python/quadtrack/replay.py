"""`python -m quadtrack.replay CHECKPOINT [--scenario F] [--episodes N] [--save FILE.rrd |
--spawn]`: a trained policy's episodes (mean actions, from the evaluation's seed unless told otherwise) as a 3D
recording in Rerun, saved to a file or shown in a viewer it starts. What the recording holds is
`quadtrack.viz`'s docstring. Needs the `viz` extra (`pip install './python[viz]'`)."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from .policy import EVAL_SEED


def blueprint(rrb: Any) -> Any:
    """The viewer's layout: the 3D scene beside the camera's depth image, the distance to the
    target, the actions, the reward terms and the episodes' events."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="scene", origin="world"),
            rrb.Vertical(
                rrb.Spatial2DView(name="depth camera", origin="world/tracker/camera"),
                rrb.TimeSeriesView(name="distance (m)", origin="distance"),
                rrb.TimeSeriesView(name="actions", origin="actions"),
                rrb.TimeSeriesView(name="reward terms", origin="reward"),
                rrb.TextLogView(name="events", origin="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def replay(checkpoint: str, scenario: str | None, episodes: int, recording: Any, seed: int = EVAL_SEED) -> list[Any]:
    """Logs `episodes` episodes of `checkpoint`'s policy, one after another on the timelines,
    into `recording`; returns their logs."""
    import gymnasium

    from . import viz
    from .policy import Policy

    policy = Policy.load(checkpoint)
    env = gymnasium.make(
        "quadtrack/Tracking-v0",
        observation=policy.observation,
        config=os.path.join(checkpoint, "config.toml") if os.path.isdir(checkpoint) else None,
        scenario=scenario,
    )
    batch = (lambda obs: obs[None]) if policy.observation == "state" else (lambda obs: {k: v[None] for k, v in obs.items()})
    logs: list[Any] = []
    for episode in range(episodes):
        first_step = logs[-1].next_step if logs else 0
        logs.append(
            viz.log_episode(
                env,
                lambda obs: policy.act(batch(obs))[0],
                seed=seed if episode == 0 else None,
                recording=recording,
                first_step=first_step,
            )
        )
    env.close()
    return logs


def main(argv: list[str] | None = None) -> int:
    """Parses the command line, records the episodes and says how each ended."""
    parser = argparse.ArgumentParser(prog="python -m quadtrack.replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a checkpoint directory with policy.safetensors (quadtrack export)")
    parser.add_argument("--scenario", help="a scenario file (configs/scenarios/) applied to the checkpoint's task")
    parser.add_argument("--episodes", type=int, default=1, help="episodes to record, one after another (default 1)")
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="the first episode's seed (default: the evaluation's)")
    sink = parser.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file")
    sink.add_argument("--spawn", action="store_true", help="show it in a Rerun viewer started for it (the default)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes: must be at least 1, not {args.episodes}")
    try:
        import rerun as rr
        import rerun.blueprint as rrb
    except ImportError:
        print("error: quadtrack.replay needs rerun-sdk: pip install 'quadtrack[viz]'", file=sys.stderr)
        return 1
    recording = rr.RecordingStream("quadtrack", recording_id=f"replay-{os.getpid()}")
    name = os.path.basename(os.path.normpath(args.checkpoint))
    recording.send_recording_name(f"{name}, {os.path.basename(args.scenario)}" if args.scenario else name)
    try:
        if args.save:
            recording.save(args.save, default_blueprint=blueprint(rrb))
        else:
            recording.spawn(default_blueprint=blueprint(rrb))
        logs = replay(args.checkpoint, args.scenario, args.episodes, recording, args.seed)
    except (OSError, ValueError, ImportError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    finally:
        recording.disconnect()
    for log in logs:
        print(f"episode {log.episode}: {log.steps} steps, {log.ending}, return {log.paper_return:.2f}")
    if args.save:
        print(f"wrote {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
