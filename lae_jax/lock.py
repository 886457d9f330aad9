"""One writer per output: an exclusive lock held while a command writes it."""

from __future__ import annotations

import os
from pathlib import Path

from lae_jax.errors import ArtifactError
from lae_jax.files import check_output_dir, check_output_file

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
