"""The ``chs-ocp`` command line.

::

    chs-ocp simulate FILE [--out DIR] [--set key=value ...] [--method M] [--quiet]
    chs-ocp optimize FILE [same options]  # trajectory optimization ([ocp], chs_ocp.runs.ocp)
    chs-ocp linearize FILE [same options] # trim + linear models ([linearize])
    chs-ocp mpc FILE [same options]       # closed-loop NMPC ([mpc], chs_ocp.runs.mpc)
    chs-ocp feasibility FILE [same options]  # can the train make the turn? ([feasibility])
    chs-ocp run FILE [same options]       # does what the scenario's `run` says
    chs-ocp sweep FILE [--grid K=a:b:n] [--values K=v1,v2] [--sample K=dist(...)] [--samples N]
                  [--seed S] [--scheduler ADDRESS] [--workers N] [--force] [--out DIR]
                                          # the scenario's run over a grid or a sample of keys
    chs-ocp estimate LOG [--model FILE] [--keys terrain.mu_y,...] [--window A:B] [--out DIR]
                                          # floor keys fitted to a logged run
    chs-ocp show DIR [--animate]          # summary table of a saved run (or sweep), re-plot
    chs-ocp schema KIND [--out FILE]      # JSON Schema: model | terrain | scenario file

Every run writes into ``results/<scenario name>/`` (or ``--out DIR``): ``result.npz`` and
``summary.json`` (written first, atomically); simulations, optimizations and NMPC runs the PNG
figures (with a ``[mine]``, its pillars under the top view) and ``animation.gif``;
linearizations the linear models (``linear_*.mat``/``.json``) and ``key_bode.png``,
``key_step.png``; feasibility analyses ``verdict.json`` and ``feasibility.png``. ``optimize``
of a scenario without an ``[ocp]`` table, or ``mpc`` without
``[mpc]``, is bad input (exit 2). For ``mpc``, ``--set model.*`` keys change the plant only:
the controller keeps the model file's values (a plant-model mismatch).
``--set key=value`` overrides a scenario value (``simulate.t_final=30``) or,
with the prefix ``model.``, a model value (``model.terrain.mu_y=0.6``); the value is read as a
TOML value (``0.6``, ``[1, 2]``, ``"text"``), and as a plain string if it is not one.

``sweep`` runs the scenario's run kind once per case of its ``[sweep]`` table and the
``--grid``/``--values``/``--sample`` options (:mod:`chs_ocp.runs.sweep_table`), each case in its own
directory ``cases/<key>/`` under ``--out`` (default ``results/<name>_sweep/``), on a local Dask
cluster or the scheduler at ``--scheduler`` (:mod:`chs_ocp.sweep.engine`), and writes
``table.csv``, ``table.parquet`` and the maps; run again, it runs only the cases not finished
(``--force``: all). Its exit code is 0 when every case ran to its end (whether it succeeded
or not is in the table), 1 when a case could not run (bad input, crash, timeout).

``schema`` prints the JSON Schema (draft 2020-12) of a kind of input file, for editors (the
repository ships them in ``schemas/``, see :mod:`chs_ocp.runs.schema`), or writes it to
``--out FILE``.

Exit codes: 0 success; 1 the run stopped early (e.g. a pig out of reach; everything computed
so far is written); 2 bad input (missing file, invalid scenario or model key, bad ``--set``),
reported in one line without traceback; 3 an unexpected error (a bug; the traceback is
printed); 130 interrupted (Ctrl-C, or SIGTERM from a scheduler
or ``kill``: what was computed is saved and marked interrupted, files already written stay, no
temporary file is left).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import tomllib
import traceback
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from chs_ocp.config.errors import InputFileError
from chs_ocp.config.model_file import SchemaNotice
from chs_ocp.runs.dispatch import run_scenario
from chs_ocp.runs.estimate import add_arguments as add_estimate_arguments
from chs_ocp.runs.estimate import estimate_command
from chs_ocp.runs.saved import format_value, saved_model, summary_table
from chs_ocp.runs.scenario import RunKind, load_scenario
from chs_ocp.runs.schema import FILE_KINDS, schema_text
from chs_ocp.sim.interrupt import end_with_parent, signals_received, stop_signals
from chs_ocp.sim.results import load_result
from chs_ocp.sweep.command import add_arguments as add_sweep_arguments
from chs_ocp.sweep.command import show_sweep, sweep_command
from chs_ocp.sweep.table import SWEEP_FILE
from chs_ocp.viz.plots import plot_result
from chs_ocp.viz.topview import ANIMATION_FILE, animate_result

__all__ = ["EXIT_BAD_INPUT", "EXIT_ERROR", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "main",
           "main_for_scenario"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_ERROR = 3
EXIT_INTERRUPTED = 130

RESULTS_DIR = Path("results")
"""Parent of the default output directories ``results/<scenario name>/``."""


class UsageError(Exception):
    """Bad command-line input (reported in one line, exit code 2)."""


def parse_set(item: str) -> tuple[str, object]:
    """Split ``key=value`` and read the value as TOML (a plain string if it is not TOML).

    Parameters
    ----------
    item : str
        E.g. ``"simulate.t_final=30"`` or ``"model.terrain.mu_y=0.6"``.

    Returns
    -------
    tuple
        ``(key, value)``, e.g. ``("simulate.t_final", 30)``.

    Raises
    ------
    UsageError
        Without ``=`` or with an empty key.
    """
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UsageError(f"--set {item!r}: expected key=value, e.g. simulate.t_final=30")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key, value


class _Progress:
    """``progress(step, t, t_final)`` printing step, simulated and wall time to a stream.

    On a terminal the line is rewritten in place every 0.2 s; otherwise a line is printed
    every 5 s of wall time.
    """

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.start = time.perf_counter()
        self.last = -float("inf")
        self.open_line = False

    def __call__(self, step: int, t: float, t_final: float, detail: str = "") -> None:
        now = time.perf_counter()
        done = t >= t_final
        if not done and now - self.last < (0.2 if self.tty else 5.0):
            return
        self.last = now
        line = (f"step {step:6d}  t = {t:8.2f} / {t_final:.2f} s  "
                f"wall {now - self.start:7.1f} s" + (f"  {detail}" if detail else ""))
        end = "\n" if done or not self.tty else ""
        self.stream.write(f"\r{line}{end}" if self.tty else f"{line}{end}")
        self.stream.flush()
        self.open_line = self.tty and not done

    def finish(self) -> None:
        """End a line left open on a terminal (a run that stopped before ``t_final``)."""
        if self.open_line:
            self.stream.write("\n")
            self.open_line = False


def _note(args: argparse.Namespace, text: str) -> None:
    """A status line on stderr unless ``--quiet``."""
    if not args.quiet:
        print(text, file=sys.stderr, flush=True)


_KIND_OF_COMMAND = {"simulate": RunKind.SIMULATE, "linearize": RunKind.LINEARIZE,
                    "optimize": RunKind.OCP, "mpc": RunKind.MPC,
                    "feasibility": RunKind.FEASIBILITY}
_DOING = {RunKind.SIMULATE: "simulating", RunKind.LINEARIZE: "linearizing",
          RunKind.OCP: "optimizing", RunKind.MPC: "running NMPC",
          RunKind.FEASIBILITY: "analysing the turn of"}


def _run(args: argparse.Namespace) -> int:
    """``simulate`` / ``linearize`` / ``optimize`` / ``run``: load, run, write; the exit code."""
    sets = dict(parse_set(item) for item in args.set)
    if getattr(args, "method", None) is not None:
        sets["simulate.method"] = args.method
    scenario = load_scenario(args.file, sets)
    kind = _KIND_OF_COMMAND.get(args.command, scenario.run)
    if kind is RunKind.SIMULATE and scenario.simulate is None:
        raise scenario.error("simulate", "missing table (needed to simulate)")
    if kind is RunKind.LINEARIZE and scenario.linearize is None:
        raise scenario.error("linearize", "missing table (needed to linearize)")
    model = scenario.load_model()
    out = _output_directory(args.out, scenario.name)
    _note(args, f"{_DOING[kind]} {scenario.name} ({model.params.name}) -> {out}")
    progress: Any = None
    if not args.quiet:
        progress = (_Progress(sys.stderr) if kind in (RunKind.SIMULATE, RunKind.MPC)
                    else _StatusLine(sys.stderr))
    try:
        result = run_scenario(scenario, out, kind, model=model, progress=progress,
                              note=lambda text: _note(args, text))
    finally:
        if isinstance(progress, _Progress):
            progress.finish()
    print(summary_table(result, out))
    if result.stats.get("stop_reason") == "interrupted":
        return EXIT_INTERRUPTED
    if not result.success:
        print(f"chs-ocp: the run stopped early: {result.message}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


class _StatusLine:
    """Progress of a run other than a simulation: every call prints its arguments as a line
    (``key=value`` for keywords), e.g. ``progress(iteration, cost, status=...)``."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def __call__(self, *values: Any, **named: Any) -> None:
        parts = [format_value(v) for v in values]
        parts += [f"{k}={format_value(v)}" for k, v in named.items()]
        print("  ".join(parts), file=self.stream, flush=True)


