"""`lae train-policy`, `lae pick-checkpoint`, `lae eval-policy` and `lae ship-policy`.

    lae train-policy --out runs/policy [--config cfg.json] [--set lr=3e-4 --set env.n_drones=1]
    lae train-policy --out runs/policy --resume           # continue a killed run, bitwise
    lae pick-checkpoint RUN_DIR [--configs 1000] [--out RUN_DIR/selected] [--max-minutes M]
                      [--trim-configs 200]
    lae eval-policy [--policy RUN_DIR] [--configs N] [--seed-start S] [--json]
    lae ship-policy RUN_DIR [--eval-json FILE]            # install as lae_jax/assets/policy
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from envs.config import ConfigError
from lae_cli import config_flags
from lae_jax.artifacts import check_output_dir
from lae_jax.seeds import POLICY_EVAL, range_of
from train.config import TrainConfig

TRAIN_FLAGS = {"--seed": "seed", "--total-steps": "total_agent_steps", "--worlds": "n_worlds"}


def add(sub) -> None:
    """Add `train-policy`, `eval-policy` and `pick-checkpoint` to an argparse subparsers object."""
    p = sub.add_parser("train-policy", help="train the base policy with independent PPO (CPU)")
    p.add_argument("--out", type=Path, required=True, help="run directory to write")
    p.add_argument("--config", type=Path, help="TrainConfig JSON (fields not given: defaults)")
    config_flags.add(p, TrainConfig, TRAIN_FLAGS,
                     helps={"--seed": "run seed", "--total-steps": "agent-steps to train",
                            "--worlds": "parallel worlds"})
    p.add_argument("--no-replay", action="store_true", help="disable the collision replay")
    p.add_argument("--init-from", type=Path, default=None, metavar="POLICY_DIR",
                   help="start from this finished policy's actor and critic instead of a fresh "
                        "initialisation (config field 'init_from'; a fine-tuning probe)")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    p.add_argument("--finalise", action="store_true",
                   help="write params/manifest from the last checkpoint of a stopped run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_train_policy)

    e = sub.add_parser("eval-policy", help="evaluate a policy deterministically on N configs")
    e.add_argument("--policy", type=Path, default=None,
                   help="policy run directory (default: the shipped policy)")
    e.add_argument("--configs", type=int, default=1000, help="number of configurations")
    e.add_argument("--seed-start", type=int, default=POLICY_EVAL[0],
                   help=f"first configuration seed (default {POLICY_EVAL[0]}, POLICY_EVAL)")
    e.add_argument("--drones", type=int, default=None, help="override the policy's n_drones")
    e.add_argument("--density", type=float, default=None, help="override obstacle density")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--figure", type=Path, default=Path("out/eval_policy_trajectories.png"),
                   help="trajectory figure of a few configurations ('' for none)")
    e.add_argument("--figure-configs", type=int, default=3)
    e.set_defaults(func=run_eval_policy)

    s = sub.add_parser("pick-checkpoint",
                       help="ship-ready copy of a run's best checkpoint on a large validation")
    s.add_argument("run", type=Path, help="policy run directory (with checkpoints/)")
    s.add_argument("--configs", type=int, default=1000,
                   help="validation configurations (the reserved top of POLICY_TRAIN)")
    s.add_argument("--out", type=Path, default=None, help="output run (default RUN/selected)")
    s.add_argument("--max-minutes", type=float, default=None,
                   help="only checkpoints written within this much training wall time")
    s.add_argument("--trim-configs", type=int, default=200,
                   help="validation worlds (the top of the range) on which each checkpoint's "
                        "hover offset is measured and trimmed before scoring; 0 = no trim")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=run_select_policy)

    h = sub.add_parser("ship-policy",
                       help="install a finished policy run as the package default "
                            "(lae_jax/assets/policy); refit the editor after it (lae pipeline "
                            "--ship)")
    h.add_argument("run", type=Path, help="finished policy run (e.g. RUN/selected)")
    h.add_argument("--eval-json", type=Path, help="output of `lae eval-policy --json`, kept in "
                   "the manifest")
    h.add_argument("--extra-json", type=Path, help="more manifest fields, as a JSON object")
    h.add_argument("--dest", type=Path, default=None,
                   help="install here instead (default: lae_jax/assets/policy)")
    h.set_defaults(func=run_ship_policy)


def build_config(args):
    """The run's TrainConfig: --config FILE (or the defaults), then the flags and --set."""
    from lae_jax import overrides

    cfg = TrainConfig.from_file(args.config) if args.config else TrainConfig()
    cfg = config_flags.build(TrainConfig, args, TRAIN_FLAGS, base=cfg)
    extra = {}
    if args.no_replay:
        extra["replay.enabled"] = False
    if args.init_from is not None:
        extra["init_from"] = str(args.init_from)
    return overrides.apply(cfg, extra)


