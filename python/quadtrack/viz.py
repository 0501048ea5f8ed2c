"""Episodes as 3D recordings in Rerun (`rerun-sdk`, the `viz` extra): `EpisodeLog` logs an
episode of a `TrackingEnv` step by step from the caller's own loop, and `log_episode` runs one
with a policy and logs it. `python -m quadtrack.replay` records a checkpoint's episodes with it.

What a recording holds, on the timelines `step` (control steps since the recording's first) and
`time` (seconds of simulated flight):

- `world/ground` and `world/obstacles`: the arena's floor and its spheres, at each episode's start;
- `world/tracker`: the quadrotor's pose, its body and collision sphere under it, and
  `world/tracker/camera`, its depth camera, a pinned frustum with the depth image it sees;
- `world/target`, and the episode's trails `world/tracker_trail` and `world/target_trail`;
- the time series `actions/{thrust,rate_x,rate_y,rate_z}`, `distance/{tracker_to_target,band_min,
  band_max}` (metres) and `reward/<term>` (each term of `quadtrack.REWARD_TERMS`) and
  `reward/total` (the paper's reward, without the learning-only shaping);
- `events`: each episode's start and how it ended.

Each entity has one time point per step of the episode: the state from which the step's action
was taken, the action, and the reward it earned. The state after an episode's last step is not
logged; the environment has already begun the next episode there (Gymnasium's same-step autoreset).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .env import ENDINGS, PAPER_TERMS, REWARD_TERMS, TrackingEnv

#: The action's components, as the time series under `actions/` name them.
ACTION_NAMES = ("thrust", "rate_x", "rate_y", "rate_z")

_TRACKER = (215, 40, 40)
_TRACKER_TRAIL = (240, 160, 160)
_TARGET = (40, 90, 220)
_TARGET_TRAIL = (150, 175, 240)
_OBSTACLE = (128, 128, 128)
_GROUND = (226, 224, 212)
_BAND = (120, 180, 120)


def _rerun() -> Any:
    """Imports rerun, or says in one line how to install it."""
    try:
        import rerun
    except ImportError:
        raise ImportError("quadtrack.viz needs rerun-sdk: pip install 'quadtrack[viz]'") from None
    return rerun


def _tracking_env(env: Any) -> Any:
    """The `TrackingEnv` under Gymnasium's wrappers, or a TypeError."""
    inner = getattr(env, "unwrapped", env)
    if not isinstance(inner, TrackingEnv):
        kind = type(inner).__name__
        raise TypeError(f"env: must be a quadtrack TrackingEnv (gymnasium.make('quadtrack/Tracking-v0')), not {kind}")
    return inner


