"""Editors fitted once per pipeline setting and kept, for sweeps and Table I: latents collected
once per collection setting (CACHE/datasets/...), an editor fitted once per setting
(CACHE/editors/<digest of its settings and policy>), a gain editor on the LCWM editor of the
same settings. A kept editor is loaded as every command loads one (`lae_jax.loading`).

    params, editor_cfg, fit_metrics, seconds = fitted_editor(run, cfg, cache, progress)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

from experiments.gain import DEFAULT_FIT as GAIN_FIT
from experiments.gain import run_fit_gain
from experiments.pipeline import PipelineConfig, collect, fit_editor
from lae_jax.gain_editor import GainConfig
from lae_jax.loading import load_editor_for
from loops.collect import load_dataset


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]


def _dataset_dir(out: Path, cfg: PipelineConfig, fingerprint: str) -> Path:
    """The cache name of a collection: its settings, world and policy."""
    c = cfg.collect
    body = {"collect": dataclasses.asdict(c), "env": cfg.env.to_dict(),
            "configs": cfg.collect_configs, "seed_start": cfg.collect_seed_start,
            "policy": fingerprint}
    return out / "datasets" / (f"c{cfg.collect_configs}_H{c.horizon_h}_n{c.history_n}_"
                               f"m{c.lookahead_m}_s{c.safe_fraction:g}_{_digest(body)[:8]}")


def _editor_name(cfg: PipelineConfig, fingerprint: str) -> str:
    """The cache name of an editor: its pipeline settings' and policy's digest (of an LCWM
    editor with a gain stage: "gain-" and the digest of the LCWM editor's name and the
    stage's settings)."""
    d = cfg.to_dict()
    gain = {k: d.pop(k) for k in ("gain_configs", "gain", "gain_fit")}
    # only the settings the editor depends on: an LCWM editor does not change with another
    # strategy's hyper-parameters, nor one strategy's editor with another's
    if cfg.strategy == "lcwm":
        d.pop("strategies"), d.pop("strategy_fit")
    else:
        d.pop("lcwm_kind"), d.pop("lcwm_fit")
        d["strategies"] = {cfg.strategy: d["strategies"][cfg.strategy],
                           "max_samples": d["strategies"]["max_samples"]}
    for k in ("eval_configs", "eval_seed_start", "batch"):
        d.pop(k)
    name = _digest({"cfg": d, "policy": fingerprint})
    if gain["gain_configs"]:
        return "gain-" + _digest({"lcwm": name, "seed_start": cfg.collect_seed_start, **gain})
    return name


def fitted_editor(run, cfg: PipelineConfig, out: Path, progress: bool,
                  policy_dir=None) -> tuple[dict, object, dict, float]:
    """The editor of pipeline settings `cfg` for the policy of `run` (`lae_jax.loading.load`),
    fitted once (CACHE/editors/<digest>) on latents collected once per collection setting
    (CACHE/datasets/...): (params, EditorConfig, fit metrics, seconds spent here). With
    `cfg.gain_configs`, the gain editor fitted on the LCWM editor of the same settings (itself
    fitted once, shared with the lcwm_gru row). A kept editor is checked as every command
    checks one (`lae_jax.loading.load_editor_for`: its manifest, dataset settings and edit
    spec against the policy)."""
    t0 = time.perf_counter()
    edir = out / "editors" / _editor_name(cfg, run.fingerprint)
    if (edir / "manifest.json").is_file():
        params, ecfg, manifest, _ = load_editor_for(edir, run.net, run.actor, run.fingerprint)
        return params, ecfg, manifest["metrics"], 0.0
    if cfg.gain_configs:
        lcwm_cfg = dataclasses.replace(cfg, gain_configs=None, gain=GainConfig(),
                                       gain_fit=GAIN_FIT)
        fitted_editor(run, lcwm_cfg, out, progress)  # the LCWM editor, cached
        run_fit_gain(edir, policy_dir, out / "editors" / _editor_name(lcwm_cfg, run.fingerprint),
                     configs=cfg.gain_configs, seed_start=cfg.collect_seed_start, cfg=cfg.gain,
                     fit=cfg.gain_fit, batch=cfg.batch, progress=progress)
        params, ecfg, manifest, _ = load_editor_for(edir, run.net, run.actor, run.fingerprint)
        return params, ecfg, manifest["metrics"], time.perf_counter() - t0
    ddir = _dataset_dir(out, cfg, run.fingerprint)
    if not (ddir / "manifest.json").is_file():
        collect(run.actor, cfg, ddir, run.fingerprint, progress)
    data = load_dataset(ddir)
    params, ecfg, metrics = fit_editor(data, cfg, run.fingerprint, edir, progress)
    return params, ecfg, metrics, time.perf_counter() - t0
