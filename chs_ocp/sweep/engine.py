"""A sweep on Dask: every case a task, on a local cluster or an existing scheduler.

:func:`run_sweep` prepares the cases (:func:`chs_ocp.sweep.cases.prepare_cases`), writes
``sweep.json``, skips the cases whose directory holds a finished record (unless ``force``),
submits the others to a ``dask.distributed`` cluster -- by default a local one with one
single-threaded worker process per core (CasADi and IPOPT hold the interpreter: threads
would run one case at a time), or the scheduler at ``scheduler`` -- and collects the records
as they come: a case that fails, crashes or raises is recorded with its message and the
others go on. Ctrl-C (or SIGTERM) stops the running cases the way a single run stops (each
saves what it computed, marked interrupted), keeps every finished case, writes the table and
re-raises ``KeyboardInterrupt``.

The output directory::

    sweep.json        the sweep: scenario, overrides, axes, every case's values and key
    cases/<key>/      one run each (its own scenario.toml, model.toml, results, case.json)
    table.csv         one row per case (chs_ocp.sweep.table), also as table.parquet
    *.png             maps or sample plots (chs_ocp.viz.sweep)
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from chs_ocp.runs.sweep_table import SweepSpec
from chs_ocp.sim.results import atomic_write_json, software_versions
from chs_ocp.sweep.cases import CaseTask, SweepError, package_version, prepare_cases
from chs_ocp.sweep.execute import (
    finished,
    not_run_record,
    read_record,
    run_case,
    running_cases,
    stop_cases,
)
from chs_ocp.sweep.table import SWEEP_FILE, SweepResult

__all__ = ["SweepProgress", "connect", "run_sweep", "unfinished"]

CONNECT_TIMEOUT_S = 10.0
"""Seconds to reach an existing scheduler before the address is reported unreachable."""

STOP_WAIT_S = 600.0
"""Seconds a Ctrl-C waits for the stopped cases to save what they computed."""


class SweepProgress:
    """What a sweep reports while it runs: ``update(done, failed, running, total)``.

    The default does nothing; the command line shows a progress bar
    (:class:`chs_ocp.sweep.progress.ProgressBar`).
    """

    def start(self, total: int, skipped: int) -> None:
        """The sweep runs ``total`` cases; ``skipped`` more were finished before."""

    def update(self, done: int, failed: int, running: int) -> None:
        """``done`` cases finished (``failed`` of them did not succeed), ``running`` run."""

    def close(self) -> None:
        """The sweep has ended."""


def connect(scheduler: str | None, workers: int | None) -> Any:
    """A ``dask.distributed`` client: of the scheduler at ``scheduler`` (an address such as
    ``tcp://10.0.0.5:8786`` or a scheduler file), else of a new local cluster of ``workers``
    single-threaded worker processes (default: one per core).

    Raises
    ------
    SweepError
        Naming the address, if the scheduler cannot be reached within
        :data:`CONNECT_TIMEOUT_S`.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        file = Path(scheduler)
        try:
            if file.is_file():
                return Client(scheduler_file=str(file), timeout=CONNECT_TIMEOUT_S)
            return Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError("--scheduler", scheduler, f"cannot reach the scheduler "
                             f"({str(exc).splitlines()[0]})") from None
    n = workers or os.cpu_count() or 1
    # saturation 1: a case waits on the scheduler, not behind a long case on a busy worker.
    # SIGINT ignored while the processes start: they inherit it, so that a Ctrl-C in the
    # terminal (sent to the whole process group) reaches this process alone, which stops
    # the cases itself (_stop) instead of the workers dying with them.
    previous = signal.getsignal(signal.SIGINT)
    main_thread = threading.current_thread() is threading.main_thread()
    try:
        if main_thread:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster)


def _close(client: Any) -> None:
    cluster = client.cluster  # None for a client of an existing scheduler
    client.close()
    if cluster is not None:
        cluster.close()


