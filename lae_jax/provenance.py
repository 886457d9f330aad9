"""What a run was made with: package versions and the git commit, for manifests and reports."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
from pathlib import Path

_PACKAGES = ("lae-jax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy")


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
