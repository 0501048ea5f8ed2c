"""The simulator's batch of environments (Rust), stepped with arrays the caller owns."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str

#: The reward terms in `infos["reward_terms"]`, in the simulator's order; they sum to the reward.
REWARD_TERMS: tuple[str, ...]

#: How an episode can end, the keys of `infos["final_info"]`.
ENDINGS: tuple[str, ...]

class VecCore:
    """A batch of tracking environments with one model; episodes reset on their own when they end."""

    def __init__(
        self,
        num_envs: int,
        config_toml: str | None = None,
        scenario_toml: str | None = None,
        state: bool = True,
        depth: bool = True,
    ) -> None:
        """`num_envs` environments of the task of `config_toml` (a training config's text, or its
        `[sim]` table's; None: the defaults) changed by `scenario_toml`, for a caller that holds
        the state (`state`) and depth (`depth`) observations besides. Raises ValueError naming a
        bad field, or naming `num_envs` with the bytes it needs where that is more memory than is
        available, before allocating."""
    @property
    def num_envs(self) -> int:
        """Environments in the batch."""
    @property
    def state_len(self) -> int:
        """Floats of the teacher's state observation."""
    @property
    def proprio_len(self) -> int:
        """Floats of the proprioception beside the depth image."""
    @property
    def depth_shape(self) -> tuple[int, int]:
        """(height, width) of the depth image."""
    @property
    def action_len(self) -> int:
        """Floats of an action."""
    @property
    def max_steps(self) -> int:
        """Control steps of an episode before its time limit."""
    @property
    def control_dt_s(self) -> float:
        """Seconds of one control step."""
    @property
    def camera(self) -> dict[str, Any]:
        """The depth camera: `width`, `height`, `focal_px`, `min_range_m`, `max_range_m` and
        `body_from_camera` (3 x 3, camera frame x right, y down, z forward, to body frame)."""
    @property
    def distance_band_m(self) -> tuple[float, float]:
        """The reward's distance band (metres)."""
    def scene(self, i: int) -> dict[str, Any]:
        """Environment `i`'s scene now in the world frame: `episode`, `step`, `tracker_position`,
        `tracker_attitude_wxyz`, `tracker_radius_m`, `target_position`, `target_radius_m`,
        `obstacle_centres` (k x 3), `obstacle_radii` (k) and `arena_size_m`."""
    def reset(self, seed: int) -> None:
        """Starts every environment's first episode of a run seeded with `seed`."""
    def enable_render(self, height: int, width: int) -> None:
        """Keeps each environment's recent trail from now on, for `render_rgb` frames of
        `height x width` pixels (each side 16 to 4096). Raises ValueError naming `render_size`
        for another size, or with the bytes needed where the frames do not fit in memory."""
    def render_rgb(self, frames: npt.NDArray[np.uint8]) -> None:
        """Draws every environment's view from above, centred on its quadrotor, into `frames`
        (num_envs x height x width x 3, uint8, C-contiguous)."""
    def observe(
        self, state: npt.NDArray[np.float32], proprio: npt.NDArray[np.float32], depth: npt.NDArray[np.float32]
    ) -> None:
        """Writes the current observations into the arrays given (an empty array: not wanted)."""
    def step(
        self,
        actions: npt.NDArray[np.float32],
        state: npt.NDArray[np.float32],
        proprio: npt.NDArray[np.float32],
        depth: npt.NDArray[np.float32],
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], dict[str, Any]]:
        """Steps every environment without the GIL, writes the observations into the arrays
        given (an empty array: not wanted) and returns new arrays of the rewards, terminations
        and truncations, and the step's infos in Gymnasium's layout."""
    def step_random(self, steps: int, seed: int, state: bool, depth: bool) -> None:
        """Steps every environment `steps` times with uniform random actions drawn in Rust, without
        the GIL, writing the observations asked for into buffers of its own: the simulator's own
        rate, for `python/bench.py`."""