def _sweep(args: argparse.Namespace) -> int:
    """``sweep``: the scenario's run over the cases of a sweep (:mod:`chs_ocp.sweep`)."""
    sets = dict(parse_set(item) for item in args.set)
    return sweep_command(args, sets, UsageError, lambda text: _note(args, text))


def _show(args: argparse.Namespace) -> int:
    """``show``: summary table of a saved run (or sweep), figures re-drawn into its
    directory."""
    directory = Path(args.dir)
    if (directory / SWEEP_FILE).is_file():
        try:
            return show_sweep(directory)
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
    try:
        result = load_result(directory)
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise UsageError(f"{directory}: not a readable chs-ocp result ({exc})") from exc
    print(summary_table(result, directory))
    if result.kind in ("linearization", "feasibility"):
        return EXIT_OK
    model = saved_model(result, directory)
    mine = result.metadata.get("mine") or {}
    polygons = [*mine.get("pillars", []), *mine.get("barriers", [])] or None
    plot_result(result, model, directory, background=polygons)
    if args.animate:
        animate_result(result, model, directory / ANIMATION_FILE, background=polygons)
    return EXIT_OK


def _schema(args: argparse.Namespace) -> int:
    """``schema``: the JSON Schema of a file kind on stdout, or written to ``--out FILE``."""
    text = schema_text(args.kind)
    if args.out is None:
        sys.stdout.write(text)
        return EXIT_OK
    if not args.out.strip():
        raise UsageError("--out: empty file name")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out: {out} is a directory")
    out.write_text(text)  # an OSError (no such directory, not writable) is reported by main
    return EXIT_OK


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="chs-ocp",
        description="Dynamics, simulation and control of continuous haulage systems.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    for name, text in (("simulate", "simulate a scenario open loop"),
                       ("optimize", "solve the scenario's trajectory optimization ([ocp])"),
                       ("linearize", "trim and linearize the scenario's model ([linearize])"),
                       ("mpc", "run the scenario's closed-loop NMPC ([mpc])"),
                       ("feasibility", "can the train make the [feasibility] turn in the "
                                       "[mine]? verdict.json and the worst pose"),
                       ("run", "do what the scenario's `run` key says")):
        cmd = commands.add_parser(name, help=text, description=text)
        cmd.add_argument("file", help="scenario file, e.g. problems/open_loop_turn.toml")
        cmd.add_argument("--out", metavar="DIR",
                         help="output directory (default: results/<scenario name>/)")
        cmd.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                         help="override a scenario key (simulate.t_final=30) or a model key "
                              "(model.terrain.mu_y=0.6); repeatable; TOML values")
        cmd.add_argument("--method", help="integration method: cvodes, idas, rk4, collocation "
                                          "(same as --set simulate.method=...)")
        cmd.add_argument("--quiet", action="store_true", help="no progress display")
    text = "run the scenario's run over a grid or a sample of scenario and model keys, on Dask"
    sweep = commands.add_parser("sweep", help=text, description=text)
    sweep.add_argument("file", help="sweep file (e.g. problems/sweeps/robustness_map.toml) or "
                                    "scenario file (its [sweep] table)")
    sweep.add_argument("--out", metavar="DIR", help="output directory (default: "
                                                    "results/<sweep file's name>/, or "
                                                    "results/<scenario name>_sweep/)")
    sweep.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                       help="override a key of every case (as for run); repeatable")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    add_sweep_arguments(sweep)
    text = ("fit floor keys of a model file to a logged run: estimate, standard errors, "
            "what the log identifies, and a model file with the estimated floor")
    add_estimate_arguments(commands.add_parser("estimate", help=text, description=text))
    text = "summary table of a saved run or sweep; re-plot into DIR"
    show = commands.add_parser("show", help=text, description=text)
    show.add_argument("dir", help="result directory, e.g. results/open_loop_turn")
    show.add_argument("--animate", action="store_true", help="also re-draw animation.gif")
    text = "JSON Schema of a kind of input file (for editors)"
    schema = commands.add_parser("schema", help=text, description=text)
    schema.add_argument("kind", choices=list(FILE_KINDS), help=", ".join(
        f"{name}: {kind.title}" for name, kind in FILE_KINDS.items()))
    schema.add_argument("--out", metavar="FILE", help="write the schema to FILE (default: "
                                                      "print it)")
    return parser


