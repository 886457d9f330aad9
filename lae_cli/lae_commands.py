"""`lae demo`, `lae select-configs`, `lae evaluate` and `lae pipeline`.

    lae demo [--configs N] [--out DIR] [--json]
    lae select-configs [--seed-start S] [--count N] --out FILE [--policy DIR]
    lae evaluate [--configs FILE] [--editor DIR] [--policy DIR] [--json] [--stochastic-runs K]
                 [--gain G] [--trigger oracle] [--edit true-future|random-direction]
    lae pipeline --out DIR [--policy RUN_DIR] [--collect-configs N] [--set FIELD=VALUE] [--ship]
    lae sweep --param P --values V1,V2,... --configs FILE --out DIR [--set FIELD=VALUE]
    lae table1 [--configs FILE] [--limit N] [--out DIR] [--json]

Several hosts: set LAE_DISTRIBUTED=1 (and JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES,
JAX_PROCESS_ID unless the cluster provides them) and start the same command on every host; see
`train.sharding`. Only process 0 writes files.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from envs.config import ConfigError
from lae_cli import config_flags
from lae_jax.artifacts import check_output_dir
from lae_jax.editor import SITES
from lae_jax.editor_artifact import load_checked_editor
from lae_jax.eval_configs import read_configs, write_configs
from lae_jax.lcwm import KINDS
from lae_jax.probes import EDITS, TRIGGERS, Probe
from lae_jax.seeds import LAE_EVAL, LAE_VALIDATION, REPLAY_RANGES, range_of
from train import evaluate as evaluation
from train.pipeline import PipelineConfig

PIPELINE_FLAGS = {
    "--collect-configs": "collect_configs", "--eval-configs": "eval_configs", "--site": "site",
    "--lcwm": "lcwm_kind", "--horizon": "horizon_h", "--history": "history_n",
    "--lookahead": "lookahead_m", "--threshold": "threshold", "--episode-steps": "episode_steps",
    "--batch": "batch",
}


def add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="base policy vs LAE on the shipped evaluation configurations, with the shipped "
        "policy and editor: the results table and the figures",
    )
    p.add_argument("--configs", type=int, default=None,
                   help="evaluate only the first N shipped configurations (default: all)")
    p.add_argument("--out", type=Path, default=Path("out"), help="figure directory")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_demo)


def run_demo(args) -> int:
    from train.demo import run_demo as demo
    from train.pipeline import results_markdown

    if args.configs is not None and args.configs < 2:
        raise ConfigError("--configs must be >= 2 (the paired test needs two)")
    check_output_dir(args.out)
    result = demo(args.configs, args.out)
    if result.get("selection_warning"):
        print(f"lae demo: {result['selection_warning']}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
        return 0
    editor = result["editor"]
    print(f"lae demo: {result['configs']} evaluation configurations (8 drones, 20% density, "
          f"deterministic), editor at {editor['site']}, n = {editor['history_n']}")
    print(results_markdown(result))
    print(f"figures: {args.out}/fig3_base_vs_lae.png, {args.out}/fig5_trajectories.png "
          f"({result['seconds_total']:.0f} s)")
    return 0


def add(sub) -> None:
    """`select`, `evaluate` and `pipeline`."""
    s = sub.add_parser("select-configs", help="find the first N evaluation configurations "
                       "(LAE_EVAL seeds) in which the base policy collides")
    s.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    s.add_argument("--seed-start", type=int, default=LAE_EVAL[0],
                   help=f"first seed scanned (default {LAE_EVAL[0]}; must lie in LAE_EVAL, or in "
                   f"LAE_VALIDATION from {LAE_VALIDATION[0]} for the configurations the "
                   "editor's choices are made on)")
    s.add_argument("--count", type=int, default=evaluation.DEFAULT_COUNT,
                   help="configurations to keep")
    s.add_argument("--out", type=Path, required=True, help="JSON file to write")
    s.add_argument("--episode-steps", type=int, default=None, help="default 1500 (15 s)")
    s.add_argument("--drones", type=int, default=None, help="default 8")
    s.add_argument("--density", type=float, default=None, help="default 0.2")
    s.add_argument("--batch", type=int, default=evaluation.DEFAULT_BATCH,
                   help="worlds per jitted chunk")
    s.add_argument("--max-scan", type=int, default=None, help="give up after this many seeds")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=run_select)

    e = sub.add_parser("evaluate", help="replay the evaluation configurations with and "
                                        "without LAE: the paper's metrics and paired t-test")
    e.add_argument("--configs", type=Path, default=None,
                   help="evaluation-configuration file (default: the shipped one)")
    e.add_argument("--editor", type=Path, default=None, help="editor dir (default: shipped)")
    e.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    e.add_argument("--limit", type=int, default=None, help="only the first N configurations")
    e.add_argument("--stochastic-runs", type=int, default=0, metavar="K",
                   help="also K runs with motor/sensor noise (the paper's Fig. 4: K = 10)")
    e.add_argument("--noise-seed-start", type=int, default=0)
    e.add_argument("--threshold", type=float, default=None, help="override the classifier's")
    e.add_argument("--gain", type=float, default=None, metavar="G",
                   help="override the editor's gain: edit Z + G (target - Z); 0 edits nothing")
    e.add_argument("--batch", type=int, default=evaluation.DEFAULT_BATCH,
                   help="worlds per jitted chunk")
    e.add_argument("--out", type=Path, default=Path("out"),
                   help="writes evaluation.json (with per-configuration arrays) and figures")
    e.add_argument("--no-figures", action="store_true")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--no-progress", action="store_true")
    g = e.add_argument_group("probes of the editing step (lae_jax/probes.py; deterministic only)")
    g.add_argument("--trigger", choices=TRIGGERS, default="learned",
                   help="oracle: edit where the base run has a collision within --oracle-horizon")
    g.add_argument("--edit", choices=[x.replace("_", "-") for x in EDITS], default="lcwm",
                   help="true-future: the base run's latent --future-m steps later; "
                        "random-direction: the LCWM's change, its direction random")
    g.add_argument("--oracle-horizon", type=int, default=250, metavar="H")
    g.add_argument("--future-m", type=int, default=10, metavar="M")
    e.set_defaults(func=run_evaluate)

    p = sub.add_parser(
        "pipeline",
        help="policy run directory -> report directory: collect latents, fit the classifier "
        "and LCWM, select colliding configurations, evaluate base vs LAE, figures",
    )
    p.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    p.add_argument("--out", type=Path, required=True, help="report directory to write")
    config_flags.add(p, PipelineConfig, PIPELINE_FLAGS,
                     choices={"--site": SITES, "--lcwm": KINDS},
                     helps={"--horizon": "H, steps", "--history": "n",
                            "--lookahead": "m, steps", "--batch": "worlds per jitted chunk"})
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--ship", action="store_true",
                   help="afterwards, install the editor and evaluation configurations as the "
                   "package defaults (lae_jax/assets/)")
    p.set_defaults(func=run_pipeline)

    from train.sweep import PARAMS

    w = sub.add_parser(
        "sweep",
        help="one editor setting over several values (the paper's ablations), each paired "
        "with one base run on the validation configurations: table, sweep.json, sweep.png")
    w.add_argument("--param", required=True,
                   help=f"one of {', '.join(sorted(PARAMS))}. threshold / gain: the editor "
                   "evaluated per value; horizon (H), lookahead (m), history (n), site, lcwm, "
                   "collect_configs, strategy (Table I's): refitted per value; or a strategy's "
                   "hyper-parameter strategies.NAME.FIELD with --set strategy=NAME")
    w.add_argument("--values", required=True, help="comma-separated, e.g. 50,100,250")
    w.add_argument("--configs", type=Path, required=True,
                   help="configuration file to evaluate on: validation ones (`lae "
                   f"select-configs --seed-start {LAE_VALIDATION[0]}`)")
    w.add_argument("--out", type=Path, required=True,
                   help="directory: sweep.json, sweep.png, and the collected latents and "
                   "fitted editors of a refitting sweep (reused when rerun)")
    w.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    w.add_argument("--editor", type=Path, default=None,
                   help="editor of a threshold / gain sweep (default: shipped)")
    w.add_argument("--reference", default=None,
                   help="the value the others are compared with, paired (default: the current "
                   "default)")
    w.add_argument("--cache", type=Path, default=None,
                   help="where collected latents and fitted editors are kept and reused "
                   "(default: --out); sweeps sharing it share their fits")
    w.add_argument("--limit", type=int, default=None, help="only the first N configurations")
    w.add_argument("--batch", type=int, default=evaluation.DEFAULT_BATCH,
                   help="worlds per jitted chunk")
    w.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="PipelineConfig field of a refitting sweep's other settings "
                   "(repeatable), e.g. --set site=z1_obstacle")
    w.add_argument("--json", action="store_true", help="print one JSON object")
    w.add_argument("--no-progress", action="store_true")
    w.set_defaults(func=run_sweep)

    t = sub.add_parser(
        "table1",
        help="the paper's Table I: every edit strategy (KD-tree, SAE, UMAP, Barlow Twins, AE, "
        "the two LCWMs) on the same configurations beside the paper's numbers: table, "
        "table1.json, table1.png")
    t.add_argument("--configs", type=Path, default=None,
                   help="configuration file (default: the shipped 2,600 evaluation ones)")
    t.add_argument("--out", type=Path, default=Path("table1"),
                   help="directory: table1.json, table1.png, strategies.json, and the "
                   "collected latents and fitted editors (reused when rerun; default ./table1)")
    t.add_argument("--limit", type=int, default=None, help="only the first N configurations")
    t.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    t.add_argument("--batch", type=int, default=evaluation.DEFAULT_BATCH,
                   help="worlds per jitted chunk")
    t.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="PipelineConfig field over the shipped editor's settings (repeatable), "
                   "e.g. --set strategies.sae.scale=2")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=run_table1)

    a = sub.add_parser(
        "sensitivity",
        help="how far the frozen policy's action moves when Z1[10:30] is edited (LCWM into "
        "both tokens, one token, the true future, a random direction), on collected windows")
    a.add_argument("--dataset", type=Path, required=True,
                   help="a collected latent dataset (`lae pipeline` writes OUT/dataset)")
    a.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    a.add_argument("--editor", type=Path, default=None,
                   help="a z1_partial editor (default: shipped)")
    a.add_argument("--windows", type=int, default=20000,
                   help="LCWM windows drawn (seeded) from the dataset's held-out "
                   "configurations")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=run_sensitivity)


def run_sensitivity(args) -> int:
    import numpy as np

    from lae_jax.policy_artifact import load_policy
    from lae_jax.probes import action_sensitivity
    from train.collect import load_dataset, split_by_seed

    if args.windows < 1:
        raise ConfigError("--windows must be >= 1")
    actor, _pcfg, _ = load_policy(args.policy)
    fp = evaluation.policy_fingerprint(actor)
    params, ecfg, manifest = load_checked_editor(args.editor, fp)
    if ecfg.site != "z1_partial":
        raise ConfigError(f"--editor: a z1_partial editor is needed, this one edits {ecfg.site}")
    data = load_dataset(args.dataset)
    if data["manifest"]["config"].get("policy_fingerprint", fp) != fp:
        raise ConfigError(f"--dataset {args.dataset}: collected with another policy")
    n = manifest["config"]["dataset"]["history_n"]
    win = data["win_pos"]
    held = split_by_seed(data["seg_seed"][win[:, 0]])
    win = win[held & (win[:, 0] >= n - 1)]
    if win.size == 0:
        raise ConfigError(f"--dataset {args.dataset}: no held-out LCWM windows")
    pick = np.random.default_rng(0).choice(len(win), min(args.windows, len(win)), replace=False)
    if "lcwm" not in params:
        raise ConfigError("--editor: an LCWM editor is needed (this one rewrites with "
                          f"{sorted(set(params) - {'classifier'})[0]})")
    out = action_sensitivity(actor, params["lcwm"], data["seg_z1"], win[np.sort(pick)], n)
    if args.json:
        print(json.dumps(out))
        return 0
    lc = out["latent_change"]
    print(f"action change |a' - a| over {out['windows']:,} held-out LCWM windows; latent "
          f"change |Z' - Z| per token, LCWM: neighbour {lc['neighbour']:.3f}, obstacle "
          f"{lc['obstacle']:.3f}; true future: {lc['true_future_neighbour']:.3f}, "
          f"{lc['true_future_obstacle']:.3f}; cosine of the two {lc['cos_lcwm_true_future']:.3f}")
    print(f"{'edit of Z1':<24} {'|a_edit - a|':>12} {'cos with true future':>21}")
    for k, v in out.items():
        if isinstance(v, dict) and "action_change" in v:
            print(f"{k:<24} {v['action_change']:>12.4f} {v['cos_with_true_future']:>21.3f}")
    return 0


def run_sweep(args) -> int:
    from train.sweep import format_sweep, parse_values
    from train.sweep import run_sweep as sweep

    values = parse_values(args.param, args.values)
    if args.limit is not None and args.limit < 2:
        raise ConfigError("--limit must be >= 2 (the paired test needs two)")
    cfg = config_flags.build(PipelineConfig, args, {})
    check_output_dir(args.out)
    result = sweep(args.param, values, args.configs, args.out, policy_dir=args.policy,
                   editor_dir=args.editor, pipeline=cfg, reference=args.reference,
                   limit=args.limit, batch=args.batch, cache_dir=args.cache,
                   progress=not args.no_progress)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_sweep(result))
        print(f"files: {args.out}/sweep.json, {args.out}/sweep.png")
    return 0


def run_table1(args) -> int:
    from train.table1 import format_table1, shipped_pipeline
    from train.table1 import run_table1 as table1

    if args.limit is not None and args.limit < 2:
        raise ConfigError("--limit must be >= 2 (the paired test needs two)")
    cfg = config_flags.build(PipelineConfig, args, {}, base=shipped_pipeline())
    check_output_dir(args.out)
    result = table1(args.out, args.configs, limit=args.limit, policy_dir=args.policy,
                    pipeline=cfg, batch=args.batch, progress=not args.no_progress)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table1(result))
        print(f"files: {args.out}/table1.json, {args.out}/table1.png, "
              f"{args.out}/strategies.json")
    return 0


def _is_writer() -> bool:
    import jax

    return jax.process_index() == 0


def run_select(args) -> int:
    from envs import EnvConfig
    from lae_jax.policy_artifact import load_policy
    from train.sharding import maybe_initialize_distributed

    maybe_initialize_distributed()
    if args.count < 1:
        raise ConfigError("--count must be >= 1")
    if range_of(args.seed_start) not in REPLAY_RANGES:
        raise ConfigError(f"--seed-start {args.seed_start} is outside the evaluation range "
                          f"LAE_EVAL {list(LAE_EVAL)} and the validation range LAE_VALIDATION "
                          f"{list(LAE_VALIDATION)} (it would overlap "
                          f"{range_of(args.seed_start) or 'no named range'})")
    over = {k: v for k, v in (("episode_steps", args.episode_steps), ("n_drones", args.drones),
                              ("obstacle_density", args.density)) if v is not None}
    env_cfg = EnvConfig(**over)
    check_output_dir(Path(args.out).parent)
    actor, _pcfg, _manifest = load_policy(args.policy)
    fp = evaluation.policy_fingerprint(actor)
    t0 = time.perf_counter()
    sel = evaluation.select(actor, env_cfg, args.seed_start, args.count, batch=args.batch,
                    max_scan=args.max_scan, progress=not args.no_progress)
    seconds = time.perf_counter() - t0
    if _is_writer():
        write_configs(args.out, sel, fp, env_cfg)
    scanned = sel.scanned[1] - sel.scanned[0]
    out = {"configs": sel.count, "out": str(args.out), "seed_range_scanned": list(sel.scanned),
           "scanned": scanned, "fraction_colliding": sel.count / scanned,
           "base_total_collisions": int(sum(sel.base_collisions)),
           "policy_fingerprint": fp, "seconds": round(seconds, 1)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"lae select-configs: {sel.count} colliding configurations among seeds "
              f"{sel.scanned[0]}..{sel.scanned[1] - 1} ({100 * sel.count / scanned:.1f}% of "
              f"{scanned} scanned) -> {args.out} ({seconds:.0f} s)")
    return 0


def run_evaluate(args) -> int:
    from envs import EnvConfig
    from lae_jax.policy_artifact import load_policy
    from train.sharding import maybe_initialize_distributed

    maybe_initialize_distributed()
    t0 = time.perf_counter()
    actor, _pcfg, _ = load_policy(args.policy)
    fp = evaluation.policy_fingerprint(actor)
    doc = read_configs(args.configs, policy_fingerprint=fp)
    over = {k: v for k, v in (("threshold", args.threshold), ("gain", args.gain))
            if v is not None}
    try:
        editor_params, editor_cfg, _ = load_checked_editor(args.editor, fp, **over)
    except ValueError as e:
        raise ConfigError(str(e)) from e
    seeds, expected = list(doc["seeds"]), doc.get("base_collisions")
    if args.limit is not None:
        if args.limit < 2:
            raise ConfigError("--limit must be >= 2 (the paired test needs two)")
        seeds = seeds[: args.limit]
        expected = expected[: args.limit] if expected is not None else None
    if args.stochastic_runs < 0:
        raise ConfigError("--stochastic-runs must be >= 0")
    if _is_writer() and str(args.out) not in ("", "."):
        check_output_dir(args.out)
    env_cfg = EnvConfig.from_dict(doc["env"])
    try:
        probe = Probe(trigger=args.trigger, edit=args.edit.replace("-", "_"),
                      horizon_h=args.oracle_horizon, lookahead_m=args.future_m)
    except ValueError as e:
        raise ConfigError(str(e)) from e
    if not probe.is_identity and args.stochastic_runs:
        raise ConfigError("--stochastic-runs with a probe (--trigger/--edit): "
                          "probes run deterministic only")
    report = evaluation.evaluate_lae(
        actor, editor_params, editor_cfg, env_cfg, seeds, batch=args.batch,
        stochastic_runs=args.stochastic_runs, noise_seed_start=args.noise_seed_start,
        expected_base_collisions=expected, progress=not args.no_progress,
        probe=None if probe.is_identity else probe)
    result = report.to_json()
    result["configs_file"] = doc["path"]
    result["editor"] = {**editor_cfg.to_dict(), "dir": str(args.editor or "shipped")}
    if _is_writer() and str(args.out) not in ("", "."):
        result["files"] = _write_outputs(args, report, env_cfg, actor, editor_params, editor_cfg)
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_report(result))
    warning = evaluation.selection_warning(report.stats, doc.get("numerics"))
    if warning:
        print(f"lae evaluate: {warning}", file=sys.stderr)
    return 0


def _write_outputs(args, report, env_cfg, actor, editor_params, editor_cfg) -> list[str]:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "evaluation.json"]
    files[0].write_text(json.dumps(report.to_json(arrays=True), indent=1) + "\n")
    if not args.no_figures:
        from train import figures

        files += figures.write_figures(out, report, env_cfg, actor, editor_params, editor_cfg)
    return [str(f) for f in files]


def format_report(r: dict) -> str:
    """A plain-text table of an evaluation report (`EvaluationReport.to_json`)."""
    b, e, s, t = r["base"], r["edited"], r["stats"], r["timing"]
    lines = [
        f"lae evaluate: {r['configs']} configurations x {r['n_drones']} drones, {r['steps']} "
        f"steps, deterministic, {r['devices']} device(s)",
        f"  {'':30s} {'base':>10s} {'LAE':>10s}",
        f"  {'total collisions':30s} {b['total_collisions']:>10,d} {e['total_collisions']:>10,d}",
        f"  {'zero-collision trajectories':30s} {b['zero_collision_trajectories']:>10,d} "
        f"{e['zero_collision_trajectories']:>10,d}",
        f"  {'average success rate':30s} {b['success_rate']:>10.3f} {e['success_rate']:>10.3f}",
        f"  {'  reference success (ever)':30s} {b['success_ever_rate']:>10.3f} "
        f"{e['success_ever_rate']:>10.3f}",
        f"  edit rate {100 * e['edit_rate']:.2f}% of drone-steps (flagged "
        f"{100 * e['flagged_rate']:.2f}%), {100 * e['drones_edited_fraction']:.1f}% of drones "
        "edited at least once" + (f"; {e['fallback_steps']:,} drone-steps with a non-finite "
                                  "observation or action got the fallback action"
                                  if e.get("fallback_steps") else ""),
        f"  paired t-test: mean reduction {s['mean_reduction']:.3f} per configuration, 95% CI "
        f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}], p {s['p_text']}"
        + (f" (log10 p = {s['log10_p']:.1f})" if s.get("log10_p") is not None else "")
        + ", Cohen's d "
        + ("undefined" if s["cohens_d"] is None else f"{s['cohens_d']:.2f}"),
        *(f"  {name:30s} {v['configs']:,d} configs: collisions {v['base']['total_collisions']:,d} "
          f"(drone {v['base']['drone_collisions']:,d}, column "
          f"{v['base']['obstacle_collisions']:,d}) -> {v['edited']['total_collisions']:,d} "
          f"(drone {v['edited']['drone_collisions']:,d}, column "
          f"{v['edited']['obstacle_collisions']:,d})"
          + ("" if v["collision_reduction_pct"] is None
             else f", {-v['collision_reduction_pct']:+.1f}%")
          for name, v in r.get("by_scenario", {}).items()),
        *([f"  probe: {r['probe']}"] if r.get("probe") else []),
        f"  drones clean in the base run that collide with LAE: "
        f"{s['clean_drones_colliding_edited']:,d} ({s['collisions_of_clean_drones_edited']:,d} "
        "collisions)",
        f"  never-edited configurations identical to base: {s['never_edited_identical']} "
        f"({s['never_edited_configs']} of {r['configs']})",
        f"  time: base {t['seconds_base']:.1f} s, LAE {t['seconds_edited']:.1f} s (overhead "
        f"x{t['edit_overhead_ratio']:.2f}), compile {t['compile_s']:.1f} s",
    ]
    st = r.get("stochastic")
    if st:
        lines.append(f"  stochastic, {st['runs']} noise seeds (mean [95% CI]):")
        for m in ("total_collisions", "zero_collision_trajectories", "success_rate"):
            lines.append(f"    {m:28s} base {_ci(st['base'][m])}   LAE {_ci(st['edited'][m])}")
    if r.get("files"):
        lines.append("  wrote " + ", ".join(r["files"]))
    return "\n".join(lines)


def _ci(m: dict) -> str:
    if m["ci95"] is None:
        return f"{m['mean']:.3f}"
    return f"{m['mean']:.3f} [{m['ci95'][0]:.3f}, {m['ci95'][1]:.3f}]"


def run_pipeline(args) -> int:
    from train.pipeline import run_pipeline as pipeline
    from train.pipeline import ship

    cfg = config_flags.build(PipelineConfig, args, PIPELINE_FLAGS)
    # The latent dataset dominates: 2,000 configurations made 237 MB (the shipped editor's run).
    check_output_dir(args.out, need_bytes=cfg.collect_configs * 150_000 + 50_000_000)
    result = pipeline(args.policy, args.out, cfg)
    if args.ship:
        print(f"lae pipeline: shipped the editor and configurations to {ship(args.out)}",
              file=sys.stderr)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "per_config"}))
    else:
        print((args.out / "report.md").read_text())
        print(f"report: {args.out}/report.json, figures: {args.out}/*.png")
    return 0
