#!/usr/bin/env python3
"""Reference learning curves from JaxMARL's own Q-learning baselines.

Runs one of JaxMARL's `baselines/QLearning/*.py` scripts (qmix_rnn, vdn_rnn, iql_rnn) from a
JaxMARL checkout, unmodified, with its published Hydra configuration plus any overrides,
and prints the greedy test return *per agent* at each of its test points (every 5 % of
training, 512 greedy episodes each) as JSON lines; `--out` writes them all to one file.

JaxMARL's `MPELogWrapper` multiplies the logged MPE return by the number of agents ("as
per on-policy codebase"); this script divides it back out, so the numbers are comparable to
`agtrl eval`'s mean per-agent return on the same task (JaxMARL's `MPE_simple_spread_v3`:
a random policy scores -26.5 per agent there, as on agtrl's mpe2-exact Spread).

Usage (a JaxMARL checkout and a Python with jaxmarl, hydra-core, flashbax, wandb):

    python agtrl-train/benches/jaxmarl_qlearning.py --jaxmarl ~/JaxMARL \
        --alg qmix_rnn --config ql_rnn_mpe --steps 2.5e6 --seed 42 \
        --out results/jaxmarl-qlearning-spread/qmix-42.json

`--set KEY=VALUE` overrides one entry of the algorithm's config (YAML-parsed), e.g.
`--set LR=0.001 --set GAMMA=0.99`.
"""

import argparse
import importlib.util
import json
import os
import sys
import time

import yaml


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jaxmarl", required=True, help="JaxMARL checkout (repository root)")
    ap.add_argument("--alg", default="qmix_rnn", help="script in baselines/QLearning")
    ap.add_argument("--config", default="ql_rnn_mpe", help="config/alg/<name>.yaml")
    ap.add_argument("--steps", type=float, default=2.5e6, help="TOTAL_TIMESTEPS")
    ap.add_argument("--seed", type=int, default=0, help="SEED (one run per process)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", help="write every test point to this JSON file")
    args = ap.parse_args()

    base = os.path.join(args.jaxmarl, "baselines", "QLearning")
    path = os.path.join(base, args.alg + ".py")
    if not os.path.isfile(path):
        sys.exit(f"error: {path} not found (is --jaxmarl a JaxMARL checkout?)")
    with open(os.path.join(base, "config", "config.yaml")) as f:
        config = yaml.safe_load(f)
    with open(os.path.join(base, "config", "alg", args.config + ".yaml")) as f:
        alg = yaml.safe_load(f)
    for kv in args.set:
        if "=" not in kv:
            sys.exit(f"error: --set wants KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        if k not in alg:
            sys.exit(f"error: {k} is not a key of {args.config}.yaml: {sorted(alg)}")
        alg[k] = yaml.safe_load(v)
    alg["TOTAL_TIMESTEPS"] = args.steps
    config.update(alg)
    config["alg"] = alg
    config["SEED"] = args.seed
    # One run per process: with NUM_SEEDS > 1 (vmapped runs) the logging callback stalls
    # under jax 0.10 on CPU; run one process per seed instead.
    config["NUM_SEEDS"] = 1
    # The scripts only call wandb.log when the mode is not "disabled"; the log is taken over
    # below, nothing is sent or written by wandb.
    config["WANDB_MODE"] = "offline"
    config["WANDB_LOG_ALL_SEEDS"] = False
    config["SAVE_PATH"] = None

    sys.path.insert(0, base)
    spec = importlib.util.spec_from_file_location("jaxmarl_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    import jax

    env, env_name = mod.env_from_config(dict(config, ENV_KWARGS=dict(config["ENV_KWARGS"])))
    n_agents = len(env.agents)
    per_agent = 1.0 / n_agents if "mpe" in env_name.lower() else 1.0
    points = []
    t0 = time.time()

    def log(metrics):
        upd = int(metrics["update_steps"])
        every = max(1, int(config["NUM_UPDATES"] * config["TEST_INTERVAL"]))
        if upd % every != 0:
            return
        row = {
            "update": upd,
            "env_steps": int(metrics["env_step"]),
            "test_return_per_agent": float(metrics["test_returned_episode_returns"]) * per_agent,
            "loss": float(metrics["loss"]),
            "qvals": float(metrics["qvals"]),
            "wall_s": round(time.time() - t0, 1),
        }
        points.append(row)
        print(json.dumps(row), flush=True)

    mod.wandb.log = log
    rng = jax.random.PRNGKey(config["SEED"])
    rngs = jax.random.split(rng, 1)
    train = jax.jit(jax.vmap(mod.make_train(config, env)))
    jax.block_until_ready(train(rngs))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(
                {
                    "jaxmarl_script": f"baselines/QLearning/{args.alg}.py",
                    "config": args.config,
                    "overrides": args.set,
                    "env": env_name,
                    "total_timesteps": args.steps,
                    "seed": args.seed,
                    "return_scale": "per agent (MPELogWrapper's x n_agents divided out)"
                    if per_agent != 1.0
                    else "as logged",
                    "points": points,
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
