"""Shared helpers of the benchmark scripts: timing, statistics, compilation, output files.

The scripts import this file as a sibling module (``python benchmarks/bench_rhs.py`` puts
``benchmarks/`` on the module path); the tests load it with :mod:`importlib` from its path.

Every benchmark writes three files into its output directory (``results/benchmarks/`` by
default): ``<stem>.json`` (a JSON list of rows, one dict per measurement), ``<stem>.md`` (the
same rows as a markdown table, headed by the machine and software versions) and
``<stem>.meta.json`` (machine, software versions, command line, configuration and the
target verdicts of the run).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from chs_ocp.sim.results import atomic_write_bytes, atomic_write_json, software_versions

REPO_ROOT = Path(__file__).resolve().parent.parent
"""Root of the repository (model files are found relative to it)."""

DEFAULT_OUT = REPO_ROOT / "results" / "benchmarks"
"""Default output directory of every benchmark."""


@dataclass(frozen=True)
class Column:
    """One column of a markdown table.

    Attributes
    ----------
    key : str
        Key of the row dict.
    header : str
        Column header.
    fmt : str
        Format specification of a number (``format(value, fmt)``), e.g. ``".3g"``.
    """

    key: str
    header: str
    fmt: str = ".3g"


def repeat_timing(fn: Callable[[], Any], repeats: int, number: int) -> np.ndarray:
    """Time ``fn`` ``number`` times in a row, ``repeats`` times.

    Parameters
    ----------
    fn : callable
        Function without arguments.
    repeats : int
        Number of samples.
    number : int
        Calls per sample (amortizes the timer for fast functions).

    Returns
    -------
    numpy.ndarray, shape (repeats,)
        Seconds per call of every sample.
    """
    fn()  # warm-up: first-call allocations, lazy initialization
    samples = np.empty(repeats)
    for k in range(repeats):
        tic = time.perf_counter()
        for _ in range(number):
            fn()
        samples[k] = (time.perf_counter() - tic) / number
    return samples


def calls_for(fn: Callable[[], Any], budget_s: float, max_calls: int = 1_000_000) -> int:
    """Number of calls of ``fn`` that take about ``budget_s`` seconds (at least 1).

    Parameters
    ----------
    fn : callable
        Function without arguments (called a few times to estimate its cost).
    budget_s : float
        Target duration of one timing sample [s].
    max_calls : int
        Upper bound of the result.
    """
    n, elapsed = 1, 0.0
    while True:
        tic = time.perf_counter()
        for _ in range(n):
            fn()
        elapsed = time.perf_counter() - tic
        if elapsed >= 0.2 * budget_s or n >= max_calls:
            break
        n *= 10
    per_call = max(elapsed / n, 1e-9)
    return int(min(max_calls, max(1, round(budget_s / per_call))))


def summarize(samples: Sequence[float] | np.ndarray, scale: float = 1.0) -> dict[str, float]:
    """Median and spread of timing samples.

    Parameters
    ----------
    samples : sequence of float
        Samples (e.g. seconds per call).
    scale : float
        Factor applied to every statistic (e.g. ``1e6`` for microseconds).

    Returns
    -------
    dict
        ``median``, ``iqr`` (75th minus 25th percentile), ``min``, ``max`` and ``n``.
    """
    arr = np.asarray(samples, dtype=float) * scale
    q1, med, q3 = np.percentile(arr, [25.0, 50.0, 75.0])
    return {
        "median": float(med),
        "iqr": float(q3 - q1),
        "min": float(arr.min()),
        "max": float(arr.max()),
        "n": int(arr.size),
    }


def timed(fn: Callable[[], Any], repeats: int, budget_s: float, scale: float = 1e6) -> dict:
    """:func:`summarize` of :func:`repeat_timing` with the number of calls from :func:`calls_for`.

    Parameters
    ----------
    fn : callable
        Function without arguments.
    repeats : int
        Number of samples.
    budget_s : float
        Duration of one sample [s].
    scale : float
        Unit of the statistics (default microseconds per call).

    Returns
    -------
    dict
        As :func:`summarize`, plus ``calls`` (calls per sample).
    """
    number = calls_for(fn, budget_s)
    stats = summarize(repeat_timing(fn, repeats, number), scale)
    stats["calls"] = number
    return stats


def timed_interleaved(
    fns: Mapping[str, Callable[[], Any]],
    repeats: int,
    budget_s: float,
    scales: Mapping[str, float] | None = None,
) -> dict[str, dict]:
    """Time several functions side by side: every round takes one sample of each, in turn.

    Interleaving spreads slow drifts of a noisy machine (other jobs, frequency changes) over
    all functions alike, so that ratios computed from the medians are fair.

    Parameters
    ----------
    fns : mapping of str to callable
        Functions without arguments, by name.
    repeats : int
        Number of rounds (samples per function).
    budget_s : float
        Duration of one sample [s] (the number of calls is chosen per function).
    scales : mapping of str to float, optional
        Unit factor per name (default ``1e6``: microseconds per call).

    Returns
    -------
    dict of str to dict
        :func:`summarize` of every function, plus ``calls`` (calls per sample).
    """
    scales = scales or {}
    numbers = {name: calls_for(fn, budget_s) for name, fn in fns.items()}
    samples = {name: np.empty(repeats) for name in fns}
    for k in range(repeats):
        for name, fn in fns.items():
            number = numbers[name]
            tic = time.perf_counter()
            for _ in range(number):
                fn()
            samples[name][k] = (time.perf_counter() - tic) / number
    out = {}
    for name in fns:
        out[name] = summarize(samples[name], scales.get(name, 1e6))
        out[name]["calls"] = numbers[name]
    return out


def machine_info() -> dict[str, Any]:
    """Processor, core count and software versions of this machine.

    Returns
    -------
    dict
        ``cpu``, ``cores``, ``machine`` and the entries of
        :func:`chs_ocp.sim.results.software_versions`, plus ``c_compiler``.
    """
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {"cpu": cpu, "cores": os.cpu_count(), "machine": platform.machine()}
    info.update(software_versions())
    cc = c_compiler()
    info["c_compiler"] = compiler_version(cc) if cc else None
    return info


def c_compiler() -> str | None:
    """Path of a C compiler (``$CC``, ``gcc``, ``cc`` or ``clang``), or None if there is none."""
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and (path := shutil.which(name)):
            return path
    return None


def compiler_version(cc: str) -> str:
    """First line of ``cc --version`` (empty string if it cannot be run)."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.splitlines()[0] if out.stdout else ""


