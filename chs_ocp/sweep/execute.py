"""One case of a sweep, run on a worker: :func:`run_case`.

The case runs as its own ``chs-ocp run`` process (the worker's Python): a crash of the solver
(a segmentation fault in compiled code, memory exhausted) ends that process, not the worker,
and is recorded with its exit status; and a run stopped by SIGTERM -- a timeout, the sweep's
Ctrl-C, a scheduler ending the worker -- saves what it computed, marked interrupted, exactly
as a single run does (:func:`chs_ocp.sim.interrupt.stop_signals`). On Linux the run gets
SIGTERM when the worker's thread that started it ends (``PR_SET_PDEATHSIG``), so a worker
killed by its scheduler does not leave runs behind.

The worker writes the case's ``scenario.toml`` and ``model.toml`` into its directory, runs
it, and writes ``case.json``, the case's record (:func:`case_record`), last: a directory
without it is not finished.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from chs_ocp.runs.inputs import MODEL_FILE, SCENARIO_FILE
from chs_ocp.sim.results import atomic_write_bytes, atomic_write_json
from chs_ocp.sweep.cases import CaseTask, package_version

__all__ = ["CASE_FILE", "FINISHED", "LOG_FILE", "case_record", "flat_metrics", "read_record",
           "run_case", "stop_running_cases"]

CASE_FILE = "case.json"
"""The record of a finished (or failed) case, in its directory."""

LOG_FILE = "log.txt"
"""What the case's run printed (stdout and stderr)."""

STOP_GRACE_S = 300.0
"""Seconds a stopped run gets to save what it computed before it is killed."""

FINISHED = ("completed", "stopped")
"""Statuses of a case that ran to its end (the run succeeded, or reported why it did not):
a resumed sweep skips them; every other status is run again."""

_STATUS_OF_EXIT = {0: "completed", 1: "stopped", 2: "bad_input", 130: "interrupted"}

_LIBC: Any = None
if sys.platform.startswith("linux"):
    with contextlib.suppress(OSError):
        _LIBC = ctypes.CDLL(None, use_errno=True)  # loaded here: not in the forked child

_PR_SET_PDEATHSIG = 1

_RUNNING: dict[int, subprocess.Popen] = {}
_RUNNING_LOCK = threading.Lock()


def _end_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def stop_running_cases() -> int:
    """SIGTERM to every run this worker process has going (the sweep's Ctrl-C: each saves
    what it computed and is recorded as interrupted). Returns how many were signalled."""
    with _RUNNING_LOCK:
        running = list(_RUNNING.values())
    for process in running:
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(signal.SIGTERM)
    return len(running)


def _wait(process: subprocess.Popen, timeout: float | None) -> bool:
    """Wait for the run; on ``timeout`` stop it (SIGTERM, then SIGKILL after a grace).
    Returns True if it timed out."""
    try:
        process.wait(timeout=timeout)
        return False
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        return True


def run_case(task: CaseTask) -> dict[str, Any]:
    """Run one case in its directory and return its record (also written as ``case.json``).

    Parameters
    ----------
    task : CaseTask
        The case (:func:`chs_ocp.sweep.cases.prepare_cases`).

    Returns
    -------
    dict
        :func:`case_record`.
    """
    out = Path(task.directory)
    out.mkdir(parents=True, exist_ok=True)
    (out / CASE_FILE).unlink(missing_ok=True)
    atomic_write_bytes(out / SCENARIO_FILE, task.scenario_toml.encode())
    atomic_write_bytes(out / MODEL_FILE, task.model_toml.encode())
    command = [sys.executable, "-m", "chs_ocp.cli", "run", str(out / SCENARIO_FILE),
               "--out", str(out), "--quiet"]
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
    start = time.time()
    with open(out / LOG_FILE, "wb") as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                   stdin=subprocess.DEVNULL, preexec_fn=_end_with_parent)
        with _RUNNING_LOCK:
            _RUNNING[process.pid] = process
        try:
            timed_out = _wait(process, task.timeout)
        finally:
            with _RUNNING_LOCK:
                _RUNNING.pop(process.pid, None)
    record = case_record(task, process.returncode, timed_out, time.time() - start)
    atomic_write_json(out / CASE_FILE, record)
    return record


