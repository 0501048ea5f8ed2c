"""The Python API's speed against the simulator's own: environment steps per second through
`TrackingVectorEnv.step` and through `VecCore.step_random` (the same batch stepped in Rust,
uniform random actions drawn there), for the state and the depth observation, 1 and 64
environments. The Python loop is timed twice: with its random actions drawn by numpy in each
step, as a user's loop would, and with them drawn in advance (64 batches, cycled), which leaves
the API alone. The three are alternated, best of `--rounds` each, in one run, and the machine
is printed. Then the render modes' cost: the step rate of an environment made with
`render_mode="rgb_array"` (which keeps every environment's trail) against one without, and the
frames a second `render()` draws, alternated the same way.

    python -P python/bench.py [--json docs/bench_python.json]   # -P: the installed package, not python/quadtrack
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import quadtrack


def machine() -> str:
    """The CPU's model name and the cores this process may use."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            model = next(line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{model} ({cores} cores, {platform.system().lower()} {platform.machine()})"


def python_rate(env: quadtrack.TrackingVectorEnv, steps: int, rng: np.random.Generator) -> float:
    """Environment steps per second through `step`, random actions drawn each step."""
    start = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1.0, 1.0, (env.num_envs, 4)).astype(np.float32))
    return steps * env.num_envs / (time.perf_counter() - start)


def api_rate(env: quadtrack.TrackingVectorEnv, steps: int, drawn: list[np.ndarray]) -> float:
    """Environment steps per second through `step`, random actions drawn in advance."""
    start = time.perf_counter()
    for i in range(steps):
        env.step(drawn[i % len(drawn)])
    return steps * env.num_envs / (time.perf_counter() - start)


def native_rate(env: quadtrack.TrackingVectorEnv, steps: int, observation: str) -> float:
    """Environment steps per second of the same batch stepped in Rust."""
    start = time.perf_counter()
    env._core.step_random(steps, 7, observation == "state", observation == "depth")
    return steps * env.num_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="also write the results to this file")
    parser.add_argument("--rounds", type=int, default=5, help="alternations of the two; the best of each counts")
    parser.add_argument("--seconds", type=float, default=0.5, help="about how long each timing runs")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    rows = []
    for observation in ("state", "depth"):
        for num_envs in (1, 64):
            env = quadtrack.TrackingVectorEnv(num_envs, observation, copy=False)
            env.reset(seed=1)
            rng = np.random.default_rng(1)
            # Steps for about `seconds` of each, from a short first timing.
            steps = max(10, int(args.seconds * python_rate(env, 20, rng) / num_envs))
            drawn = [rng.uniform(-1.0, 1.0, (num_envs, 4)).astype(np.float32) for _ in range(64)]
            best_python = best_api = best_native = 0.0
            for _ in range(args.rounds):
                best_python = max(best_python, python_rate(env, steps, rng))
                best_api = max(best_api, api_rate(env, steps, drawn))
                best_native = max(best_native, native_rate(env, steps, observation))
            row = {
                "observation": observation,
                "num_envs": num_envs,
                "python_steps_per_s": best_python,
                "python_api_steps_per_s": best_api,
                "rust_steps_per_s": best_native,
                "python_over_rust": best_python / best_native,
                "python_api_over_rust": best_api / best_native,
            }
            rows.append(row)
            print(
                f"{observation:5} {num_envs:3} envs: Rust {best_native:9,.0f} steps/s; Python, numpy drawing: "
                f"{best_python:9,.0f} ({row['python_over_rust']:.2f}); actions drawn in advance: {best_api:9,.0f} "
                f"({row['python_api_over_rust']:.2f})"
            )
    render = [render_row(num_envs, args.rounds, args.seconds) for num_envs in (1, 64)]
    if args.json:
        with open(args.json, "w", encoding="utf-8") as file:
            json.dump({"machine": machine(), "rows": rows, "render": render}, file, indent=2)


def frame_rate(env: quadtrack.TrackingVectorEnv, frames: int) -> float:
    """Frames per second through `render` (each environment's frame counted)."""
    start = time.perf_counter()
    for _ in range(frames):
        env.render()
    return frames * env.num_envs / (time.perf_counter() - start)


def render_row(num_envs: int, rounds: int, seconds: float) -> dict[str, float]:
    """The step rate with and without the "rgb_array" mode, and its frames a second."""
    plain = quadtrack.TrackingVectorEnv(num_envs, copy=False)
    rendering = quadtrack.TrackingVectorEnv(num_envs, copy=False, render_mode="rgb_array")
    rng = np.random.default_rng(1)
    drawn = [rng.uniform(-1.0, 1.0, (num_envs, 4)).astype(np.float32) for _ in range(64)]
    for env in (plain, rendering):
        env.reset(seed=1)
    steps = max(10, int(seconds * api_rate(plain, 20, drawn) / num_envs))
    frames = max(2, int(seconds * frame_rate(rendering, 2) / num_envs))
    best_plain = best_rendering = best_frames = 0.0
    for _ in range(rounds):
        best_plain = max(best_plain, api_rate(plain, steps, drawn))
        best_rendering = max(best_rendering, api_rate(rendering, steps, drawn))
        best_frames = max(best_frames, frame_rate(rendering, frames))
    row = {
        "num_envs": num_envs,
        "steps_per_s": best_plain,
        "steps_per_s_rgb_array": best_rendering,
        "rgb_array_over_plain": best_rendering / best_plain,
        "frames_per_s": best_frames,
        "steps_per_frame": best_plain / best_frames,
    }
    print(
        f"render {num_envs:3} envs: steps/s {best_plain:9,.0f} without a render mode, {best_rendering:9,.0f} with "
        f"rgb_array ({row['rgb_array_over_plain']:.2f}); {best_frames:7,.0f} frames/s of {rendering._frames.shape[1]} x "
        f"{rendering._frames.shape[2]} (a frame costs {row['steps_per_frame']:.0f} steps)"
    )
    return row


if __name__ == "__main__":
    main()
