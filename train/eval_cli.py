"""`lae select` and `lae evaluate`; `lae_jax/cli.py` calls `add_lae_eval_commands`.

    lae select [--seed-start S] [--count N] --out FILE [--policy DIR]
    lae evaluate [--configs FILE] [--editor DIR] [--policy DIR] [--json] [--stochastic-runs K]

The evaluation-configuration file (JSON, written by `write_configs`, read by `read_configs`;
the shipped one is `lae_jax/assets/eval_configs.json`):

    {"format": "lae_eval_configs/1",
     "count": 2600,                          # len(seeds)
     "seeds": [900000003, ...],              # the configurations, in seed order
     "seed_range_scanned": [start, stop],    # [seed_start, last seed + 1): every seed in it
                                             # not listed had 0 base collisions
     "seed_range_name": "lae_eval",          # lae_jax.seeds: disjoint from every training range
     "policy_fingerprint": "<sha256>",       # train.evaluate.policy_fingerprint of the policy
     "env": {... EnvConfig.to_dict() ...},   # the world family (8 drones, 20%, 1500 steps)
     "base_collisions": [1, 3, ...],         # per configuration, as found while selecting
     "created": "...", "git_commit": "..."}

A configuration is only meaningful for the policy it was selected for (it is a world where
*that* policy collides), so reading checks the fingerprint.

Several hosts: set LAE_DISTRIBUTED=1 (and JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES,
JAX_PROCESS_ID unless the cluster provides them) and start the same command on every host; see
`train.sharding`. Only process 0 writes files.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import sys
import time
from importlib import resources
from pathlib import Path

from lae_jax.seeds import LAE_EVAL, range_of

FORMAT = "lae_eval_configs/1"
# train.evaluate's defaults, repeated so that building the parser does not import JAX
# (tests/test_evaluate.py checks they agree).
DEFAULT_BATCH = 512
DEFAULT_COUNT = 2600


def _artifact_error():
    from lae_jax.artifacts import ArtifactError

    return ArtifactError


def shipped_configs_path() -> Path:
    """lae_jax/assets/eval_configs.json, the configurations `lae evaluate` uses by default."""
    return Path(str(resources.files("lae_jax") / "assets" / "eval_configs.json"))


def write_configs(path, selection, policy_fingerprint: str, env_cfg) -> dict:
    """Write a `train.evaluate.Selection` as the JSON above (atomically); returns the dict."""
    from envs import numerics
    from lae_jax.artifacts import git_commit

    doc = {
        "format": FORMAT,
        "count": selection.count,
        "seeds": [int(s) for s in selection.seeds],
        "seed_range_scanned": [int(selection.scanned[0]), int(selection.scanned[1])],
        "seed_range_name": range_of(int(selection.scanned[0])),
        "policy_fingerprint": policy_fingerprint,
        "env": dataclasses.replace(env_cfg, stochastic=False).to_dict(),
        "base_collisions": [int(c) for c in selection.base_collisions],
        "numerics": numerics.info(),  # envs.numerics: portable results match every x86-64 CPU
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, path)
    return doc


def read_configs(path=None, policy_fingerprint: str | None = None) -> dict:
    """The checked JSON of an evaluation-configuration file (default: shipped), with 'path'
    added. Raises `ArtifactError` when it is missing, malformed, outside LAE_EVAL, or (given
    `policy_fingerprint`) selected for another policy."""
    from envs import EnvConfig
    from lae_jax.artifacts import ArtifactError
    from train.evaluate import check_eval_seeds

    path = Path(path) if path is not None else shipped_configs_path()
    if not path.is_file():
        raise ArtifactError(f"{path}: no evaluation configurations here; create them with "
                            f"`lae select --out {path}` (or `lae pipeline`), or pass --configs")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ArtifactError(f"{path}: not an evaluation-configuration file (format "
                            f"{doc.get('format') if isinstance(doc, dict) else None!r}, "
                            f"expected {FORMAT!r})")
    for field in ("seeds", "count", "policy_fingerprint", "env", "seed_range_scanned"):
        if field not in doc:
            raise ArtifactError(f"{path}: missing field '{field}'")
    if len(doc["seeds"]) != doc["count"]:
        raise ArtifactError(f"{path}: count {doc['count']} but {len(doc['seeds'])} seeds")
    try:
        check_eval_seeds(doc["seeds"])
        EnvConfig.from_dict(doc["env"])
    except ValueError as e:
        raise ArtifactError(f"{path}: {e}") from e
    bc = doc.get("base_collisions")
    if bc is not None and len(bc) != doc["count"]:
        raise ArtifactError(f"{path}: {len(bc)} base_collisions for {doc['count']} seeds")
    if policy_fingerprint is not None and doc["policy_fingerprint"] != policy_fingerprint:
        raise ArtifactError(
            f"{path}: these configurations were selected for policy "
            f"{doc['policy_fingerprint'][:16]}..., not for the policy in use "
            f"({policy_fingerprint[:16]}...); run `lae select --out FILE` for this policy")
    doc["path"] = str(path)
    return doc


def load_checked_editor(editor_dir, policy_fingerprint: str, **overrides):
    """`load_editor` plus the dataset settings an editor must satisfy: horizon H >= lookahead
    m (a forecast cannot reach past the labelled window) and the history n the LCWM was fitted
    with equal to the editor's. Raises `ArtifactError` naming the problem."""
    from lae_jax.artifacts import ArtifactError
    from lae_jax.editor_artifact import load_editor, shipped_editor_dir

    params, editor_cfg, manifest = load_editor(editor_dir, policy_fingerprint, **overrides)
    where = editor_dir if editor_dir is not None else shipped_editor_dir()
    ds = manifest["config"].get("dataset", {})
    h, m, n = ds.get("horizon_h"), ds.get("lookahead_m"), ds.get("history_n")
    if h is None or m is None or n is None:
        raise ArtifactError(f"{where}: editor manifest lacks horizon_h/lookahead_m/history_n")
    if h < m:
        raise ArtifactError(f"{where}: horizon H = {h} < lookahead m = {m}: the LCWM would be "
                            "trained to forecast past the unsafe window; refit with H >= m")
    if n != editor_cfg.history_n:
        raise ArtifactError(f"{where}: the LCWM was fitted on histories of n = {n} latents but "
                            f"the editor is set to n = {editor_cfg.history_n}")
    return params, editor_cfg, manifest


