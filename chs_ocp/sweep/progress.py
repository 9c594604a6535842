"""The progress bar of a sweep on the command line (tqdm): finished, failed and running cases,
and the time left estimated from the rate of the finished ones."""

from __future__ import annotations

import sys
from typing import Any, TextIO

from chs_ocp.sweep.engine import SweepProgress

__all__ = ["ProgressBar"]


class ProgressBar(SweepProgress):
    """A tqdm bar on ``stream`` (stderr): ``37/100 [02:10<03:40, failed=2, running=2]``."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stderr
        self.bar: Any = None
        self.done = 0

    def start(self, total: int, skipped: int) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, file=self.stream, unit="case", dynamic_ncols=True,
                        mininterval=1.0 if self.stream.isatty() else 10.0,
                        desc="sweep", smoothing=0.1)
        self.bar.set_postfix(failed=0, running=0, refresh=False)

    def update(self, done: int, failed: int, running: int) -> None:
        if self.bar is None:
            return
        self.bar.set_postfix(failed=failed, running=running, refresh=False)
        self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
