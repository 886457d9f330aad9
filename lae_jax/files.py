"""Outputs written whole or not at all, and checked before long work begins.

    write_atomic(path, text)          # a reader sees the old file or the whole new one
    save_arrays(path, x=x, y=y)       # np.savez, the same way
    check_output_dir(out, need_bytes) # before long work: writable, room enough
    doc = read_format(path, "lae-eval-configs", "an evaluation-configuration file")

A write that fails (a full disk, a file-size limit, a read-only place) is one `WriteError`
naming the path, with nothing half-written left under its name; a place that cannot be written
is an `ArtifactError` naming it before any work.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from lae_jax.errors import ArtifactError, WriteError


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
