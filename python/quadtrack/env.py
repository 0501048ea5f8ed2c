"""The tracking task as Gymnasium environments: `TrackingVectorEnv` over the simulator's own
batch (`VecCore`), and `TrackingEnv`, one environment, for `gymnasium.make`."""

from __future__ import annotations

import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._quadtrack import ENDINGS, REWARD_TERMS, VecCore

#: The reward terms that make the paper's reward R (Eq. 8), in the simulator's order; the rest of
#: `REWARD_TERMS` is learning-only shaping, which every evaluation leaves out.
PAPER_TERMS = tuple(term for term in REWARD_TERMS if term != "shaping")

#: The observations an environment can give.
OBSERVATIONS = ("state", "depth", "both")

#: Gymnasium's render modes the environments support: the scene from above, centred on the
#: quadrotor ("rgb_array", uint8 frames drawn in Rust from the simulator's state), and the depth
#: image the student sees ("depth_array", float32 in [0, 1]).
RENDER_MODES = ("rgb_array", "depth_array")

#: The (height, width) of an "rgb_array" frame unless `render_size` says otherwise.
RENDER_SIZE = (240, 320)


def _render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode: must be None or one of {', '.join(RENDER_MODES)}, not {render_mode!r}")
    return render_mode


def _render_size(render_size: Any) -> tuple[int, int]:
    if not (isinstance(render_size, tuple) and len(render_size) == 2 and all(isinstance(s, int) for s in render_size)):
        raise ValueError(f"render_size: must be a (height, width) tuple of two ints, not {render_size!r}")
    return render_size


def _text(path: str | os.PathLike[str] | None, what: str) -> str | None:
    if path is None:
        return None
    try:
        with open(path, encoding="utf-8") as file:
            return file.read()
    except OSError as error:
        raise ValueError(f"cannot read {what} {os.fspath(path)}: {error.strerror}") from None


