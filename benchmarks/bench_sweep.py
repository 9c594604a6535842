"""Scaling of a sweep (issue 15 item 6): one 16-case sweep on 1 and 2 local workers, on a
scheduler and two workers started as separate processes, and the cases run one by one in one
process, the loop a user would write instead.

The cases: ``problems/mbc_turn.toml`` (one MBC through its turn) cut to ``--t-final`` seconds,
over 16 values of the plant's ``mu_x``; each writes its result files, figures and animation,
as every run does. Rows, all in one run of this script on this machine, in the order
given (``--rounds`` repeats the whole set, interleaved): wall time of the sweep (from the
first case submitted to the table written, the cluster's start-up excluded and reported
apart), speed-up over the one-by-one loop and over one worker, the median wall time of a
case as its worker saw it (its ``chs-ocp run`` process included), and the overhead per case:
``workers x wall / cases`` minus the median time of the same case in the one-by-one loop,
i.e. what running a case as a task in its own process costs beyond the run itself.

    python benchmarks/bench_sweep.py            # sweep.{json,md,meta.json}, about 8 min
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import common

from chs_ocp.runs.dispatch import run_scenario
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.runs.sweep_table import SweepSpec
from chs_ocp.sweep import engine

SCENARIO = common.REPO_ROOT / "problems" / "mbc_turn.toml"
COLUMNS = (
    common.Column("engine", "engine"),
    common.Column("workers", "workers", "d"),
    common.Column("cases", "cases", "d"),
    common.Column("startup_s", "cluster start [s]", ".1f"),
    common.Column("wall_s", "sweep wall [s]", ".1f"),
    common.Column("speedup_vs_loop", "speed-up vs loop", ".2f"),
    common.Column("speedup_vs_one_worker", "speed-up vs 1 worker", ".2f"),
    common.Column("case_median_s", "case median [s]", ".2f"),
    common.Column("overhead_per_case_s", "overhead per case [s]", ".2f"),
)


def _spec(n: int) -> SweepSpec:
    return SweepSpec.build(grid=[f"model.terrain.mu_x=0.04:0.09:{n}"])


def _loop(n: int, t_final: float, out: Path) -> dict[str, Any]:
    """The cases one by one in this process (run_scenario, as chs-ocp run does)."""
    times = []
    tic = time.perf_counter()
    for case in _spec(n).cases():
        sets = {**case.values, "simulate.t_final": t_final}
        start = time.perf_counter()
        run_scenario(load_scenario(SCENARIO, sets), out / f"case{case.index}")
        times.append(time.perf_counter() - start)
    return {"engine": "one by one, one process", "workers": 1, "cases": n, "startup_s": 0.0,
            "wall_s": time.perf_counter() - tic, "case_median_s": statistics.median(times)}


def _sweep(n: int, t_final: float, out: Path, workers: int | None,
           scheduler: str | None) -> dict[str, Any]:
    tic = time.perf_counter()
    client = engine.connect(scheduler, workers)
    client.wait_for_workers(workers or 2, timeout=120)
    startup = time.perf_counter() - tic
    original = engine.connect
    engine.connect = lambda *args: client  # the cluster's start-up is timed apart
    try:
        tic = time.perf_counter()
        result = engine.run_sweep(SCENARIO, _spec(n), out, workers=workers,
                                  scheduler=scheduler, sets={"simulate.t_final": t_final})
        wall = time.perf_counter() - tic
    finally:
        engine.connect = original
    walls = [r["wall_s"] for r in result.records.values()]
    assert result.counts() == {"completed": n}, result.counts()
    return {"engine": "Dask, local cluster" if scheduler is None else
            "Dask, separate scheduler + 2 workers", "workers": workers or 2, "cases": n,
            "startup_s": startup, "wall_s": wall, "case_median_s": statistics.median(walls)}


def _separate(n: int, t_final: float, out: Path) -> dict[str, Any]:
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1."""
    address_file = out / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    processes = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host",
                                   "127.0.0.1", "--port", "0", "--no-dashboard",
                                   "--scheduler-file", str(address_file)], **quiet)]
    try:
        deadline = time.monotonic() + 120
        while not address_file.is_file():
            if time.monotonic() > deadline or processes[0].poll() is not None:
                raise RuntimeError("dask scheduler did not start")
            time.sleep(0.2)
        address = json.loads(address_file.read_text())["address"]
        for i in range(2):
            processes.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                 "--no-dashboard", "--name", f"w{i}"], **quiet))
        return _sweep(n, t_final, out / "cases", None, address)
    finally:
        for process in reversed(processes):
            process.terminate()
            process.wait(timeout=60)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``sweep.json``, ``sweep.md`` and ``sweep.meta.json``."""
    parser = common.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=16)
    parser.add_argument("--t-final", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args(argv)
    n, t_final = (4, 2.0) if args.quick else (args.cases, args.t_final)
    scratch = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    rows: list[dict[str, Any]] = []
    try:
        _loop(1, t_final, scratch / "warm")  # the model's compiled code in the cache
        for r in range(args.rounds):
            rows.append(_loop(n, t_final, scratch / f"loop{r}"))
            for workers in (1, 2):
                rows.append(_sweep(n, t_final, scratch / f"local{workers}-{r}", workers,
                                   None))
            sep = scratch / f"separate{r}"
            sep.mkdir()
            rows.append(_separate(n, t_final, sep))
            for row in rows[-4:]:
                print(f"{row['engine']:40s} {row['workers']} workers  wall "
                      f"{row['wall_s']:6.1f} s", flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    loop = statistics.median(r["wall_s"] for r in rows if r["engine"].startswith("one"))
    loop_case = statistics.median(r["case_median_s"] for r in rows
                                  if r["engine"].startswith("one"))
    one = statistics.median(r["wall_s"] for r in rows if r["workers"] == 1
                            and r["engine"].startswith("Dask"))
    for row in rows:
        row["speedup_vs_loop"] = loop / row["wall_s"]
        row["speedup_vs_one_worker"] = one / row["wall_s"]
        row["overhead_per_case_s"] = row["workers"] * row["wall_s"] / row["cases"] - loop_case
    notes = [
        f"{n} cases of problems/mbc_turn.toml cut to {t_final:g} s (plant mu_x 0.04..0.09), "
        "each writing its result files, figures and animation; every row in this one run, "
        f"{args.rounds} round(s). Sweep wall: first case submitted to table written; the "
        "cluster's start-up is the column before.",
        "Overhead per case: workers x wall / cases minus the median case time of the "
        "one-by-one loop (what a case costs as a Dask task in its own chs-ocp process).",
    ]
    common.write_results(args.out, "sweep", rows, COLUMNS, "Sweeps on Dask: scaling",
                         {"quick": args.quick, "cases": n, "t_final": t_final,
                          "rounds": args.rounds}, notes)
    return rows


if __name__ == "__main__":
    main()
