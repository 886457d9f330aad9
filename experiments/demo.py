"""`lae demo`: the shipped policy with and without the shipped editor on the shipped
evaluation configurations: the report and the figures.

Nothing is fitted here: it replays the artifacts of one shipped regime in `lae_jax/assets/`
(policy, editor, eval_configs.json; `lae_jax.assets`), each checked against the policy it
belongs to (`lae_jax.loading`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from experiments import figures
from lae_jax.assets import shipped
from lae_jax.loading import load
from loops import colliding_configs, evaluate


def run_demo(limit: int | None = None, out: Path = Path("out"), progress: bool = True,
             write: bool = True, paper_editor: bool = False, regime: str = "default") -> dict:
    """Base vs LAE on the first `limit` shipped configurations (default: all) with the
    shipped policy and editor; writes the figures and `demo_report.json` into `out` (unless
    `write` is False: a process other than 0 of a multi-process run) and returns the report
    (`EvaluationReport.to_json`) with the editor settings and any `selection_warning`.
    `paper_editor`: the shipped editor's LCWM alone (the paper's editor, no gain head).
    `regime`: which shipped policy with its editor and configurations (`lae_jax.assets`)."""
    t0 = time.perf_counter()
    run = load(shipped("policy", regime), shipped("editor", regime),
               shipped("eval_configs", regime), limit=limit, paper_editor=paper_editor)
    rep = evaluate.evaluate_lae(run.actor, run.editor_params, run.editor_cfg, run.env_cfg,
                                run.seeds, expected_base_collisions=run.base_collisions,
                                progress=progress)
    out = Path(out)
    if write:
        out.mkdir(parents=True, exist_ok=True)
        figures.write_figures(out, rep, run.env_cfg, run.actor, run.editor_params,
                              run.editor_cfg)
    result = rep.to_json()
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    if write:
        (out / "demo_report.json").write_text(json.dumps(result, indent=1) + "\n")
    result["editor"] = {**run.editor_cfg.to_dict(), "strategy": run.edit_spec.strategy}
    result["regime"] = regime
    result["selection_warning"] = colliding_configs.selection_warning(rep.stats,
                                                                      run.configs.get("numerics"))
    return result
