"""`lae pipeline`: from a policy run directory to a report directory in one command.

Stages (each with its own progress bar, the whole under one stage bar):
  1. collect  latents of the frozen policy on LATENT_COLLECT seeds -> out/dataset/
  2. fit      the behaviour classifier and the LCWM                -> out/editor/
  3. gain     the outcome-trained gain head on the LCWM's edit     -> out/gain/
              (`experiments.gain`, `lae fit-gain`'s; --gain_configs 0 skips it)
  4. select   the first N colliding configurations of LAE_EVAL     -> out/eval_configs.json
  5. evaluate base vs LAE (the gain editor, else the LCWM) on them -> out/report.json
  6. figures  Fig. 3 (bars) and Fig. 5 (one configuration twice)   -> out/*.png, out/report.md

Every number in `report.md` is read from `report.json`, which this command writes. The
defaults are the settings of the shipped editor: `lae pipeline --out DIR --ship` refits it and
installs the editor it evaluated (the gain editor; with --gain_configs 0 the paper's LCWM).

Any policy network and any behaviour: `--policy RUN` may be a run of another network
(`lae_jax.networks`, e.g. `lae distill-policy`'s MLP), edited at a site by name
(`--editing.site hidden_1:__call__`, `lae_jax.sites`; resolved against the network before
anything runs), and `--behaviour NAME` relabels what the editor steers away from
(`lae_jax.behaviours`: collisions by default): the label, the selection (configurations in
which the base policy shows the behaviour) and the report's `behaviour` block follow it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm.auto import tqdm

from envs import ConfigError, EnvConfig
from envs.checks import check, field
from experiments import figures, report
from experiments.gain import DEFAULT_FIT as GAIN_FIT
from experiments.gain import run_fit_gain
from lae_jax import behaviours, edit_spec, networks, sites
from lae_jax.assets import assets_dir
from lae_jax.behaviours import BehaviourSettings
from lae_jax.classifier import ClassifierConfig
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import save_editor
from lae_jax.errors import ArtifactError
from lae_jax.eval_configs import read_configs, write_configs
from lae_jax.files import check_fields, read_json, write_atomic
from lae_jax.gain_editor import GainConfig
from lae_jax.lcwm import LCWMConfig
from lae_jax.lcwm import config_of as lcwm_config_of
from lae_jax.loading import load, load_editor_for
from lae_jax.policy_artifact import load_policy_network, policy_fingerprint
from lae_jax.seeds import LAE_EVAL, LATENT_COLLECT
from lae_jax.strategies import StrategySettings
from loops import colliding_configs
from loops import evaluate as evaluation
from loops.collect import CollectConfig, collect_latents, load_dataset
from loops.fit import FitConfig, fit_classifier, fit_lcwm
from loops.fit_strategies import fit_strategy


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """The pipeline's settings: the world, the collection, the editor and its fits."""

    # the world of the collection (with the reference's noise under --env.stochastic true), and
    # of the gain head's outcomes, the selection and the evaluation (always noise-free)
    env: EnvConfig = EnvConfig()
    # what the editor steers away from (lae_jax.behaviours): collision (the paper's label) or
    # near_speeding (faster than a speed limit near another drone), or a registered plug-in;
    # the label, the selection and the report follow it
    behaviour: str = "collision"
    behaviours: BehaviourSettings = BehaviourSettings()  # each built-in behaviour's settings
    collect: CollectConfig = CollectConfig()  # labels (H), LCWM windows (n, m), safe subsample
    editing: EditorConfig = EditorConfig()  # the editor: site, history n, threshold, gain
    # What replaces a flagged latent (Table I): the LCWM (the paper's method) or another of
    # `lae_jax.strategies.NAMES`, with its hyper-parameters in `strategies`.
    strategy: Literal["lcwm", "kdtree", "sae", "umap", "barlow", "ae"] = "lcwm"
    lcwm_kind: Literal["gru", "transformer"] = "gru"
    # the LCWM's hidden size (GRU) or width (Transformer); the GRU's sets the C edit step's cost
    lcwm_hidden: int = field(LCWMConfig().hidden, ge=1)
    # collection configurations (the shipped editor's 2,000)
    collect_configs: int = field(2000, ge=2)
    eval_configs: int = field(2600, ge=1)  # colliding evaluation configurations selected
    collect_seed_start: int = LATENT_COLLECT[0]
    eval_seed_start: int = LAE_EVAL[0]
    classifier_fit: FitConfig = FitConfig(lr=1e-3, batch_size=1024, max_epochs=30, patience=4)
    lcwm_fit: FitConfig = FitConfig(lr=2e-3, batch_size=512, max_epochs=40, patience=5)
    strategies: StrategySettings = StrategySettings()
    strategy_fit: FitConfig = FitConfig(lr=1e-3, batch_size=512, max_epochs=40, patience=5)
    # The outcome-trained gain head on the LCWM's edit (stage 3, `lae fit-gain`): collection
    # configurations its outcomes are flown on. Default: 500 where it applies (a GRU LCWM at
    # z1_partial of the shipped network, against collisions), else none; 0: the paper's
    # editor alone is evaluated and shipped.
    gain_configs: int | None = field(None, ge=0)
    gain: GainConfig = GainConfig()  # the head, its outcomes and its objective
    gain_fit: FitConfig = GAIN_FIT
    batch: int = field(512, ge=1)  # worlds per jitted chunk of the selection and evaluation

    def __post_init__(self) -> None:
        check(self)
        if self.editing.history_n > self.collect.history_n:
            raise ConfigError(
                f"PipelineConfig.editing.history_n: {self.editing.history_n} exceeds the "
                f"{self.collect.history_n} latents of history the collection keeps; set "
                f"--collect.history_n {self.editing.history_n} too")
        if self.behaviour not in behaviours.names():
            raise ConfigError(f"PipelineConfig.behaviour: must be one of {behaviours.names()}, "
                              f"got {self.behaviour!r}")

    @property
    def behaviour_obj(self):
        """The behaviour (`lae_jax.behaviours`) with its settings."""
        return self.behaviours.of(self.behaviour)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


