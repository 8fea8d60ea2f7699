"""``python -m experiments``: see :mod:`experiments.cli`."""

import os
import signal
import sys
import threading

from experiments.cli import EXIT_INTERRUPTED, main

#: After an interrupt, how long the interpreter may take to exit [s] before it is ended at once.
INTERRUPTED_EXIT_S = 10.0

if __name__ == "__main__":
    code = main()
    if code == EXIT_INTERRUPTED:
        # The workers were ended and the finished runs are on disk. The interpreter's exit hooks
        # join the process pool's manager thread, which can wait forever on a pool whose workers
        # were just terminated: a daemon timer ends the process if exiting takes too long, and a
        # second Ctrl-C while exiting is ignored rather than raised inside those hooks.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        timer = threading.Timer(INTERRUPTED_EXIT_S, os._exit, args=(code,))
        timer.daemon = True
        timer.start()
    sys.exit(code)
