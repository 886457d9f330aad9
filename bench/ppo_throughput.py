"""Agent-steps per second of the PPO chunk: rollout alone, and rollout + update.

    .venv/bin/python bench/ppo_throughput.py [--worlds 256] [--rollout 64] [--epochs 3]
        [--minibatches 16] [--reps 3] [--no-noise]

Prints one JSON line. Timings exclude compilation (the first call) and vary with the load on
the machine: run it alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time

import jax

from envs.checks import ConfigError
from loops import ppo
from loops.config import TrainConfig


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--worlds", type=int, default=256)
    p.add_argument("--rollout", type=int, default=64)
    p.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    p.add_argument("--minibatches", type=int, default=TrainConfig.minibatches)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--noise", action=argparse.BooleanOptionalAction,
                   default=TrainConfig().env.stochastic,
                   help="the reference's motor and sensor noise, as training runs (default on)")
    a = p.parse_args()
    if a.reps < 1:
        p.error("--reps must be >= 1")
    cfg = TrainConfig()
    try:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, stochastic=a.noise),
                                  n_worlds=a.worlds, rollout_len=a.rollout, iters_per_chunk=1,
                                  epochs=a.epochs, minibatches=a.minibatches)
    except ConfigError as e:  # TrainConfig's own checks name the field: one line
        p.error(f"--worlds / --rollout / --epochs / --minibatches: {e}")
    ts = ppo.init_train_state(cfg)
    rollout = jax.jit(functools.partial(ppo.rollout, cfg))
    it = jax.jit(functools.partial(ppo.iteration, cfg))
    jax.block_until_ready(rollout(ts))
    jax.block_until_ready(it(ts))
    best = {}
    for name, fn in (("rollout", rollout), ("rollout+update", it)):
        times = []
        for _ in range(a.reps):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(ts))
            times.append(time.perf_counter() - t0)
        best[name] = cfg.steps_per_iter / min(times)
    print(json.dumps({"worlds": a.worlds, "drones": cfg.env.n_drones, "rollout_len": a.rollout,
                      "epochs": cfg.epochs, "minibatches": cfg.minibatches, "noise": a.noise,
                      "agent_steps_per_s": {k: round(v) for k, v in best.items()}}))


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    main()