GAIN_CONFIGS = 500  # the gain stage's default where it applies


def gain_configs(cfg: PipelineConfig, net) -> int:
    """How many configurations the gain stage flies for `cfg` on the policy network `net`:
    `cfg.gain_configs`, or by default GAIN_CONFIGS where the gain head applies and 0 where it
    does not. Asked for where it does not apply: `ConfigError` naming why."""
    why = [w for w, bad in (
        (f"strategy {cfg.strategy!r}", cfg.strategy != "lcwm"),
        (f"LCWM {cfg.lcwm_kind!r}", cfg.lcwm_kind != "gru"),
        (f"site {cfg.editing.site!r}", cfg.editing.site != "z1_partial"),
        (f"behaviour {cfg.behaviour!r}", cfg.behaviour != "collision"),
        (f"a {type(net).__name__} policy", not networks.is_attention(net))) if bad]
    if cfg.gain_configs is None:
        return 0 if why else GAIN_CONFIGS
    if cfg.gain_configs and why:
        raise ConfigError(f"--gain_configs {cfg.gain_configs}: the gain head scales a GRU "
                          "LCWM's edit at z1_partial of the shipped network against "
                          f"collisions, not with {', '.join(why)}; leave --gain_configs out "
                          "or set it to 0")
    return cfg.gain_configs


def collect_config(cfg: PipelineConfig) -> CollectConfig:
    """The collection's settings, with no more worlds per chunk than configurations."""
    return dataclasses.replace(cfg.collect, worlds_per_chunk=min(cfg.collect.worlds_per_chunk,
                                                                 cfg.collect_configs))


