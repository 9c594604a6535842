"""``chs-ocp sweep`` and ``chs-ocp show SWEEP_DIR``: the command line of a sweep.

:func:`add_arguments` declares the options, :func:`sweep_command` runs them
(:func:`chs_ocp.sweep.engine.run_sweep`), :func:`show_sweep` prints a saved sweep's table and
re-draws its figures.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from chs_ocp.runs.scenario import load_scenario
from chs_ocp.runs.sweep_table import SweepSpec, SweepSpecError, is_sweep_file, load_sweep_file
from chs_ocp.sweep.engine import run_sweep
from chs_ocp.sweep.execute import FINISHED
from chs_ocp.sweep.progress import ProgressBar
from chs_ocp.sweep.table import CSV_FILE, SweepResult, load_sweep
from chs_ocp.viz.sweep import SWEEP_METRICS

__all__ = ["add_arguments", "print_table", "show_sweep", "sweep_command"]

_MAX_ROWS = 40


def add_arguments(cmd: argparse.ArgumentParser) -> None:
    """The options of ``chs-ocp sweep`` (besides ``FILE``, ``--out``, ``--set``, ``--quiet``)."""
    cmd.add_argument("--grid", metavar="KEY=START:STOP:N", action="append", default=[],
                     help="N evenly spaced values of KEY (repeatable), e.g. "
                          "model.terrain.mu_y=0.4:0.8:5")
    cmd.add_argument("--values", metavar="KEY=V1,V2,...", action="append", default=[],
                     help="listed values of KEY (TOML values; repeatable), e.g. "
                          "mpc.prediction=kinematic,dynamic")
    cmd.add_argument("--sample", metavar="KEY=DIST(...)", action="append", default=[],
                     help="draw KEY from uniform(a,b), loguniform(a,b), normal(m,s), "
                          "truncnormal(m,s,a,b) or choice(v1,...) (repeatable)")
    cmd.add_argument("--link", metavar="KEY=OTHER", action="append", default=[],
                     help="KEY takes the value of the swept key OTHER in every case, e.g. "
                          "mine.crosscut_width=mine.entry_width")
    cmd.add_argument("--samples", type=int, metavar="N", help="number of draws of the "
                                                              "sampled keys")
    cmd.add_argument("--seed", type=int, metavar="S", help="sweep seed (default: [sweep] "
                                                           "seed, else 0)")
    cmd.add_argument("--timeout", type=float, metavar="SECONDS",
                     help="stop a case still running after SECONDS (recorded as timeout)")
    cmd.add_argument("--scheduler", metavar="ADDRESS",
                     help="an existing Dask scheduler (tcp://host:8786 or a scheduler file); "
                          "default: a local cluster")
    cmd.add_argument("--workers", type=int, metavar="N",
                     help="worker processes of the local cluster (default: one per core)")
    cmd.add_argument("--force", action="store_true", help="run finished cases again")


def sweep_command(args: argparse.Namespace, sets: dict[str, object],
                  usage_error: type[Exception], note: Callable[[str], None]) -> int:
    """Run ``chs-ocp sweep`` on a scenario file (its ``[sweep]``) or a sweep file (its
    scenario, ``[set]`` under ``--set``, and ``[sweep]``); returns the exit code (0: every
    case ran to its end; 1: some could not run). Bad options raise ``usage_error``."""
    if args.workers is not None and args.workers < 1:
        raise usage_error(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise usage_error("--workers is for the local cluster; the scheduler at --scheduler "
                          "has its own workers")
    if args.timeout is not None and not args.timeout > 0:
        raise usage_error(f"--timeout must be > 0 s, got {args.timeout:g}")
    if is_sweep_file(args.file):
        sweep_file, scenario_file = load_sweep_file(args.file)
        sets = {**sweep_file.set, **sets}
        table, name = sweep_file.sweep, sweep_file.name
    else:
        scenario_file, table, name = Path(args.file), None, None
    scenario = load_scenario(scenario_file, sets)
    table = scenario.sweep if table is None else table
    try:
        spec = SweepSpec.build(table, grid=args.grid, values=args.values,
                               sample=args.sample, link=args.link, samples=args.samples,
                               seed=args.seed, timeout=args.timeout)
    except SweepSpecError as exc:
        raise usage_error(f"{args.file}: {exc}") from None
    out = Path(args.out) if args.out else Path("results") / (name or f"{scenario.name}_sweep")
    if out.exists() and not out.is_dir():
        raise usage_error(f"--out: {out} exists and is not a directory")
    note(f"sweep of {scenario.name} ({scenario.run.value}): {spec.count} cases over "
         f"{', '.join(spec.keys)} -> {out}")
    progress = None if args.quiet else ProgressBar(sys.stderr)
    result = run_sweep(scenario_file, spec, out, sets=sets, scheduler=args.scheduler,
                       workers=args.workers, force=args.force, progress=progress, note=note)
    print_table(result)
    unfinished = {s: n for s, n in result.counts().items() if s not in FINISHED}
    if unfinished:
        print(f"chs-ocp: {sum(unfinished.values())} case(s) could not run to their end ("
              + ", ".join(f"{n} {s}" for s, n in unfinished.items())
              + f"); their messages are in {out / CSV_FILE}", file=sys.stderr)
        return 1
    return 0


def print_table(result: SweepResult, stream: Any = None) -> None:
    """Counts per status and the table's main columns (at most 40 rows) on ``stream``."""
    stream = stream or sys.stdout
    frame = result.frame()
    counts = ", ".join(f"{n} {s}" for s, n in result.counts().items())
    succeeded = int(frame["success"].fillna(False).astype(bool).sum()) if len(frame) else 0
    print(f"{result.directory}: {len(frame)} cases ({counts}); {succeeded} succeeded",
          file=stream)
    columns = ["case", *[k for k in result.keys if k in frame], "status", "success",
               *[m for m in SWEEP_METRICS if m in frame and m not in ("success", "wall_s")]]
    shown = frame[columns].rename(columns={k: k.rsplit(".", 1)[-1] for k in result.keys})
    text = shown.head(_MAX_ROWS).to_string(index=False, float_format=lambda v: f"{v:.4g}")
    print(text, file=stream)
    if len(frame) > _MAX_ROWS:
        print(f"... {len(frame) - _MAX_ROWS} more rows in {result.directory / CSV_FILE}",
              file=stream)
    if result.sampled:
        for rate in result.failure_rates():
            print(f"failure rate ({rate['group']}): {rate['failed']} of {rate['cases']} = "
                  f"{rate['failure_rate']:.1%}, {rate['confidence']:.0%} interval "
                  f"[{rate['ci_low']:.1%}, {rate['ci_high']:.1%}] (Clopper-Pearson)",
                  file=stream)


def show_sweep(directory: Path) -> int:
    """``chs-ocp show SWEEP_DIR``: the table, and the table files and figures re-written."""
    result = load_sweep(directory)
    result.write()
    print_table(result)
    return 0