class TrackingVectorEnv(VectorEnv):
    """`num_envs` quadrotors tracking a moving target through clutter: the task `quadtrack train`
    trains on, with the same dynamics, reward and episodes (seed `s` gives the episodes of the
    Rust vector environment of seed `s`).

    `observation` is "state" (the teacher's state vector), "depth" (the student's depth image
    and proprioception, a dict) or "both". `config` is a TOML file (a training config, whose
    `[sim]` is used, or a simulator config); `scenario` a scenario file (`configs/scenarios/`).
    Episodes reset in the step that ends them (`AutoresetMode.SAME_STEP`): that step returns the
    next episode's first observation, and the ended one's last in `infos["final_obs"]`.

    With `copy=False` the observation arrays returned are the environment's own buffers, which
    the next `step` overwrites; with `copy=True` (the default) each step returns fresh arrays.

    `render_mode` "rgb_array" makes `render()` return every environment's view from above,
    centred on its quadrotor (a tuple of height x width x 3 uint8 frames; `render_size` is
    (height, width), each side 16 to 4096): the obstacles, the target and its distance band, the
    recent trails of both and the quadrotor's heading. "depth_array" returns the depth images the
    student sees (height x width, float32 in [0, 1]). Without a render mode nothing is kept.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": list(RENDER_MODES), "render_fps": 50}

    def __init__(
        self,
        num_envs: int = 1,
        observation: str = "state",
        config: str | os.PathLike[str] | None = None,
        scenario: str | os.PathLike[str] | None = None,
        copy: bool = True,
        render_mode: str | None = None,
        render_size: tuple[int, int] = RENDER_SIZE,
    ) -> None:
        self.render_mode = _render_mode(render_mode)
        render_size = _render_size(render_size)
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation: must be one of {', '.join(OBSERVATIONS)}, not {observation!r}")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: must be a positive integer, not {num_envs!r}")
        wants_state, wants_depth = observation in ("state", "both"), observation in ("depth", "both")
        self._core = VecCore(num_envs, _text(config, "config"), _text(scenario, "scenario"), wants_state, wants_depth)
        self.num_envs = num_envs
        self.observation = observation
        self.copy = copy
        self.single_action_space = spaces.Box(-1.0, 1.0, (self._core.action_len,), np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        state = spaces.Box(-np.inf, np.inf, (self._core.state_len,), np.float32)
        proprio = spaces.Box(-np.inf, np.inf, (self._core.proprio_len,), np.float32)
        depth = spaces.Box(0.0, 1.0, self._core.depth_shape, np.float32)
        self.single_observation_space = {
            "state": state,
            "depth": spaces.Dict({"proprio": proprio, "depth": depth}),
            "both": spaces.Dict({"state": state, "proprio": proprio, "depth": depth}),
        }[observation]
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        n = num_envs

        def buffer(wanted: bool, shape: tuple[int, ...]) -> np.ndarray:
            return np.zeros((n, *shape) if wanted else (0,), np.float32)

        self._obs = {
            "state": buffer(wants_state, (self._core.state_len,)),
            "proprio": buffer(wants_depth, (self._core.proprio_len,)),
            "depth": buffer(wants_depth, self._core.depth_shape),
        }
        # The buffers in the order `VecCore` takes them.
        self._buffers = (self._obs["state"], self._obs["proprio"], self._obs["depth"])
        self._action_shape = (num_envs, self._core.action_len)
        self._keys = {"state": ("state",), "depth": ("proprio", "depth"), "both": ("state", "proprio", "depth")}[observation]
        self._started = False
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._core.control_dt_s)}
        self._frames = None
        if self.render_mode == "rgb_array":
            self._core.enable_render(*render_size)
            self._frames = np.zeros((num_envs, *render_size, 3), np.uint8)

    def _observation(self) -> Any:
        """Every environment's current observation: the buffers themselves, or copies."""
        if self.observation == "state":
            state = self._obs["state"]
            return state.copy() if self.copy else state
        return {key: self._obs[key].copy() if self.copy else self._obs[key] for key in self._keys}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Starts every environment's first episode; `seed` (an int of 0 to 2^64 - 1) gives
        the same episodes as the Rust vector environment of that seed, None a fresh seed."""
        if options:
            raise ValueError(f"options: none are taken, got {sorted(options)}")
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0])
        if not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
            raise ValueError(f"seed: must be an integer in [0, 2^64), not {seed!r}")
        self._core.reset(int(seed))
        self._core.observe(*self._buffers)
        self._started = True
        return self._observation(), {}

    def _actions(self, actions: Any) -> np.ndarray:
        """`actions` as the C-contiguous float32 array of the batch's shape that `VecCore.step`
        takes (which checks that it is finite); the caller's own array where it is one."""
        if not (type(actions) is np.ndarray and actions.dtype == np.float32 and actions.flags.c_contiguous):
            array = np.asarray(actions)
            if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
                raise TypeError(f"actions: must be numbers (float32), not {array.dtype}")
            actions = np.ascontiguousarray(array, dtype=np.float32)
        if actions.shape != self._action_shape:
            raise ValueError(f"actions: expected shape {self._action_shape}, got {actions.shape}")
        return actions

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control step of every environment; actions in [-1, 1]^4 (values outside are
        clipped): (thrust, body rate x, y, z)."""
        if not self._started:
            raise RuntimeError("step before reset: call reset() first")
        rewards, terminated, truncated, infos = self._core.step(self._actions(actions), *self._buffers)
        return self._observation(), rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every environment's frame of the render mode, a tuple of new arrays as Gymnasium's
        vector environments give them, or None without a render mode."""
        if self.render_mode is None:
            return None
        if not self._started:
            raise RuntimeError("render before reset: call reset() first")
        if self.render_mode == "rgb_array":
            self._core.render_rgb(self._frames)
            return tuple(self._frames.copy())
        return tuple(self.depth_images())

    def depth_images(self) -> np.ndarray:
        """Every environment's depth image now (num_envs x height x width, float32 in [0, 1], a
        new array), whatever the observation."""
        if not self._started:
            raise RuntimeError("depth_images before reset: call reset() first")
        if self.observation != "state":
            return self._obs["depth"].copy()
        depth = np.zeros((self.num_envs, *self._core.depth_shape), np.float32)
        self._core.observe(np.zeros((0,), np.float32), np.zeros((0,), np.float32), depth)
        return depth

    def scene(self, index: int = 0) -> dict[str, Any]:
        """Environment `index`'s scene now, in the world frame (metres, z up), as a viewer draws
        it (`quadtrack.viz`): its `episode` and `step`, the tracker's `tracker_position`,
        `tracker_attitude_wxyz` and `tracker_radius_m`, the target's `target_position` and
        `target_radius_m`, the `obstacle_centres` (k x 3) and `obstacle_radii`, and the
        `arena_size_m`. After a step that ends an episode it shows the next one's start."""
        if not self._started:
            raise RuntimeError("scene before reset: call reset() first")
        if not isinstance(index, (int, np.integer)) or not 0 <= int(index) < self.num_envs:
            raise ValueError(f"index: must be an environment of the batch (0 to {self.num_envs - 1}), not {index!r}")
        return self._core.scene(int(index))

    @property
    def camera(self) -> dict[str, Any]:
        """The depth camera: `width`, `height`, `focal_px`, `min_range_m`, `max_range_m` (a
        normalised depth of 1) and `body_from_camera` (the rotation from the camera frame, x right
        and y down and z along the optical axis, to the body frame; it sits at the body's origin)."""
        return self._core.camera

    @property
    def distance_band_m(self) -> tuple[float, float]:
        """The reward's distance band: the tracker keeps the target between these (metres)."""
        return self._core.distance_band_m

    @property
    def control_dt_s(self) -> float:
        """Seconds of simulated flight per step."""
        return self._core.control_dt_s

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release beyond the batch itself."""


class TrackingEnv(gymnasium.Env):
    """One tracking environment (`gymnasium.make("quadtrack/Tracking-v0")`): the vector
    environment of one, its episode's end reported, and the next started, at `reset`."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 50}

    def __init__(
        self,
        observation: str = "state",
        config: str | os.PathLike[str] | None = None,
        scenario: str | os.PathLike[str] | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = RENDER_SIZE,
    ) -> None:
        self._vector = TrackingVectorEnv(1, observation, config, scenario, render_mode=render_mode, render_size=render_size)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self._vector.metadata["render_fps"]}
        self.observation_space = self._vector.single_observation_space
        self.action_space = self._vector.single_action_space
        self._pending: tuple[Any, dict[str, Any]] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Starts an episode: with `seed`, the first of that seed; without, the next one."""
        super().reset(seed=seed)
        if seed is None and self._pending is not None:
            obs, info = self._pending
            self._pending = None
            return obs, info
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63))
        obs, info = self._vector.reset(seed=seed, options=options)
        return self._first(obs), info

    def render(self) -> np.ndarray | None:
        """The frame of the render mode (height x width x 3 uint8, or height x width float32
        depths), or None without one. After an episode's last step, until `reset`, it shows the
        next episode's start, which the vector environment has already begun."""
        frames = self._vector.render()
        return None if frames is None else frames[0]

    def scene(self) -> dict[str, Any]:
        """The scene now, in the world frame (`TrackingVectorEnv.scene`)."""
        return self._vector.scene(0)

    @property
    def camera(self) -> dict[str, Any]:
        """The depth camera (`TrackingVectorEnv.camera`)."""
        return self._vector.camera

    @property
    def distance_band_m(self) -> tuple[float, float]:
        """The reward's distance band (`TrackingVectorEnv.distance_band_m`)."""
        return self._vector.distance_band_m

    @property
    def control_dt_s(self) -> float:
        """Seconds of simulated flight per step."""
        return self._vector.control_dt_s

    def depth_image(self) -> np.ndarray:
        """The depth image the student sees now (height x width, float32 in [0, 1]), whatever the
        observation and render mode."""
        return self._vector.depth_images()[0]

    def _first(self, batch: Any) -> Any:
        return batch[0] if not isinstance(batch, dict) else {key: value[0] for key, value in batch.items()}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """One control step; at an episode's end the observation is its last, and `reset()`
        starts the next."""
        obs, reward, terminated, truncated, infos = self._vector.step(np.asarray(action)[None])
        info = {name: float(values[0]) for name, values in infos["reward_terms"].items() if not name.startswith("_")}
        if terminated[0] or truncated[0]:
            self._pending = (self._first(obs), {})
            info.update({name: bool(flag[0]) for name, flag in infos["final_info"].items() if not name.startswith("_")})
            obs = infos["final_obs"][0]
        else:
            obs = self._first(obs)
        return obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]), info
