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
import importlib.metadata
import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import jax
import numpy as np

MANIFEST = "manifest.json"
PARAMS_DIR = "params"
# The data files a manifest's checksums cover (directories: every file below them).
DATA = (PARAMS_DIR, "state", "host.json", "shard_*.npz", "metrics.jsonl",
        "edit_spec.json")
_PACKAGES = ("lae-jax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy")


class ArtifactError(ValueError):
    """A run directory that is missing, malformed, or does not match what the caller expects."""


class WriteError(OSError):
    """An output that could not be written (a full disk, a file-size limit, a read-only path):
    the message names the path; nothing half-written is left under its name."""

    def __init__(self, path, cause: BaseException):
        why = getattr(cause, "strerror", None) or str(cause).splitlines()[0][:160] or \
            type(cause).__name__
        super().__init__(getattr(cause, "errno", None), f"{path}: cannot write ({why})")
        self.path = Path(path)

    def __str__(self) -> str:
        return self.strerror


def write_atomic(path, text: str) -> Path:
    """Write `text` to `path` through a temporary file renamed into place: a reader sees the old
    file or the whole new one, and a failed write leaves no temporary behind (`WriteError`)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise WriteError(path, e) from e
    return path


def read_format(path, fmt: str, what: str) -> dict:
    """The JSON document at `path`, which must be an object whose `format` is `fmt`; anything
    else is one `ArtifactError` naming the file as `what` it should have been."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ArtifactError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        got = doc.get("format") if isinstance(doc, dict) else None
        raise ArtifactError(f"{path}: not {what} (format {got!r}, expected {fmt!r})")
    return doc


def check_room(directory, nbytes: int) -> None:
    """Before a write of about `nbytes` into `directory` by a library that does not fail
    cleanly (Orbax's checkpoint writers leave threads printing tracebacks): write that much to
    a probe file and remove it. A full disk or a file-size limit is one `WriteError` naming the
    directory, before the real write begins."""
    directory = Path(directory)
    probe = directory / ".lae-room-probe"
    block = b"\0" * (1 << 20)
    try:
        with open(probe, "wb") as f:
            left = int(nbytes)
            while left > 0:
                left -= f.write(block[: min(left, len(block))])
    except OSError as e:
        raise WriteError(directory, e) from e
    finally:
        probe.unlink(missing_ok=True)


def save_arrays(path, **arrays) -> Path:
    """`np.savez(path, **arrays)` through a temporary file renamed into place (as
    `write_atomic`): a reader sees the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise WriteError(path, e) from e
    return path


def save_figure(fig, path, **savefig_kw) -> Path:
    """`fig.savefig(path)` through a temporary file renamed into place, then the figure closed:
    a full disk or a read-only place is one `WriteError` naming `path`, with nothing left."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **savefig_kw)
        os.replace(tmp, path)
    except (OSError, ValueError) as e:  # PIL reports a short write as either
        tmp.unlink(missing_ok=True)
        if isinstance(e, ValueError) and "format" in str(e):
            raise
        raise WriteError(path, e) from e
    finally:
        fig.clf()
        try:
            import matplotlib.pyplot as plt

            plt.close(fig)
        except Exception:  # noqa: BLE001 - a figure made without pyplot
            pass
    return path


# ---- one writer per output --------------------------------------------------------------------
LOCK = ".lae-lock"


class OutputLock:
    """An exclusive lock on an output (a directory, or a file beside which the lock lives),
    held while a command writes it: a second writer is refused with one line naming the one
    that holds it. `fcntl.flock` on a lock file: the system releases it when its process ends,
    killed or not, so a lock left by a crash is stale, detectably (the file names a process that
    no longer holds it), and never blocks."""

    def __init__(self, path, command: str = "lae"):
        path = Path(path)
        self.target = path
        self.file = path / LOCK if path.is_dir() or not path.suffix else \
            path.with_name(f".{path.name}{LOCK}")
        self.command = command
        self._fd = None

    def __enter__(self) -> OutputLock:
        import fcntl

        if self.file.parent == self.target:
            check_output_dir(self.target)
        else:
            check_output_file(self.target)
        fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise ArtifactError(f"{self.target}: {holder} is writing here; wait for it to end or "
                                "choose another output") from None
        self.stale = os.pread(fd, 4096, 0).decode(errors="replace").strip()  # a crashed holder
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} (`{self.command}`)".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            finally:
                os.close(self._fd)  # releases the lock
                self._fd = None


# ---- Ctrl-C -------------------------------------------------------------------------------
_INTERRUPTED: list[bool] = [False]


class Interruptible:
    """While `lae` runs a command: a Ctrl-C is remembered as well as raised. JAX's compile path
    catches bare exceptions around calls into XLA, so a KeyboardInterrupt that lands just after
    a long compile can be swallowed there; the long loops (`check_interrupt`: every batch of
    worlds, training chunk and fitting epoch) raise it again, so the run still stops at the next
    unit of work, with what it saved whole. Main thread only; elsewhere it does nothing."""

    def __enter__(self):
        import signal
        import threading

        _INTERRUPTED[0] = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            def on_sigint(signum, frame):
                _INTERRUPTED[0] = True
                raise KeyboardInterrupt
            self._previous = signal.signal(signal.SIGINT, on_sigint)
        return self

    def __exit__(self, *exc) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        _INTERRUPTED[0] = False


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if a Ctrl-C came while `Interruptible` was on (see there)."""
    if _INTERRUPTED[0]:
        raise KeyboardInterrupt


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


# ---- output directories -------------------------------------------------------------------
def check_output_dir(path, need_bytes: int = 0) -> Path:
    """Before long work: create `path` if needed, check that a file can be written there and,
    with `need_bytes`, that the disk has that much free. Raises `ArtifactError` naming it."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".lae-write-check"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ArtifactError(f"{path}: cannot write here ({e.strerror or e}); choose another "
                            "output directory") from e
    free = shutil.disk_usage(path).free
    if need_bytes and free < need_bytes:
        raise ArtifactError(f"{path}: {free / 1e9:.2f} GB free, the run needs about "
                            f"{need_bytes / 1e9:.2f} GB; free some space or choose another "
                            "output directory")
    return path


def check_output_file(path) -> Path:
    """Before long work: `path` must be a file that can be written (not an existing directory,
    its directory writable). Raises `ArtifactError` naming it."""
    path = Path(path)
    if path.is_dir():
        raise ArtifactError(f"{path}: is a directory; give the file to write (e.g. "
                            f"{path / 'configs.json'})")
    check_output_dir(path.parent)
    if path.exists() and not os.access(path, os.W_OK):
        raise ArtifactError(f"{path}: cannot write here (read-only); choose another file")
    return path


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
    manifest = {k: v for k, v in json.loads(path.read_text()).items()
                if k not in ("files", "manifest_sha256")}
    manifest = _seal({**manifest, "files": data_files(run_dir)})
    path.write_text(_manifest_text(manifest))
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
            raise ArtifactError(f"{path}: parameter {k} has dtype {np.dtype(sd)}, expected {wd}")
