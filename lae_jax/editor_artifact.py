"""The editor artifact: classifier + LCWM (or another edit strategy) + editing settings, bound
to one policy.

    save_editor(run_dir, params, editor_cfg, clf_cfg, lcwm_cfg, policy_fingerprint, ...)
    params, editor_cfg, manifest = load_editor(run_dir, policy_fingerprint=fp)
    params, editor_cfg, manifest, spec = load_editor_onto(run_dir, net, actor, fp)

A run directory holds `manifest.json` (kind "lae_editor") and the Orbax `params`
{'classifier': {'params', 'batch_stats'}, 'lcwm': ...} (or, for another of Table I's
strategies, its params under its name: `lae_jax.strategies`). The manifest's config records
the editor settings, both networks' configs (config 'lcwm', or 'strategy': name, d, config),
the dataset parameters (horizon H, history n, lookahead m) and the fingerprint of the policy
whose latents it was fitted on: an editor is meaningless on another policy's latents, so
loading checks that fingerprint. Beside them, `edit_spec.json` (`lae_jax.edit_spec`) names the
site, the trigger, the strategy, the behaviour, the network and both fingerprints;
`load_editor_onto` checks it against the policy it is loaded onto (the site exists there with
the width the editor was fitted on). An editor saved before specs has none: its manifest
implies one (`edit_spec.from_manifest`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax

from lae_jax import edit_spec, strategies
from lae_jax.assets import shipped
from lae_jax.classifier import ClassifierConfig, init_classifier
from lae_jax.editor import EditorConfig
from lae_jax.errors import ArtifactError
from lae_jax.lcwm import LCWMConfig, init_lcwm
from lae_jax.run_artifact import MANIFEST, load_params, read_manifest, save_params, write_manifest

KIND = "lae_editor"


def save_editor(run_dir, params: dict, editor_cfg: EditorConfig, clf_cfg: ClassifierConfig,
                lcwm_cfg: LCWMConfig | None, policy_fingerprint: str, dataset: dict,
                metrics: dict | None = None, strategy_cfg=None, net=None,
                behaviour=None) -> dict:
    """Write the artifact. `dataset`: at least horizon_h, history_n, lookahead_m. An editor of
    another strategy than the LCWM passes lcwm_cfg None and its `strategy_cfg`
    (`lae_jax.strategies.StrategySettings.of(name)`). `net` (default: the shipped network)
    and `behaviour` (default: collisions) go into the edit spec; the site's width is the
    classifier's input."""
    for k in ("horizon_h", "history_n", "lookahead_m"):
        if k not in dataset:
            raise ValueError(f"save_editor: dataset needs '{k}'")
    name = strategies.name_of(params)
    if (name == "lcwm") != (lcwm_cfg is not None) or (name != "lcwm") != (strategy_cfg
                                                                          is not None):
        raise ValueError(f"save_editor: params of strategy {name!r} need "
                         f"{'lcwm_cfg' if name == 'lcwm' else 'strategy_cfg'} (and only it)")
    d = strategies.dim_of(params)
    if d != editor_cfg.edit_dim:
        raise ValueError(f"save_editor: the {name} edits d={d} values but site "
                         f"{editor_cfg.site} edits {editor_cfg.edit_dim}")
    save_params(run_dir, params)
    edit_spec.write(run_dir, edit_spec.make(params, editor_cfg, clf_cfg.in_dim,
                                            policy_fingerprint, net, behaviour))
    config = {
        "editor": editor_cfg.to_dict(),
        "classifier": clf_cfg.to_dict(),
        **({"lcwm": lcwm_cfg.to_dict()} if lcwm_cfg is not None else
           {"strategy": {"name": name, "d": d, "config": dataclasses.asdict(strategy_cfg)}}),
        "dataset": dict(dataset),
        "policy_fingerprint": policy_fingerprint,
    }
    return write_manifest(run_dir, KIND, config, metrics or {})


