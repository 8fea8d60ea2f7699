"""Why a run failed, in two classes: its own fault, or the machine's.

``permanent``
    the run's own fault, the same on any machine: the loop went unstable or left the safe
    set, the QP was infeasible, the design could not be made for these numbers, the FMU
    rejected a value. Rerunning gives the same answer, so the failure is cached like a
    success (``--rerun-failed`` reruns it anyway).
``environment``
    the machine's fault, gone when its cause is gone: memory exhausted (``MemoryError``), a
    file or a shared library that could not be read or loaded (``OSError``, a missing FMU
    binary), an interrupted run. Never a cache hit: the next batch runs it again.
"""

from __future__ import annotations

import re

PERMANENT = "permanent"
ENVIRONMENT = "environment"
FAILURE_CLASSES = (PERMANENT, ENVIRONMENT)

#: Exception types whose cause lies outside the run's description.
ENVIRONMENT_EXCEPTIONS: tuple[type[BaseException], ...] = (MemoryError, OSError, KeyboardInterrupt)
#: Messages of the FMI importer (fmpy) when the FMU's binary cannot be found or loaded.
_LIBRARY_MESSAGES = ("Cannot find shared library", "Failed to load shared library")
#: ``<Type>:`` or ``raised <Type>`` naming an environmental exception inside a reason text.
_ENV_NAMES = re.compile(r"\b(MemoryError|OSError|IOError|FileNotFoundError|PermissionError|"
                        r"KeyboardInterrupt|BrokenPipeError|ConnectionError|TimeoutError)\b")


def classify_exception(exc: BaseException) -> str:
    """:data:`ENVIRONMENT` for memory, file, library-loading and interruption errors, else
    :data:`PERMANENT`."""
    if isinstance(exc, ENVIRONMENT_EXCEPTIONS):
        return ENVIRONMENT
    text = str(exc)
    if any(m in text for m in _LIBRARY_MESSAGES):
        return ENVIRONMENT
    return PERMANENT


def classify_reason(success: bool, reason: str) -> str | None:
    """The class of a recorded failure from its reason text (None for a success).

    Used for failures that happened inside the loop, where the exception itself is gone: a
    controller whose ``step`` raised ``MemoryError`` is recorded as ``controller_error ...
    raised MemoryError: ...``."""
    if success:
        return None
    text = str(reason)
    if _ENV_NAMES.search(text) or any(m in text for m in _LIBRARY_MESSAGES):
        return ENVIRONMENT
    return PERMANENT
