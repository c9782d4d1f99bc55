#!/usr/bin/env python3
"""JaxMARL SMAX throughput on CPU: env steps per second of HeuristicEnemySMAX.

jit + vmap over --envs environments, uniformly random ally actions, auto-reset
(`env.step`), after two warm-up calls (the state `reset` returns has other weak types
than the state `step` returns, so the second call compiles again). Prints `env_steps_per_s=<float>`.

    JAX_PLATFORMS=cpu python smax_rate.py --map 5m_vs_6m --envs 256 --seconds 5
"""
import argparse
import os
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jaxmarl import make  # noqa: E402
from jaxmarl.environments.smax import map_name_to_scenario  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--map", default="5m_vs_6m")
    ap.add_argument("--envs", type=int, default=256)
    ap.add_argument("--steps", type=int, default=32, help="env steps per jitted call")
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    env = make("HeuristicEnemySMAX", scenario=map_name_to_scenario(a.map))
    n_act = env.action_space(env.agents[0]).n

    def one(carry, _):
        key, state = carry
        key, k_act, k_step = jax.random.split(key, 3)
        acts = jax.random.randint(k_act, (a.envs, len(env.agents)), 0, n_act)
        actions = {ag: acts[:, i] for i, ag in enumerate(env.agents)}
        keys = jax.random.split(k_step, a.envs)
        _, state, _, _, _ = jax.vmap(env.step)(keys, state, actions)
        return (key, state), None

    @jax.jit
    def run(key, state):
        (key, state), _ = jax.lax.scan(one, (key, state), None, length=a.steps)
        return key, state

    key = jax.random.PRNGKey(0)
    _, state = jax.vmap(env.reset)(jax.random.split(key, a.envs))
    for _ in range(2):
        key, state = run(key, state)
        jax.block_until_ready(state)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < a.seconds:
        key, state = run(key, state)
        jax.block_until_ready(state)
        calls += 1
    dt = time.perf_counter() - t0
    print(f"env_steps_per_s={calls * a.steps * a.envs / dt:.1f}")


if __name__ == "__main__":
    main()
