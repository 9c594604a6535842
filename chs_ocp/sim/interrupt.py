"""Ctrl-C during a CasADi call: :class:`InterruptWatch` tells it apart from a solver failure.

CasADi catches the ``KeyboardInterrupt`` of a SIGINT inside an integrator or an NLP solver and
reports a failure (``RuntimeError``); the simulator and the NMPC controller use the watch to
stop the run instead of treating the interruption as a failed step.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

__all__ = ["InterruptWatch"]


class InterruptWatch:
    """Notes a Ctrl-C (SIGINT) during a CasADi call, which CasADi turns into a solver error.

    A context manager: inside it (main thread only) SIGINT sets :attr:`seen` and raises
    ``KeyboardInterrupt`` as usual.
    """

    def __init__(self) -> None:
        self.seen = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        self.seen = True
        raise KeyboardInterrupt

    def __enter__(self) -> InterruptWatch:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
