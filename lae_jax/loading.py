"""The one loader: what a command needs, loaded and checked together.

    run = load()                                     # the shipped policy, editor, configurations
    run = load(policy=RUN, editor=EDITOR, configs=FILE, limit=100, threshold=0.7)
    run = load(policy=RUN, with_editor=False, with_configs=False)   # the policy alone
    run.actor, run.fingerprint, run.editor_params, run.editor_cfg, run.seeds, run.env_cfg
    run.net, run.edit_spec, run.behaviour    # the network (a Flax module), the editor's spec
    params, editor_cfg, manifest, spec = load_editor_for(EDITOR, run.net, run.actor)

Each artifact is checked as its own loader checks it (`docs/reliability.md`), and against the
others: the editor and the configurations must belong to the policy (its fingerprint), the
editor's site must exist on the policy's network with the width it was fitted on (its edit
spec, `lae_jax.edit_spec`), the editor's settings must satisfy its dataset's (H >= m, n), and
the world (`env_cfg`) is the one
the configurations were selected in, or else the policy's own world, deterministic. Any
mismatch is an `ArtifactError` (or `ConfigError` for a bad override) naming what is wrong.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from envs import ConfigError, EnvConfig
from lae_jax import behaviours, strategies
from lae_jax.edit_spec import EditSpec
from lae_jax.editor import EditorConfig
from lae_jax.editor_artifact import load_editor_onto
from lae_jax.errors import ArtifactError
from lae_jax.eval_configs import read_configs
from lae_jax.policy import Actor, PolicyConfig
from lae_jax.policy_artifact import load_policy_network, policy_fingerprint
from lae_jax.run_artifact import params_fingerprint


@dataclasses.dataclass(frozen=True)
class Loaded:
    """A policy with what belongs to it. `seeds` and `base_collisions` are the configurations'
    (cut to `limit`); `env_cfg` is deterministic."""

    actor: Any  # actor parameters
    policy_cfg: PolicyConfig | None  # the attention network's config (None for another)
    policy_manifest: dict
    fingerprint: str  # `policy_fingerprint(actor)`: what the editor and configurations name
    env_cfg: EnvConfig
    editor_params: dict | None = None
    editor_cfg: EditorConfig | None = None
    editor_manifest: dict | None = None
    configs: dict | None = None  # the checked evaluation-configuration file (`read_configs`)
    seeds: tuple[int, ...] = ()
    base_collisions: tuple[int, ...] | None = None  # per configuration, as found at selection
    net: Any = None  # the policy network, a Flax module (`lae_jax.networks`)
    edit_spec: EditSpec | None = None  # the editor's (`lae_jax.edit_spec`)

    @property
    def behaviour(self):
        """The behaviour the editor steers away from (collisions without an editor)."""
        return (behaviours.DEFAULT if self.edit_spec is None else
                self.edit_spec.behaviour_obj())


def load(policy=None, editor=None, configs=None, *, with_editor: bool = True,
         with_configs: bool = True, limit: int | None = None, paper_editor: bool = False,
         **editor_overrides) -> Loaded:
    """Load the policy run `policy` (default: shipped), and unless told otherwise the editor
    `editor` and the evaluation configurations `configs` (default: the shipped ones), checked
    against it. `limit`: keep the first N configurations. `editor_overrides`: EditorConfig
    fields replacing the saved ones (threshold, gain, ...; None values are ignored).
    `paper_editor`: the paper's LCWM editor inside the editor (an outcome-trained editor's
    LCWM without its gain head, `lae_jax.strategies.paper_editor`); the spec says so."""
    actor, net, policy_manifest = load_policy_network(policy)
    policy_cfg = net.cfg if isinstance(net, Actor) else None
    fingerprint = policy_fingerprint(actor)
    editor_params = editor_cfg = editor_manifest = spec = None
    if with_editor:
        editor_params, editor_cfg, editor_manifest, spec = load_editor_for(
            editor, net, actor, fingerprint, paper_editor=paper_editor, **editor_overrides)
    elif editor is not None or editor_overrides or paper_editor:
        raise ValueError("load: an editor was given but with_editor is False")
    doc, seeds, expected = None, (), None
    env_dict = policy_manifest["config"].get("env")
    if with_configs:
        doc = read_configs(configs, policy_fingerprint=fingerprint)
        seeds = tuple(int(s) for s in doc["seeds"])
        if doc.get("base_collisions") is not None:
            expected = tuple(int(c) for c in doc["base_collisions"])
        if limit is not None:
            seeds = seeds[:limit]
            expected = expected[:limit] if expected is not None else None
        env_dict = doc["env"]
    elif configs is not None:
        raise ValueError("load: configurations were given but with_configs is False")
    env_cfg = EnvConfig.from_dict(env_dict) if env_dict is not None else EnvConfig()
    return Loaded(actor=actor, policy_cfg=policy_cfg, policy_manifest=policy_manifest,
                  fingerprint=fingerprint,
                  env_cfg=dataclasses.replace(env_cfg, stochastic=False),
                  editor_params=editor_params, editor_cfg=editor_cfg,
                  editor_manifest=editor_manifest, configs=doc, seeds=seeds,
                  base_collisions=expected, net=net, edit_spec=spec)


def load_editor_for(editor, net, actor, fingerprint: str | None = None, *,
                    paper_editor: bool = False, **editor_overrides
                    ) -> tuple[dict, EditorConfig, dict, EditSpec]:
    """The editor `editor` (default: shipped) checked against policy `actor` of network `net`
    (its `fingerprint`, computed when not given), as `load` checks it: the manifest, the
    dataset's settings (H >= m, n) and the edit spec (`lae_jax.editor_artifact.
    load_editor_onto`). For a command that holds its policy already (a pipeline resuming
    after its fit). Returns (params, EditorConfig, manifest, spec); `editor_overrides` and
    `paper_editor` as `load`."""
    fingerprint = policy_fingerprint(actor) if fingerprint is None else fingerprint
    over = {k: v for k, v in editor_overrides.items() if v is not None}
    try:
        params, editor_cfg, manifest, spec = load_editor_onto(editor, net, actor, fingerprint,
                                                              **over)
    except (ArtifactError, ConfigError):
        raise
    except (TypeError, ValueError) as e:  # an override the EditorConfig refuses
        raise ConfigError(str(e)) from e
    if paper_editor:
        try:
            params = strategies.paper_editor(params)
        except ValueError as e:
            raise ConfigError(f"--paper_editor: {e}") from None
        spec = dataclasses.replace(spec, strategy="lcwm",
                                   editor_fingerprint=params_fingerprint(params))
    return params, editor_cfg, manifest, spec
