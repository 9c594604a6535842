"""Sweeps on Dask (chs_ocp.sweep.engine): a grid on a local cluster of two workers gives the
runs one by one, failures are recorded, a resumed sweep runs only what is missing, Ctrl-C
keeps the finished cases, and a separately started scheduler and worker run a sweep too."""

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
from chs_ocp.sim.results import load_result
from chs_ocp.sweep import engine, execute
from chs_ocp.sweep.cases import prepare_cases
from chs_ocp.sweep.engine import run_sweep, unfinished
from chs_ocp.sweep.execute import CASE_FILE, case_record, finished, read_record, run_case
from chs_ocp.sweep.spec import SweepSpec
from chs_ocp.sweep.table import load_sweep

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


def test_a_failing_case_is_recorded_and_the_others_finish(tmp_path):
    """Case 1 fails (its run refuses the dolly placement); cases 0 and 2 are the same run
    (the same effective inputs): it runs once, both rows get its record."""
    spec = SweepSpec.build(values=["initial.e_d=2.0,10.0,2.0"], timeout=None)
    result = run_sweep(TRAIN, spec, tmp_path, workers=2, sets={"simulate.t_final": 1.0})
    rows = result.rows()
    assert [r["status"] for r in rows] == ["completed", "bad_input", "completed"]
    assert rows[0]["success"] is True and rows[1]["success"] is False
    assert "initial.e_d" in rows[1]["message"] and "travel" in rows[1]["message"]
    assert rows[1]["exit_code"] == 2
    assert rows[0]["key"] == rows[2]["key"] and [r["case"] for r in rows] == [0, 1, 2]
    assert len(list((tmp_path / "cases").iterdir())) == 2
    assert (rows[0]["t_end_s"], rows[0]["wall_s"]) == (rows[2]["t_end_s"], rows[2]["wall_s"])


def test_a_case_past_its_timeout_is_stopped_and_recorded(tmp_path):
    spec = SweepSpec.build(values=["simulate.t_final=3600.0"], timeout=3.0)
    result = run_sweep(SHORT, spec, tmp_path, workers=1, sets={"simulate.dt": 0.01})
    (row,) = result.rows()
    assert row["status"] == "timeout" and "timeout of 3 s" in row["message"]
    assert row["wall_s"] < 60.0  # the 3600 s run takes about a minute
    assert not _hidden(tmp_path)


def _start(argv: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, **kw)


def test_ctrl_c_keeps_the_finished_cases_and_saves_the_running_one(tmp_path):
    """A short and a long case on two workers; Ctrl-C once the short one is finished, as a
    terminal sends it: SIGINT to the whole process group (the sweep, its cluster's
    processes)."""
    out = tmp_path / "s"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "chs_ocp.cli", "sweep", str(SHORT), "--out", str(out),
         "--values", "simulate.t_final=2.0,1800.0", "--set", "simulate.dt=0.01",
         "--workers", "2", "--quiet"], stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    deadline = time.monotonic() + 240
    records = []
    while time.monotonic() < deadline and sweep.poll() is None:
        records = [read_record(d) for d in (out / "cases").glob("*")] if out.exists() else []
        if any(r is not None for r in records):
            break
        time.sleep(0.5)
    assert sweep.poll() is None, sweep.stderr.read()
    long_case = next(d for d in (out / "cases").glob("*") if read_record(d) is None)
    assert not (long_case / "summary.json").exists()  # still simulating
    os.killpg(sweep.pid, signal.SIGINT)
    _, err = sweep.communicate(timeout=240)
    assert sweep.returncode == 130, err
    table = pd.read_csv(out / "table.csv")
    assert sorted(table["status"]) == ["completed", "interrupted"]
    saved = load_result(long_case)
    assert saved.stats["stop_reason"] == "interrupted"
    assert 0.0 < saved.t[-1] < 1800.0
    assert not _hidden(out)


def test_a_sweep_on_a_separately_started_scheduler_and_worker(tmp_path, capsys):
    address_file = tmp_path / "scheduler.json"
    scheduler = _start(["-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                        "--no-dashboard", "--scheduler-file", str(address_file)])
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not address_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(address_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _start(["-m", "dask", "worker", address, "--nthreads", "1",
                         "--no-dashboard", "--name", "separate"],
                        env={**os.environ, "MPLBACKEND": "Agg"})
        out = tmp_path / "s"
        code = main(["sweep", str(SHORT), "--out", str(out), "--scheduler", address,
                     "--values", "simulate.t_final=1.0,2.0", "--quiet"])
        assert code == 0, capsys.readouterr().err
        result = load_sweep(out)
        assert result.counts() == {"completed": 2}
        assert [r["metrics"]["t_end_s"] for r in result.records.values()] == [1.0, 2.0]
    finally:
        for process in (worker, scheduler):
            if process is not None:
                process.terminate()
                process.wait(timeout=30)


def test_an_unreachable_scheduler_is_one_line_naming_the_address(tmp_path, capsys,
                                                                  monkeypatch):
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 1.0)
    code = main(["sweep", str(SHORT), "--out", str(tmp_path / "s"), "--quiet",
                 "--values", "simulate.t_final=1.0", "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("chs-ocp: error:") and "tcp://127.0.0.1:9" in err
    assert "\n" not in err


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
