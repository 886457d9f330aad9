"""`lae simulate` (the scripted controller in the simulator) and `lae export` (C headers).

    lae simulate [--configs N] [--drones N] [--density D] [--steps T] [--stochastic] [--out DIR]
    lae export --policy RUN --classifier EDITOR_DIR --out c_runtime/gen
    lae export --random-seed 0 --site z1_partial --out c_runtime/build/generated
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from envs.config import ConfigError
from export.c_format import FORMATS
from lae_jax.artifacts import check_output_dir
from lae_jax.editor import SITES

EXPORT_DESCRIPTION = ("Artifact directories (or seeded stand-ins) -> lae_config.h, lae_params.h "
                      "and lae_golden.h for c_runtime/; prints one JSON line with the "
                      "fingerprint, the parameter counts and the paths.")


def add_simulate(sub) -> None:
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
    p.set_defaults(func=run_simulate)


def run_simulate(args) -> int:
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
        raise ConfigError("--configs must be >= 1")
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


def add_export(subparsers) -> None:
    p = subparsers.add_parser("export", help="write the C runtime's headers from artifacts",
                              description=EXPORT_DESCRIPTION)
    src = p.add_argument_group("sources (artifact directories, or --random-seed)")
    src.add_argument("--policy", help="policy run directory")
    src.add_argument("--classifier", help="classifier run directory (or an editor directory "
                     "holding {'classifier', 'lcwm'} when --lcwm is left out)")
    src.add_argument("--lcwm", help="GRU LCWM run directory")
    src.add_argument("--random-seed", type=int, default=None,
                     help="export seeded random stand-ins instead (until trained ones exist)")
    ed = p.add_argument_group("editing settings (default: from the manifests, else defaults)")
    ed.add_argument("--site", choices=SITES)
    ed.add_argument("--history-n", type=int)
    ed.add_argument("--threshold", type=float)
    p.add_argument("--out", required=True, help="directory for the headers")
    p.add_argument("--format", choices=FORMATS, default="hex",
                   help="float literals: hexfloat (default) or %%.9g")
    p.add_argument("--golden-n", type=int, default=8, help="single-shot golden vectors")
    p.add_argument("--golden-t", type=int, default=64, help="golden Algorithm-1 sequence steps")
    p.add_argument("--golden-seed", type=int, default=0)
    p.set_defaults(func=run_export)




def run_export(args) -> int:
    from export.c_export import export_c

    overrides = {k: v for k, v in (("site", args.site), ("history_n", args.history_n),
                                   ("threshold", args.threshold)) if v is not None}
    if args.random_seed is not None and (args.policy or args.classifier or args.lcwm):
        raise ConfigError("give artifact directories or --random-seed, not both")
    if args.random_seed is None and not (args.policy and args.classifier):
        raise ConfigError("--policy and --classifier are required (or --random-seed for "
                          "stand-ins)")
    check_output_dir(args.out)
    print(json.dumps(export_c(args.out, policy=args.policy, classifier=args.classifier,
                              lcwm=args.lcwm, random_seed=args.random_seed,
                              editor_overrides=overrides, fmt=args.format,
                              golden_n=args.golden_n, golden_t=args.golden_t,
                              golden_seed=args.golden_seed)))
    return 0
