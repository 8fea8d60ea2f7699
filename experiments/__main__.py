"""``python -m experiments``: see :mod:`experiments.cli`."""

import multiprocessing.util
import os
import signal
import sys
import threading

from experiments.cli import EXIT_INTERRUPTED, main

#: After an interrupt, how long the interpreter may take to exit [s] before it is ended at once.
INTERRUPTED_EXIT_S = 10.0

def _leave_interrupted(code: int) -> None:
    """End an interrupted batch now, without the interpreter's exit hooks.

    The workers were ended and the finished runs are on disk. The exit hooks would join the
    process pool's manager thread, which waits forever when a worker was ended in the middle
    of writing a result to the pool's pipe (the thread then blocks reading the rest of that
    message; measured: 1 exit in 7 hung). So the exit runs only what must happen — the flush
    of the output and multiprocessing's finalizers of priority ≥ 0, which unlink the pool's
    semaphores (else the resource tracker warns of leaked ones) and delete the extracted FMUs —
    and leaves through ``os._exit``. A second Ctrl-C meanwhile is ignored, and a daemon timer
    ends the process should a finalizer itself hang."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    timer = threading.Timer(INTERRUPTED_EXIT_S, os._exit, args=(code,))
    timer.daemon = True
    timer.start()
    sys.stdout.flush()
    sys.stderr.flush()
    multiprocessing.util._run_finalizers(0)
    os._exit(code)


if __name__ == "__main__":
    code = main()
    if code == EXIT_INTERRUPTED:
        _leave_interrupted(code)
    sys.exit(code)