# ---- the commands --------------------------------------------------------------------------
def add_lae_eval_commands(sub) -> None:
    """Add `select` and `evaluate` to an argparse subparsers object."""
    s = sub.add_parser("select", help="find the first N evaluation configurations (LAE_EVAL "
                                      "seeds) in which the base policy collides")
    s.add_argument("--policy", type=Path, default=None, help="policy run dir (default: shipped)")
    s.add_argument("--seed-start", type=int, default=LAE_EVAL[0],
                   help=f"first seed scanned (default {LAE_EVAL[0]}; must lie in LAE_EVAL)")
    s.add_argument("--count", type=int, default=DEFAULT_COUNT, help="configurations to keep")
    s.add_argument("--out", type=Path, required=True, help="JSON file to write")
    s.add_argument("--episode-steps", type=int, default=None, help="default 1500 (15 s)")
    s.add_argument("--drones", type=int, default=None, help="default 8")
    s.add_argument("--density", type=float, default=None, help="default 0.2")
    s.add_argument("--batch", type=int, default=DEFAULT_BATCH, help="worlds per jitted chunk")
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
    e.add_argument("--batch", type=int, default=DEFAULT_BATCH, help="worlds per jitted chunk")
    e.add_argument("--out", type=Path, default=Path("out"),
                   help="writes evaluation.json (with per-configuration arrays) and figures")
    e.add_argument("--no-figures", action="store_true")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=run_evaluate)


def _clear_errors(command: str):
    """Bad input (missing or foreign artifacts, bad configs) ends the command with one line
    naming the problem instead of a traceback."""

    def wrap(fn):
        def run(args) -> int:
            from envs.config import ConfigError

            try:
                return fn(args)
            except (_artifact_error(), ConfigError) as e:
                raise SystemExit(f"lae {command}: {e}") from e

        run.__doc__ = fn.__doc__
        return run

    return wrap


def _is_writer() -> bool:
    import jax

    return jax.process_index() == 0


