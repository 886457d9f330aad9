"""Outputs written whole or not at all and checked before long work begins; the one reader of
the JSON files the tool is handed.

    write_atomic(path, text)          # a reader sees the old file or the whole new one
    save_arrays(path, x=x, y=y)       # np.savez, the same way
    check_output_dir(out, need_bytes) # before long work: writable, room enough
    doc = read_json(path, "a policy's manifest")  # any JSON file the tool is handed
    doc = read_format(path, "lae-eval-configs", "an evaluation-configuration file")
    check_fields(doc, path, {"seeds": [int], "count": int}, optional={"env": dict})

A write that fails (a full disk, a file-size limit, a read-only place) is one `WriteError`
naming the path, with nothing half-written left under its name; a place that cannot be written
is an `ArtifactError` naming it before any work. A file read that is damaged in any way
(unreadable bytes, bad syntax, a field of the wrong type) is one `ArtifactError` naming the file
and what is wrong.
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


def _read_text(path: Path, what: str) -> str:
    """The UTF-8 text of `path`; missing, a directory, unreadable or not UTF-8 is one
    `ArtifactError` naming it."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ArtifactError(f"{path}: no such file (expected {what})") from None
    except IsADirectoryError:
        raise ArtifactError(f"{path}: is a directory, not {what}") from None
    except OSError as e:
        raise ArtifactError(f"{path}: cannot be read ({e.strerror or e})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise ArtifactError(f"{path}: damaged (byte {e.start}, line {line}, is not UTF-8 text); "
                            f"{what} is JSON text") from None


def read_json(path, what: str = "a JSON file"):
    """The JSON document at `path`: the one reader of every file the tool is handed (manifests,
    configs, evaluation configurations, edit specs, `--config`, `--against`). Whatever can be
    wrong with the file itself -- missing, a directory, unreadable, bytes that are not UTF-8,
    bad syntax -- is one `ArtifactError` naming it and what is wrong."""
    path = Path(path)
    text = _read_text(path, what)  # an ArtifactError is a ValueError: read outside the try
    try:
        return json.loads(text, parse_constant=_no_constant)
    except ValueError as e:  # json.JSONDecodeError, or a constant JSON does not have
        raise ArtifactError(f"{path}: not valid JSON ({e}); expected {what}") from None


def read_json_lines(path, what: str = "a JSON-lines file") -> list[tuple[str, dict]]:
    """The (line, object) pairs of a JSON-lines file (one object per line, blank lines
    skipped), each line read as `read_json` reads a file: any damage is one `ArtifactError`
    naming the file and the line."""
    path = Path(path)
    out = []
    for i, line in enumerate(_read_text(path, what).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line, parse_constant=_no_constant)
        except ValueError as e:
            raise ArtifactError(f"{path}: line {i} is not valid JSON ({e}); expected "
                                f"{what}") from None
        out.append((line, check_fields(row, f"{path}: line {i}", {})))
    return out


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
               dict: "an object", list: "a list"}


def _is(value, kind) -> bool:
    if isinstance(kind, list):  # [T]: a list of T
        return isinstance(value, list) and all(_is(v, kind[0]) for v in value)
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, kind)


def _name(kind) -> str:
    if isinstance(kind, list):
        return "a list of " + {int: "integers", float: "numbers", str: "strings",
                               dict: "objects"}.get(kind[0], _name(kind[0]))
    return _TYPE_NAMES.get(kind, kind.__name__)


def check_fields(doc, path, required: dict, optional: dict | None = None) -> dict:
    """`doc` (read by `read_json`) must be an object whose fields `required` are all there and,
    like those of `optional` that are, of the type given: `int`, `float` (any number), `str`,
    `bool`, `dict`, `list` or `[T]` (a list of T). Otherwise one `ArtifactError` naming the file
    and the field. Returns `doc`."""
    if not isinstance(doc, dict):
        raise ArtifactError(f"{path}: expected a JSON object, got {_name(type(doc))}")
    for field, kind in {**required, **(optional or {})}.items():
        if field not in doc:
            if field in required:
                raise ArtifactError(f"{path}: missing field '{field}'")
            continue
        if not _is(doc[field], kind):
            got = json.dumps(doc[field])
            got = got if len(got) <= 40 else got[:37] + "..."
            raise ArtifactError(f"{path}: field '{field}' must be {_name(kind)}, got {got}")
    return doc


def read_format(path, fmt: str, what: str) -> dict:
    """The JSON document at `path` (`read_json`), which must be an object whose `format` is
    `fmt`; anything else is one `ArtifactError` naming the file as `what` it should have been."""
    doc = check_fields(read_json(path, what), path, {})
    if doc.get("format") != fmt:
        raise ArtifactError(f"{path}: not {what} (format {doc.get('format')!r}, expected "
                            f"{fmt!r})")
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
