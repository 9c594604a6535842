"""Sweeps on Dask (chs_ocp.sweep.engine): a grid on a local cluster of two workers gives the
runs one by one, its table reads back, a resumed sweep runs only what is missing, records
read only what their attempt wrote, a stop leaves other sweeps alone. (Failures, timeouts,
Ctrl-C and separate schedulers: tests/test_sweep_faults.py.)"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from chs_ocp.cli import main
from chs_ocp.runs.sweep_table import SweepSpec
from chs_ocp.sim.results import load_result
from chs_ocp.sweep import execute
from chs_ocp.sweep.cases import prepare_cases
from chs_ocp.sweep.engine import run_sweep, unfinished
from chs_ocp.sweep.execute import CASE_FILE, case_record, finished, read_record, run_case

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
SHORT = PROBLEMS / "mbc_turn.toml"  # one MBC: quick to build and to run
TRAIN = PROBLEMS / "open_loop_turn.toml"  # three MBCs (dollies: initial.e_d is checked)

GRID = SweepSpec.build(grid=["model.terrain.mu_x=0.05:0.1:2"],
                       values=["simulate.t_final=2.0,3.0"])

pytestmark = pytest.mark.timeout(400)


def _hidden(directory: Path) -> list[Path]:
    return [p for p in directory.rglob(".*")]


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "grid"
    notes: list[str] = []
    result = run_sweep(SHORT, GRID, out, workers=2, note=notes.append)
    return out, result, notes


def test_a_grid_on_two_workers_gives_the_runs_one_by_one(grid_sweep, tmp_path):
    out, result, notes = grid_sweep
    assert any("2 worker(s)" in n for n in notes)
    assert result.counts() == {"completed": 4}
    finals = set()
    for case in result.cases:
        alone = tmp_path / f"alone{case['index']}"
        sets = [f"{k}={v!r}" for k, v in case["values"].items()]
        argv = ["run", str(SHORT), "--out", str(alone), "--quiet"]
        assert main([*argv, *[a for s in sets for a in ("--set", s)]]) == 0
        mine = load_result(alone)
        swept = load_result(out / "cases" / case["key"])
        np.testing.assert_array_equal(swept.t, mine.t)
        np.testing.assert_allclose(swept.x, mine.x, rtol=1e-12, atol=1e-12)
        assert swept.metrics == mine.metrics
        finals.add(round(float(mine.x[-1, 0]), 9))
    assert len(finals) == 4  # the cases differ: the comparison is not of one run with itself


def test_the_table_has_a_row_per_case_and_reads_back(grid_sweep, capsys):
    out, result, _ = grid_sweep
    csv = pd.read_csv(out / "table.csv")
    parquet = pd.read_parquet(out / "table.parquet")
    assert len(csv) == len(parquet) == 4
    assert list(csv["model.terrain.mu_x"]) == [0.05, 0.05, 0.1, 0.1]
    assert list(parquet["simulate.t_final"]) == [2.0, 3.0, 2.0, 3.0]
    assert parquet["status"].tolist() == ["completed"] * 4
    np.testing.assert_allclose(csv["t_end_s"], [2.0, 3.0, 2.0, 3.0])
    for (_, row), case in zip(parquet.iterrows(), result.cases, strict=True):
        summary = json.loads((out / "cases" / case["key"] / "summary.json").read_text())
        assert row["key"] == case["key"]
        assert row["max_abs_slip.max"] == pytest.approx(max(summary["metrics"]["max_abs_slip"]))
    map_png = out / "map_wall_s.png"
    map_png.unlink()
    assert main(["show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "4 cases (4 completed)" in shown and shown.count("completed") == 5
    assert map_png.is_file()
    assert not _hidden(out)


def test_a_resumed_sweep_runs_only_the_missing_cases(grid_sweep):
    out, result, _ = grid_sweep
    missing = out / "cases" / result.cases[2]["key"]
    (missing / CASE_FILE).unlink()
    kept = {c["key"]: (out / "cases" / c["key"] / CASE_FILE).stat().st_mtime_ns
            for c in result.cases if c["index"] != 2}
    notes: list[str] = []
    again = run_sweep(SHORT, GRID, out, workers=2, note=notes.append)
    assert any(n.startswith("1 of 4 cases") for n in notes)
    assert again.counts() == {"completed": 4}
    assert read_record(missing)["status"] == "completed"
    for key, mtime in kept.items():
        assert (out / "cases" / key / CASE_FILE).stat().st_mtime_ns == mtime


def test_force_and_changed_inputs_select_the_cases_to_run(grid_sweep):
    out, _, _ = grid_sweep
    tasks = prepare_cases(SHORT, GRID, out)
    assert unfinished(tasks, force=False) == []
    assert unfinished(tasks, force=True) == tasks
    changed = prepare_cases(SHORT, GRID, out, sets={"simulate.dt": 0.1})
    assert unfinished(changed, force=False) == changed  # other inputs: other directories


def _task(tmp_path: Path, sweep: str = "a", timeout: float | None = None):
    (task,) = prepare_cases(SHORT, SweepSpec.build(values=["simulate.t_final=1.0"],
                                                   timeout=timeout), tmp_path)
    return dataclasses.replace(task, sweep=sweep)


def test_records_read_only_what_the_attempt_wrote(tmp_path):
    """Exit 1 without a summary of this attempt is an error, not the run's verdict; a summary
    left by an earlier attempt is not read; a timeout under the same timeout is finished."""
    task = _task(tmp_path, timeout=60.0)
    directory = Path(task.directory)
    directory.mkdir(parents=True)
    (directory / "summary.json").write_text(json.dumps(
        {"success": True, "message": "", "kind": "simulation", "metrics": {"t_end_s": 9.0}}))
    old = time.time() - 3600.0
    os.utime(directory / "summary.json", (old, old))
    record = case_record(task, 1, False, 5.0, since=time.time())
    assert record["status"] == "error" and record["metrics"] == {}
    assert case_record(task, 1, False, 5.0, since=old)["status"] == "stopped"
    assert case_record(task, -11, False, 5.0)["status"] == "crashed"
    assert "SIGSEGV" in case_record(task, -11, False, 5.0)["message"]
    timed_out = case_record(task, None, True, 60.0, since=time.time())
    assert timed_out["status"] == "timeout" and finished(timed_out, task)
    assert not finished(timed_out, dataclasses.replace(task, timeout=120.0))
    assert not finished(record, task) and not finished(None, task)


def test_stopping_a_sweep_leaves_the_runs_of_another_alone(tmp_path, monkeypatch):
    """stop_cases(sweep) signals that sweep's runs and keeps its queued cases from starting;
    a run of another sweep on the same worker goes on."""
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    mine = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    monkeypatch.setitem(execute._RUNNING, "other", {other.pid: other})
    monkeypatch.setitem(execute._RUNNING, "mine", {mine.pid: mine})
    try:
        assert execute.running_cases("mine") == 1
        assert execute.stop_cases("mine") == 1
        assert mine.wait(timeout=30) == -signal.SIGTERM
        assert other.poll() is None
        record = run_case(_task(tmp_path, sweep="mine"))
        assert record["status"] == "not_run" and not (tmp_path / "cases").exists()
    finally:
        execute._STOPPED.discard("mine")
        for process in (other, mine):
            process.kill()
            process.wait()