def _sweep_description(path: Path, spec: SweepSpec, sets: Mapping[str, object],
                       tasks: list[CaseTask]) -> dict[str, Any]:
    return {
        "format": "chs-ocp sweep", "format_version": 1,
        "scenario": str(path.resolve()), "sets": dict(sets), "sweep": spec.to_dict(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "version": package_version(), "software": software_versions(),
        "cases": [{"index": t.case.index, "key": t.key, "values": t.case.values,
                   "sample": t.case.sample, "seed": t.case.seed} for t in tasks],
    }


def _error_record(task: CaseTask, exc: BaseException) -> dict[str, Any]:
    """The record of a case whose task raised (the worker died, a file could not be written)."""
    text = str(exc).splitlines()[0] if str(exc) else ""
    return {**not_run_record(task, f"{type(exc).__name__}: {text}"), "status": "error"}


def run_sweep(path: str | os.PathLike, spec: SweepSpec, out_dir: str | os.PathLike, *,
              sets: Mapping[str, object] | None = None, scheduler: str | None = None,
              workers: int | None = None, force: bool = False,
              progress: SweepProgress | None = None,
              note: Callable[[str], None] | None = None) -> SweepResult:
    """Run every case of ``spec`` on the scenario ``path``; write the table.

    Parameters
    ----------
    path : str or os.PathLike
        The scenario file (any run kind).
    spec : SweepSpec
        What varies.
    out_dir : str or os.PathLike
        Output directory (module docstring). On a cluster it must be on a file system that
        the workers share with this process.
    sets : mapping, optional
        ``--set`` overrides of every case.
    scheduler : str, optional
        Address or scheduler file of an existing Dask scheduler (default: a local cluster).
    workers : int, optional
        Worker processes of the local cluster (default: one per core).
    force : bool
        Run again the cases that are finished already.
    progress : SweepProgress, optional
        Told how far the sweep is.
    note : callable, optional
        ``note(text)``: status lines.

    Returns
    -------
    SweepResult
        Every case's record, in case order (those not run: status ``not_run``).

    Raises
    ------
    SweepError, InputFileError
        Bad sweep or scenario input (before anything runs), an unreachable scheduler.
    KeyboardInterrupt
        After Ctrl-C or SIGTERM, once the finished cases and the table are written.
    """
    path = Path(path)
    out = Path(out_dir)
    sets = dict(sets or {})
    say = note or (lambda text: None)
    progress = progress or SweepProgress()
    tasks = prepare_cases(path, spec, out, sets, note=say)
    todo = unfinished(tasks, force)
    client = connect(scheduler, workers) if todo else None  # before anything is written
    result = None
    try:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / SWEEP_FILE, _sweep_description(path, spec, sets, tasks))
        running = {t.case.index for t in todo}
        records = {t.case.index: read_record(t.directory) for t in tasks
                   if t.case.index not in running}
        result = SweepResult(out, tasks, records, axes=[k for k, _ in spec.axes],
                             sampled=[k for k, _ in spec.sample])
        if client is None:
            say(f"all {len(tasks)} cases are finished already (--force runs them again)")
            return result
        say(f"{len(todo)} of {len(tasks)} cases on {_where(client)}"
            + (f"; {len(tasks) - len(todo)} finished before" if len(todo) < len(tasks)
               else ""))
        _gather(client, todo, records, progress, len(tasks) - len(todo), say)
        return result
    finally:
        progress.close()
        if client is not None:
            with contextlib.suppress(Exception):
                _close(client)
        if result is not None:
            _write(result, say)


def _write(result: SweepResult, say: Callable[[str], None]) -> None:
    """Write the table; a figure that cannot be drawn is reported, not raised (the table and
    the cases are what a stopped sweep must keep)."""
    try:
        result.write()
    except OSError:
        raise
    except Exception as exc:
        say(f"the sweep's figures were not all drawn: {type(exc).__name__}: {exc}")


def _finished(task: CaseTask) -> bool:
    return finished(read_record(task.directory), task)


def unfinished(tasks: list[CaseTask], force: bool = False) -> list[CaseTask]:
    """The cases to run: every one with ``force``; else those whose directory holds no
    finished record (:func:`chs_ocp.sweep.execute.finished`)."""
    return [task for task in tasks if force or not _finished(task)]


