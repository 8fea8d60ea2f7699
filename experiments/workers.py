"""Local worker processes that never outlive their batch, and where they extract FMUs.

Every worker of a local batch runs :func:`init_worker` first:

- it follows the batch's main process: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` (Linux) ends it
  when its parent ends, and a watchdog thread checks every :data:`WATCH_PERIOD_S` seconds
  that the main process still exists (a worker's parent is the forkserver, not the main
  process, and the main may die by ``kill -9``); when it is gone, the worker removes its
  extracted FMUs and exits at once;
- it ignores SIGINT: Ctrl-C reaches the whole process group, and only the main process
  answers it (it ends the workers itself);
- its temporary folder is the batch's own ``<out>/.tmp/<main pid>/``, so an FMU it extracts
  lives under the output folder, never in ``/tmp``.

:func:`clean_stale` removes the ``.tmp/<pid>`` folders of batches that no longer run, at the
start of the next batch on the same output folder.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import sys
import tempfile
import threading
from pathlib import Path

#: Seconds between two checks of the main process by a worker's watchdog.
WATCH_PERIOD_S = 0.5
TMP_NAME = ".tmp"
_PR_SET_PDEATHSIG = 1


def batch_tmp(out: Path, pid: int | None = None) -> Path:
    """``<out>/.tmp/<pid>`` (absolute: an FMU extracted there is loaded by its file URI): the
    temporary folder of the batch whose main process is ``pid``."""
    return Path(out).resolve() / TMP_NAME / str(os.getpid() if pid is None else pid)


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    state = stat[stat.rfind(b")") + 2:][:1]
    return state not in (b"Z", b"X")


def clean_stale(out: Path) -> list[Path]:
    """Remove ``<out>/.tmp/<pid>`` folders whose batch process no longer runs; return them."""
    root = Path(out) / TMP_NAME
    removed = []
    if not root.is_dir():
        return removed
    for d in root.iterdir():
        if d.is_dir() and d.name.isdigit() and int(d.name) != os.getpid() and not process_alive(int(d.name)):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _leave(tmp: str, code: int) -> None:
    shutil.rmtree(tmp, ignore_errors=True)
    os._exit(code)


def _set_parent_death_signal(sig: int) -> None:
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the watchdog alone does the job
        pass


def init_worker(main_pid: int, tmp: str) -> None:
    """Initializer of a local worker process (see the module docstring)."""
    own = os.path.join(os.path.abspath(tmp), f"worker-{os.getpid()}")
    os.makedirs(own, exist_ok=True)
    tempfile.tempdir = own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: _leave(own, 128 + signal.SIGTERM))
    _set_parent_death_signal(signal.SIGTERM)

    def watch() -> None:
        while process_alive(main_pid):
            threading.Event().wait(WATCH_PERIOD_S)
        _leave(own, 1)

    threading.Thread(target=watch, name="batch-watchdog", daemon=True).start()
    if not process_alive(main_pid):   # the main ended before the watchdog started
        _leave(own, 1)
