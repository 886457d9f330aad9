"""`lae demo`: the shipped policy with and without the shipped editor on the shipped
evaluation configurations: the report and the figures.

Nothing is fitted here: it replays the artifacts in `lae_jax/assets/` (policy, editor,
eval_configs.json), each checked against the policy it belongs to.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from envs import ConfigError, EnvConfig


def run_demo(configs: int | None = None, out: Path = Path("out")) -> dict:
    """Base vs LAE on the first `configs` shipped configurations (default: all) with the
    shipped policy and editor; writes the figures and `demo_report.json` into `out` and returns
    the report (`EvaluationReport.to_json`) with the editor settings and any
    `selection_warning`."""
    from lae_jax.editor_artifact import load_checked_editor
    from lae_jax.eval_configs import read_configs
    from lae_jax.policy_artifact import load_policy
    from train import evaluate
    from train.figures import write_figures

    t0 = time.perf_counter()
    actor, _pcfg, _ = load_policy(None)
    fingerprint = evaluate.policy_fingerprint(actor)
    editor_params, editor_cfg, _ = load_checked_editor(None, fingerprint)
    sel = read_configs(None, policy_fingerprint=fingerprint)
    seeds = list(sel["seeds"])
    expected = sel.get("base_collisions")
    if configs is not None:
        if configs < 2:
            raise ConfigError("--configs must be >= 2 (the paired test needs two)")
        seeds = seeds[:configs]
        expected = expected[:configs] if expected is not None else None
    env_cfg = EnvConfig.from_dict(sel["env"]) if "env" in sel else EnvConfig()
    report = evaluate.evaluate_lae(actor, editor_params, editor_cfg, env_cfg, seeds,
                                   expected_base_collisions=expected)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_figures(out, report, env_cfg, actor, editor_params, editor_cfg)
    result = report.to_json()
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    (out / "demo_report.json").write_text(json.dumps(result, indent=1) + "\n")
    result["editor"] = editor_cfg.to_dict()
    result["selection_warning"] = evaluate.selection_warning(report.stats,
                                                             sel.get("numerics"))
    return result