def _last_error(directory: Path) -> str:
    """The run's ``chs-ocp: error: ...`` line, or the last line it printed."""
    try:
        lines = (directory / LOG_FILE).read_text(errors="replace").splitlines()
    except OSError:
        return ""
    lines = [line.strip() for line in lines if line.strip()]
    errors = [line.removeprefix("chs-ocp: error:").strip() for line in lines
              if line.startswith("chs-ocp: error:")]
    return (errors or lines or [""])[-1]


def case_record(task: CaseTask, exit_code: int | None, timed_out: bool,
                wall_s: float) -> dict[str, Any]:
    """The record of a case that ran: inputs, how it ended, its summary's scalar metrics.

    Returns
    -------
    dict
        ``index, key, values, sample, seed, status`` (``completed``, ``stopped`` -- the run
        ended early and said why --, ``bad_input``, ``interrupted``, ``timeout``,
        ``crashed``), ``exit_code``, ``success``, ``message``, ``wall_s``, ``host``,
        ``version``, ``kind``, ``cost`` and ``metrics`` (:func:`flat_metrics`).
    """
    directory = Path(task.directory)
    status = "timeout" if timed_out else _STATUS_OF_EXIT.get(exit_code, "crashed")
    summary = _summary(directory)
    message = summary.get("message", "") if summary else ""
    if status not in FINISHED:
        detail = _last_error(directory)
        if status == "crashed":
            name = (signal.Signals(-exit_code).name if exit_code is not None and exit_code < 0
                    and -exit_code in signal.valid_signals() else f"exit code {exit_code}")
            detail = f"the run crashed ({name}); {detail}".rstrip("; ")
        elif status == "timeout":
            detail = f"stopped after the timeout of {task.timeout:g} s"
        elif status == "interrupted":
            detail = ("interrupted while writing its figures" if summary.get("success")
                      else "" if message == "interrupted" else "interrupted")
        message = f"{message}; {detail}" if message and detail else (detail or message)
    return {
        "index": task.case.index, "key": task.key, "values": task.case.values,
        "sample": task.case.sample, "seed": task.case.seed, "status": status,
        "exit_code": exit_code, "success": bool(summary.get("success")) and status ==
        "completed", "message": message, "wall_s": wall_s, "host": socket.gethostname(),
        "version": package_version(), "kind": summary.get("kind"),
        "cost": summary.get("cost"), "metrics": flat_metrics(summary.get("metrics") or {}),
    }


def _summary(directory: Path) -> dict[str, Any]:
    try:
        return json.loads((directory / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def _scalar(value: Any) -> bool:
    return isinstance(value, bool | int | float | str) or value is None


def flat_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """The scalar metrics of a summary, one level of tables flattened.

    A scalar stays (``min_clearance_m``); a table of scalars gives ``name.sub``
    (``solve_time_s.median``); a list of numbers (one per MBC) gives ``name.min`` and
    ``name.max``; deeper structures are left out (they stay in the case's ``summary.json``).
    Non-finite numbers become None.
    """
    out: dict[str, Any] = {}

    def put(name: str, value: Any) -> None:
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        out[name] = value

    for name, value in metrics.items():
        if _scalar(value):
            put(name, value)
        elif isinstance(value, dict):
            for sub, inner in value.items():
                if _scalar(inner):
                    put(f"{name}.{sub}", inner)
        elif isinstance(value, list) and value and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            put(f"{name}.min", float(min(value)))
            put(f"{name}.max", float(max(value)))
    return out


def read_record(directory: str | os.PathLike) -> dict[str, Any] | None:
    """A case directory's ``case.json``, or None if it has none or it is unreadable."""
    try:
        return json.loads((Path(directory) / CASE_FILE).read_text())
    except (OSError, ValueError):
        return None
