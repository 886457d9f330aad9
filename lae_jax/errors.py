"""The two errors every artifact reader and output writer raises, each naming its file."""

from __future__ import annotations

from pathlib import Path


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
