"""Run directories: `manifest.json` plus Orbax parameter checkpoints.

    write_manifest(run_dir, "policy", config, metrics)     # after save_params(run_dir, params)
    m = read_manifest(run_dir)
    check_manifest(m, "policy", expected_config)           # ArtifactError naming the mismatch
    params = load_params(run_dir, like=template)

Every artifact of the project (policies, classifiers, editors) is such a directory. The manifest
says how the artifact was produced (config, package versions, git commit, time) and carries the
fingerprint of its parameters, so a loader can tell a stale or foreign file from the right one.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib.metadata
import json
import os
import subprocess
from pathlib import Path
from typing import Any

import jax
import numpy as np

MANIFEST = "manifest.json"
PARAMS_DIR = "params"
_PACKAGES = ("lae-jax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy")


class ArtifactError(ValueError):
    """A run directory that is missing, malformed, or does not match what the caller expects."""


# ---- fingerprints -------------------------------------------------------------------------
def params_fingerprint(tree: Any) -> str:
    """sha256 (hex) over every leaf in tree-path order: the path string, dtype, shape, bytes."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(jax.tree_util.keystr(path).encode())
        h.update(str(a.dtype).encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


# ---- provenance ---------------------------------------------------------------------------
def package_versions() -> dict[str, str]:
    out = {}
    for p in _PACKAGES:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


def git_commit(path: str | os.PathLike | None = None) -> str:
    """HEAD of the repository holding `path` (default: this file), '+dirty' if modified, or
    'unknown' outside a git checkout."""
    cwd = Path(path or __file__).resolve()
    cwd = cwd if cwd.is_dir() else cwd.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"


def _jsonable(x: Any) -> Any:
    """Tuples to lists, numpy/JAX scalars to Python numbers, recursively."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.ndarray, jax.Array)):
        return _jsonable(np.asarray(x).tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


# ---- manifests ----------------------------------------------------------------------------
def write_manifest(run_dir, kind: str, config: dict, metrics: dict,
                   extra: dict | None = None) -> dict:
    """Write `run_dir/manifest.json` and return it. The params fingerprint is that of the
    parameters saved in `run_dir` (None if `save_params` has not been called there)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = None
    if (run_dir / PARAMS_DIR).exists():
        fingerprint = params_fingerprint(load_params(run_dir))
    manifest = {
        "kind": kind,
        "config": _jsonable(config),
        "versions": package_versions(),
        "git_commit": git_commit(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "metrics": _jsonable(metrics),
        "params_fingerprint": fingerprint,
    }
    if extra:
        manifest.update(_jsonable(extra))
    tmp = run_dir / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, run_dir / MANIFEST)  # atomic: a killed writer never leaves half a manifest
    return manifest


def read_manifest(run_dir) -> dict:
    path = Path(run_dir) / MANIFEST
    if not path.is_file():
        raise ArtifactError(f"{path}: no manifest (is {run_dir} a run directory?)")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{path}: not valid JSON ({e})") from e
    for field in ("kind", "config"):
        if field not in manifest:
            raise ArtifactError(f"{path}: manifest has no '{field}' field")
    return manifest


def _diff(expected: Any, got: Any, prefix: str) -> list[str]:
    """Dotted names of the fields where `got` differs from `expected` (only expected keys)."""
    if isinstance(expected, dict):
        if not isinstance(got, dict):
            return [prefix or "config"]
        out = []
        for k in sorted(expected):
            name = f"{prefix}.{k}" if prefix else str(k)
            if k not in got:
                out.append(f"{name} (missing)")
            else:
                out += _diff(expected[k], got[k], name)
        return out
    return [] if expected == got else [prefix]


def check_manifest(manifest: dict, kind: str, expected_config: dict) -> None:
    """Raise `ArtifactError` naming the first mismatching field (kind, or a dotted config field
    with both values) if `manifest` is not a `kind` artifact made with `expected_config`. Only
    the fields of `expected_config` are compared."""
    if manifest.get("kind") != kind:
        raise ArtifactError(f"artifact kind: expected '{kind}', got '{manifest.get('kind')}'")
    expected = _jsonable(expected_config)
    got = manifest.get("config", {})
    bad = _diff(expected, got, "")
    if bad:
        name = bad[0].removesuffix(" (missing)")
        e, g = expected, got
        for part in name.split("."):
            e = e.get(part) if isinstance(e, dict) else None
            g = g.get(part) if isinstance(g, dict) else None
        more = f" (and {len(bad) - 1} more: {', '.join(bad[1:4])})" if len(bad) > 1 else ""
        raise ArtifactError(f"config field '{name}': expected {e!r}, artifact has {g!r}{more}")


# ---- parameters ---------------------------------------------------------------------------
def _checkpointer():
    import orbax.checkpoint as ocp  # deferred: importing orbax is slow

    return ocp.StandardCheckpointer()


def save_params(run_dir, params: Any) -> Path:
    """Save a parameter pytree to `run_dir/params` with Orbax (overwrites). Returns the path."""
    path = (Path(run_dir) / PARAMS_DIR).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    ckpt = _checkpointer()
    params = jax.tree_util.tree_map(np.asarray, params)
    ckpt.save(path, params, force=True)
    ckpt.wait_until_finished()
    ckpt.close()
    return path


def load_params(run_dir, like: Any = None) -> Any:
    """Load `run_dir/params`. With `like` (a pytree of arrays or ShapeDtypeStructs), the result
    has its structure and a mismatch in structure, shape or dtype raises `ArtifactError`."""
    path = (Path(run_dir) / PARAMS_DIR).resolve()
    if not path.exists():
        raise ArtifactError(f"{path}: no saved parameters")
    ckpt = _checkpointer()
    try:
        if like is None:
            restored = ckpt.restore(path)
        else:
            _check_like(ckpt, path, like)
            target = jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype)
                if not isinstance(x, jax.ShapeDtypeStruct) else x, like)
            restored = ckpt.restore(path, target)
    finally:
        ckpt.close()
    return jax.tree_util.tree_map(np.asarray, restored)


def _check_like(ckpt, path: Path, like: Any) -> None:
    """Compare the saved tree's paths, shapes and dtypes with `like`; raise naming the first."""
    meta = ckpt.metadata(path)
    meta = getattr(meta, "item_metadata", meta)
    meta = getattr(meta, "tree", meta)
    saved = {jax.tree_util.keystr(p): m for p, m in
             jax.tree_util.tree_flatten_with_path(meta, is_leaf=lambda x: hasattr(x, "shape"))[0]}
    want = {jax.tree_util.keystr(p): x for p, x in jax.tree_util.tree_flatten_with_path(like)[0]}
    for k in sorted(set(want) | set(saved)):
        if k not in saved:
            raise ArtifactError(f"{path}: parameter {k} expected but not in the checkpoint")
        if k not in want:
            raise ArtifactError(f"{path}: checkpoint has parameter {k} the caller does not expect")
        ws, ss = tuple(np.shape(want[k])), tuple(saved[k].shape)
        if ws != ss:
            raise ArtifactError(f"{path}: parameter {k} has shape {ss}, expected {ws}")
        wd = np.dtype(want[k].dtype)
        sd = getattr(saved[k], "dtype", None)
        if sd is not None and np.dtype(sd) != wd:
            raise ArtifactError(f"{path}: parameter {k} has dtype {np.dtype(sd)}, expected {wd}")