def resolve_site(cfg: PipelineConfig, net, actor) -> tuple[EditorConfig, int]:
    """The editor config with its site resolved on the policy network `net` (a by-name
    site's open slice closed at the output's width), and that width; a site the network lacks
    is a `ConfigError` naming --editing.site and the network's sites."""
    try:
        site, width = sites.check(net, actor, networks.obs_dim(net), cfg.editing.site)
    except sites.SiteError as e:
        raise ConfigError(f"--editing.site: {e}") from None
    ecfg = cfg.editing
    if not ecfg.is_preset:
        ecfg = dataclasses.replace(ecfg, site=str(site))
    return ecfg, width


def fit_editor(data: dict, cfg: PipelineConfig, fingerprint: str, out_dir,
               progress: bool = True, editor_cfg: EditorConfig | None = None,
               width: int = 30, net=None) -> tuple[dict, EditorConfig, dict]:
    """Fit the classifier and the edit (the LCWM, or `cfg.strategy`) on a loaded dataset and
    save the editor artifact. `editor_cfg`, `width`: the editor with its site resolved on the
    policy network `net` (`resolve_site`; default `cfg.editing` on the shipped network)."""
    ecfg = cfg.editing if editor_cfg is None else editor_cfg
    clf_vars, clf_rep = fit_classifier(data, ecfg.site, cfg.classifier_fit,
                                       threshold=ecfg.threshold, progress=progress)
    lcwm_cfg = strategy_cfg = None
    if cfg.strategy == "lcwm":
        edit_params, edit_rep = fit_lcwm(data, ecfg.site, cfg.lcwm_kind, cfg.lcwm_fit,
                                         history_n=ecfg.history_n, progress=progress,
                                         hidden=cfg.lcwm_hidden)
        lcwm_cfg = lcwm_config_of(edit_params)
    else:
        edit_params, strategy_cfg, edit_rep = fit_strategy(
            data, ecfg.site, cfg.strategy, cfg.strategies, cfg.strategy_fit, progress)
    params = {"classifier": clf_vars, cfg.strategy: edit_params}
    metrics = {"classifier": _drop_history(clf_rep), cfg.strategy: _drop_history(edit_rep)}
    col = cfg.collect
    save_editor(out_dir, params, ecfg, ClassifierConfig(in_dim=width), lcwm_cfg, fingerprint,
                {"horizon_h": col.horizon_h, "history_n": ecfg.history_n,
                 "lookahead_m": col.lookahead_m, "safe_fraction": col.safe_fraction,
                 "configs": data["manifest"]["metrics"]["configs"],
                 "behaviour": behaviours.describe(cfg.behaviour_obj)},
                metrics, strategy_cfg=strategy_cfg, net=net, behaviour=cfg.behaviour_obj)
    (Path(out_dir) / "fit_history.json").write_text(json.dumps(
        {"classifier": clf_rep["history"], cfg.strategy: edit_rep.get("history", [])},
        indent=1))
    return params, ecfg, metrics


def _drop_history(rep: dict) -> dict:
    return {k: v for k, v in rep.items() if k != "history"}


def collect(actor, cfg: PipelineConfig, out_dir, fingerprint: str, progress: bool, net=None,
            editor_cfg: EditorConfig | None = None) -> dict:
    """Stage 1: the latents of `cfg.collect_configs` collection configurations, at the site
    of `editor_cfg` (default `cfg.editing`) of the policy network `net`, labelled for
    `cfg.behaviour`."""
    seeds = np.arange(cfg.collect_seed_start, cfg.collect_seed_start + cfg.collect_configs)
    ecfg = cfg.editing if editor_cfg is None else editor_cfg
    return collect_latents(actor, cfg.env, out_dir, seeds, collect_config(cfg),
                           policy_fingerprint=fingerprint, progress=progress, net=net,
                           site=ecfg.site_spec, behaviour=cfg.behaviour_obj)


STAGES_FILE = "pipeline_stages.json"