def load_editor(run_dir=None, policy_fingerprint: str | None = None,
                **editor_overrides) -> tuple[dict, EditorConfig, dict]:
    """(params, EditorConfig, manifest). With `policy_fingerprint`, an editor fitted on another
    policy raises `ArtifactError`. `editor_overrides` (e.g. threshold=0.7, enabled=False)
    replace fields of the saved EditorConfig."""
    run_dir = Path(run_dir) if run_dir is not None else shipped("editor")
    if not (run_dir / MANIFEST).is_file():
        raise ArtifactError(f"{run_dir}: no editor artifact here (missing manifest.json); "
                            "fit one with `lae pipeline` or pass --editor DIR")
    manifest = read_manifest(run_dir)
    if manifest.get("kind") != KIND:
        raise ArtifactError(f"{run_dir}: artifact kind is {manifest.get('kind')!r}, "
                            f"expected {KIND!r}")
    cfg = manifest["config"]
    if policy_fingerprint is not None and cfg.get("policy_fingerprint") != policy_fingerprint:
        raise ArtifactError(
            f"{run_dir}: this editor was fitted on the latents of policy "
            f"{cfg.get('policy_fingerprint')!r}, not of the policy in use ({policy_fingerprint!r})"
        )
    editor_cfg = EditorConfig(**{**cfg["editor"], **editor_overrides})
    clf_cfg = ClassifierConfig(**cfg["classifier"])
    key = jax.random.PRNGKey(0)
    n = cfg["dataset"]["history_n"]
    like = {"classifier": init_classifier(key, clf_cfg)}
    if "strategy" in cfg:
        s = cfg["strategy"]
        if s.get("name") not in strategies.CONFIGS:
            raise ArtifactError(f"{run_dir}: unknown edit strategy {s.get('name')!r}")
        like[s["name"]] = strategies.init_params(
            s["name"], key, s["d"], n, strategies.CONFIGS[s["name"]](**s["config"]))
    else:
        lcwm_cfg = LCWMConfig(**cfg["lcwm"])
        sizes = {k: v for k, v in lcwm_cfg.to_dict().items() if k not in ("kind", "d")}
        like["lcwm"] = init_lcwm(key, lcwm_cfg.kind, lcwm_cfg.d, n, **sizes)
    params = load_params(run_dir, like=like)
    return params, editor_cfg, manifest


def load_checked_editor(editor_dir, policy_fingerprint: str, **overrides):
    """`load_editor` plus the dataset settings an editor must satisfy: horizon H >= lookahead
    m (a forecast cannot reach past the labelled window) and the history n the LCWM was fitted
    with equal to the editor's. Raises `ArtifactError` naming the problem."""
    params, editor_cfg, manifest = load_editor(editor_dir, policy_fingerprint, **overrides)
    where = editor_dir if editor_dir is not None else shipped("editor")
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


def load_spec(run_dir, params: dict, manifest: dict) -> edit_spec.EditSpec:
    """The editor's edit spec: its `edit_spec.json`, or the one its manifest implies."""
    spec = edit_spec.read(run_dir)
    return spec if spec is not None else edit_spec.from_manifest(params, manifest)


def load_editor_onto(editor_dir, net, actor, policy_fingerprint: str, **overrides):
    """`load_checked_editor` onto policy `actor` of network `net` (a Flax module), its edit
    spec checked first (`lae_jax.edit_spec.check`: the network, the site and its width, the
    fingerprints), so that an editor of another network or site fails naming the site.
    Returns (params, EditorConfig, manifest, spec)."""
    where = editor_dir if editor_dir is not None else shipped("editor")
    params, editor_cfg, manifest = load_checked_editor(editor_dir, None, **overrides)
    spec = load_spec(where, params, manifest)
    edit_spec.check(spec, net, actor, policy_fingerprint, params, where=str(where))
    return params, editor_cfg, manifest, spec
