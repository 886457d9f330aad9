"""What the exporter exports: a policy actor, a classifier, a GRU LCWM and the editing settings,
with the fingerprints of where they came from.

    bundle = ModelBundle(actor, classifier_vars, lcwm_params, EditorConfig(...), sources)
    bundle = load_bundle(policy_dir, classifier_dir, lcwm_dir)      # artifact directories
    bundle = random_bundle(seed, EditorConfig(...))                  # until trained ones exist

`random_bundle` gives seeded stand-ins with the right shapes. Initialisers leave biases at 0,
batch statistics at (0, 1) and the action head near 0.01 scale, which would leave half the C
code untested, so every leaf is perturbed, the action head is scaled to matter, and the
classifier's logit bias is centred so that about half of typical latents are flagged.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax import classifier as clf
from lae_jax import edit_spec, gain_editor, lcwm
from lae_jax import policy as lae_policy
from lae_jax.editor import SITES, EditorConfig
from lae_jax.errors import ArtifactError
from lae_jax.policy_artifact import policy_fingerprint


@dataclasses.dataclass(frozen=True)
class ModelBundle:
    actor: Any  # policy actor params (Flax tree of Actor)
    classifier: dict  # {'params', 'batch_stats'}
    lcwm: dict  # GRU LCWM params, edit_dim in and out
    editor: EditorConfig
    sources: dict  # name -> fingerprint (or description) of each source artifact
    # the outcome-trained editor's head, bounds and standardisation (`lae_jax.gain_editor`:
    # its params without the LCWM), or None for the paper's editor
    gain: dict | None = None

    @property
    def editor_params(self) -> dict:
        if self.gain is not None:
            return {"classifier": self.classifier, "gain": {**self.gain, "lcwm": self.lcwm}}
        return {"classifier": self.classifier, "lcwm": self.lcwm}

    def fingerprint(self) -> str:
        """sha256 over the parameter fingerprints and the editing settings."""
        from lae_jax.run_artifact import params_fingerprint

        h = hashlib.sha256()
        for tree in (self.actor, self.classifier, self.lcwm):
            h.update(params_fingerprint(tree).encode())
        if self.gain is not None:
            h.update(params_fingerprint(self.gain).encode())
        h.update(json.dumps(self.editor.to_dict(), sort_keys=True).encode())
        return h.hexdigest()

    def validate(self) -> None:
        cfg = lcwm.config_of(self.lcwm)
        if cfg.kind != "gru":
            raise ValueError("the C runtime runs the GRU LCWM only; got a Transformer LCWM")
        if cfg.d != self.editor.edit_dim:
            raise ValueError(f"LCWM latent size {cfg.d} does not match site {self.editor.site}"
                             f" (edits {self.editor.edit_dim} values)")
        if clf.config_of(self.classifier).in_dim != 30:
            raise ValueError("the classifier must read the 30-value site latent")
        if self.gain is not None:
            f = gain_editor.features_dim(self.editor.history_n, self.editor.edit_dim)
            w0, w1 = self.gain["head"]["h0"]["kernel"], self.gain["head"]["h1"]["kernel"]
            if np.shape(w0)[0] != f or np.shape(w1)[1] != len(gain_editor.GAINS):
                raise ValueError(f"gain head: expected {f} features in and "
                                 f"{len(gain_editor.GAINS)} scores out for n = "
                                 f"{self.editor.history_n}, d = {self.editor.edit_dim}; got "
                                 f"{np.shape(w0)} and {np.shape(w1)}")
            for k in ("lo", "hi", "mean", "std"):
                if not np.all(np.isfinite(self.gain[k])):
                    raise ValueError(f"gain head: {k} must be finite to export")


def _perturb(tree, key, scale: float):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    keys = jax.random.split(key, len(leaves))
    return jax.tree_util.tree_unflatten(treedef, [
        x + scale * jax.random.normal(k, x.shape, x.dtype)
        for x, k in zip(leaves, keys, strict=True)])


def random_gain_head(key: jax.Array, lcwm_params: dict, history_n: int, d: int) -> dict:
    """A seeded random gain head (`lae_jax.gain_editor`, without its LCWM) whose choices vary
    between the gains, with bounds that bind now and then."""
    k0, k1, k2 = jax.random.split(key, 3)
    p = gain_editor.init_gain(k0, lcwm_params, history_n, d)
    p["head"]["h1"]["kernel"] = jax.random.normal(k1, p["head"]["h1"]["kernel"].shape)
    p["head"]["h1"]["bias"] = jnp.zeros_like(p["head"]["h1"]["bias"])
    p["lo"] = -0.3 - jax.random.uniform(k2, (d,))
    p["hi"] = 0.3 + jax.random.uniform(jax.random.fold_in(k2, 1), (d,))
    return {k: v for k, v in p.items() if k != "lcwm"}


def random_bundle(seed: int = 0, editor: EditorConfig | None = None,
                  calibration_obs: np.ndarray | None = None,
                  action_gain: float = 30.0, gain_head: bool = False) -> ModelBundle:
    """Seeded random models of the deployed shapes. `calibration_obs` (K, 40) sets the
    classifier's logit bias to the median logit (default: 256 `random_observations`).
    `gain_head`: the outcome-trained editor's, random (`random_gain_head`)."""
    editor = editor or EditorConfig()
    k_pol, k_clf, k_lcwm, k_p1, k_p2, k_p3, k_obs = jax.random.split(jax.random.PRNGKey(seed), 7)
    actor = lae_policy.init_policy(k_pol)["actor"]
    actor = _perturb(actor, k_p1, 0.05)
    head = actor["action_head"]
    actor = {**actor, "action_head": {"kernel": head["kernel"] * action_gain,
                                      "bias": head["bias"]}}
    variables = clf.init_classifier(k_clf)
    variables = {"params": _perturb(variables["params"], k_p2, 0.1),
                 "batch_stats": {"norm": {
                     "mean": 0.2 * jax.random.normal(k_p3, (64,)),
                     "var": jax.random.uniform(jax.random.fold_in(k_p3, 1), (64,),
                                               minval=0.3, maxval=2.0)}}}
    lcwm_params = _perturb(lcwm.init_lcwm(k_lcwm, "gru", editor.edit_dim), k_p3, 0.05)
    obs = jnp.asarray(random_observations(k_obs, 256) if calibration_obs is None
                      else calibration_obs)
    _, z1, z2 = lae_policy.forward(actor, obs)
    z = z2 if editor.site == "z2_all" else z1
    med = float(np.median(np.asarray(clf.apply_eval(variables, z))))
    p = variables["params"]
    variables["params"] = {**p, "logit": {"kernel": p["logit"]["kernel"],
                                          "bias": p["logit"]["bias"] - med}}
    sources = {"policy": f"random seed {seed}", "classifier": f"random seed {seed}",
               "lcwm": f"random seed {seed}"}
    gain = (random_gain_head(jax.random.fold_in(k_lcwm, 7), lcwm_params, editor.history_n,
                             editor.edit_dim) if gain_head else None)
    return ModelBundle(actor, variables, lcwm_params, editor, sources, gain)


