"""One case of a sweep, run on a worker: :func:`run_case`.

The case runs as its own ``chs-ocp run`` process (the worker's Python) in a session of its own:
a crash of the solver (a segmentation fault in compiled code, memory exhausted) ends that
process, not the worker, and is recorded with its exit status; a Ctrl-C in the terminal of the
sweep does not reach it directly; and a run stopped by SIGTERM -- a timeout, the sweep's Ctrl-C
(:func:`stop_cases`), a scheduler ending the worker -- saves what it computed, marked
interrupted, exactly as a single run does (:func:`chs_ocp.sim.interrupt.stop_signals`). On
Linux the run gets SIGTERM when the worker's thread that started it ends
(:func:`chs_ocp.sim.interrupt.end_with_parent`), so a worker killed by its scheduler does not
leave runs behind.

The worker writes the case's ``scenario.toml`` and ``model.toml`` into its directory, runs it
(``run.pid`` names the run while it runs: a second attempt at the same case, after its worker
was lost, waits for the first to end), and writes ``case.json``, the case's record
(:func:`case_record`), last: a directory without it is not finished.
"""

from __future__ import annotations

import contextlib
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
from chs_ocp.sim.interrupt import PARENT_ENV
from chs_ocp.sim.results import atomic_write_bytes, atomic_write_json
from chs_ocp.sweep.cases import CaseTask, package_version

__all__ = ["CASE_FILE", "FINISHED", "LOG_FILE", "PID_FILE", "case_record", "finished",
           "flat_metrics", "not_run_record", "read_record", "run_case", "running_cases",
           "stop_cases"]

CASE_FILE = "case.json"
"""The record of a finished (or failed) case, in its directory."""

LOG_FILE = "log.txt"
"""What the case's run printed (stdout and stderr)."""

PID_FILE = "run.pid"
"""``<pid> <host>`` of the case's run while it runs."""

STOP_GRACE_S = 300.0
"""Seconds a stopped run gets to save what it computed before it is killed."""

FINISHED = ("completed", "stopped")
"""Statuses of a case that ran to its end (the run succeeded, or reported why it did not):
a resumed sweep skips them (and a timeout under the same timeout); every other status is run
again."""

_STATUS_OF_EXIT = {0: "completed", 1: "stopped", 2: "bad_input", 3: "error",
                   130: "interrupted"}

_RUNNING: dict[str, dict[int, subprocess.Popen]] = {}
"""Sweep id -> pid -> the runs this worker process has going."""
_STOPPED: set[str] = set()
"""Sweeps that were stopped: their cases not started yet are not started."""
_RUNNING_LOCK = threading.Lock()


def stop_cases(sweep: str) -> int:
    """Stop sweep ``sweep`` on this worker (run by ``Client.run`` on every worker at the
    sweep's Ctrl-C): its runs get SIGTERM (each saves what it computed and is recorded as
    interrupted), its cases not started yet are not started. Other sweeps on the same workers
    are not touched. Returns how many runs were signalled."""
    with _RUNNING_LOCK:
        _STOPPED.add(sweep)
        running = list(_RUNNING.get(sweep, {}).values())
    for process in running:
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(signal.SIGTERM)
    return len(running)


def running_cases(sweep: str) -> int:
    """How many runs of sweep ``sweep`` this worker has going (for the progress display)."""
    with _RUNNING_LOCK:
        return len(_RUNNING.get(sweep, {}))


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


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _wait_for_earlier_run(out: Path) -> None:
    """An earlier attempt at this case whose worker was lost may still be saving what it
    computed: wait for it to end (at most :data:`STOP_GRACE_S`) before this one starts."""
    try:
        pid_text, host = (out / PID_FILE).read_text().split()
        pid = int(pid_text)
    except (OSError, ValueError):
        return
    deadline = time.monotonic() + STOP_GRACE_S
    while host == socket.gethostname() and _alive(pid) and time.monotonic() < deadline:
        time.sleep(1.0)


