"""Evaluation-configuration files: the colliding configurations `lae select-configs` finds for one
policy and `lae evaluate` replays. The file (JSON, written by `write_configs`, read by
`read_configs`; the shipped one is `lae_jax/assets/eval_configs.json`):

    {"format": "lae_eval_configs/1",
     "count": 2600,                          # len(seeds)
     "seeds": [900000003, ...],              # the configurations, in seed order
     "seed_range_scanned": [start, stop],    # [seed_start, last seed + 1): every seed in it
                                             # not listed had 0 base collisions
     "seed_range_name": "lae_eval",          # lae_jax.seeds: disjoint from every training range
     "policy_fingerprint": "<sha256>",       # lae_jax.policy_artifact.policy_fingerprint
     "env": {... EnvConfig.to_dict() ...},   # the world family (8 drones, 20%, 1500 steps)
     "base_collisions": [1, 3, ...],         # per configuration, as found while selecting
     "behaviour": {"name": ..., "config": ...},  # only when selected for another behaviour
                                             # than collisions (lae_jax.behaviours)
     "numerics": {...}, "created": "...", "git_commit": "...",
     "sha256": "<hex>"}                      # of the rest, canonical JSON: checked on read

A configuration is only meaningful for the policy it was selected for (it is a world where
*that* policy collides), so reading checks the fingerprint.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
from pathlib import Path

from envs import EnvConfig, numerics
from lae_jax.assets import shipped
from lae_jax.errors import ArtifactError
from lae_jax.files import check_fields, read_format, write_atomic
from lae_jax.provenance import git_commit
from lae_jax.seeds import check_eval_seeds, range_of

FORMAT = "lae_eval_configs/1"


def write_configs(path, selection, policy_fingerprint: str, env_cfg, behaviour=None) -> dict:
    """Write a selection (seeds, count, scanned range and base collisions, as in
    `loops.colliding_configs.Selection`) as the JSON above, atomically; returns the dict. A
    selection for a behaviour other than collisions (`lae_jax.behaviours`: configurations in which
    the base policy shows it) records it as "behaviour" {"name", "config"}."""
    doc = {
        "format": FORMAT,
        "count": selection.count,
        "seeds": [int(s) for s in selection.seeds],
        "seed_range_scanned": [int(selection.scanned[0]), int(selection.scanned[1])],
        "seed_range_name": range_of(int(selection.scanned[0])),
        "policy_fingerprint": policy_fingerprint,
        "env": dataclasses.replace(env_cfg, stochastic=False).to_dict(),
        "base_collisions": [int(c) for c in selection.base_collisions],
        "numerics": numerics.info(),  # envs.numerics: portable results match every x86-64 CPU
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
    }
    if behaviour is not None and behaviour.name != "collision":
        doc["behaviour"] = {"name": behaviour.name, "config": behaviour.to_dict()}
    doc["sha256"] = _checksum(doc)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(doc, indent=1) + "\n")
    return doc


def _checksum(doc: dict) -> str:
    """sha256 of the file's content without its own checksum, in a canonical form."""
    body = {k: v for k, v in doc.items() if k not in ("sha256", "path")}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def reseal(path) -> dict:
    """Record the checksum of a file whose content is known good (one written by an older
    lae-jax); returns it."""
    path = Path(path)
    doc = read_format(path, FORMAT, "an evaluation-configuration file")
    doc["sha256"] = _checksum(doc)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def read_configs(path=None, policy_fingerprint: str | None = None) -> dict:
    """The checked JSON of an evaluation-configuration file (default: shipped), with 'path'
    added. Raises `ArtifactError` when it is missing, malformed, outside LAE_EVAL, or (given
    `policy_fingerprint`) selected for another policy."""
    path = Path(path) if path is not None else shipped("eval_configs")
    if path.is_dir():
        raise ArtifactError(f"{path}: is a directory; give the evaluation-configuration file "
                            f"(e.g. {path / 'eval_configs.json'}, which `lae select-configs "
                            f"--out {path / 'eval_configs.json'}` writes)")
    if not path.is_file():
        raise ArtifactError(f"{path}: no evaluation configurations here; create them with "
                            f"`lae select-configs --out {path}` (or `lae pipeline`), or pass "
                            "--configs")
    doc = read_format(path, FORMAT, "an evaluation-configuration file")
    check_fields(doc, path, {"seeds": [int], "count": int, "policy_fingerprint": str,
                             "env": dict, "seed_range_scanned": [int]},
                 optional={"base_collisions": [int], "sha256": str, "behaviour": dict})
    if len(doc["seed_range_scanned"]) != 2:
        raise ArtifactError(f"{path}: field 'seed_range_scanned' must be [start, stop]")
    if len(doc["seeds"]) != doc["count"]:
        raise ArtifactError(f"{path}: count {doc['count']} but {len(doc['seeds'])} seeds")
    try:
        check_eval_seeds(doc["seeds"])
        EnvConfig.from_dict(doc["env"])
    except (TypeError, ValueError) as e:  # a field of the wrong type, or out of range
        raise ArtifactError(f"{path}: {e}") from e
    bc = doc.get("base_collisions")
    if bc is not None and len(bc) != doc["count"]:
        raise ArtifactError(f"{path}: {len(bc)} base_collisions for {doc['count']} seeds")
    if doc.get("sha256") != _checksum(doc):
        why = "has no checksum (written by an older lae-jax?)" if "sha256" not in doc else \
            "is damaged or was edited since it was written (its checksum does not match)"
        raise ArtifactError(f"{path}: {why}; re-create it with `lae select-configs --out FILE`"
                            " or, for the shipped file, reinstall lae-jax")
    if policy_fingerprint is not None and doc["policy_fingerprint"] != policy_fingerprint:
        raise ArtifactError(
            f"{path}: these configurations were selected for policy "
            f"{doc['policy_fingerprint'][:16]}..., not for the policy in use "
            f"({policy_fingerprint[:16]}...); run `lae select-configs --out FILE` for this policy")
    doc["path"] = str(path)
    return doc
