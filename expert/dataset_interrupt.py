"""Ctrl-C during a dataset run: SIGINT is deferred to the gap between two solves.

CasADi runs Python's signal handlers from inside IPOPT and turns a handler that
raises into a failed solve, which the retry ladder would answer with another rung.
So a process that solves (the command itself with ``--workers 1``, every local
worker) only records the signal, and :func:`_check_interrupt`, called between
trajectories, raises ``KeyboardInterrupt``.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["Interrupted"]


class Interrupted(KeyboardInterrupt):
    """The run was stopped by SIGINT; the shards written so far are kept and a rerun resumes."""


_SIGINT_SEEN = False
_STOP_EVENT: Any = None
"""In a local worker: the driver's ``multiprocessing.Event``, set when the run stops."""


def _record_sigint(signum: int, frame: Any) -> None:
    global _SIGINT_SEEN
    _SIGINT_SEEN = True


@contextlib.contextmanager
def _deferred_sigint() -> Iterator[None]:
    """While solving: SIGINT only sets a flag that :func:`_check_interrupt` turns into ``KeyboardInterrupt``.

    CasADi runs Python's signal handlers from inside IPOPT and, if one raises,
    reports the solve as failed instead of propagating; the ladder would then try
    another rung and the trajectory would come out differently. A handler that
    does not raise leaves the solve untouched. Only the main thread can set one.
    """
    global _SIGINT_SEEN
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _SIGINT_SEEN = False
    previous = signal.signal(signal.SIGINT, _record_sigint)
    try:
        yield
    finally:
        # A SIGINT after the last check changed nothing: every shard was written whole.
        signal.signal(signal.SIGINT, previous)
        _SIGINT_SEEN = False


def _check_interrupt() -> None:
    """Raise ``KeyboardInterrupt`` between two solves if this run was interrupted."""
    if _SIGINT_SEEN or (_STOP_EVENT is not None and _STOP_EVENT.is_set()):
        raise KeyboardInterrupt


def _worker_init(stop_event: Any) -> None:
    """A local worker defers SIGINT (a terminal's Ctrl-C reaches the whole process group)."""
    global _STOP_EVENT
    _STOP_EVENT = stop_event
    signal.signal(signal.SIGINT, _record_sigint)