def _where(client: Any) -> str:
    workers = client.scheduler_info().get("workers", {})
    threads = sum(w.get("nthreads", 1) for w in workers.values())
    where = f"{len(workers)} worker(s), {threads} thread(s) at {client.scheduler.address}"
    return where + ("" if workers else " (none yet: the cases wait for workers to join)")


def _running(client: Any, sweep: str) -> int:
    """Runs of this sweep going on the workers (their own count, not the scheduler's)."""
    with contextlib.suppress(Exception):
        return sum(client.run(running_cases, sweep, on_error="ignore").values())
    return 0


def _gather(client: Any, todo: list[CaseTask], records: dict[int, dict[str, Any]],
            progress: SweepProgress, skipped: int, say: Callable[[str], None]) -> None:
    """Submit ``todo``, put each record into ``records`` as it comes (see :func:`run_sweep`).

    Cases of the same key (the same effective inputs: a ``choice`` drawn twice) run once;
    each gets the record of that run under its own index, draw and seed.
    """
    from dask.distributed import wait

    sweep = uuid.uuid4().hex
    same: dict[str, list[CaseTask]] = {}
    for task in todo:
        same.setdefault(task.key, []).append(task)
    progress.start(len(todo), skipped)
    futures: dict[Any, str] = {}
    counts = {"done": 0, "failed": 0}
    try:
        for key, group in same.items():
            task = dataclasses.replace(group[0], sweep=sweep)
            futures[client.submit(run_case, task, key=f"case-{key}-{sweep[:8]}", pure=False,
                                  retries=0)] = key
        pending = set(futures)
        last = 0.0
        while pending:
            try:
                finished_now, pending = wait(pending, timeout=1.0,
                                             return_when="FIRST_COMPLETED")
            except TimeoutError:
                finished_now = set()
            for future in finished_now:
                _store(future, same[futures[future]], records, counts)
            if finished_now or time.monotonic() - last > 2.0:
                last = time.monotonic()
                progress.update(counts["done"], counts["failed"], _running(client, sweep))
    except KeyboardInterrupt:
        say("stopping: the running cases save what they computed")
        _stop(client, sweep, futures, same, records, counts, say)
        raise


def _store(future: Any, group: list[CaseTask], records: dict[int, dict[str, Any]],
           counts: dict[str, int]) -> None:
    """The record of a finished task, for every case of its key."""
    try:
        record = future.result()
    except Exception as exc:  # the task itself failed: recorded, the sweep goes on
        record = _error_record(group[0], exc)
    for task in group:
        records[task.case.index] = {**record, "index": task.case.index,
                                    "sample": task.case.sample, "seed": task.case.seed,
                                    "values": task.case.values}
        counts["done"] += 1
        counts["failed"] += not record["success"]


def _stop(client: Any, sweep: str, futures: dict[Any, str], same: dict[str, list[CaseTask]],
          records: dict[int, dict[str, Any]], counts: dict[str, int],
          say: Callable[[str], None]) -> None:
    """Stop the sweep on every worker (its runs save what they computed, its cases not
    started are not started) and collect the records that come back."""
    from dask.distributed import wait

    pending = [f for f in futures if not f.done()]
    try:
        stopped = client.run(stop_cases, sweep, on_error="return")
    except Exception as exc:  # the workers cannot be reached: closing the cluster ends them
        say(f"could not reach the workers to stop the cases ({type(exc).__name__}: {exc}); "
            "their runs end with the workers")
        stopped = {}
    failed = {w: r for w, r in stopped.items() if isinstance(r, BaseException)}
    if failed:
        say(f"{len(failed)} worker(s) did not take the stop: {next(iter(failed.values()))}")
    if stopped and not failed:
        with contextlib.suppress(TimeoutError):
            wait(pending, timeout=STOP_WAIT_S)
    for future in futures:
        if future.done() and same[futures[future]][0].case.index not in records:
            _store(future, same[futures[future]], records, counts)
    client.cancel([f for f in futures if not f.done()])
