"""Stable-Baselines3's PPO on `quadtrack.TrackingVectorEnv(observation="state")`: the teacher's
task trained by a library this project did not write, with the settings of quadtrack's own
teacher where SB3 has them (docs/python.md lists them), a learning curve written as it trains,
and at the end the policy evaluated as `quadtrack eval` evaluates (`quadtrack.evaluate`).

    pip install stable-baselines3 ./python[policy]
    python python/examples/sb3_ppo.py --total-timesteps 2000000 --out runs/sb3-ppo

Needs torch (through stable-baselines3), which is kept out of the package's tests and CI.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import time
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

import quadtrack


class Sb3VecEnv(VecEnv):
    """SB3's vector-environment interface over a Gymnasium `TrackingVectorEnv`: both reset an
    environment in the step that ends its episode, so the adapter only moves the final
    observation and the episode's statistics into SB3's per-environment info dicts."""

    def __init__(self, env: quadtrack.TrackingVectorEnv, seed: int) -> None:
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self.env = env
        self.first_seed = seed
        self.actions: np.ndarray | None = None
        self.returns = np.zeros(env.num_envs)
        self.lengths = np.zeros(env.num_envs, np.int64)
        self.start = time.perf_counter()

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self.first_seed)
        self.returns[:] = 0.0
        self.lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self.actions = np.asarray(actions, np.float32)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminated, truncated, infos = self.env.step(self.actions)
        self.returns += rewards
        self.lengths += 1
        dones = terminated | truncated
        per_env: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            per_env[i] = {
                "terminal_observation": infos["final_obs"][i],
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "episode": {"r": float(self.returns[i]), "l": int(self.lengths[i]), "t": time.perf_counter() - self.start},
            }
            self.returns[i], self.lengths[i] = 0.0, 0
        return obs, rewards.astype(np.float32), dones, per_env

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.env, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(f"set_attr: the environments share one batch; cannot set {attr_name}")

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        raise AttributeError(f"env_method: the environments share one batch; cannot call {method_name}")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


class Curve(BaseCallback):
    """Writes a row per rollout: steps, wall clock, and the mean return and length of the
    training episodes that ended in it (undiscounted, unscaled rewards: the column
    `mean_return` of quadtrack's own `curve.csv`)."""

    def __init__(self, path: str) -> None:
        super().__init__()
        self.file = open(path, "w", newline="", encoding="utf-8")
        self.writer = csv.writer(self.file)
        self.writer.writerow(["global_step", "wall_s", "mean_return", "mean_length", "episodes"])
        self.start = time.perf_counter()
        self.episodes: list[tuple[float, int]] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                self.episodes.append((info["episode"]["r"], info["episode"]["l"]))
        return True

    def _on_rollout_end(self) -> None:
        if self.episodes:
            returns, lengths = zip(*self.episodes)
            row = [np.mean(returns), np.mean(lengths), len(self.episodes)]
        else:
            row = ["", "", 0]
        self.writer.writerow([self.num_timesteps, f"{time.perf_counter() - self.start:.3f}", *row])
        self.file.flush()
        self.episodes.clear()

    def _on_training_end(self) -> None:
        self.file.close()


class Sb3Policy:
    """The trained SB3 policy in the shape `quadtrack.evaluate` takes: observations normalised
    with the run's final statistics, the mean action when deterministic."""

    stage = "teacher"
    observation = "state"

    def __init__(self, model: PPO, normalize: VecNormalize) -> None:
        self.model, self.normalize = model, normalize

    def act(self, obs: np.ndarray, deterministic: bool = True, rng: np.random.Generator | None = None) -> np.ndarray:
        actions, _ = self.model.predict(self.normalize.normalize_obs(obs), deterministic=deterministic)
        return np.asarray(actions, np.float32)


def machine() -> str:
    """The CPU's model name and the cores this process may use."""
    model = platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            model = next(line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model} ({len(os.sched_getaffinity(0))} cores)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--total-timesteps", type=int, default=2_000_000, help="environment steps over all environments")
    parser.add_argument("--num-envs", type=int, default=64, help="environments stepped together (quadtrack's ppo.num_envs)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the environments and of SB3")
    parser.add_argument("--eval-episodes", type=int, default=256, help="episodes of the final evaluation")
    parser.add_argument("--out", default="runs/sb3-ppo", help="directory for curve.csv, eval.json and the model")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    print(f"machine: {machine()}, torch threads: {torch.get_num_threads()}")

    env = Sb3VecEnv(quadtrack.TrackingVectorEnv(args.num_envs, "state"), args.seed)
    # quadtrack's teacher normalises observations with running statistics and divides rewards by
    # the deviation of the discounted return (ppo.normalize_obs, ppo.scale_rewards).
    normalize = VecNormalize(env, norm_obs=True, norm_reward=True, gamma=0.99)
    samples = args.num_envs * 64
    model = PPO(
        "MlpPolicy",
        normalize,
        n_steps=64,
        batch_size=samples // 4,
        n_epochs=5,
        learning_rate=lambda remaining: 3e-4 * remaining,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        clip_range_vf=0.2,
        ent_coef=0.0,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs={"net_arch": [256, 256], "activation_fn": torch.nn.ReLU, "log_std_init": -1.0},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(args.total_timesteps, callback=Curve(os.path.join(args.out, "curve.csv")))
    wall_s = time.perf_counter() - start
    model.save(os.path.join(args.out, "model.zip"))
    normalize.save(os.path.join(args.out, "vecnormalize.pkl"))

    report = quadtrack.evaluate(Sb3Policy(model, normalize), quadtrack.TrackingVectorEnv(64, "state"), args.eval_episodes)
    report.pop("returns")
    summary = {"machine": machine(), "total_timesteps": model.num_timesteps, "train_wall_s": wall_s, "eval": report}
    with open(os.path.join(args.out, "eval.json"), "w", encoding="utf-8") as file:
        json.dump(summary, file, indent=2)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
