"""Ctrl-C and SIGTERM: a run stops the same way on either, and keeps what it computed.

CasADi catches the ``KeyboardInterrupt`` of a SIGINT inside an integrator or an NLP solver:
it reports a failure (``RuntimeError``), or, where the solver treats a failed evaluation as
recoverable (CVODES retrying a right-hand side with a smaller step), nothing at all and the
call succeeds. The simulator and the NMPC controller call CasADi inside :func:`interruptible`,
which notes the signal (:class:`InterruptWatch`) and stops the run in both cases instead of
treating the interruption as a failed step or missing it.

Batch schedulers (Slurm, PBS, Kubernetes, a Dask nanny) stop work with SIGTERM, whose default
action ends the process at once: nothing computed is written and temporary files stay.
:func:`stop_signals` makes SIGTERM raise ``KeyboardInterrupt`` too, so that a terminated run
saves what it has, is marked interrupted, and removes its temporary files (the command line
runs inside it). :func:`end_with_parent` has the process get SIGTERM when the process that
started it ends (a sweep's worker, :mod:`chs_ocp.sweep.execute`).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["PARENT_ENV", "STOP_SIGNALS", "InterruptWatch", "end_with_parent", "interruptible",
           "stop_signals"]

PARENT_ENV = "CHS_OCP_END_WITH_PARENT"
"""Environment variable: the pid of the process whose end is to end this one too."""

_PR_SET_PDEATHSIG = 1

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that stop a run: Ctrl-C, and a scheduler's or ``kill``'s request to stop."""


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Inside (main thread only; elsewhere a no-op), SIGTERM raises ``KeyboardInterrupt`` as
    SIGINT does; the previous handlers are restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _raise_interrupt) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def end_with_parent() -> bool:
    """If :data:`PARENT_ENV` names this process's parent, get SIGTERM when the parent's thread
    that started it ends (Linux ``PR_SET_PDEATHSIG``), or now if it has ended already. Call it
    inside :func:`stop_signals`, so that the SIGTERM stops the run as Ctrl-C would. The
    variable is removed (processes started by this one do not inherit it).

    Returns
    -------
    bool
        Whether the request was made (False elsewhere than on Linux, or without the variable).
    """
    expected = os.environ.pop(PARENT_ENV, None)
    if expected is None or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if str(os.getppid()) != expected:  # the parent ended before the request was made
        os.kill(os.getpid(), signal.SIGTERM)
    return True


class InterruptWatch:
    """Notes a stop signal (SIGINT, SIGTERM) during a CasADi call, which CasADi turns into a
    solver error.

    A context manager: inside it (main thread only) a stop signal sets :attr:`seen` and raises
    ``KeyboardInterrupt``.
    """

    def __init__(self) -> None:
        self.seen = False
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        self.seen = True
        raise KeyboardInterrupt

    def __enter__(self) -> InterruptWatch:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handler) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}


@contextlib.contextmanager
def interruptible() -> Iterator[InterruptWatch]:
    """A CasADi call whose ``RuntimeError`` may be a stop signal in disguise: CasADi reports a
    Ctrl-C or SIGTERM inside its routines (``expand``, loading compiled code, building a
    solver) as an error, which a caller that falls back on errors would swallow, and the run
    would go on. Inside, a stop signal is noted; a ``RuntimeError`` after one, or the end of
    the block after one, is a ``KeyboardInterrupt``; other errors pass unchanged."""
    with InterruptWatch() as watch:
        try:
            yield watch
        except RuntimeError:
            if watch.seen:
                raise KeyboardInterrupt from None
            raise
    if watch.seen:
        raise KeyboardInterrupt
