"""quadtrack from Python: the quadrotor target-tracking simulator as Gymnasium environments.

`TrackingVectorEnv` is a `gymnasium.vector.VectorEnv` over the simulator's own batch of
environments (Rust, stepped without the GIL); `TrackingEnv`, one of them, is registered as
`gymnasium.make("quadtrack/Tracking-v0")`; both render "rgb_array" (the scene from above) and
"depth_array" (the student's depth image) frames. `Policy.load` runs a trained checkpoint's policy
(as an ONNX graph, with onnxruntime) and `evaluate` judges it as `quadtrack eval` does;
`quadtrack.viz` logs episodes to Rerun and `python -m quadtrack.replay` records a policy's.
`STATE_LAYOUT` and `PROPRIO_LAYOUT` name the parts of the state and proprioception vectors, each
as `(start, stop)` indices.
"""

import gymnasium

from ._quadtrack import PROPRIO_LAYOUT, STATE_LAYOUT, VecCore, __version__
from .env import ENDINGS, OBSERVATIONS, PAPER_TERMS, RENDER_MODES, REWARD_TERMS, TrackingEnv, TrackingVectorEnv
from .policy import EVAL_SEED, Policy, evaluate

__all__ = [
    "ENDINGS", "EVAL_SEED", "OBSERVATIONS", "PAPER_TERMS", "PROPRIO_LAYOUT", "RENDER_MODES", "REWARD_TERMS", "STATE_LAYOUT", "Policy",
    "TrackingEnv",
    "TrackingVectorEnv", "VecCore", "__version__", "evaluate",
]  # fmt: skip

if "quadtrack/Tracking-v0" not in gymnasium.registry:
    gymnasium.register(id="quadtrack/Tracking-v0", entry_point="quadtrack.env:TrackingEnv", max_episode_steps=None)