class EpisodeLog:
    """Logs one episode of a `TrackingEnv` to a Rerun recording, from the caller's loop: make it
    right after `env.reset()`, then call `step` after every `env.step` until the episode ends.

        log = EpisodeLog(env)
        obs, _ = env.reset(seed=7)
        ...  # make the log here
        while not log.ended:
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            log.step(action, info, terminated, truncated)

    `recording` is a `rerun.RecordingStream` (None: Rerun's global one); `first_step` places the
    episode on the recording's timelines after earlier ones (`next_step` of the log before)."""

    def __init__(self, env: Any, *, recording: Any = None, first_step: int = 0) -> None:
        self._rr = _rerun()
        self._env = _tracking_env(env)
        if not isinstance(first_step, (int, np.integer)) or first_step < 0:
            raise ValueError(f"first_step: must be a non-negative integer, not {first_step!r}")
        self._recording = recording
        self._first_step = int(first_step)
        self._dt = self._env.control_dt_s
        self._camera = self._env.camera
        self._band = self._env.distance_band_m
        self.steps = 0
        self.ending: str | None = None
        self.paper_return = 0.0
        self._trails: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])
        scene = self._env.scene()
        self.episode = int(scene["episode"])
        self._at(self._first_step)
        self._log_layout(scene)
        self._log_state(scene)

    @property
    def ended(self) -> bool:
        """Whether the episode's last step has been logged."""
        return self.ending is not None

    @property
    def next_step(self) -> int:
        """The timeline step at which an episode after this one starts."""
        return self._first_step + self.steps

    def step(self, action: Any, info: dict[str, Any], terminated: bool, truncated: bool) -> None:
        """Logs the step just taken: its `action`, the reward terms in `info` (`TrackingEnv.step`'s
        info) and, where it ended the episode, how; else the state it reached."""
        if self.ended:
            raise RuntimeError(f"step after the episode's end ({self.ending}): make a new EpisodeLog after reset()")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (len(ACTION_NAMES),):
            raise ValueError(f"action: expected {len(ACTION_NAMES)} numbers, got shape {np.shape(action)}")
        missing = [term for term in REWARD_TERMS if term not in info]
        if missing:
            raise ValueError(f"info: lacks the reward terms {', '.join(missing)} (pass TrackingEnv.step's info)")
        rr = self._rr
        self._at(self._first_step + self.steps)
        for name, value in zip(ACTION_NAMES, action):
            self._log(f"actions/{name}", rr.Scalars(value))
        for term in REWARD_TERMS:
            self._log(f"reward/{term}", rr.Scalars(float(info[term])))
        reward = sum(float(info[term]) for term in PAPER_TERMS)
        self._log("reward/total", rr.Scalars(reward))
        self.paper_return += reward
        self.steps += 1
        if terminated or truncated:
            self.ending = next((name for name in ENDINGS if info.get(name)), "time_limit" if truncated else "terminated")
            level = "INFO" if self.ending == "time_limit" else "WARN"
            text = f"episode {self.episode} ends after {self.steps} steps: {self.ending} (return {self.paper_return:.2f})"
            self._log("events", rr.TextLog(text, level=level))
            return
        self._at(self._first_step + self.steps)
        self._log_state(self._env.scene())

    def _at(self, step: int) -> None:
        self._rr.set_time("step", sequence=step, recording=self._recording)
        self._rr.set_time("time", duration=step * self._dt, recording=self._recording)

    def _log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self._rr.log(path, *archetypes, static=static, recording=self._recording)

    def _log_layout(self, scene: dict[str, Any]) -> None:
        """What stays put through the episode: the floor, the obstacles, the camera's frustum,
        the tracker's body and the band's series."""
        rr = self._rr
        solid, wireframe = rr.components.FillMode.Solid, rr.components.FillMode.MajorWireframe
        half = np.asarray(scene["arena_size_m"], np.float64) / 2.0
        floor = rr.Boxes3D(centers=[[0.0, 0.0, -0.01]], half_sizes=[[half[0], half[1], 0.01]], colors=[_GROUND], fill_mode=solid)
        self._log("world/ground", floor)
        radii = np.asarray(scene["obstacle_radii"], np.float64)
        spheres = rr.Ellipsoids3D(
            centers=scene["obstacle_centres"], half_sizes=np.repeat(radii[:, None], 3, axis=1), colors=[_OBSTACLE], fill_mode=solid
        )
        self._log("world/obstacles", spheres)
        collision = rr.Ellipsoids3D(radii=[scene["tracker_radius_m"]], colors=[_TRACKER], fill_mode=wireframe)
        self._log("world/tracker/collision", collision)
        self._log("world/tracker/body", rr.Boxes3D(half_sizes=[[0.12, 0.12, 0.02]], colors=[_TRACKER], fill_mode=solid))
        self._log("world/tracker/heading", rr.Arrows3D(vectors=[[0.5, 0.0, 0.0]], colors=[_TRACKER]))
        camera = self._camera
        frustum = rr.Pinhole(
            focal_length=float(camera["focal_px"]),
            width=int(camera["width"]),
            height=int(camera["height"]),
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=1.0,
        )
        self._log("world/tracker/camera", rr.Transform3D(mat3x3=np.asarray(camera["body_from_camera"], np.float64)), frustum)
        target = rr.Ellipsoids3D(radii=[scene["target_radius_m"]], colors=[_TARGET], fill_mode=solid)
        self._log("world/target/body", target)
        for name in ("band_min", "band_max"):
            self._log(f"distance/{name}", rr.SeriesLines(colors=[_BAND], names=[name]), static=True)
        self._log("events", rr.TextLog(f"episode {scene['episode']} starts", level="INFO"))
        self._trails[0].clear()
        self._trails[1].clear()

    def _log_state(self, scene: dict[str, Any]) -> None:
        """The state at the current time: both poses and trails, the depth image, the distance."""
        rr = self._rr
        tracker, target = np.asarray(scene["tracker_position"]), np.asarray(scene["target_position"])
        w, x, y, z = scene["tracker_attitude_wxyz"]
        self._log("world/tracker", rr.Transform3D(translation=tracker, quaternion=rr.Quaternion(xyzw=[x, y, z, w])))
        self._log("world/target", rr.Transform3D(translation=target))
        trails = zip(self._trails, (tracker, target), ("world/tracker_trail", "world/target_trail"), (_TRACKER_TRAIL, _TARGET_TRAIL))
        for points, position, path, colour in trails:
            points.append(position)
            if len(points) > 1:
                self._log(path, rr.LineStrips3D([np.stack(points)], colors=[colour], radii=[0.02]))
        depth = self._env.depth_image()
        self._log("world/tracker/camera", rr.DepthImage(depth, meter=1.0 / float(self._camera["max_range_m"])))
        self._log("distance/tracker_to_target", rr.Scalars(float(np.linalg.norm(target - tracker))))
        for name, value in zip(("band_min", "band_max"), self._band):
            self._log(f"distance/{name}", rr.Scalars(value))


def log_episode(
    env: Any,
    act: Callable[[Any], Any],
    *,
    seed: int | None = None,
    recording: Any = None,
    first_step: int = 0,
) -> EpisodeLog:
    """Runs one episode of `env` (a `TrackingEnv`), `act` choosing each action from the
    observation, and logs it to `recording` (None: Rerun's global one) from the timeline's
    `first_step`; `seed` starts the episode as `env.reset(seed=...)` does (None: the next one).
    Returns the finished log: its `steps`, `ending` and `paper_return`."""
    obs, _ = env.reset(seed=seed)
    log = EpisodeLog(env, recording=recording, first_step=first_step)
    while not log.ended:
        action = act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        log.step(action, info, terminated, truncated)
    return log
