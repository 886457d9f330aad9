"""`lae demo`: the shipped policy with and without the shipped editor on the shipped
evaluation configurations; prints the results table and writes the figures.

Nothing is fitted here: it replays the artifacts in `lae_jax/assets/` (policy, editor,
eval_configs.json), each checked against the policy it belongs to.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from envs import EnvConfig


def run_demo(configs: int | None = None, out: Path = Path("out"), as_json: bool = False) -> int:
    from train import eval_cli
    from train import evaluate as ev
    from train.cli import load_policy
    from train.pipeline import results_markdown, write_figures

    t0 = time.perf_counter()
    actor, _pcfg, _ = load_policy(None)
    fingerprint = ev.policy_fingerprint(actor)
    editor_params, editor_cfg, _ = eval_cli.load_checked_editor(None, fingerprint)
    sel = eval_cli.read_configs(None, policy_fingerprint=fingerprint)
    seeds = list(sel["seeds"])
    expected = sel.get("base_collisions")
    if configs is not None:
        if configs < 2:
            raise SystemExit("lae demo: --configs must be >= 2 (the paired test needs two)")
        seeds = seeds[:configs]
        expected = expected[:configs] if expected is not None else None
    env_cfg = EnvConfig.from_dict(sel["env"]) if "env" in sel else EnvConfig()
    report = ev.evaluate_lae(actor, editor_params, editor_cfg, env_cfg, seeds,
                             expected_base_collisions=expected)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_figures(out, report, env_cfg, actor, editor_params, editor_cfg)
    result = ev.report_json(report)
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    (out / "demo_report.json").write_text(json.dumps(result, indent=1) + "\n")
    warning = ev.selection_warning(report["stats"], sel.get("numerics"))
    if warning:
        print(f"lae demo: {warning}", file=sys.stderr)
    if as_json:
        print(json.dumps(result))
    else:
        print(f"lae demo: {result['configs']} evaluation configurations (8 drones, 20% density, "
              f"deterministic), editor at {editor_cfg.site}, n = {editor_cfg.history_n}")
        print(results_markdown(result))
        print(f"figures: {out}/fig3_base_vs_lae.png, {out}/fig5_trajectories.png "
              f"({result['seconds_total']:.0f} s)")
    return 0