def done_stages(out: Path, record: dict) -> list[str]:
    """The stages a previous run of the same config and policy completed in `out` (their
    outputs are checked again when loaded); says plainly when it restarts instead."""
    path = out / STAGES_FILE
    if not path.is_file():
        if any((out / n).exists() for n in ("dataset", "editor", "eval_configs.json")):
            print(f"lae pipeline: {out} holds outputs without a stage record; restarting from "
                  "the first stage", file=sys.stderr)
        return []
    try:
        previous = check_fields(read_json(path, "the pipeline's stage record"), path, {},
                                optional={"done": [str]})
    except ArtifactError:  # damaged: nothing is known done, the stages run again
        previous = {}
    if {k: previous.get(k) for k in record} != record:
        print(f"lae pipeline: {out} holds a run of another config or policy; restarting from "
              "the first stage", file=sys.stderr)
        return []
    done = [s for s in ("collect", "fit", "gain", "select") if s in previous.get("done", [])]
    if done:
        print(f"lae pipeline: resuming {out} after {', '.join(done)} (same config and policy)",
              file=sys.stderr)
    return done


def _mark_done(out: Path, record: dict, done: list[str]) -> None:
    write_atomic(out / STAGES_FILE, json.dumps({**record, "done": done}, indent=1) + "\n")


