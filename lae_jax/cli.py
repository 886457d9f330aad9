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


def _add_pipeline(sub) -> None:
    from train.pipeline import PipelineConfig

    d = PipelineConfig()
    p = sub.add_parser(
        "pipeline",
        help="policy run directory -> report directory: collect latents, fit the classifier "
        "and LCWM, select colliding configurations, evaluate base vs LAE, figures",
    )
    p.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    p.add_argument("--out", type=Path, required=True, help="report directory to write")
    p.add_argument("--collect-configs", type=int, default=d.collect_configs)
    p.add_argument("--eval-configs", type=int, default=d.eval_configs)
    p.add_argument("--site", choices=("z1_all", "z1_partial", "z2_all"), default=d.site)
    p.add_argument("--lcwm", choices=("gru", "transformer"), default=d.lcwm_kind)
    p.add_argument("--horizon", type=int, default=d.horizon_h, help="H, steps (default 250)")
    p.add_argument("--history", type=int, default=d.history_n, help="n (default 3)")
    p.add_argument("--lookahead", type=int, default=d.lookahead_m, help="m (default 10)")
    p.add_argument("--threshold", type=float, default=d.threshold)
    p.add_argument("--episode-steps", type=int, default=d.episode_steps)
    p.add_argument("--batch", type=int, default=d.batch, help="worlds per jitted chunk")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--ship", action="store_true",
                   help="afterwards, install the editor and evaluation configurations as the "
                   "package defaults (lae_jax/assets/)")
    p.set_defaults(func=_run_pipeline)


def _run_pipeline(args) -> int:
    from train.pipeline import PipelineConfig, run_pipeline

    cfg = PipelineConfig(
        collect_configs=args.collect_configs, eval_configs=args.eval_configs, site=args.site,
        lcwm_kind=args.lcwm, horizon_h=args.horizon, history_n=args.history,
        lookahead_m=args.lookahead, threshold=args.threshold,
        episode_steps=args.episode_steps, batch=args.batch,
    )
    result = run_pipeline(args.policy, args.out, cfg)
    if args.ship:
        from train.pipeline import ship

        print(f"lae pipeline: shipped the editor and configurations to {ship(args.out)}",
              file=sys.stderr)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "per_config"}))
    else:
        print((args.out / "report.md").read_text())
        print(f"report: {args.out}/report.json, figures: {args.out}/*.png")
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="base policy vs LAE on the shipped evaluation configurations, with the shipped "
        "policy and editor: the results table and the figures",
    )
    p.add_argument("--configs", type=int, default=None,
                   help="evaluate only the first N shipped configurations (default: all)")
    p.add_argument("--out", type=Path, default=Path("out"), help="figure directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run_demo)


def _run_demo(args) -> int:
    from train.demo import run_demo

    return run_demo(args.configs, args.out, as_json=args.json)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lae",
        description="Latent Activation Editing for multi-quadrotor policies (JAX).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_demo(sub)
    _add_simulate(sub)
    from train.cli import add_policy_commands

    add_policy_commands(sub)
    from train.eval_cli import add_lae_eval_commands

    add_lae_eval_commands(sub)
    _add_pipeline(sub)
    from export.cli import add_export_command, run_export

    add_export_command(sub).set_defaults(func=run_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from envs.config import ConfigError
    from lae_jax.artifacts import ArtifactError

    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ArtifactError, ConfigError, FileNotFoundError) as e:  # bad input: one clear line
        print(f"lae {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
