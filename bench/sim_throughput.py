"""Simulator throughput: drone-steps per second against the number of worlds.

One drone-step = one drone advancing one 100 Hz policy step (2 physics sub-steps, collisions,
observation, reward). 8 drones, 20% density, the geometric controller choosing the actions
inside the same jitted scan. Compilation is timed separately from the runs.

    python bench/sim_throughput.py [--worlds 64 256 1024 4096] [--steps 200] [--repeats 3]

The last line printed is one JSON object; `drone_steps_per_s` is the figure for the largest
batch (the median of the repeats).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs import EnvConfig, controller_act_fn, make_worlds, rollout
from envs.checks import ConfigError


def _hover_act_fn(config):
    a = 2.0 * config.vehicle.hover_cmd - 1.0

    def act_fn(carry, obs):
        return carry, jnp.full(obs.shape[:-1] + (4,), a, jnp.float32), {}

    return act_fn


def measure(config, act_fn, n_worlds: int, steps: int, repeats: int) -> dict:
    worlds = make_worlds(config, np.arange(n_worlds))
    jax.block_until_ready(worlds)
    t0 = time.perf_counter()
    compiled = rollout.lower(config, act_fn, None, worlds, steps).compile()
    jit_s = time.perf_counter() - t0
    state = worlds
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = compiled(None, state)
        jax.block_until_ready(res.state)
        times.append(time.perf_counter() - t0)
        state = res.state
    med = statistics.median(times)
    return {
        "worlds": n_worlds,
        "drones": config.n_drones,
        "steps": steps,
        "jit_s": round(jit_s, 3),
        "run_s_median": round(med, 4),
        "drone_steps_per_s": round(n_worlds * config.n_drones * steps / med),
        "world_steps_per_s": round(n_worlds * steps / med),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", type=int, nargs="+", default=[64, 256, 1024, 4096])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--drones", type=int, default=8)
    ap.add_argument("--density", type=float, default=0.2)
    args = ap.parse_args()
    if min(args.worlds) < 1 or args.steps < 1 or args.repeats < 1:
        ap.error("--worlds, --steps and --repeats must be >= 1")
    try:
        config = EnvConfig(n_drones=args.drones, obstacle_density=args.density)
    except ConfigError as e:  # a world it cannot build (--drones, --density): one line
        ap.error(f"--drones / --density: {e}")
    rows = []
    print(f"{'worlds':>7} {'jit s':>7} {'run s':>8} {'drone-steps/s':>14}  (controller in loop)")
    for n in args.worlds:
        r = measure(config, controller_act_fn(config), n, args.steps, args.repeats)
        rows.append(r)
        print(f"{n:>7} {r['jit_s']:>7.2f} {r['run_s_median']:>8.3f} {r['drone_steps_per_s']:>14,}")
    largest = max(args.worlds)
    sim_only = measure(config, _hover_act_fn(config), largest, args.steps, args.repeats)
    print(f"{largest:>7} {sim_only['jit_s']:>7.2f} {sim_only['run_s_median']:>8.3f} "
          f"{sim_only['drone_steps_per_s']:>14,}  (constant action: simulator alone)")
    best = rows[-1]
    summary = {
        "benchmark": "sim_throughput",
        "drone_steps_per_s": best["drone_steps_per_s"],
        "worlds": best["worlds"],
        "drones": config.n_drones,
        "density": config.obstacle_density,
        "jit_s": best["jit_s"],
        "sim_only_drone_steps_per_s": sim_only["drone_steps_per_s"],
        "rows": rows,
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "jax": jax.__version__,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    from envs import numerics

    numerics.pin()  # the portable numerics, before the first JAX computation
    main()
