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
runs inside it).

A ``KeyboardInterrupt`` raised at an arbitrary bytecode is not always a clean exception: inside
numpy's conversion of a CasADi matrix it comes out as a ``SystemError``, and some conversions
drop it. A time loop therefore runs inside :class:`DeferredStop`, where a stop signal is only
noted and the loop stops at the next safe point (:meth:`DeferredStop.check`), while the CasADi
calls inside it, in :func:`interruptible`, still see the signal at once (IPOPT and CVODES stop
on it). :func:`signals_received` counts the signals, so that the command line can tell an
error or a normal end that a signal caused. :func:`end_with_parent` has the process get SIGTERM
when the process that started it ends (a sweep's worker, :mod:`chs_ocp.sweep.execute`).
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

__all__ = ["PARENT_ENV", "STOP_SIGNALS", "DeferredStop", "InterruptWatch", "end_with_parent",
           "interruptible", "signals_received", "stop_signals"]

PARENT_ENV = "CHS_OCP_END_WITH_PARENT"
"""Environment variable: the pid of the process whose end is to end this one too."""

_PR_SET_PDEATHSIG = 1

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that stop a run: Ctrl-C, and a scheduler's or ``kill``'s request to stop."""


_received = 0
"""Stop signals received by this module's handlers since the process started."""


def signals_received() -> int:
    """The number of stop signals this module's handlers have received in this process (a
    mark to compare with later: did a signal arrive in between?)."""
    return _received


def _note_signal(signum: int, frame: Any) -> None:
    global _received
    _received += 1


def _raise_interrupt(signum: int, frame: Any) -> None:
    _note_signal(signum, frame)
    raise KeyboardInterrupt


def _install(handler: Any) -> dict[int, Any]:
    """Install ``handler`` for the stop signals (main thread only); the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.signal(s, handler) for s in STOP_SIGNALS}


def _restore(previous: dict[int, Any]) -> None:
    for s, handler in previous.items():
        signal.signal(s, handler)


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Inside (main thread only; elsewhere a no-op), SIGTERM raises ``KeyboardInterrupt`` as
    SIGINT does; the previous handlers are restored on exit."""
    previous = _install(_raise_interrupt)
    try:
        yield
    finally:
        _restore(previous)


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
        _raise_interrupt(signum, frame)

    def __enter__(self) -> InterruptWatch:
        self._previous = _install(self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        _restore(self._previous)
        self._previous = {}


class DeferredStop:
    """A time loop's guard: inside (main thread only), a stop signal is noted, not raised, and
    :meth:`check`, called where stopping is safe, raises ``KeyboardInterrupt``; CasADi calls in
    :func:`interruptible` inside it raise at once as before. A signal noted but not yet
    raised when the block ends normally is raised then.
    """

    def __init__(self) -> None:
        self._noted = 0
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        self._noted += 1
        _note_signal(signum, frame)

    def pending(self) -> bool:
        """Whether a stop signal arrived inside that no :meth:`check` has raised yet."""
        return self._noted > 0

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a stop signal arrived since the last check."""
        if self._noted:
            self._noted = 0
            raise KeyboardInterrupt

    def __enter__(self) -> DeferredStop:
        self._noted = 0
        self._previous = _install(self._handler)
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        _restore(self._previous)
        self._previous = {}
        if exc_type is None:
            self.check()


@contextlib.contextmanager
def interruptible() -> Iterator[InterruptWatch]:
    """A CasADi call whose error may be a stop signal in disguise: CasADi reports a Ctrl-C or
    SIGTERM inside its routines (``expand``, loading compiled code, building a solver) as a
    ``RuntimeError``, which a caller that falls back on errors would swallow, and the run would
    go on; inside the conversion of its arguments the interrupt can come out as a
    ``SystemError``. Inside, a stop signal is noted; an error after one, or the end of the
    block after one, is a ``KeyboardInterrupt``; errors without a signal pass unchanged."""
    with InterruptWatch() as watch:
        try:
            yield watch
        except Exception:
            if watch.seen:
                raise KeyboardInterrupt from None
            raise
    if watch.seen:
        raise KeyboardInterrupt
