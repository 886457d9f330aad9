"""The `lae` command. This module is the only place that wires the packages together."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _add_simulate(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="fly the scripted geometric controller in a batch of worlds; print a summary and "
        "write a trajectory figure",
    )
    p.add_argument("--configs", type=int, default=64, help="number of worlds (default 64)")
    p.add_argument("--seed-start", type=int, default=0, help="first configuration seed")
    p.add_argument("--drones", type=int, default=8)
    p.add_argument("--density", type=float, default=0.2)
    p.add_argument("--steps", type=int, default=1500, help="policy steps (100 Hz)")
    p.add_argument("--stochastic", action="store_true", help="reference motor/sensor noise")
    p.add_argument("--out", type=Path, default=Path("out"), help="figure directory")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_simulate)


def _run_simulate(args) -> int:
    import jax

    from envs import EnvConfig, controller_act_fn, make_worlds, rollout, summarise
    from envs.plots import plot_rollout, world_trace

    config = EnvConfig(
        n_drones=args.drones,
        obstacle_density=args.density,
        episode_steps=args.steps,
        stochastic=args.stochastic,
    )
    if args.configs < 1:
        raise SystemExit("lae simulate: --configs must be >= 1")
    seeds = [args.seed_start + i for i in range(args.configs)]
    worlds = make_worlds(config, seeds)
    act = controller_act_fn(config)
    t0 = time.perf_counter()
    result = rollout(config, act, None, worlds, args.steps, record=True)
    jax.block_until_ready(result.metrics)
    elapsed = time.perf_counter() - t0
    summary = summarise(result.metrics)
    summary.update(
        policy="geometric controller",
        steps=args.steps,
        seconds_including_jit=round(elapsed, 3),
    )
    args.out.mkdir(parents=True, exist_ok=True)
    fig_path = args.out / "simulate_rollout.png"
    tr = world_trace(result, 0, worlds)
    plot_rollout(config, tr, title=f"geometric controller, configuration {seeds[0]}").savefig(
        fig_path, dpi=120
    )
    summary["figure"] = str(fig_path)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"lae simulate: {args.configs} worlds x {args.drones} drones, {args.steps} steps "
              f"({elapsed:.1f} s with compilation)")
        for k, v in summary.items():
            print(f"  {k:32s} {v}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lae",
        description="Latent Activation Editing for multi-quadrotor policies (JAX).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
