"""What a run prints goes into its record, not onto the terminal of the batch.

Solvers print from C and C++ (CasADi's ``qpsol`` matrix dumps, OSQP banners) straight to file
descriptors 1 and 2, past ``sys.stdout``. :func:`captured_output` points both descriptors at a
temporary file for the duration of one run and hands back what was written, so the batch's
terminal shows only its progress bar and summary, and each run's output is kept with its result
(``runs/<key>/output.log``, and the first part in ``result.json``).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
import threading
from typing import Iterator

#: Characters of a run's output kept in result.json (the whole text is in output.log).
RECORD_CHARS = 20_000
#: File descriptors belong to the process: one capture at a time (threads of a Dask worker).
_FD_LOCK = threading.Lock()


def _flush_all() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    try:
        ctypes.CDLL(None).fflush(None)  # C stdio buffers (C++ iostreams are synced with them)
    except (OSError, AttributeError):
        pass


class Captured:
    """The text written to fds 1 and 2 inside :func:`captured_output` (set when it exits)."""

    text: str = ""


@contextlib.contextmanager
def captured_output() -> Iterator[Captured]:
    """Redirect file descriptors 1 and 2 (and so ``sys.stdout``/``sys.stderr``) into a
    temporary file while the block runs; the result's ``text`` holds what was written.

    The descriptors are shared by every thread of the process: while another thread holds the
    capture (two runs at once in one Dask worker), the block runs without its own capture and
    ``text`` says so (what it prints meanwhile lands in the holder's record)."""
    result = Captured()
    if not _FD_LOCK.acquire(blocking=False):
        result.text = "[output not captured: another run of this process was being captured]\n"
        yield result
        return
    try:
        with _redirected(result):
            yield result
    finally:
        _FD_LOCK.release()


@contextlib.contextmanager
def _redirected(result: Captured) -> Iterator[None]:
    _flush_all()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as sink:
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield
        finally:
            _flush_all()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            result.text = sink.read().decode("utf-8", errors="replace")


def record_text(text: str, limit: int = RECORD_CHARS) -> str:
    """``text`` shortened for result.json: its head and tail around a note of what was cut."""
    if len(text) <= limit:
        return text
    half = limit // 2
    return f"{text[:half]}\n[... {len(text) - 2 * half} characters cut; see output.log ...]\n{text[-half:]}"