def compile_functions(
    functions: Iterable[ca.Function],
    name: str,
    workdir: str | os.PathLike | None = None,
    flags: Sequence[str] = ("-O2",),
) -> tuple[dict[str, ca.Function], float] | None:
    """Generate C code for CasADi functions, compile it and load it back.

    Parameters
    ----------
    functions : iterable of casadi.Function
        Functions to put into one shared library (names must differ).
    name : str
        Base name of the generated file and library.
    workdir : path-like, optional
        Directory of the generated files; default a fresh temporary directory.
    flags : sequence of str
        Compiler flags.

    Returns
    -------
    (dict, float) or None
        ``name -> casadi.external`` of every function and the time of code generation plus
        compilation [s]; None if no C compiler is found (the caller skips the variant).

    Raises
    ------
    RuntimeError
        If the compiler is present but fails (its error output is included).
    """
    cc = c_compiler()
    if cc is None:
        return None
    directory = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="chsbench"))
    directory.mkdir(parents=True, exist_ok=True)
    functions = list(functions)
    tic = time.perf_counter()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for fn in functions:
        gen.add(fn)
    gen.generate(str(directory) + os.sep)
    library = directory / f"{name}.so"
    cmd = [cc, *flags, "-fPIC", "-shared", str(directory / f"{name}.c"), "-o", str(library)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    elapsed = time.perf_counter() - tic
    return {fn.name(): ca.external(fn.name(), str(library)) for fn in functions}, elapsed


def base_parser(description: str) -> argparse.ArgumentParser:
    """Argument parser with the options every benchmark has.

    ``--out DIR`` (default ``results/benchmarks/``), ``--quick`` (a tiny configuration for the
    tests: few repeats, small problems) and ``--repeats N``.

    Parameters
    ----------
    description : str
        Description shown by ``--help``.
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory")
    parser.add_argument(
        "--quick", action="store_true", help="tiny configuration (smoke test, not a measurement)"
    )
    parser.add_argument("--repeats", type=int, default=None, help="timing samples per row")
    return parser


def format_value(value: Any, fmt: str) -> str:
    """Markdown cell of ``value``: numbers with ``fmt``, None and NaN as an em dash."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float | np.integer | np.floating):
        return format(value, fmt)
    return str(value)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[Column]) -> str:
    """Rows as a markdown table with the given columns (missing keys show as an em dash)."""
    lines = [
        "| " + " | ".join(c.header for c in columns) + " |",
        "| " + " | ".join("---" for _ in columns) + " |",
    ]
    for row in rows:
        cells = [format_value(row.get(c.key), c.fmt) for c in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def machine_line(info: dict[str, Any]) -> str:
    """One-line summary of :func:`machine_info` for the head of a markdown file."""
    return (
        f"{info.get('cpu')} ({info.get('cores')} cores), Python {info.get('python')}, "
        f"CasADi {info.get('casadi')}, NumPy {info.get('numpy')}, "
        f"chs_ocp {info.get('chs_ocp')}, compiler: {info.get('c_compiler') or 'none'}"
    )


def write_results(
    out_dir: str | os.PathLike,
    stem: str,
    rows: Sequence[dict[str, Any]],
    columns: Sequence[Column],
    title: str,
    meta: dict[str, Any],
    notes: Sequence[str] = (),
) -> dict[str, Path]:
    """Write ``<stem>.json`` (rows), ``<stem>.meta.json`` and ``<stem>.md`` atomically.

    Parameters
    ----------
    out_dir : path-like
        Output directory (created if needed).
    stem : str
        Base name of the files.
    rows : sequence of dict
        Measurements; written as a JSON list.
    columns : sequence of Column
        Columns of the markdown table.
    title : str
        Heading of the markdown file.
    meta : dict
        Run information; the machine info, command line and a UTC time stamp are added.
    notes : sequence of str
        Lines written under the table (e.g. target verdicts).

    Returns
    -------
    dict of str to Path
        ``json``, ``meta`` and ``md`` paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    full_meta = {
        "benchmark": stem,
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv else "",
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": info,
        **meta,
    }
    md = [f"## {title}", "", f"Machine: {machine_line(info)}.", "", markdown_table(rows, columns)]
    if notes:
        md += [*notes, ""]
    paths = {
        "json": atomic_write_json(out / f"{stem}.json", list(rows)),
        "meta": atomic_write_json(out / f"{stem}.meta.json", full_meta),
        "md": atomic_write_bytes(out / f"{stem}.md", "\n".join(md).encode("utf-8")),
    }
    return paths


def verdict(name: str, passed: bool | None, detail: str) -> dict[str, Any]:
    """A target verdict ``{"target", "passed", "detail"}`` (``passed`` None: not measured)."""
    return {"target": name, "passed": passed, "detail": detail}


def verdict_lines(verdicts: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown bullet lines of target verdicts: PASS, FAIL or NOT MEASURED."""
    labels = {True: "PASS", False: "FAIL", None: "NOT MEASURED"}
    return [f"- **{labels[v['passed']]}** {v['target']}: {v['detail']}" for v in verdicts]