@_clear_errors("select")
def run_select(args) -> int:
    from envs import EnvConfig
    from train import evaluate as ev
    from train.cli import load_policy
    from train.sharding import maybe_initialize_distributed

    maybe_initialize_distributed()
    if args.count < 1:
        raise SystemExit("lae select: --count must be >= 1")
    lo, hi = LAE_EVAL
    if not lo <= args.seed_start < hi:
        raise SystemExit(f"lae select: --seed-start {args.seed_start} is outside the "
                         f"evaluation range LAE_EVAL [{lo}, {hi}) (it would overlap "
                         f"{range_of(args.seed_start) or 'no named range'})")
    over = {k: v for k, v in (("episode_steps", args.episode_steps), ("n_drones", args.drones),
                              ("obstacle_density", args.density)) if v is not None}
    env_cfg = EnvConfig(**over)
    actor, _pcfg, _manifest = load_policy(args.policy)
    fp = ev.policy_fingerprint(actor)
    t0 = time.perf_counter()
    sel = ev.select(actor, env_cfg, args.seed_start, args.count, batch=args.batch,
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
        print(f"lae select: {sel.count} colliding configurations among seeds "
              f"{sel.scanned[0]}..{sel.scanned[1] - 1} ({100 * sel.count / scanned:.1f}% of "
              f"{scanned} scanned) -> {args.out} ({seconds:.0f} s)")
    return 0


@_clear_errors("evaluate")
def run_evaluate(args) -> int:
    from envs import EnvConfig
    from train import evaluate as ev
    from train.cli import load_policy
    from train.sharding import maybe_initialize_distributed

    maybe_initialize_distributed()
    t0 = time.perf_counter()
    actor, _pcfg, _ = load_policy(args.policy)
    fp = ev.policy_fingerprint(actor)
    doc = read_configs(args.configs, policy_fingerprint=fp)
    over = {} if args.threshold is None else {"threshold": args.threshold}
    editor_params, editor_cfg, _ = load_checked_editor(args.editor, fp, **over)
    seeds, expected = list(doc["seeds"]), doc.get("base_collisions")
    if args.limit is not None:
        if args.limit < 2:
            raise SystemExit("lae evaluate: --limit must be >= 2 (the paired test needs two)")
        seeds = seeds[: args.limit]
        expected = expected[: args.limit] if expected is not None else None
    if args.stochastic_runs < 0:
        raise SystemExit("lae evaluate: --stochastic-runs must be >= 0")
    env_cfg = EnvConfig.from_dict(doc["env"])
    report = ev.evaluate_lae(actor, editor_params, editor_cfg, env_cfg, seeds, batch=args.batch,
                             stochastic_runs=args.stochastic_runs,
                             noise_seed_start=args.noise_seed_start,
                             expected_base_collisions=expected, progress=not args.no_progress)
    result = ev.report_json(report)
    result["configs_file"] = doc["path"]
    result["editor"] = {**editor_cfg.to_dict(), "dir": str(args.editor or "shipped")}
    if _is_writer() and str(args.out) not in ("", "."):
        result["files"] = _write_outputs(args, report, env_cfg, actor, editor_params, editor_cfg)
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_report(result))
    warning = ev.selection_warning(report["stats"], doc.get("numerics"))
    if warning:
        print(f"lae evaluate: {warning}", file=sys.stderr)
    return 0


def _write_outputs(args, report, env_cfg, actor, editor_params, editor_cfg) -> list[str]:
    from train import evaluate as ev

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "evaluation.json"]
    files[0].write_text(json.dumps(ev.report_json(report, arrays=True), indent=1) + "\n")
    if not args.no_figures:
        from train import figures

        figures.fig3_bars(report).savefig(out / "fig3_base_vs_lae.png", dpi=130)
        files.append(out / "fig3_base_vs_lae.png")
        if "stochastic" in report:
            figures.fig4_bars(report).savefig(out / "fig4_stochastic.png", dpi=130)
            files.append(out / "fig4_stochastic.png")
        fig5 = figures.fig5_pair(report, env_cfg, actor, editor_params, editor_cfg)
        if fig5 is not None:
            fig5.savefig(out / "fig5_trajectories.png", dpi=130)
            files.append(out / "fig5_trajectories.png")
    return [str(f) for f in files]


def format_report(r: dict) -> str:
    """A plain-text table of an evaluation report (`report_json`)."""
    b, e, s, t = r["base"], r["edited"], r["stats"], r["timing"]
    lines = [
        f"lae evaluate: {r['configs']} configurations x {r['n_drones']} drones, {r['steps']} "
        f"steps, deterministic, {r['devices']} device(s)",
        f"  {'':30s} {'base':>10s} {'LAE':>10s}",
        f"  {'total collisions':30s} {b['total_collisions']:>10,d} {e['total_collisions']:>10,d}",
        f"  {'zero-collision trajectories':30s} {b['zero_collision_trajectories']:>10,d} "
        f"{e['zero_collision_trajectories']:>10,d}",
        f"  {'average success rate':30s} {b['success_rate']:>10.3f} {e['success_rate']:>10.3f}",
        f"  edit rate {100 * e['edit_rate']:.2f}% of drone-steps (flagged "
        f"{100 * e['flagged_rate']:.2f}%), {100 * e['drones_edited_fraction']:.1f}% of drones "
        "edited at least once",
        f"  paired t-test: mean reduction {s['mean_reduction']:.3f} per configuration, 95% CI "
        f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}], p {s['p_text']}"
        + (f" (log10 p = {s['log10_p']:.1f})" if s.get("log10_p") is not None else "")
        + ", Cohen's d "
        + ("undefined" if s["cohens_d"] is None else f"{s['cohens_d']:.2f}"),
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