def _output_directory(option: str | None, name: str) -> Path:
    """The run's output directory, checked before anything runs: ``--out`` must name a
    directory (existing or not), not a file and not the empty string."""
    if option is None:
        return RESULTS_DIR / name
    if not option.strip():
        raise UsageError("--out: empty directory name")
    out = Path(option)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    return out


def _one_line_notice(message, category, filename, lineno, file=None, line=None) -> None:
    """Show a warning of a command-line run as one line on stderr, without the source line."""
    print(f"chs-ocp: {category.__name__}: {message}", file=sys.stderr)


def _estimate(args: argparse.Namespace) -> int:
    """``estimate``: floor keys fitted to a log (:mod:`chs_ocp.runs.estimate`)."""
    return estimate_command(args, lambda text: _note(args, text))


_COMMANDS = {"show": _show, "schema": _schema, "sweep": _sweep, "estimate": _estimate}
"""The commands other than the runs (:func:`_run`)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the module docstring).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 1 run stopped early, 2 bad input, 3 unexpected error, 130 interrupted.
    """
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse has printed its usage message
        return EXIT_OK if exc.code == 0 else EXIT_BAD_INPUT
    handler = logging.StreamHandler(sys.stderr)  # e.g. "compiling ... (about 10 s)"
    handler.setFormatter(logging.Formatter("chs-ocp: %(message)s"))
    logger = logging.getLogger("chs_ocp")
    level = logger.level
    if not getattr(args, "quiet", True):
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    mark = signals_received()
    try:
        with warnings.catch_warnings(), stop_signals():
            end_with_parent()  # a sweep's case: stop with the worker that started it
            warnings.simplefilter("always", SchemaNotice)
            warnings.showwarning = _one_line_notice
            code = _COMMANDS.get(args.command, _run)(args)
        if signals_received() == mark:
            return code
        return _interrupted()  # a stop signal some library call swallowed: not a normal end
    except (UsageError, InputFileError) as exc:
        print(f"chs-ocp: error: {exc}", file=sys.stderr)
    except OSError as exc:
        print(f"chs-ocp: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
    except KeyboardInterrupt:
        return _interrupted()
    except Exception as exc:
        if signals_received() != mark:  # a stop signal that numpy or CasADi turned into an error
            return _interrupted()
        # a bug: the traceback for the report, and its own exit code
        traceback.print_exc()
        print(f"chs-ocp: internal error: {type(exc).__name__}: {exc} (a bug: please report "
              "it with the traceback above)", file=sys.stderr)
        return EXIT_ERROR
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    return EXIT_BAD_INPUT


def _interrupted() -> int:
    print("chs-ocp: interrupted (files written so far are kept)", file=sys.stderr)
    return EXIT_INTERRUPTED


_T_FINAL_TABLE = {RunKind.SIMULATE: "simulate", RunKind.MPC: "mpc"}
"""The table whose ``t_final`` a problem script's ``--t-final`` sets, by run kind."""


def _run_of(path: str | os.PathLike) -> RunKind | None:
    """The ``run`` of a scenario file, or None if the file cannot be read (main reports it)."""
    try:
        with open(path, "rb") as file:
            return RunKind(tomllib.load(file).get("run"))
    except (OSError, ValueError, tomllib.TOMLDecodeError):
        return None


def main_for_scenario(path: str | os.PathLike, argv: Sequence[str] | None = None) -> int:
    """Entry of a problem script: ``chs-ocp run`` on one scenario file, few options.

    ``python problems/<name>.py [--out DIR] [--t-final T] [--set KEY=VALUE ...] [--quiet]`` is
    ``chs-ocp run problems/<name>.toml`` with the same options (``--t-final T`` is
    ``--set simulate.t_final=T``, or ``mpc.t_final`` for an NMPC scenario; an error for an
    optimization); the default output directory is ``results/<name>/``.

    Parameters
    ----------
    path : str or os.PathLike
        The scenario file, e.g. ``Path(__file__).with_suffix(".toml")``.
    argv : sequence of str, optional
        Arguments without the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code of :func:`main`.
    """
    parser = argparse.ArgumentParser(
        prog=Path(path).with_suffix(".py").name,
        description=f"chs-ocp run {Path(path).name}: writes result.npz, summary.json, the "
                    "figures and animation.gif",
    )
    parser.add_argument("--out", metavar="DIR", help="output directory (default: "
                                                     "results/<scenario name>/)")
    parser.add_argument("--t-final", type=float, metavar="T",
                        help="simulate only the first T seconds (simulate and mpc "
                             "scenarios)")
    parser.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                        help="as chs-ocp run --set")
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return EXIT_OK if exc.code == 0 else EXIT_BAD_INPUT
    forwarded = ["run", str(path)]
    if args.out is not None:
        forwarded += ["--out", args.out]
    if args.t_final is not None:
        table = _T_FINAL_TABLE.get(_run_of(path))
        if table is None:
            print(f"chs-ocp: error: {path}: --t-final applies to simulate and mpc runs only "
                  "(an ocp run's horizon is [ocp] duration or free)", file=sys.stderr)
            return EXIT_BAD_INPUT
        forwarded += ["--set", f"{table}.t_final={args.t_final!r}"]
    for item in args.set:
        forwarded += ["--set", item]
    if args.quiet:
        forwarded.append("--quiet")
    return main(forwarded)


if __name__ == "__main__":
    sys.exit(main())
