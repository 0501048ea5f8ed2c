"""Trained policies from Python: `Policy.load` reads the export `quadtrack export` writes
(`policy.safetensors` in a checkpoint directory), builds the policy as an ONNX graph with its
observation normalisation inside, and runs it with onnxruntime; `evaluate` runs it on a
`TrackingVectorEnv` and reports what `quadtrack eval` reports.

The graph (opset `OPSET`) reads float32 batches and gives the Gaussian policy's mean action:

- a teacher: input `state` `[batch, 50]`, the environment's "state" observation;
- a student: inputs `depth` `[batch, 1, height, width]` (normalised depth in [0, 1]) and
  `proprio` `[batch, 18]`, the environment's "depth" observation;
- output `action_mean` `[batch, 4]`: collective thrust and body rates, each in [-1, 1] once
  clipped (the simulator clips; the graph does not).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .env import ENDINGS, PAPER_TERMS, TrackingVectorEnv

#: The ONNX operator set the exported graphs use.
OPSET = 17

#: The seed of evaluation episodes unless told otherwise, as `quadtrack eval`'s.
EVAL_SEED = 1_000_003

#: The observation normaliser's clip, as the Rust policy's.
_OBS_CLIP = 10.0


def _needs(module: str) -> Any:
    """Imports an optional dependency of policies, or says how to install it."""
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(f"quadtrack.Policy needs {module}: pip install 'quadtrack[policy]'") from None


def _read_toml(text: str) -> dict[str, Any]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:
        tomllib = _needs("tomli")
    return tomllib.loads(text)


@dataclass
class Policy:
    """A trained policy, teacher or student, as an ONNX graph run by onnxruntime."""

    #: "teacher" (reads the state) or "student" (reads depth and proprioception).
    stage: str
    #: The graph: normalisation, network and the mean action.
    graph: Any
    #: The Gaussian's state-independent log standard deviation, one per action dimension.
    log_std: np.ndarray
    #: The training config the policy was trained with (the checkpoint's `config.toml`).
    config: dict[str, Any]
    #: The export's probe: observations of a short rollout and the Rust policy's mean actions.
    probe: dict[str, np.ndarray] = field(repr=False)
    _session: Any = field(default=None, repr=False)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Policy:
        """Loads a checkpoint directory's `policy.safetensors` (written by `quadtrack export
        --checkpoint DIR`), or such a file itself."""
        path = os.fspath(path)
        file = os.path.join(path, "policy.safetensors") if os.path.isdir(path) else path
        if not os.path.isfile(file):
            hint = f"; write it with `quadtrack export --checkpoint {path}`" if os.path.isdir(path) else ""
            raise FileNotFoundError(f"no policy export at {file}{hint}")
        safetensors = _needs("safetensors")
        try:
            with safetensors.safe_open(file, framework="np") as export:
                metadata = export.metadata() or {}
                tensors = {name: export.get_tensor(name) for name in export.keys()}
        except Exception as error:  # the library raises its own error types for bad bytes
            raise ValueError(f"{file}: not a safetensors export: {error}") from None
        stage = metadata.get("policy")
        if stage not in ("teacher", "student"):
            raise ValueError(f"{file}: metadata `policy` must be teacher or student, not {stage!r}")
        config = _read_toml(metadata.get("config", ""))
        try:
            graph = policy_graph(stage, tensors, config)
        except KeyError as missing:
            raise ValueError(f"{file}: the export has no {missing}") from None
        probe = {name.removeprefix("probe."): t for name, t in tensors.items() if name.startswith("probe.")}
        for key in ("probe_seed", "probe_envs", "probe_steps"):
            if key in metadata:
                probe[key.removeprefix("probe_")] = np.asarray(int(metadata[key]))
        return cls(stage, graph, tensors["log_std"].astype(np.float32), config, probe)

    @property
    def observation(self) -> str:
        """The `TrackingVectorEnv` observation this policy reads."""
        return "state" if self.stage == "teacher" else "depth"

    def _inputs(self, obs: Any) -> dict[str, np.ndarray]:
        def batch(array: Any, name: str, width: tuple[int, ...]) -> np.ndarray:
            array = np.asarray(array, dtype=np.float32)
            if array.ndim == len(width):
                array = array[None]
            if array.shape[1:] != width:
                raise ValueError(f"{name}: expected shape (batch, {', '.join(map(str, width))}), got {array.shape}")
            return np.ascontiguousarray(array)

        inputs = {i.name: tuple(i.type.tensor_type.shape.dim) for i in self.graph.graph.input}
        widths = {name: tuple(d.dim_value for d in dims[1:]) for name, dims in inputs.items()}
        if self.stage == "teacher":
            state = obs["state"] if isinstance(obs, dict) else obs
            return {"state": batch(state, "state", widths["state"])}
        if not isinstance(obs, dict) or "depth" not in obs or "proprio" not in obs:
            raise ValueError("obs: a student reads a dict with `depth` and `proprio` (observation='depth')")
        depth = np.asarray(obs["depth"], dtype=np.float32)
        if depth.ndim in (2, 3) and depth.shape[-2:] == widths["depth"][1:]:
            depth = depth.reshape((-1, 1) + depth.shape[-2:])
        return {"depth": batch(depth, "depth", widths["depth"]), "proprio": batch(obs["proprio"], "proprio", widths["proprio"])}

    def mean(self, obs: Any) -> np.ndarray:
        """The policy's mean actions for a batch of observations (or one), `[batch, 4]`."""
        if self._session is None:
            ort = _needs("onnxruntime")
            options = ort.SessionOptions()
            self._session = ort.InferenceSession(self.graph.SerializeToString(), options, providers=["CPUExecutionProvider"])
        return self._session.run(["action_mean"], self._inputs(obs))[0]

    def act(self, obs: Any, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        """Actions for `obs` as the environment gives it: the mean, or with
        `deterministic=False` a sample of the Gaussian (drawn from `rng`)."""
        mean = self.mean(obs)
        if deterministic:
            return mean
        rng = rng if rng is not None else np.random.default_rng()
        return (mean + np.exp(self.log_std) * rng.standard_normal(mean.shape)).astype(np.float32)

    def probe_observation(self) -> Any:
        """The export probe's observations, as the environment gives them."""
        if self.stage == "teacher":
            return self.probe["state"]
        return {"depth": self.probe["depth"], "proprio": self.probe["proprio"]}

    def probe_gap(self) -> float:
        """The largest difference between this policy's mean actions on the probe's observations
        and the Rust policy's, which the export recorded."""
        if "action_mean" not in self.probe:
            raise ValueError("the export has no probe: write it again with `quadtrack export`")
        return float(np.abs(self.mean(self.probe_observation()) - self.probe["action_mean"]).max())

    def export_onnx(self, path: str | os.PathLike[str]) -> None:
        """Writes the graph as an ONNX file (written beside its name, then renamed into place)."""
        path = os.fspath(path)
        partial = path + ".partial"
        with open(partial, "wb") as file:
            file.write(self.graph.SerializeToString())
        os.replace(partial, path)


def policy_graph(stage: str, tensors: dict[str, np.ndarray], config: dict[str, Any]) -> Any:
    """The policy's mean action as an ONNX graph, built from an export's tensors and config."""
    onnx = _needs("onnx")
    from onnx import TensorProto, helper, numpy_helper

    # The export's config is the whole training config, every field written out.
    model_config = config["model"][stage]
    activation = {"relu": "Relu", "tanh": "Tanh"}[model_config["activation"]]
    normalise = config["ppo"]["normalize_obs"]
    nodes: list[Any] = []
    initializers: list[Any] = []

    def constant(name: str, value: np.ndarray) -> str:
        initializers.append(numpy_helper.from_array(np.ascontiguousarray(value, dtype=np.float32), name))
        return name

    def node(op: str, inputs: list[str], output: str, **attributes: Any) -> str:
        nodes.append(helper.make_node(op, inputs, [output], name=output, **attributes))
        return output

    def dense(x: str, prefix: str) -> str:
        # Gemm with transB: the export keeps PyTorch's [out, in] layout.
        weight, bias = constant(f"{prefix}.weight", tensors[f"{prefix}.weight"]), constant(f"{prefix}.bias", tensors[f"{prefix}.bias"])
        return node("Gemm", [x, weight, bias], f"{prefix}.out", transB=1)

    def normalised(x: str) -> str:
        if not normalise:
            return x
        # As the Rust normaliser: (x - mean) * (1 / sqrt(var + 1e-8)), clipped; the scale in f64.
        scale = 1.0 / np.sqrt(tensors["obs_var"].astype(np.float64) + 1e-8)
        shifted = node("Sub", [x, constant("obs_mean", tensors["obs_mean"])], "obs.shifted")
        scaled = node("Mul", [shifted, constant("obs_scale", scale)], "obs.scaled")
        low, high = constant("obs.clip_low", np.float32(-_OBS_CLIP)), constant("obs.clip_high", np.float32(_OBS_CLIP))
        return node("Clip", [scaled, low, high], "obs.normalised")

    def count(prefix: str) -> int:
        return sum(1 for name in tensors if name.startswith(prefix) and name.endswith(".weight"))

    if stage == "teacher":
        width = tensors["trunk.0.weight"].shape[1]
        inputs = [helper.make_tensor_value_info("state", TensorProto.FLOAT, ["batch", width])]
        h = normalised("state")
        for i in range(count("trunk.")):
            h = node(activation, [dense(h, f"trunk.{i}")], f"trunk.{i}.act")
    else:
        camera = config["sim"]["camera"]
        height, width = int(camera["height_px"]), int(camera["width_px"])
        proprio = tensors["obs_mean"].shape[0]
        inputs = [
            helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["batch", 1, height, width]),
            helper.make_tensor_value_info("proprio", TensorProto.FLOAT, ["batch", proprio]),
        ]
        x = "depth"
        for i, (_, kernel, stride) in enumerate(model_config["conv"]):
            weight, bias = constant(f"conv.{i}.weight", tensors[f"conv.{i}.weight"]), constant(f"conv.{i}.bias", tensors[f"conv.{i}.bias"])
            conv = node("Conv", [x, weight, bias], f"conv.{i}.out", kernel_shape=[kernel, kernel], strides=[stride, stride])
            x = node("Relu", [conv], f"conv.{i}.act")
        flat = node("Flatten", [x], "conv.flat", axis=1)
        latent = node("Relu", [dense(flat, "latent")], "latent.act")
        h = node("Concat", [latent, normalised("proprio")], "features", axis=1) if proprio else latent
        for i in range(count("hidden.")):
            h = node(activation, [dense(h, f"hidden.{i}")], f"hidden.{i}.act")
    mean = dense(h, "policy_head")
    nodes.append(helper.make_node("Identity", [mean], ["action_mean"], name="action_mean"))
    outputs = [helper.make_tensor_value_info("action_mean", TensorProto.FLOAT, ["batch", tensors["policy_head.bias"].shape[0]])]
    graph = helper.make_graph(nodes, f"quadtrack-{stage}", inputs, outputs, initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="quadtrack")
    helper.set_model_props(model, {"stage": stage, "normalised_inside": str(bool(normalise)).lower()})
    onnx.checker.check_model(model)
    return model


def evaluate(
    policy: Policy,
    env: TrackingVectorEnv,
    episodes: int = 256,
    deterministic: bool = True,
    seed: int = EVAL_SEED,
) -> dict[str, Any]:
    """Runs `episodes` episodes of `policy` on `env` (reset with `seed`) and reports what
    `quadtrack eval` reports. As there, each environment contributes its first episodes, as many
    as the others (one more for the first `episodes % num_envs`), so that short episodes are not
    over-counted by finishing first; the returns are undiscounted."""
    if episodes < 1:
        raise ValueError(f"episodes: must be at least 1, not {episodes}")
    if env.observation not in (policy.observation, "both"):
        raise ValueError(f"env: observation={env.observation!r}, but the {policy.stage} reads {policy.observation!r}")
    n = env.num_envs
    quota = np.array([episodes // n + (e < episodes % n) for e in range(n)])
    counted = np.zeros(n, np.int64)
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    done: list[tuple[float, int]] = []
    endings = {name: 0 for name in ENDINGS}
    steps = occluded = 0
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    while len(done) < episodes:
        obs, _, terminated, truncated, infos = env.step(policy.act(obs, deterministic, rng))
        live = counted < quota
        # The paper's R (Eq. 8), summed in float32 in the simulator's order: the learning-only
        # shaping that `reward` may carry is left out, as `quadtrack eval` leaves it out.
        terms = infos["reward_terms"]
        paper = sum((terms[term] for term in PAPER_TERMS[1:]), terms[PAPER_TERMS[0]])
        returns[live] += paper[live]
        lengths[live] += 1
        steps += int(live.sum())
        occluded += int((live & (infos["reward_terms"]["occlusion"] < 0)).sum())
        for e in np.flatnonzero(live & (terminated | truncated)):
            counted[e] += 1
            done.append((float(returns[e]), int(lengths[e])))
            for name in ENDINGS:
                endings[name] += bool(infos["final_info"][name][e])
            returns[e], lengths[e] = 0.0, 0
    total = np.array([d[0] for d in done])
    return {
        "episodes": len(done),
        "mean_return": float(total.mean()),
        "std_return": float(total.std()),
        "mean_length": float(np.mean([d[1] for d in done])),
        "truncated_fraction": endings["time_limit"] / len(done),
        "collision_fraction": endings["collision"] / len(done),
        "distance_fraction": endings["lost_target"] / len(done),
        "occluded_step_fraction": occluded / max(steps, 1),
        "returns": total.tolist(),
    }
