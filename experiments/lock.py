"""One writer per experiment folder: an advisory lock file ``<folder>/.lock``.

A batch takes the lock of every experiment folder it writes before it computes anything and
holds it to the end. The lock is ``flock`` on the open file, so the kernel releases it when
the holder ends in any way (``kill -9`` included): a stale file never blocks a later batch.
The file holds the holder's pid, which the refusal names.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = ".lock"


class FolderLocked(RuntimeError):
    """Another process holds the lock of an experiment folder (the message names its pid)."""


class FolderLock:
    """Exclusive, non-blocking lock of ``folder`` (created if needed); use as a context
    manager or call :meth:`acquire` / :meth:`release`."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> "FolderLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderLocked(
                f"{self.folder}: another run (pid {holder}) is writing these results "
                f"(lock file {self.path}); allowed: wait until it has finished, or give another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.ftruncate(fd, 0)
            finally:
                os.close(fd)   # closing the descriptor releases the flock

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
