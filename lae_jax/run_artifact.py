"""Run directories: `manifest.json` plus Orbax parameter checkpoints.

    write_manifest(run_dir, "policy", config, metrics)     # after save_params(run_dir, params)
    m = read_manifest(run_dir)
    check_manifest(m, "policy", expected_config)           # ArtifactError naming the mismatch
    params = load_params(run_dir, like=template)

Every artifact of the project (policies, editors, checkpoints, latent datasets) is such a
directory. The manifest says how the artifact was produced (config, package versions, git
commit, time), carries the fingerprint of its parameters, and records the sha256 of every data
file (`DATA`: the parameters, a checkpoint's state and host file, a dataset's shards, an
editor's edit spec) and of
itself. `read_manifest` checks the manifest's own checksum and `verify_files` the data files',
and every loader calls both before it reads a byte: a damaged download or disk, or a file
edited by hand, is an `ArtifactError` naming the file, never a wrong result. Manifests are
written last and atomically, so a killed writer leaves no artifact that looks complete.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from lae_jax.errors import ArtifactError, WriteError
from lae_jax.files import check_fields, read_json, write_atomic
from lae_jax.provenance import git_commit, package_versions

MANIFEST = "manifest.json"
PARAMS_DIR = "params"
# The data files a manifest's checksums cover (directories: every file below them).
DATA = (PARAMS_DIR, "state", "host.json", "shard_*.npz", "metrics.jsonl",
        "edit_spec.json")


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


# ---- checksums ----------------------------------------------------------------------------
def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def data_files(run_dir) -> dict[str, str]:
    """{path relative to run_dir: sha256} of the data files (`DATA`) in run_dir."""
    run_dir = Path(run_dir)
    out = {}
    for pattern in DATA:
        for p in sorted(run_dir.glob(pattern)):
            for f in (sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]):
                out[f.relative_to(run_dir).as_posix()] = file_sha256(f)
    return out


def _manifest_text(manifest: dict) -> str:
    return json.dumps(manifest, indent=2, sort_keys=True) + "\n"


def _seal(manifest: dict) -> dict:
    body = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
    return {**body, "manifest_sha256": hashlib.sha256(_manifest_text(body).encode()).hexdigest()}


def _fix(manifest: dict) -> str:
    return {"policy": "re-run the command that wrote it (lae train-policy, lae pick-checkpoint) "
                      "or, for the shipped policy, reinstall lae-jax",
            "lae_editor": "refit it with lae pipeline or, for the shipped editor, reinstall "
                          "lae-jax",
            "latent_dataset": "re-run the collection (lae pipeline)",
            "ppo-checkpoint": "delete this checkpoint directory; --resume then starts from the "
                              "one before"}.get(manifest.get("kind"), "re-create the artifact")


def verify_files(run_dir, manifest: dict) -> None:
    """Raise `ArtifactError` naming the first data file that is missing or whose sha256 differs
    from the manifest's record."""
    run_dir = Path(run_dir)
    recorded = manifest.get("files")
    if not isinstance(recorded, dict):
        raise ArtifactError(f"{run_dir / MANIFEST}: no file checksums (written by an older "
                            f"lae-jax?); {_fix(manifest)}")
    for rel, digest in sorted(recorded.items()):
        f = run_dir / rel
        if not f.is_file():
            raise ArtifactError(f"{f}: missing from the artifact; {_fix(manifest)}")
        if file_sha256(f) != digest:
            raise ArtifactError(f"{f}: damaged or changed since it was written (its sha256 "
                                f"differs from the manifest's record); {_fix(manifest)}")


# ---- manifests ----------------------------------------------------------------------------
def write_manifest(run_dir, kind: str, config: dict, metrics: dict,
                   extra: dict | None = None) -> dict:
    """Write `run_dir/manifest.json` (last, atomically) and return it. The params fingerprint
    is that of the parameters saved in `run_dir` (None if `save_params` has not been called
    there); the checksums cover the data files there now (`DATA`)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = None
    if (run_dir / PARAMS_DIR).exists():
        fingerprint = params_fingerprint(load_params(run_dir, verify=False))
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
    manifest["files"] = data_files(run_dir)
    manifest = _seal(manifest)
    write_atomic(run_dir / MANIFEST, _manifest_text(manifest))  # a killed writer leaves none
    return manifest


def reseal(run_dir) -> dict:
    """Re-record the checksums of an artifact whose files are known good (shipping one made by
    an older lae-jax); returns the manifest."""
    path = Path(run_dir) / MANIFEST
    manifest = {k: v for k, v in check_fields(read_json(path, "a run's manifest"), path,
                                              {}).items()
                if k not in ("files", "manifest_sha256")}
    manifest = _seal({**manifest, "files": data_files(run_dir)})
    path.write_text(_manifest_text(manifest))
    return manifest


def read_manifest(run_dir) -> dict:
    path = Path(run_dir) / MANIFEST
    if not path.is_file():
        raise ArtifactError(f"{path}: no manifest (is {run_dir} a run directory?)")
    manifest = check_fields(read_json(path, "a run's manifest"), path,
                            {"kind": str, "config": dict},
                            optional={"manifest_sha256": str, "files": dict, "metrics": dict})
    if "manifest_sha256" not in manifest:
        raise ArtifactError(f"{path}: no checksum (written by an older lae-jax?); "
                            f"{_fix(manifest)}")
    if _seal(manifest)["manifest_sha256"] != manifest["manifest_sha256"]:
        raise ArtifactError(f"{path}: damaged or edited since it was written (its checksum "
                            f"does not match); {_fix(manifest)}")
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
    try:
        ckpt.save(path, params, force=True)
        ckpt.wait_until_finished()
    except Exception as e:  # noqa: BLE001 - Orbax/TensorStore raise many kinds on a full disk
        remove_orbax_temporaries(path.parent)
        raise WriteError(path, e) from e
    finally:
        ckpt.close()
    return path


def remove_orbax_temporaries(directory) -> None:
    """Delete what an interrupted or failed Orbax save left in `directory` (its
    `*.orbax-checkpoint-tmp*` folders: never complete, never read)."""
    for p in Path(directory).glob("*.orbax-checkpoint-tmp*"):
        shutil.rmtree(p, ignore_errors=True)


def load_params(run_dir, like: Any = None, verify: bool = True) -> Any:
    """Load `run_dir/params`, after checking the manifest and the files' checksums (`verify`;
    off only while the manifest is being written). With `like` (a pytree of arrays or
    ShapeDtypeStructs), the result has its structure and a mismatch in structure, shape or
    dtype raises `ArtifactError`."""
    path = (Path(run_dir) / PARAMS_DIR).resolve()
    if not path.exists():
        raise ArtifactError(f"{path}: no saved parameters")
    if verify:
        verify_files(run_dir, read_manifest(run_dir))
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
    except ArtifactError:
        raise
    except Exception as e:  # noqa: BLE001 - Orbax/TensorStore raise many kinds on bad data
        raise ArtifactError(f"{path}: the parameters cannot be read ({type(e).__name__}: "
                            f"{str(e).splitlines()[0][:200]})") from e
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
            x64 = " (JAX_ENABLE_X64 is on: lae-jax computes in float32; unset it)" if \
                jax.config.jax_enable_x64 and wd.itemsize == 8 else ""
            raise ArtifactError(f"{path}: parameter {k} has dtype {np.dtype(sd)}, expected "
                                f"{wd}{x64}")
