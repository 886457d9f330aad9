"""`lae fit-gain`: the outcome-trained editor from an LCWM editor.

    lae fit-gain --out DIR [--editor LCWM_EDITOR] [--configs 500]
    lae evaluate --configs VAL.json --editor DIR

1. outcomes  the LCWM editor flies `configs` collection configurations (LATENT_COLLECT); every
             `gain.every` steps each gain of `lae_jax.gain_editor.GAINS` is flown
             `gain.lookahead` steps ahead for the drones it edits (`loops.outcomes`)
                                                              -> DIR/outcomes_1.npz
2. fit       the gain head on those outcomes (`loops.fit_gain`) -> DIR (an editor artifact of
             strategy "gain": the same classifier, the LCWM inside, the head beside it)
3. with --rounds R > 1: the editor just fitted flies the next `configs` configurations, and the
   head is refitted on every round's outcomes (DAgger)           -> DIR/outcomes_2.npz, ...

The outcomes are kept: rerun with the same settings (after a kill, say) and they are read back,
checked against what would be flown, instead of flown again. The classifier, the site and the
settings are the LCWM editor's, so the two editors differ only in what replaces a flagged
latent.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from envs.checks import ConfigError
from lae_jax import strategies
from lae_jax.assets import shipped
from lae_jax.classifier import ClassifierConfig
from lae_jax.editor_artifact import save_editor
from lae_jax.files import check_fields, read_json, save_arrays, write_atomic
from lae_jax.gain_editor import GainConfig
from lae_jax.lcwm import config_of as lcwm_config_of
from lae_jax.loading import load
from lae_jax.run_artifact import params_fingerprint
from lae_jax.seeds import LATENT_COLLECT
from loops.fit import FitConfig
from loops.fit_gain import fit_gain
from loops.outcomes import collect_outcomes

DEFAULT_FIT = FitConfig(lr=3e-3, batch_size=512, max_epochs=200, patience=20)


def _record(fingerprint: str, editor_params: dict, seeds: np.ndarray, cfg: GainConfig,
            env: dict) -> str:
    """What the outcomes were flown from, as one hash: a file made otherwise is not reused."""
    doc = {"policy": fingerprint, "editor": params_fingerprint(editor_params),
           "seeds": [int(seeds[0]), int(seeds[-1]), len(seeds)],
           "gain": {k: v for k, v in dataclasses.asdict(cfg).items()
                    if k in ("lookahead", "every")}, "env": env}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def outcomes_for(path: Path, run, editor_params: dict, seeds: np.ndarray, cfg: GainConfig,
                 batch: int, progress: bool) -> dict:
    """The outcomes of `seeds` under `editor_params`: read from `path` when they were flown
    from the same policy, editor, seeds and settings, else flown and written there."""
    record = _record(run.fingerprint, editor_params, seeds, cfg, run.env_cfg.to_dict())
    if path.is_file():
        with np.load(path) as f:
            if str(f["record"]) == record:
                return {k: f[k] for k in f.files if k != "record"}
    got = collect_outcomes(run.actor, editor_params, run.editor_cfg, run.env_cfg, seeds, cfg,
                           batch=batch, progress=progress)
    got.pop("timing")
    save_arrays(path, record=np.asarray(record), **got)
    return got


def _pooled(rounds: list[dict]) -> dict:
    out = {k: np.concatenate([r[k] for r in rounds]) for k in rounds[0] if k not in ("lo", "hi")}
    out["lo"] = np.min([r["lo"] for r in rounds], axis=0)
    out["hi"] = np.max([r["hi"] for r in rounds], axis=0)
    return out


def run_fit_gain(out, policy=None, editor=None, configs: int = 500,
                 seed_start: int = LATENT_COLLECT[0], cfg: GainConfig | None = None,
                 fit: FitConfig | None = None, batch: int = 100, progress: bool = True,
                 rounds: int = 1) -> dict:
    """Fly the outcomes, fit the head, save the editor in `out`; returns the last fit's report
    (with each round's held-out objective under "rounds"). Round r flies `configs` new
    configurations from seed_start + (r - 1) configs with the editor of round r - 1 (round 1:
    the LCWM editor), and its head is fitted on the outcomes of every round so far (DAgger)."""
    cfg = GainConfig() if cfg is None else cfg
    fit = DEFAULT_FIT if fit is None else fit
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = load(policy, editor, with_configs=False)
    try:  # the gains scale an LCWM's edit: an LCWM editor's, or a gain editor's own LCWM
        lcwm_editor = strategies.paper_editor(run.editor_params)
    except ValueError as e:
        raise ConfigError(f"--editor: {e}") from None
    # the head's artifact records the shapes of the LCWM it scales: the LCWM's own size
    hidden = lcwm_config_of(lcwm_editor["lcwm"]).hidden
    if cfg.lcwm_hidden not in (hidden, GainConfig().lcwm_hidden):
        raise ConfigError(f"--gain.lcwm_hidden {cfg.lcwm_hidden}: the LCWM of "
                         f"--editor has {hidden} hidden units; leave the flag out (the head "
                         "takes its LCWM's size)")
    cfg = dataclasses.replace(cfg, lcwm_hidden=hidden)
    flying, flown, per_round = lcwm_editor, [], []
    for r in range(1, rounds + 1):
        start = seed_start + (r - 1) * configs
        seeds = np.arange(start, start + configs, dtype=np.int64)
        flown.append(outcomes_for(out / f"outcomes_{r}.npz", run, flying, seeds, cfg, batch,
                                  progress))
        data = _pooled(flown)
        params, report = fit_gain(data, lcwm_editor["lcwm"], cfg, fit, progress)
        per_round.append({"round": r, "samples": int(len(data["seed"])),
                          "val_choice": report["val_choice"]})
        flying = {"classifier": lcwm_editor["classifier"], "gain": params}
    src = run.editor_manifest["config"]
    history = report.pop("history", [])
    report.update(configs=configs, seed_start=seed_start, rounds=per_round,
                  samples=int(len(data["seed"])))
    save_editor(out, flying, run.editor_cfg, ClassifierConfig(**src["classifier"]), None,
                run.fingerprint,
                {**src["dataset"], "outcomes": {"configs": configs, "seed_start": seed_start,
                                                "rounds": rounds}},
                {**run.editor_manifest.get("metrics", {}), "gain": report},
                strategy_cfg=cfg)
    # beside the LCWM editor's own fit histories (classifier, LCWM), as its manifest's metrics
    src_history = Path(editor if editor is not None else shipped("editor")) / "fit_history.json"
    before = check_fields(read_json(src_history, "an editor's fit history"), src_history, {}) \
        if src_history.is_file() else {}
    write_atomic(out / "fit_history.json",
                 json.dumps({**before, "gain": history}, indent=1))
    return report


def format_report(rep: dict) -> str:
    """The fit in a few lines: the held-out objective of the head's choice beside the paper's
    and the oracle's, and how often it chooses each gain."""
    c, b = rep["val_choice"], rep["val_choice_before"]
    share = ", ".join(f"{g}: {v:.1%}" for g, v in c["chosen_gain_fraction"].items())
    return "\n".join([
        f"outcome-trained editor: {rep['samples']:,} edited drone-steps from {rep['configs']:,} "
        f"collection configurations ({rep['train_samples']:,} training, "
        f"{rep['val_samples']:,} held-out); head {rep['head_params']:,} parameters",
        f"held-out objective (lower is better): head {c['objective']:+.4f}, untrained "
        f"{b['objective']:+.4f}, paper's gain 1 {c['paper_objective']:+.4f}, oracle "
        f"{c['oracle_objective']:+.4f}",
        f"held-out soft loss: {rep['initial_val_loss']:+.4f} -> {rep['best_val_loss']:+.4f} "
        f"(epoch {rep['best_epoch']})",
        f"gains chosen (held-out): {share}"]
        + [f"round {r['round']}: {r['samples']:,} samples, held-out objective "
           f"{r['val_choice']['objective']:+.4f}" for r in rep.get("rounds", [])[:-1]])