# ---- stand-in inputs ---------------------------------------------------------------------
# Per-index scale of a plausible observation (envs/observation.py layout): offsets to the goal
# and neighbours in metres, velocities in m/s, rotation entries, body rates, SDF values.
_OBS_SCALE = np.array([3.0] * 3 + [1.5] * 3 + [0.6] * 9 + [2.0] * 3 + [1.0]
                      + ([2.0] * 3 + [1.0] * 3) * 2 + [1.0] * 9, np.float32)
_OBS_SHIFT = np.array([0.0] * 18 + [2.0] + [0.0] * 12 + [1.0] * 9, np.float32)


def random_observations(key: jax.Array, n: int) -> np.ndarray:
    """(n, 40) independent observations of plausible scale."""
    return np.asarray(jax.random.normal(key, (n, 40))) * _OBS_SCALE + _OBS_SHIFT


def random_walk_observations(key: jax.Array, n: int, step: float = 0.08) -> np.ndarray:
    """(n, 40) a smooth random walk through observation space: consecutive steps are close,
    so the classifier's flags come in runs and the editor's buffer fills."""
    k0, k1 = jax.random.split(key)
    walk = np.cumsum(np.asarray(jax.random.normal(k1, (n, 40))) * step, axis=0)
    return (np.asarray(jax.random.normal(k0, (1, 40))) + walk) * _OBS_SCALE + _OBS_SHIFT