def run_train_policy(args) -> int:
    from train.loop import finalise_from_checkpoint, train

    if args.finalise:
        m = finalise_from_checkpoint(args.out)
        print(json.dumps({k: m.get(k) for k in ("agent_steps", "wall_s", "val_success_rate",
                                                "stopped_note")}))
        return 0
    cfg = build_config(args)
    check_output_dir(args.out)
    if args.resume and (args.out / "config.json").is_file() and not (args.config or args.set):
        cfg = TrainConfig.from_file(args.out / "config.json")  # resume what was started
    import jax

    from lae_jax.policy import init_policy, param_count

    p = init_policy(jax.random.PRNGKey(0), cfg.policy)
    n_actor, n_critic = param_count(p["actor"]), param_count(p["critic"])
    print(f"lae train-policy: {cfg.n_chunks} chunks x {cfg.steps_per_chunk:,} agent-steps "
          f"({cfg.n_worlds} worlds x {cfg.env.n_drones} drones) -> {args.out}; policy "
          f"{n_actor:,} parameters (actor), {n_actor + n_critic:,} with the critic")
    summary = train(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    keys = ("agent_steps", "wall_s", "median_steps_per_s", "val_success_rate",
            "val_collision_rate", "time_to_val_success_0.8_s")
    print(json.dumps({k: summary.get(k) for k in keys}))
    return 0


def run_select_policy(args) -> int:
    from train.select import select_checkpoint

    m = select_checkpoint(args.run, args.configs, args.out, progress=not args.no_progress,
                          max_wall_s=None if args.max_minutes is None else 60.0 * args.max_minutes,
                          trim_configs=args.trim_configs)
    print(f"lae pick-checkpoint: {len(m['selection']['candidates'])} checkpoints of {args.run} "
          f"on {args.configs} validation configurations")
    for r in m["selection"]["candidates"]:
        mark = "  <- selected" if r["chunk"] == m["selected_chunk"] else ""
        print(f"  chunk {r['chunk']:5d} ({r['agent_steps'] / 1e6:6.1f}M steps): success "
              f"{r['success_rate']:.3f}, reached {r['reached_goal_rate']:.3f}, collision rate "
              f"{r['collision_rate']:.3f}"
              + (f", trim {tuple(r['trim_offset'])} m" if "trim_offset" in r else "") + mark)
    print(f"wrote {args.out or Path(args.run) / 'selected'}")
    return 0


def run_eval_policy(args) -> int:
    import dataclasses

    from envs import EnvConfig
    from lae_jax.policy_artifact import load_policy
    from train.eval_policy import JSON_KEYS, evaluate_policy, trajectory_figure

    if args.configs < 1:
        raise ConfigError("--configs must be >= 1")
    actor, pcfg, manifest = load_policy(args.policy)
    env_cfg = EnvConfig.from_dict(manifest["config"]["env"])
    env_cfg = dataclasses.replace(env_cfg, stochastic=False)  # deterministic evaluation
    if args.drones is not None:
        env_cfg = dataclasses.replace(env_cfg, n_drones=args.drones)
    if args.density is not None:
        env_cfg = dataclasses.replace(env_cfg, obstacle_density=args.density)
    seeds = [args.seed_start + i for i in range(args.configs)]
    ranges = {range_of(seeds[0]), range_of(seeds[-1])}
    t0 = time.perf_counter()
    m = evaluate_policy(actor, env_cfg, seeds, pcfg)
    m["seconds"] = round(time.perf_counter() - t0, 2)
    m["seed_start"], m["seed_range"] = args.seed_start, "/".join(sorted(map(str, ranges)))
    m["policy"] = str(args.policy or "shipped")
    fig = str(args.figure) if str(args.figure) not in ("", ".") else ""
    if fig:
        trajectory_figure(actor, pcfg, env_cfg, seeds[: args.figure_configs], Path(fig))
        m["figure"] = fig
    if args.json:
        print(json.dumps({k: m[k] for k in JSON_KEYS} | {k: m[k] for k in m if k not in
                                                         JSON_KEYS}))
    else:
        print(f"lae eval-policy: {m['worlds']} configurations x {env_cfg.n_drones} drones, "
              f"density {env_cfg.obstacle_density}, seeds {seeds[0]}..{seeds[-1]}, "
              f"deterministic ({m['seconds']} s)")
        for k, v in m.items():
            print(f"  {k:34s} {v}")
    return 0


def run_ship_policy(args) -> int:
    from lae_jax.assets import shipped
    from train.ship import ship_policy

    def read(path):
        if path is None:
            return None
        try:
            return json.loads(Path(path).read_text())
        except json.JSONDecodeError as e:
            raise ConfigError(f"{path}: not valid JSON ({e})") from e

    dest = args.dest or shipped("policy")
    m = ship_policy(args.run, dest, read(args.eval_json), read(args.extra_json))
    print(f"lae ship-policy: {args.run} -> {dest} (fingerprint {m.get('params_fingerprint')})")
    return 0
