"""The edit spec: what an editor edits, on which policy, saved beside its parameters.

An editor directory (`lae_jax.editor_artifact`) holds `edit_spec.json`:

    {"format": "lae_edit_spec/1",
     "site": {"name": "hidden_1:__call__[0:64]",       # EditorConfig.site (a preset or by name)
              "module": "hidden_1", "method": "__call__", "start": 0, "stop": 64,
              "width": 64},                              # the site output's width
     "trigger": "classifier", "strategy": "lcwm",        # read off the params' keys
     "editor": {... EditorConfig ...},
     "behaviour": {"name": "collision", "config": {}},   # lae_jax.behaviours: the label's axis
     "network": {"name": "mlp", "config": {...}},        # lae_jax.networks.describe
     "policy_fingerprint": "<sha256>",                   # the policy's actor parameters
     "editor_fingerprint": "<sha256>",                   # these editor parameters
     "sha256": "<hex>"}                                  # of the rest, canonical JSON

The editor's manifest records the file's checksum too. `check(spec, net, actor, ...)` is what a
loader runs before it uses an editor on a policy: the network and its site (it exists, is one
call, gives one latent per drone, has the width the editor was fitted on), then the
fingerprints; each mismatch is one line (`ArtifactError`). An editor saved before specs existed
has none; `from_manifest` gives the spec its manifest implies (a preset of the shipped
network, collisions).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

from lae_jax import behaviours, networks, sites, strategies, triggers
from lae_jax.errors import ArtifactError
from lae_jax.files import read_format
from lae_jax.run_artifact import params_fingerprint

FORMAT = "lae_edit_spec/1"
FILE = "edit_spec.json"


@dataclasses.dataclass(frozen=True)
class EditSpec:
    site: dict  # name, module, method, start, stop, width
    trigger: str
    strategy: str
    editor: dict  # EditorConfig fields
    behaviour: dict  # {'name', 'config'}
    network: dict | None  # {'name', 'config'}; None: a network nobody registered
    policy_fingerprint: str
    editor_fingerprint: str

    @property
    def site_spec(self) -> sites.Site:
        s = self.site
        return sites.Site(s["module"], s["method"], int(s["start"]), int(s["stop"]))

    def behaviour_obj(self):
        return behaviours.from_dict(self.behaviour)

    def to_dict(self) -> dict:
        return {"format": FORMAT, **dataclasses.asdict(self)}


def make(params: dict, editor_cfg, width: int, policy_fingerprint: str, net=None,
         behaviour=None) -> EditSpec:
    """The spec of editor `params` with settings `editor_cfg` at a site whose output has
    `width` values, fitted on the latents of policy `policy_fingerprint` of network `net`
    (default: the shipped one) for `behaviour` (default: collisions)."""
    from lae_jax.policy import Actor

    site = editor_cfg.site_spec.with_width(width)
    net = Actor() if net is None else net
    try:
        name, config = networks.describe(net)
        network = {"name": name, "config": config}
    except ValueError:
        network = None
    return EditSpec(
        site={"name": editor_cfg.site, "module": site.module, "method": site.method,
              "start": site.start, "stop": site.stop, "width": int(width)},
        trigger=triggers.name_of(params), strategy=strategies.name_of(params),
        editor=editor_cfg.to_dict(),
        behaviour=behaviours.describe(behaviours.DEFAULT if behaviour is None else behaviour),
        network=network, policy_fingerprint=policy_fingerprint,
        editor_fingerprint=params_fingerprint(params))


def _checksum(doc: dict) -> str:
    body = {k: v for k, v in doc.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def write(run_dir, spec: EditSpec) -> Path:
    """Write `run_dir/edit_spec.json` (atomically, with its checksum)."""
    doc = spec.to_dict()
    doc["sha256"] = _checksum(doc)
    path = Path(run_dir) / FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(FILE + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


def read(run_dir) -> EditSpec | None:
    """The spec in `run_dir` (None if it has none); `ArtifactError` if it is damaged."""
    path = Path(run_dir) / FILE
    if not path.is_file():
        return None
    doc = read_format(path, FORMAT, "an edit spec")
    if doc.get("sha256") != _checksum(doc):
        raise ArtifactError(f"{path}: damaged or edited since it was written (its checksum "
                            "does not match); refit the editor with lae pipeline")
    fields = {f.name for f in dataclasses.fields(EditSpec)}
    missing = fields - set(doc)
    if missing:
        raise ArtifactError(f"{path}: missing field(s) {sorted(missing)}")
    return EditSpec(**{k: doc[k] for k in fields})


def from_manifest(params: dict, manifest: dict) -> EditSpec:
    """The spec an editor saved before specs implies: its preset site on the shipped network
    (default `PolicyConfig`), collisions, the policy fingerprint its manifest records."""
    from lae_jax.editor import EditorConfig

    cfg = manifest["config"]
    editor_cfg = EditorConfig(**cfg["editor"])
    return make(params, editor_cfg, 30, cfg.get("policy_fingerprint"), None, None)


def check(spec: EditSpec, net, actor, policy_fingerprint: str | None, params: dict | None,
          where: str = "") -> None:
    """Raise `ArtifactError` (one line, starting with `where`) unless the editor of `spec`
    fits policy `actor` of network `net`: same network, the site exists there with the width
    the editor was fitted on, the policy's fingerprint (given) is the spec's, and `params`
    (given) are the spec's editor."""
    head = f"{where}: " if where else ""
    if spec.network is not None:
        try:
            name = networks.describe(net)[0]
        except ValueError:
            name = type(net).__name__
        if name != spec.network["name"]:
            raise ArtifactError(
                f"{head}this editor edits a policy of network {spec.network['name']!r} at "
                f"{sites.Site(spec.site['module'], spec.site['method'])}, not one of network "
                f"{name!r}")
    try:
        sites.check(net, actor, networks.obs_dim(net), spec.site_spec,
                    width=int(spec.site["width"]))
    except sites.SiteError as e:
        raise ArtifactError(f"{head}{e}") from None
    if policy_fingerprint is not None and spec.policy_fingerprint != policy_fingerprint:
        raise ArtifactError(f"{head}this editor was fitted on the latents of policy "
                            f"{spec.policy_fingerprint!r}, not of the policy in use "
                            f"({policy_fingerprint!r})")
    if params is not None and params_fingerprint(params) != spec.editor_fingerprint:
        raise ArtifactError(f"{head}the editor's parameters are not the ones its edit spec "
                            "names (editor_fingerprint differs)")