# ---- artifact directories ------------------------------------------------------------------
def _load(run_dir) -> tuple[Any, dict]:
    from lae_jax.errors import ArtifactError
    from lae_jax.run_artifact import load_params, params_fingerprint, read_manifest

    manifest = read_manifest(run_dir)
    params = load_params(run_dir)
    fp = manifest.get("params_fingerprint") or params_fingerprint(params)
    if manifest.get("params_fingerprint") and params_fingerprint(params) != fp:
        raise ArtifactError(f"{run_dir}: parameters do not match the manifest's "
                            "fingerprint (stale or foreign checkpoint)")
    return params, {"fingerprint": fp, "kind": manifest.get("kind"),
                    "config": manifest.get("config", {}), "dir": str(Path(run_dir))}


def load_bundle(policy_dir, classifier_dir, lcwm_dir=None, editor: EditorConfig | None = None
                ) -> ModelBundle:
    """Read the three artifacts (or a policy dir and one editor dir holding {'classifier',
    'lcwm'}: pass `lcwm_dir=None`). Editing settings come from `editor`, else from the editor
    or LCWM manifest's config (keys site, history_n, threshold), else the defaults."""
    policy, p_info = _load(policy_dir)
    net = p_info["config"].get("network")
    if net is not None and net.get("name") != "attention":
        raise ArtifactError(f"{policy_dir}: a {net.get('name')!r} policy; the C runtime runs the "
                            "shipped attention network only")
    actor = policy["actor"] if isinstance(policy, dict) and "actor" in policy else policy
    spec = edit_spec.read(classifier_dir) if lcwm_dir is None else None
    if spec is not None:
        site = f"{spec.site['module']}:{spec.site['method']}"
        if spec.site.get("name") not in SITES or (spec.network or {}).get("name") != "attention":
            raise ArtifactError(f"{classifier_dir}: edits {site} of a "
                                f"{(spec.network or {}).get('name')} policy by name; the C "
                                f"runtime edits the attention network at {', '.join(SITES)} only")
        actor_fp = policy_fingerprint(actor)
        if spec.policy_fingerprint != actor_fp:
            raise ArtifactError(f"{classifier_dir}: its edit spec names policy "
                                f"{spec.policy_fingerprint[:16]}..., not {policy_dir} "
                                f"({actor_fp[:16]}...)")
    c_tree, c_info = _load(classifier_dir)
    gain = None
    if lcwm_dir is None and "gain" in c_tree:  # the outcome-trained editor: its LCWM + head
        gain = {k: v for k, v in c_tree["gain"].items() if k != "lcwm"}
        c_tree = {"classifier": c_tree["classifier"], "lcwm": c_tree["gain"]["lcwm"]}
    if lcwm_dir is None:
        if "lcwm" not in c_tree:
            other = sorted(set(c_tree) - {"classifier"})
            raise ValueError(f"{classifier_dir}: the C runtime runs the GRU LCWM only; this "
                             f"editor rewrites latents with {other[0] if other else 'nothing'} "
                             "(a Table I strategy, evaluated in JAX only)")
        variables, lcwm_params, l_info = c_tree["classifier"], c_tree["lcwm"], c_info
    else:
        variables = c_tree
        lcwm_params, l_info = _load(lcwm_dir)
    if editor is None:
        conf = {**c_info["config"], **l_info["config"]}
        if isinstance(conf.get("editor"), dict):  # an editor artifact nests its settings
            conf = conf["editor"]
        fields = {f.name for f in dataclasses.fields(EditorConfig)}
        editor = EditorConfig(**{k: v for k, v in conf.items() if k in fields})
    sources = {"policy": p_info["fingerprint"], "classifier": c_info["fingerprint"],
               "lcwm": l_info["fingerprint"]}
    bundle = ModelBundle(actor, variables, lcwm_params, editor, sources, gain)
    bundle.validate()
    return bundle