def run_pipeline(policy_dir, out_dir, cfg: PipelineConfig = PipelineConfig(),
                 progress: bool = True) -> dict:
    """Run the six stages; returns the JSON report (also written to out_dir/report.json).

    Rerun on the same directory with the same config and policy (after a kill, say), it
    resumes after the last completed stage of collect, fit, gain and select
    (`pipeline_stages.json` records them, atomically, once a stage's output is complete),
    loading and checking their outputs; otherwise it says so and starts from the first stage."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = load(policy_dir, with_editor=False, with_configs=False)
    actor, fingerprint, net = run.actor, run.fingerprint, run.net
    editor_cfg0, width = resolve_site(cfg, net, actor)
    n_gain = gain_configs(cfg, net)
    behaviour = cfg.behaviour_obj
    env_cfg = dataclasses.replace(cfg.env, stochastic=False)
    record = {"config": json.loads(json.dumps(cfg.to_dict())), "policy_fingerprint": fingerprint}
    done = done_stages(out, record)
    times: dict[str, float] = {}
    stages = tqdm(total=6, desc="lae pipeline", unit="stage", disable=not progress)

    def stage(name: str) -> None:
        times[name] = time.perf_counter()
        stages.set_postfix_str(name)

    stage("collect")
    if "collect" not in done:
        collect(actor, cfg, out / "dataset", fingerprint, progress, net, editor_cfg0)
        _mark_done(out, record, done := ["collect"])
    stages.update()

    stage("fit")
    if "fit" in done:
        editor_params, editor_cfg, editor_manifest, _ = load_editor_for(out / "editor", net,
                                                                        actor, fingerprint)
        fit_metrics = editor_manifest["metrics"]
    else:
        data = load_dataset(out / "dataset")
        editor_params, editor_cfg, fit_metrics = fit_editor(data, cfg, fingerprint,
                                                             out / "editor", progress,
                                                             editor_cfg0, width, net)
        del data
        _mark_done(out, record, done := ["collect", "fit"])
    stages.update()

    stage("gain")
    if n_gain:
        if "gain" not in done:
            run_fit_gain(out / "gain", policy_dir, out / "editor", configs=n_gain,
                         seed_start=cfg.collect_seed_start, cfg=cfg.gain, fit=cfg.gain_fit,
                         batch=cfg.batch, progress=progress)
            _mark_done(out, record, done := ["collect", "fit", "gain"])
        editor_params, editor_cfg, editor_manifest, _ = load_editor_for(out / "gain", net,
                                                                        actor, fingerprint)
        fit_metrics = editor_manifest["metrics"]
    stages.update()

    stage("select")
    if "select" in done:
        doc = read_configs(out / "eval_configs.json", policy_fingerprint=fingerprint)
        selection = colliding_configs.Selection(tuple(doc["seeds"]),
                                                tuple(doc["base_collisions"]),
                                                tuple(doc["seed_range_scanned"]))
    else:
        try:
            selection = colliding_configs.select(actor, env_cfg, cfg.eval_seed_start,
                                                 cfg.eval_configs, batch=cfg.batch,
                                                 progress=progress, net=net,
                                                 behaviour=behaviour, base_site=editor_cfg)
        except colliding_configs.TooFewConfigs as e:
            raise ConfigError(f"{e}; lower --eval_configs") from None
        write_configs(out / "eval_configs.json", selection, fingerprint, env_cfg, behaviour)
        _mark_done(out, record, [*done, "select"])
    stages.update()

    stage("evaluate")
    rep = evaluation.evaluate_lae(
        actor, editor_params, editor_cfg, env_cfg, list(selection.seeds), batch=cfg.batch,
        expected_base_collisions=selection.base_collisions, progress=progress, net=net,
        behaviour=behaviour)
    stages.update()

    stage("figures")
    result = rep.to_json(arrays=True)
    result["pipeline"] = cfg.to_dict()
    result["fit"] = fit_metrics
    result["editor_dir"] = "gain" if n_gain else "editor"  # what was evaluated and ships
    result["policy_fingerprint"] = fingerprint
    figures.write_figures(out, rep, env_cfg, actor, editor_params, editor_cfg, net=net)
    stages.update()
    stages.close()
    t_end = time.perf_counter()
    names = list(times)
    result["stage_seconds"] = {
        n: round((times[names[i + 1]] if i + 1 < len(names) else t_end) - times[n], 1)
        for i, n in enumerate(names)}
    (out / "report.json").write_text(json.dumps(result, indent=1, default=_json_default) + "\n")
    (out / "report.md").write_text(report.results_markdown(result))
    return result


def ship(out_dir, assets=None, regime: str = "default") -> Path:
    """Copy a finished report's editor (the one it evaluated: the gain editor, or the LCWM
    editor of a run without the gain stage; its artifact only, not the outcomes it was
    fitted on) and evaluation configurations into the package beside the policy they belong
    to: `lae_jax/assets/` of `regime` (`lae_jax.assets`), the defaults of `lae evaluate` and
    `lae demo`, or the folder `assets`. The policy there must be the report's (`lae
    ship-policy` first), so that the three shipped files always belong together. Returns the
    assets directory."""
    out = Path(out_dir)
    for need in ("eval_configs.json", "report.json"):
        if not (out / need).exists():
            raise FileNotFoundError(f"{out}: no {need}; run the whole pipeline first")
    rep = json.loads((out / "report.json").read_text())
    editor = out / rep.get("editor_dir", "editor")
    if not (editor / "manifest.json").exists():
        raise FileNotFoundError(f"{out}: no {editor.name}/manifest.json; run the whole "
                                "pipeline first")
    spec = edit_spec.read(editor)
    if spec is not None and (spec.network or {}).get("name") != "attention":
        raise ConfigError(f"{editor}: edits a {(spec.network or {}).get('name')} policy; "
                          "only an editor of the shipped (attention) policy ships")
    assets = Path(assets) if assets is not None else assets_dir(regime)
    there = None
    if (assets / "policy" / "manifest.json").exists():
        there = policy_fingerprint(load_policy_network(assets / "policy")[0])
    if there != rep.get("policy_fingerprint"):
        raise ConfigError(f"{out}: its editor was fitted on policy {rep.get('policy_fingerprint')}"
                          f", and {assets / 'policy'} holds "
                          f"{'no policy' if there is None else 'policy ' + there}; ship that "
                          "policy there first (lae ship-policy --run RUN --regime "
                          f"{regime})")
    if (assets / "editor").exists():
        shutil.rmtree(assets / "editor")
    shutil.copytree(editor, assets / "editor", ignore=shutil.ignore_patterns("outcomes_*"))
    shutil.copy2(out / "eval_configs.json", assets / "eval_configs.json")
    return assets


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")
