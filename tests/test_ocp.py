"""Trajectory optimization: known answers, re-simulation, infeasibility reports."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

import chs_ocp as chs
from chs_ocp.control.guidance import PurePursuit, PursuitOptions
from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import place_train
from chs_ocp.ocp.problem import Guess, SolverOptions, TrackLimits, solve
from chs_ocp.ocp.problems import straight_run_problem, turn_problem
from chs_ocp.ocp.transcription import DirectCollocation, Dynamics, MultipleShooting

MBC = chs.load_model("models/mbc_coal_dust.toml")
LIMITS = TrackLimits(speed=1.0, acceleration=0.5)


STANDARD_GRAVITY = 9.80665  # [m/s^2]


def straight_slip(model, force_per_track):
    """Slip of a straight-running MBC whose tracks each develop ``force_per_track`` [N].

    Independent of :mod:`chs_ocp.physics.terrain`: the pressure under each track of one MBC with
    its CG
    at the centre and no pins is uniform, ``sigma = W / (2 l w)`` (eqs. 4.2-4.11); the tractive
    effort of a forward-running track (``sign(V_t) = 1``) is eq. 4.16,
    ``F(i) = w int_{-l/2}^{l/2} (c + sigma tan phi) (1 - exp(-i (l/2 - x) / K)) dx``, evaluated
    by adaptive quadrature; the slip is its root ``F(i) = force_per_track`` (Brent).
    """
    mbc, terrain = model.params.mbcs[0], model.params.terrain
    assert model.n_mbc == 1 and mbc.cg_offset_x == mbc.cg_offset_y == 0.0
    length, width = mbc.track_length, mbc.track_width
    sigma = mbc.mass * STANDARD_GRAVITY / (2 * length * width)
    shear_max = terrain.cohesion + sigma * math.tan(terrain.friction_angle)

    def effort(slip):
        def shear(x):
            return shear_max * -math.expm1(-slip * (length / 2 - x) / terrain.shear_modulus)

        return width * quad(shear, -length / 2, length / 2, epsabs=0.0, epsrel=1e-13)[0]

    assert 0.0 < force_per_track < effort(1.0)
    return brentq(lambda slip: effort(slip) - force_per_track, 0.0, 1.0, xtol=1e-15)


def straight_run_minimum_time(model, distance, limits):
    """Minimum rest-to-rest time over ``distance`` with slip, and without (``i = 0``) [s].

    With ``|V_t| <= v``, ``|dV_t/dt| <= a`` the track speeds are bang-coast-bang: up at ``a``
    for ``v/a``, at ``v`` for ``T_c``, down at ``a``. The MBC's ground speed is ``V_t (1 - i)``
    (eq. 4.14) with the slip at which the two tracks overcome the longitudinal resistance
    ``R = mu_x W`` (eq. 4.18) and, on the ramps, the inertia: per track
    ``F = R/2 + m a (1 - i)/2`` up, ``R/2 - m a (1 - i)/2`` down (the ground acceleration is
    ``a (1 - i)`` at constant slip), ``R/2`` at the constant speed. (The slip settles in
    ``m V_t / (2 dF/di)``, under 3 ms: quasi-steady.) So
    ``D = (1 - i_up) v^2/(2a) + (1 - i_s) v T_c + (1 - i_down) v^2/(2a)`` and
    ``T = 2 v/a + T_c``; to first order in the slip ``T = v/a + D / (v (1 - i_s))``.
    """
    mbc, terrain = model.params.mbcs[0], model.params.terrain
    v, a = limits.speed, limits.acceleration
    resistance = terrain.mu_x * mbc.mass * STANDARD_GRAVITY / 2  # per track

    def ramp_slip(sign):
        slip = 0.0
        for _ in range(20):  # fixed point of i = slip(R/2 + sign m a (1 - i)/2): contracts fast
            slip = straight_slip(model, resistance + sign * mbc.mass * a * (1 - slip) / 2)
        return slip

    slip, up, down = straight_slip(model, resistance), ramp_slip(1.0), ramp_slip(-1.0)
    coast = (distance - (2 - up - down) * v**2 / (2 * a)) / ((1 - slip) * v)
    return 2 * v / a + coast, v / a + distance / v


def arrival_time(res, distance):
    """Time of the first grid node from which the MBC stays at rest at ``distance`` [s].

    The transcribed optimum may end with idle intervals at rest (the rest-to-rest terminal
    condition is reached at a node before the last); the time it arrives is the answer of the
    continuous problem, approached from above.
    """
    x0 = res.x[0, 0]
    rest = ((np.abs(res.x[:, 0] - x0 - distance) < 1e-3) & (np.abs(res.x[:, 3]) < 1e-3)
            & np.all(np.abs(res.u) < 1e-3, axis=1))
    moving = np.flatnonzero(~rest)
    assert rest[-1] and moving.size
    return float(res.t[moving[-1] + 1])


STRAIGHT_DISTANCE = 20.0  # [m], as problems/straight_run.toml


@pytest.fixture(scope="module")
def straight_runs():
    """The straight run solved on 44 (as problems/straight_run.toml) and 88 intervals, the
    finer grid warm-started from the coarser solution: ``{intervals: result}``.

    The seed's formulation: the known answer (:func:`straight_run_minimum_time`) takes the
    slip quasi-steady (eq. 4.14); the relaxed slip builds over its relaxation length, and its
    MBC still creeps at 5 mm/s when the tracks have stopped."""
    problem = straight_run_problem(MBC.seed(), STRAIGHT_DISTANCE, LIMITS)
    out, guess = {}, None
    for intervals in (44, 88):
        out[intervals] = solve(problem, DirectCollocation(intervals=intervals), guess=guess)
        assert out[intervals].success, out[intervals].message
        guess = Guess.from_result(out[intervals])
    return out


def test_straight_run_matches_the_minimum_time_with_slip(straight_runs):
    """Rest to rest over 20 m, ``|V_t| <= 1 m/s``, ``|dV_t/dt| <= 0.5 m/s^2``: the arrival time
    matches the bang-coast-bang minimum time with the slip that overcomes the longitudinal
    resistance (eqs. 4.14, 4.16, 4.18; :func:`straight_run_minimum_time`).

    Known answer: slip 0.182 % at the speed limit (0.359 % accelerating, 0.026 % braking),
    T = 22.0366 s; without slip T = 22.0000 s, so the slip effect is 0.0366 s. The discrete
    optimum (piecewise-constant track accelerations) can only arrive later than the continuous
    one and converges to it at second order (measured: 0.0119 s late on 44 intervals,
    0.0032 s on 88): the Richardson extrapolation of the two grids is 2.5e-4 s from the known
    answer. The tolerance, 0.004 s, is a ninth of the slip effect: the test fails without slip
    or without the longitudinal resistance (whose slip it is).
    """
    with_slip, without = straight_run_minimum_time(MBC, STRAIGHT_DISTANCE, LIMITS)
    assert with_slip - without > 0.03  # [s] the effect the test must resolve
    arrivals = [arrival_time(straight_runs[n], STRAIGHT_DISTANCE) for n in (44, 88)]
    # discrete controls cannot beat the continuous optimum (1e-4 s: IPOPT's tolerance and the
    # collocation error), and a finer grid can only help
    assert with_slip - 1e-4 < arrivals[1] < arrivals[0]
    extrapolated = (4 * arrivals[1] - arrivals[0]) / 3  # error O(h^2)
    assert extrapolated == pytest.approx(with_slip, abs=0.004)
    # the optimum ends when it arrives (no interval idles waiting for v_x = 0 exactly, which
    # the smoothed resistance reaches only asymptotically: 22.56 s before the terminal v_x
    # row was dropped); one interval of 0.5 s is the resolution of "when it arrives"
    for n in (44, 88):
        final = straight_runs[n].metrics["final_time_s"]
        assert arrivals[(44, 88).index(n)] <= final + 1e-9
        assert final - with_slip < 22.04 / n
    res = straight_runs[88]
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


def solve_turn(method, width=6.0, margin=0.1, warm=None, hessian="exact"):
    layout, path, s_exit, x0 = crosscut_case(width)
    problem = turn_problem(MBC, layout, path, x0, np.full(2, 0.5), LIMITS, s_exit, margin)
    if warm is None:
        follower = PurePursuit(MBC, path, PursuitOptions(speed=0.5, lookahead=3.0))
        warm = chs.simulate(MBC, x0, follower, 30.0, dt=0.25)
    return layout, solve(problem, method, SolverOptions(max_iter=400, hessian=hessian),
                         Guess.from_result(warm))


@pytest.fixture(scope="module")
def one_mbc_turn():
    """``(layout, result)``: the one-MBC turn into the 6 m crosscut by collocation, 40 intervals."""
    return solve_turn(DirectCollocation(intervals=40))


def test_one_mbc_turn_into_crosscut_and_resimulation(one_mbc_turn):
    """Minimum-time turn of one MBC into a 6 m crosscut: clear of the pillars by the margin,
    and the simulator driven by the optimal track speeds reproduces the trajectory."""
    layout, res = one_mbc_turn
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


@pytest.mark.slow  # about 100 s: the 80-step RK4 shooting of the turn
def test_multiple_shooting_and_collocation_agree(one_mbc_turn):
    """The one-MBC turn by multiple shooting (RK4, 80 steps per interval) and by collocation
    (Radau, degree 3), both on 40 intervals: the same minimum time, to 0.1 %.

    Both transcribe the same problem with the same control parametrization (track
    accelerations constant on the same 40 intervals of T/40) and the same constraints at the
    same nodes: they differ only in how the dynamics are integrated across an interval (RK4
    steps of 4.7 ms, within the stable RK4 step of the smoothed model, 8.3 ms in the README,
    against the collocation polynomial), so their optima differ by the integration errors
    alone: measured 14.9648 s (collocation) and 14.9654 s (multiple shooting), 0.004 %. The
    tolerance, 0.1 %, is 25 times that, and below what a wrong transcription would give: the
    optimum moves by 0.23 % between 20 and 40 intervals (14.999 s against 14.965 s), and the
    local optimum from the scenario's warm start lies 0.6 % away (14.88 s).

    Multiple shooting is warm-started from the collocation solution (from the pure-pursuit
    guess, its RK4 sensitivities through the stiff smoothed friction lead IPOPT astray), with
    IPOPT's limited-memory Hessian: the exact one through 3200 RK4 steps costs about 10 s per
    iteration (190 s in all) and finds the same optimum (to 1e-7 s) as L-BFGS does in 25 s.
    """
    _, col = one_mbc_turn
    _, ms = solve_turn(MultipleShooting(intervals=40, substeps=80), warm=col,
                       hessian="limited-memory")
    assert col.success and ms.success, (col.message, ms.message)
    assert ms.metrics["final_time_s"] == pytest.approx(col.metrics["final_time_s"], rel=1e-3)


def test_infeasible_turn_reports_the_violated_constraint():
    """An entry too narrow for the MBC to turn in: a report naming the constraint."""
    _, res = solve_turn(DirectCollocation(intervals=20), width=3.6, margin=0.3)
    assert not res.success
    assert "clearance to the pillars" in res.message
    assert res.metrics["constraint_violation"]["clearance to the pillars"] > 1e-3


@pytest.mark.slow  # about 110 s; see also test_infeasible_turn_reports_the_violated_constraint
def test_cli_optimize_writes_results_and_reports_infeasibility(tmp_path, capsys,
                                                                straight_runs):
    """`chs-ocp optimize`: exit 0 with the result files; an infeasible turn exits 1 with the
    violated constraint named, not a traceback. `problems/straight_run.toml` states the
    straight run of :func:`test_straight_run_matches_the_minimum_time_with_slip` on 44
    intervals (with the seed's formulation, as there): the same optimum."""
    import json

    from chs_ocp.cli import main

    out = tmp_path / "straight"
    assert main(["optimize", "problems/straight_run.toml", "--out", str(out), "--quiet",
                 "--set", "model.formulation.name=seed"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and summary["kind"] == "ocp"
    assert summary["metadata"]["model_name"] == MBC.params.name  # the summary's model row
    # the same NLP from the same start, solved by IPOPT to 1e-6: equal far below 1e-6 s
    assert summary["metrics"]["final_time_s"] == pytest.approx(
        straight_runs[44].metrics["final_time_s"], abs=1e-6)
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
    ``[model_overrides]``): both give the optimizer the same model, not the scenario's."""
    from pathlib import Path

    from chs_ocp.runs.ocp_problem import ocp_spec, optimizer_model
    from chs_ocp.runs.scenario import load_scenario

    path = Path(__file__).resolve().parents[1] / "problems" / "crosscut_turn_min_time_10m.toml"
    dotted = {"formulation.rail_stiffness": 2e4, "smoothing.force": 50.0}
    quoted = load_scenario(path, {"ocp.optimizer_overrides": dotted})
    tables: dict = {}
    for key, value in dotted.items():
        table, field = key.split(".")
        tables.setdefault(table, {})[field] = value
    nested = load_scenario(path, {"ocp.optimizer_overrides": tables})
    models = [optimizer_model(s, ocp_spec(s)) for s in (quoted, nested)]
    assert models[0].params == models[1].params != quoted.load_model().params


def test_complementarity_form_at_the_models_forces_is_the_model():
    """The dollies' complementarity form (chs_ocp.ocp.coulomb) at a state of the relaxed 3-MBC
    train with its dollies sliding (0.05 and -0.1 m/s): with the friction force the model's
    bristle force and ``v+ - v-`` the model's dolly speed (its guess), the free-body residual
    vanishes (1e-9, scaled) and the rates are the model's (the bristles held); the seed's
    formulation, whose friction is inside the chain matrix, is refused."""
    from pathlib import Path

    from chs_ocp.ocp.coulomb import complementarity_dae
    from chs_ocp.ocp.problem import OCP

    model = chs.load_model(Path(__file__).resolve().parents[1] / "models" / "chs_3mbc.toml")
    x = model.initial_state(speed=0.5)
    x[3 : model.n_plant : 6] = [0.5, 0.45, 0.55]  # different speeds: the dollies slide
    x[5 : model.n_plant : 6] = [0.02, -0.01, 0.03]
    u = np.full(model.nu, 0.5)
    problem = OCP(model, x, u, dolly_friction="complementarity")
    dae = complementarity_dae(problem)
    z, a = np.r_[x, u], np.zeros(model.nu)
    w = dae.guess(z, a)
    assert np.max(np.abs(np.asarray(dae.alg(z, a, w)))) < 1e-9
    rates = np.asarray(dae.rhs(z, a, w)).ravel()
    xdot = np.asarray(model.dynamics()(x, u)).ravel()
    bristles = slice(model.n_plant + 4 * model.n_mbc, model.nx)
    np.testing.assert_allclose(rates[: model.n_plant + 4 * model.n_mbc],
                               xdot[: model.n_plant + 4 * model.n_mbc], atol=1e-9)
    assert np.all(rates[bristles] == 0.0)
    assert abs(float(model.outputs()(x=x, u=u)["v_D_2"])) > 1e-3
    with pytest.raises(ValueError, match="relaxed"):
        OCP(model.seed(), x[: model.n_plant], u, dolly_friction="complementarity")