def run_case(task: CaseTask) -> dict[str, Any]:
    """Run one case in its directory and return its record (also written as ``case.json``).

    Parameters
    ----------
    task : CaseTask
        The case (:func:`chs_ocp.sweep.cases.prepare_cases`).

    Returns
    -------
    dict
        :func:`case_record`; :func:`not_run_record` if its sweep was stopped first.
    """
    with _RUNNING_LOCK:
        if task.sweep in _STOPPED:
            return not_run_record(task)
    out = Path(task.directory)
    out.mkdir(parents=True, exist_ok=True)
    _wait_for_earlier_run(out)
    (out / CASE_FILE).unlink(missing_ok=True)
    atomic_write_bytes(out / SCENARIO_FILE, task.scenario_toml.encode())
    atomic_write_bytes(out / MODEL_FILE, task.model_toml.encode())
    command = [sys.executable, "-m", "chs_ocp.cli", "run", str(out / SCENARIO_FILE),
               "--out", str(out), "--quiet"]
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1",
           PARENT_ENV: str(os.getpid())}
    start = time.time()
    with open(out / LOG_FILE, "wb") as log:
        with _RUNNING_LOCK:
            if task.sweep in _STOPPED:
                return not_run_record(task)
            process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                       stdin=subprocess.DEVNULL, start_new_session=True)
            _RUNNING.setdefault(task.sweep, {})[process.pid] = process
        try:
            atomic_write_bytes(out / PID_FILE, f"{process.pid} {socket.gethostname()}".encode())
            timed_out = _wait(process, task.timeout)
        finally:
            if process.poll() is None:  # this thread was stopped: so is the run
                process.send_signal(signal.SIGTERM)
            with _RUNNING_LOCK:
                _RUNNING.get(task.sweep, {}).pop(process.pid, None)
    (out / PID_FILE).unlink(missing_ok=True)
    record = case_record(task, process.returncode, timed_out, time.time() - start, since=start)
    atomic_write_json(out / CASE_FILE, record)
    return record


def not_run_record(task: CaseTask, message: str = "not run: the sweep was stopped"
                   ) -> dict[str, Any]:
    """The record of a case that did not run (its sweep stopped, or its task failed)."""
    return {"index": task.case.index, "key": task.key, "values": task.case.values,
            "sample": task.case.sample, "seed": task.case.seed, "status": "not_run",
            "exit_code": None, "success": False, "message": message, "wall_s": None,
            "host": None, "version": package_version(), "kind": None, "cost": None,
            "timeout_s": task.timeout, "metrics": {}}


def finished(record: dict[str, Any] | None, task: CaseTask) -> bool:
    """``record`` is a finished run of ``task``: the same key, and a status of
    :data:`FINISHED`, or a timeout under the same timeout (it would time out again)."""
    if record is None or record.get("key") != task.key:
        return False
    status = record.get("status")
    return status in FINISHED or (status == "timeout" and record.get("timeout_s") ==
                                  task.timeout)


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
                wall_s: float, since: float = 0.0) -> dict[str, Any]:
    """The record of a case that ran: inputs, how it ended, its summary's scalar metrics.

    Parameters
    ----------
    task : CaseTask
        The case.
    exit_code : int or None
        Of its ``chs-ocp run`` process (negative: the signal that ended it).
    timed_out : bool
        It was stopped at its timeout.
    wall_s : float
        Wall time of the run [s].
    since : float
        Start of the run (``time.time()``): a ``summary.json`` older than this is an earlier
        attempt's and is not read.

    Returns
    -------
    dict
        ``index, key, values, sample, seed, status`` (``completed``, ``stopped`` -- the run
        ended early and said why --, ``bad_input``, ``error`` -- an unexpected error, the
        traceback in ``log.txt`` --, ``interrupted``, ``timeout``, ``crashed``),
        ``exit_code``, ``success``, ``message``, ``wall_s``, ``host``, ``version``, ``kind``,
        ``cost``, ``timeout_s`` and ``metrics`` (:func:`flat_metrics`).
    """
    directory = Path(task.directory)
    status = "timeout" if timed_out else _STATUS_OF_EXIT.get(exit_code, "crashed")
    summary = _summary(directory, since)
    if status == "stopped" and not summary:  # exit 1 without a summary: not the run's verdict
        status = "error"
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
        "cost": summary.get("cost"), "timeout_s": task.timeout,
        "metrics": flat_metrics(summary.get("metrics") or {}),
    }


def _summary(directory: Path, since: float) -> dict[str, Any]:
    """The run's ``summary.json`` if it was written at or after ``since``, else ``{}``."""
    path = directory / "summary.json"
    try:
        if path.stat().st_mtime < since - 1.0:  # (file-system time stamps are coarse)
            return {}
        return json.loads(path.read_text())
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
