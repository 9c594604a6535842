"""Trajectory optimization: known answers, re-simulation, infeasibility reports."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import chs_ocp as chs
from chs_ocp.clearance import exact_clearances
from chs_ocp.guidance import PurePursuit, PursuitOptions
from chs_ocp.mine import MineLayout, path_entry_to_crosscut
from chs_ocp.ocp import Guess, SolverOptions, TrackLimits, solve
from chs_ocp.ocp_problems import straight_run_problem, turn_problem
from chs_ocp.path import place_train
from chs_ocp.transcription import DirectCollocation, Dynamics, MultipleShooting

MBC = chs.load_model("models/mbc_coal_dust.toml")
LIMITS = TrackLimits(speed=1.0, acceleration=0.5)


def steady_slip(model, speed):
    """Steady straight-running slip at track speed ``speed`` (independent steady solve)."""
    x, residual = chs.steady_state(model, [speed, speed], model.initial_state(speed=speed))
    assert residual < 1e-8
    return 1.0 - x[3] / speed


def test_straight_run_matches_analytic_minimum_time():
    """Rest to rest over D with |V_t| <= v, |dV_t/dt| <= a: T = v/a + D / (v (1 - i)).

    The bang-coast-bang optimum switches between grid points, so the transcription's time
    converges like 1/intervals: the Richardson extrapolation of two grids is compared. The
    finer grid is warm-started from the coarser solution.
    """
    distance = 20.0
    problem = straight_run_problem(MBC, distance, LIMITS)
    times, guess = [], None
    for intervals in (44, 88):
        res = solve(problem, DirectCollocation(intervals=intervals), guess=guess)
        assert res.success, res.message
        times.append(res.metrics["final_time_s"])
        guess = Guess.from_result(res)
    extrapolated = 2 * times[1] - times[0]
    slip = steady_slip(MBC, LIMITS.speed)
    analytic = LIMITS.speed / LIMITS.acceleration + distance / (LIMITS.speed * (1 - slip))
    assert extrapolated == pytest.approx(analytic, rel=3e-3)
    assert times[1] < times[0]  # refining the grid can only help a minimum-time problem
    assert np.max(np.abs(res.u)) <= LIMITS.speed + 1e-6
    for name in MBC.input_names:
        assert np.max(np.abs(res.outputs[f"a_{name}"])) <= LIMITS.acceleration + 1e-6


def crosscut_case(width=6.0):
    layout = MineLayout(entry_width=width, crosscut_width=width)
    path = path_entry_to_crosscut(layout, 1, 2, "left", approach=50.0, exit=50.0, radius=4.0,
                                  transition_length=2.0)
    s_exit = 50.0 + math.pi / 2 * 4.0 + 2.0
    x0 = place_train(MBC, path, s_head=44.0, speed=0.5)
    return layout, path, s_exit, x0


def solve_turn(method, width=6.0, margin=0.1, warm=None):
    layout, path, s_exit, x0 = crosscut_case(width)
    problem = turn_problem(MBC, layout, path, x0, np.full(2, 0.5), LIMITS, s_exit, margin)
    if warm is None:
        follower = PurePursuit(MBC, path, PursuitOptions(speed=0.5, lookahead=3.0))
        warm = chs.simulate(MBC, x0, follower, 30.0, dt=0.25)
    return layout, solve(problem, method, SolverOptions(max_iter=400), Guess.from_result(warm))


def test_one_mbc_turn_into_crosscut_and_resimulation():
    """Minimum-time turn of one MBC into a 6 m crosscut: clear of the pillars by the margin,
    and the simulator driven by the optimal track speeds reproduces the trajectory."""
    layout, res = solve_turn(DirectCollocation(intervals=40))
    assert res.success, res.message
    clear = exact_clearances(MBC, layout, res.x)["min_clearance"]
    assert np.min(clear) >= 0.1 - 0.01  # the smooth constraint is conservative
    assert np.min(clear) < 0.2  # and active: the minimum-time turn hugs the corner
    t = res.t
    fine = np.arange(0.0, t[-1], 0.01)
    speeds = np.column_stack([np.interp(fine + 0.005, t, col) for col in res.u.T])
    sim = chs.simulate(MBC, res.x[0], speeds, t[-1], dt=0.01)
    assert sim.success, sim.message
    error = np.hypot(*(sim.x[-1, :2] - res.x[-1, :2]))
    assert error < 0.05  # [m] after ~15 s: transcription error of 40 intervals
    assert np.min(exact_clearances(MBC, layout, sim.x)["min_clearance"]) > 0.0


@pytest.mark.slow
def test_multiple_shooting_and_collocation_agree():
    """The same turn by multiple shooting (RK4) and by collocation: minimum times within 1 %.

    Multiple shooting is warm-started from the collocation solution (from the pure-pursuit
    guess, its RK4 sensitivities through the stiff smoothed friction lead IPOPT astray).
    """
    _, col = solve_turn(DirectCollocation(intervals=40))
    _, ms = solve_turn(MultipleShooting(intervals=40, substeps=80), warm=col)
    assert col.success and ms.success, (col.message, ms.message)
    assert ms.metrics["final_time_s"] == pytest.approx(col.metrics["final_time_s"], rel=0.01)


def test_infeasible_turn_reports_the_violated_constraint():
    """An entry too narrow for the MBC to turn in: a report naming the constraint."""
    _, res = solve_turn(DirectCollocation(intervals=20), width=3.6, margin=0.3)
    assert not res.success
    assert "clearance to the pillars" in res.message
    assert res.metrics["constraint_violation"]["clearance to the pillars"] > 1e-3


def test_cli_optimize_writes_results_and_reports_infeasibility(tmp_path, capsys):
    """`chs-ocp optimize`: exit 0 with the result files; an infeasible turn exits 1 with the
    violated constraint named, not a traceback."""
    import json

    from chs_ocp.cli import main

    out = tmp_path / "straight"
    assert main(["optimize", "problems/straight_run.toml", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["kind"] == "ocp"
    assert summary["metrics"]["final_time_s"] > 20.0  # at least distance / speed limit
    for name in ("result.npz", "path.png", "speeds.png", "animation.gif"):
        assert (out / name).stat().st_size > 0
    narrow = tmp_path / "narrow"
    code = main(["optimize", "problems/mbc_turn_min_time.toml", "--out", str(narrow), "--quiet",
                 "--set", "mine.entry_width=3.6", "--set", "mine.crosscut_width=3.6",
                 "--set", "ocp.margin=0.3", "--set", "ocp.intervals=20"])
    assert code == 1
    summary = json.loads((narrow / "summary.json").read_text())
    assert not summary["success"]
    assert "clearance to the pillars" in summary["message"]


@pytest.mark.parametrize("method", [
    MultipleShooting(intervals=10, substeps=4),
    MultipleShooting(intervals=10, substeps=2, integrator="collocation"),
    DirectCollocation(intervals=10),
    DirectCollocation(intervals=10, scheme="legendre"),
], ids=["ms-rk", "ms-collocation", "radau", "legendre"])
def test_every_transcription_solves_the_double_integrator(method):
    """Minimum time from rest to rest over 1 m with |a| <= 1 (x'' = a): T = 2 s exactly (the
    bang-bang switch falls on the grid); minimum energy with T = 3 s fixed: int a^2 dt = 4/9
    for the continuous optimum a = (2/3)(1 - 2t/3), approached from above by piecewise
    constant controls."""
    z, a = ca.SX.sym("z", 2), ca.SX.sym("a")
    f = ca.Function("f", [z, a], [ca.vertcat(z[1], a)])
    for free in (True, False):
        opti = ca.Opti()
        zs, acc = opti.variable(2, method.intervals + 1), opti.variable(1, method.intervals)
        big_t = opti.variable() if free else 3.0
        opti.set_initial(zs, np.vstack([np.linspace(0, 1, method.intervals + 1),
                                        np.full(method.intervals + 1, 0.5)]))
        if free:
            opti.set_initial(big_t, 3.0)
            opti.subject_to(opti.bounded(0.5, big_t, 10.0))
        method.add_dynamics(opti, Dynamics(f), zs, acc, big_t / method.intervals)
        opti.subject_to(zs[:, 0] == [0, 0])
        opti.subject_to(zs[:, -1] == [1, 0])
        opti.subject_to(opti.bounded(-1, acc, 1))
        energy = big_t / method.intervals * ca.sumsqr(acc)
        opti.minimize(big_t if free else energy)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
        sol = opti.solve()
        if free:
            assert sol.value(big_t) == pytest.approx(2.0, abs=1e-6)
        else:
            assert 4 / 9 - 1e-9 <= sol.value(energy) <= 4 / 9 * 1.02


def test_optimizer_overrides_accept_nested_tables():
    """``[ocp.optimizer_overrides]`` takes quoted dotted keys and nested tables alike (as
    ``[model_overrides]``): both give the optimizer the same model."""
    from pathlib import Path

    from chs_ocp.ocp_scenario import ocp_spec, optimizer_model
    from chs_ocp.scenario import load_scenario

    path = Path(__file__).resolve().parents[1] / "problems" / "crosscut_turn_min_time.toml"
    quoted = load_scenario(path)
    nested = load_scenario(path, {"ocp.optimizer_overrides":
                                  {"smoothing": {"dolly_velocity": 0.1}}})
    models = [optimizer_model(s, ocp_spec(s)) for s in (quoted, nested)]
    assert models[0].params == models[1].params
    assert models[1].params.smoothing.dolly_velocity == 0.1
