"""quadtrack's physics from Python beside the quadrotor simulators a Python user would pick
instead, each on its own vectorised CPU path, in one run on one machine (printed):

- quadtrack: `TrackingVectorEnv(observation="state")`, one control step = 20 ms of Flightmare's
  quadrotor (motor lag, body-rate controller, RK4 in 2.5 ms sub-steps), the target's motion,
  20 obstacles, the reward and the 50-float state;
- l2f (the Learning to Fly simulator's bindings): `vectorN.step` + `observe`, one step = 10 ms of
  its quadrotor (motor lag, RK4), with its observation;
- crazyflow (JAX, CPU): `Sim.body_rate_control` + `step`, one step = 2 ms of the Crazyflie
  (Euler), no observation beyond its state arrays;
- rotorpy (PyTorch, CPU, one thread): its vector environment (`QuadrotorEnv`, over
  `BatchedMultirotor`) with collective thrust and body rates, one step = 10 ms of the Crazyflie
  with rotor lag and aerodynamic drag (RK4), its 13-float state and its hover reward.

Rates are per process (pinned to one core where the OS allows), random actions, best of
`--rounds`. A simulator that is not installed is reported as not measured.

    python -P python/bench_peers.py [--json FILE]   # needs: pip install l2f crazyflow rotorpy; -P: the installed package
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from bench import machine


def best_rate(step, steps: int, rounds: int) -> float:
    """The best steps/s of `step()` called `steps` times, over `rounds` timings."""
    step()  # compiles and warms up
    best = 0.0
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(steps):
            step()
        best = max(best, steps / (time.perf_counter() - start))
    return best


def quadtrack_step(n: int):
    import quadtrack

    env = quadtrack.TrackingVectorEnv(n, "state", copy=False)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    return lambda: env.step(rng.uniform(-1, 1, (n, 4)).astype(np.float32)), 0.02


def l2f_step(n: int):
    import l2f

    vector = getattr(l2f, f"vector{n}")
    device, rng, env = l2f.Device(), vector.VectorRng(), vector.VectorEnvironment()
    params, state, next_state = vector.VectorParameters(), vector.VectorState(), vector.VectorState()
    observation = np.zeros((n, env.OBSERVATION_DIM), dtype=np.float32)
    vector.initialize_rng(device, rng, 0)
    vector.initialize_environment(device, env)
    vector.sample_initial_parameters(device, env, params, rng)
    vector.sample_initial_state(device, env, params, state, rng)
    actions = np.random.default_rng(1)

    def step():
        vector.step(device, env, params, state, actions.uniform(-1, 1, (n, 4)).astype(np.float32), next_state, rng)
        state.assign(next_state)
        vector.observe(device, env, params, state, observation, rng)

    return step, 0.01


def crazyflow_step(n: int):
    import jax
    from crazyflow.control import Control
    from crazyflow.sim import Sim

    jax.config.update("jax_platforms", "cpu")
    sim = Sim(n_worlds=n, n_drones=1, control=Control.body_rate, device="cpu")
    sim.reset()
    rng = np.random.default_rng(1)

    def step():
        cmd = rng.uniform(0.0, 0.3, (n, 1, 4)).astype(np.float32)
        sim.body_rate_control(cmd)
        sim.step(1)
        jax.block_until_ready(sim.data.states.pos)

    return step, 1.0 / sim.freq


def rotorpy_step(n: int):
    import torch
    from rotorpy.learning.quadrotor_environments import make_default_vec_env
    from rotorpy.vehicles.crazyflie_params import quad_params

    torch.set_num_threads(1)
    env = make_default_vec_env(n, quad_params, "cmd_ctbr", torch.device("cpu"), render_mode="None")
    env.reset()
    rng = np.random.default_rng(1)
    return lambda: env.step(rng.uniform(-1, 1, (n, 4)).astype(np.float32)), 1.0 / env.sim_rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="also write the results to this file")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    where = machine()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    print(f"machine: {where}; this process pinned to one core")
    rows = []
    for name, make in (("quadtrack", quadtrack_step), ("l2f", l2f_step), ("crazyflow", crazyflow_step), ("rotorpy", rotorpy_step)):
        for n in (1, 64):
            try:
                step, dt = make(n)
            except Exception as error:  # a simulator that is not installed or fails to start
                print(f"{name:9} {n:3} envs: not measured ({type(error).__name__}: {error})")
                continue
            rate = best_rate(step, args.steps, args.rounds) * n
            rows.append({"simulator": name, "num_envs": n, "steps_per_s": rate, "step_s": dt, "simulated_s_per_s": rate * dt})
            print(f"{name:9} {n:3} envs: {rate:11,.0f} env steps/s of {dt * 1e3:4.1f} ms = {rate * dt:9,.0f} simulated s/s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as file:
            json.dump({"machine": where, "pinned_to_one_core": True, "rows": rows}, file, indent=2)


if __name__ == "__main__":
    main()
