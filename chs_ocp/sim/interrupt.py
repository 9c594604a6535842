"""Ctrl-C and SIGTERM: a run stops the same way on either, and keeps what it computed.

CasADi catches the ``KeyboardInterrupt`` of a SIGINT inside an integrator or an NLP solver and
reports a failure (``RuntimeError``); the simulator and the NMPC controller use
:class:`InterruptWatch` to stop the run instead of treating the interruption as a failed step.

Batch schedulers (Slurm, PBS, Kubernetes, a Dask nanny) stop work with SIGTERM, whose default
action ends the process at once: nothing computed is written and temporary files stay.
:func:`stop_signals` makes SIGTERM raise ``KeyboardInterrupt`` too, so that a terminated run
saves what it has, is marked interrupted, and removes its temporary files (the command line
runs inside it).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["STOP_SIGNALS", "InterruptWatch", "stop_signals"]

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
