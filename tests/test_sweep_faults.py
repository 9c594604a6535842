"""Sweeps on Dask against their failures (chs_ocp.sweep.engine): a failing case recorded while
the others finish, a timeout, Ctrl-C to the whole process group, a separately started
scheduler and worker, an unreachable scheduler. (tests/test_sweep.py: results, table,
resume.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from chs_ocp.cli import main
from chs_ocp.runs.sweep_table import SweepSpec
from chs_ocp.sim.results import load_result
from chs_ocp.sweep import engine
from chs_ocp.sweep.engine import run_sweep
from chs_ocp.sweep.execute import read_record
from chs_ocp.sweep.table import load_sweep

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
SHORT = PROBLEMS / "mbc_turn.toml"  # one MBC: quick to build and to run
TRAIN = PROBLEMS / "open_loop_turn.toml"  # three MBCs (dollies: initial.e_d is checked)

pytestmark = pytest.mark.timeout(400)


def _hidden(directory: Path) -> list[Path]:
    return list(directory.rglob(".*"))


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

@pytest.mark.slow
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

@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_cases_and_saves_the_running_one(tmp_path):
    """A short and a long case on two workers; Ctrl-C once the short one is finished, as a
    terminal sends it: SIGINT to the whole process group (the sweep, its cluster's
    processes)."""
    out = tmp_path / "s"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "chs_ocp.cli", "sweep", str(SHORT), "--out", str(out),
         "--values", "simulate.t_final=2.0,3600.0", "--set", "simulate.dt=0.01",
         "--workers", "2"], stderr=subprocess.PIPE, text=True, start_new_session=True)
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
    assert "could not" not in err and "did not take the stop" not in err, err
    table = pd.read_csv(out / "table.csv")
    assert sorted(table["status"]) == ["completed", "interrupted"]
    saved = load_result(long_case)
    assert saved.stats["stop_reason"] == "interrupted"
    assert 0.0 < saved.t[-1] < 3600.0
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
