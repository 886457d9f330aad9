"""The persistent compilation cache of the `lae` command: a second run of a command reads back
the programs the first compiled instead of compiling them again.

    LAE_CACHE_DIR unset     ~/.cache/lae-jax (or $XDG_CACHE_HOME/lae-jax): on by default
    LAE_CACHE_DIR=DIR       the cache lives in DIR
    LAE_CACHE_DIR=off       no cache (also 0, false, no, none)
    JAX_COMPILATION_CACHE_DIR=DIR   JAX's own variable, set by the user: used as it is

Programs are kept under `DIR/<key>/`, `key` a digest of everything that could make a stored
program wrong for this process beyond what JAX's own key holds (the HLO, the compile options,
`XLA_FLAGS`, the jaxlib and platform versions): lae-jax's source files (every `.py` of its
packages), its numerics (portable or native, `ONEDNN_MAX_CPU_ISA`, and in native mode the
CPU's model and flags, for which XLA tunes the code), the cores it may use (XLA splits loops
between them when it compiles) and the Python version. A change of code,
flags or numerics therefore never reads a program compiled before it
(tests/integration/test_compile_cache.py). The `KEEP` most recently used keys are kept, older
ones removed (each holds a few to tens of MB). A cache that cannot be written is one warning,
and the command runs without it.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import warnings
from pathlib import Path

OFF = ("off", "0", "false", "no", "none")
PACKAGES = ("envs", "lae_jax", "loops", "export", "experiments", "lae_cli")
ROOT = Path(__file__).resolve().parents[1]
MIN_COMPILE_SECONDS = "0"  # every program: the many small ones add up to seconds
KEEP = 4  # keys kept: this one and the three used before it


def base_dir() -> Path | None:
    """Where the cache lives (None: off), from LAE_CACHE_DIR."""
    value = os.environ.get("LAE_CACHE_DIR")
    if value is not None and value.strip().lower() in OFF + ("",):
        return None
    if value:
        return Path(value).expanduser()
    home = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(home) / "lae-jax"


def source_digest(root: Path = ROOT, packages: tuple[str, ...] = PACKAGES) -> str:
    """sha256 over the path and bytes of every .py file of lae-jax's packages."""
    h = hashlib.sha256()
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def key(root: Path = ROOT) -> str:
    """The digest that names this process's part of the cache (see the module's docstring)."""
    from envs import numerics

    info = numerics.info()
    parts = [source_digest(root), repr(sorted(info.items())), sys.version,
             os.environ.get("XLA_FLAGS", ""), os.environ.get("ONEDNN_MAX_CPU_ISA", ""),
             os.environ.get("LAE_NUMERICS", ""), str(_cores())]
    if not info["portable"]:  # XLA tunes native code to this CPU: another CPU needs its own
        parts += [platform.processor(), _cpu_model()]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:24]


def _cores() -> int:
    """The cores this process may use: XLA:CPU splits its loops between them when it compiles
    (the results do not depend on it under the portable numerics; the speed does)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            lines = [x for x in f if x.startswith(("model name", "flags"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.machine()


def _prune(base: Path, current: Path) -> None:
    """Remove all but the `KEEP` most recently used keys of `base` (`current` among them)."""
    import shutil

    keys = sorted((d for d in base.iterdir() if d.is_dir() and d != current),
                  key=lambda d: d.stat().st_mtime, reverse=True)
    for old in keys[KEEP - 1:]:
        shutil.rmtree(old, ignore_errors=True)


def enable() -> Path | None:
    """Point JAX's persistent cache at this process's part of the cache (after
    `envs.numerics.pin()`, before the first compilation; the processes it starts inherit it).
    Returns the directory, or None when the cache is off, the user set
    JAX_COMPILATION_CACHE_DIR, or the place cannot be written (one warning)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None  # the user's own cache, as JAX's own variable says
    base = base_dir()
    if base is None:
        return None
    path = base / key()
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".lae-write-check"
        probe.write_bytes(b"")
        probe.unlink()
        os.utime(path)  # most recently used
        _prune(base, path)
    except OSError as e:
        warnings.warn(f"LAE_CACHE_DIR: cannot write {base} ({e.strerror or e}); compiling "
                      "without a cache (LAE_CACHE_DIR=DIR moves it, LAE_CACHE_DIR=off turns it "
                      "off)", RuntimeWarning, stacklevel=2)
        return None
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", MIN_COMPILE_SECONDS)
    import jax  # read its variables at import: set them on a JAX already loaded too

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    return path
