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
    no longer holds it), and never blocks.

    Leaving, the lock takes away what it made: its lock file, and the directories it created
    for the output that are still empty -- a command refused on its inputs leaves nothing
    behind."""

    def __init__(self, path, command: str = "lae"):
        path = Path(path)
        self.target = path
        self.file = path / LOCK if path.is_dir() or not path.suffix else \
            path.with_name(f".{path.name}{LOCK}")
        self.command = command
        self.stale = ""
        self._fd = None
        self._created: list[Path] = []

    def __enter__(self) -> OutputLock:
        import fcntl

        directory = self.file.parent
        self._created = [d for d in (directory, *directory.parents) if not d.exists()]
        if directory == self.target:
            check_output_dir(self.target)
        else:
            check_output_file(self.target)
        while True:
            fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or \
                    "another process"
                os.close(fd)
                self._remove_created()
                raise ArtifactError(f"{self.target}: {holder} is writing here; wait for it to "
                                    "end or choose another output") from None
            try:  # the file may have been removed by the holder that just left: lock anew
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self.stale = os.pread(fd, 4096, 0).decode(errors="replace").strip()  # a crashed holder
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} (`{self.command}`)".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            try:
                self.file.unlink(missing_ok=True)  # while held: no one else holds this file
            finally:
                os.close(self._fd)  # releases the lock
                self._fd = None
        self._remove_created()

    def _remove_created(self) -> None:
        for d in self._created:  # deepest first; one that holds anything stays
            try:
                d.rmdir()
            except OSError:
                break
        self._created = []
