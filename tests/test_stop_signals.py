"""SIGTERM ends a run the way Ctrl-C does (chs_ocp.sim.interrupt.stop_signals): what was
computed is saved and marked interrupted, exit code 130, no temporary file left behind --
during the simulation and while the figures are written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from chs_ocp.sim.interrupt import DeferredStop, interruptible, signals_received, stop_signals
from chs_ocp.sim.results import load_result

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
SHORT = PROBLEMS / "mbc_turn.toml"

pytestmark = pytest.mark.timeout(300)


def _swallowing_solver(signum: int) -> None:
    """What CVODES does when its right-hand side fails: the KeyboardInterrupt of a stop signal
    is caught inside and the call succeeds."""
    try:
        os.kill(os.getpid(), signum)
        time.sleep(0.5)  # the handler runs here
    except KeyboardInterrupt:
        pass


def _reporting_solver(signum: int) -> None:
    """What IPOPT does: the interruption comes back as a solver error."""
    try:
        _swallowing_solver(signum)
    finally:
        raise RuntimeError("Error in Function::call for 'solver' [IpoptInterface]")


@pytest.mark.parametrize("solver", [_swallowing_solver, _reporting_solver])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_inside_a_casadi_call_is_an_interrupt(solver, signum):
    """Whether the call swallowed the signal or reported it as a failure, the block ends with
    KeyboardInterrupt; an error without a signal passes unchanged."""
    with stop_signals(), pytest.raises(KeyboardInterrupt):
        with interruptible():
            solver(signum)
    with stop_signals(), pytest.raises(RuntimeError, match="IpoptInterface"):
        with interruptible():
            raise RuntimeError("Error in Function::call for 'solver' [IpoptInterface]")


def _converting_solver(signum: int) -> None:
    """What numpy's conversion of a CasADi matrix does with an interrupt raised inside it."""
    try:
        _swallowing_solver(signum)
    finally:
        raise SystemError("<function DM.__array__> returned a result with an exception set")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_turned_into_another_error_is_an_interrupt(signum):
    with stop_signals(), pytest.raises(KeyboardInterrupt):
        with interruptible():
            _converting_solver(signum)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_time_loop_stops_at_its_next_check_not_where_the_signal_lands(signum):
    """Inside DeferredStop the signal is noted and counted; the loop's check raises; a signal
    after the last check is raised when the block ends; CasADi calls still stop at once."""
    mark = signals_received()
    reached = []
    with stop_signals(), pytest.raises(KeyboardInterrupt):
        with DeferredStop() as stop:
            os.kill(os.getpid(), signum)
            time.sleep(0.2)  # the handler has run: nothing was raised in the middle
            reached.append("after the signal")
            assert stop.pending()
            stop.check()
            reached.append("after the check")
    assert reached == ["after the signal"] and signals_received() == mark + 1
    with stop_signals(), pytest.raises(KeyboardInterrupt):
        with DeferredStop():
            os.kill(os.getpid(), signum)
            time.sleep(0.2)
            reached.append("end of the block")
    assert reached[-1] == "end of the block"
    with stop_signals(), DeferredStop() as stop, pytest.raises(KeyboardInterrupt):
        with interruptible():
            _swallowing_solver(signum)
    assert not stop.pending()  # the interrupt was raised by interruptible()
    with stop_signals(), DeferredStop() as stop:
        stop.check()  # no signal: nothing raised


def _run_until(out: Path, line_start: str, *sets: str, scenario: Path = SHORT,
               command: str = "simulate") -> subprocess.Popen:
    """Start ``chs-ocp COMMAND`` and return once it printed a line starting ``line_start``."""
    argv = [sys.executable, "-m", "chs_ocp.cli", command, str(scenario), "--out", str(out)]
    for item in sets:
        argv += ["--set", item]
    process = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                               text=True, bufsize=1)
    deadline = time.monotonic() + 200
    for line in process.stderr:
        if line.startswith(line_start) or time.monotonic() > deadline:
            return process
    raise AssertionError(f"the run ended before printing {line_start!r}")


def _hidden(out: Path) -> list[str]:
    return [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_sigterm_during_the_simulation_saves_the_part_simulated(tmp_path):
    out = tmp_path / "run"
    process = _run_until(out, "step", "simulate.t_final=3600.0")
    time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    process.communicate(timeout=200)
    assert process.returncode == 130
    result = load_result(out)
    assert result.stats["stop_reason"] == "interrupted" and result.message == "interrupted"
    assert 0.0 < result.t[-1] < 3600.0
    assert json.loads((out / "summary.json").read_text())["success"] is False
    assert (out / "path.png").is_file() and (out / "animation.gif").is_file()
    assert _hidden(out) == []


def test_sigterm_while_writing_the_animation_leaves_no_temporary_file(tmp_path):
    out = tmp_path / "run"
    process = _run_until(out, "writing animation", "simulate.t_final=200.0")
    process.send_signal(signal.SIGTERM)
    process.communicate(timeout=200)
    assert process.returncode == 130
    assert load_result(out).stats["stop_reason"] == "completed"  # saved before the figures
    assert not (out / "animation.gif").exists()
    assert _hidden(out) == []


@pytest.mark.slow
def test_sigterm_during_an_nmpc_solve_saves_the_closed_loop_so_far(tmp_path):
    """The NMPC's solver catches the signal as CasADi does Ctrl-C (InterruptWatch): the run
    stops as interrupted, not as a solver failure with a fallback."""
    out = tmp_path / "run"
    process = _run_until(out, "step", scenario=PROBLEMS / "crosscut_turn_10m.toml",
                         command="mpc")
    time.sleep(2.0)
    process.send_signal(signal.SIGTERM)
    process.communicate(timeout=200)
    assert process.returncode == 130
    result = load_result(out)
    assert result.message == "interrupted" and not result.success
    assert 0.0 < result.t[-1] < 150.0
    assert _hidden(out) == []
