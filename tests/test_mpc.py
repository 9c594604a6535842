"""NMPC: prediction kinematics, separating lines, closed loops, fallback, scenario files."""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from chs_ocp.cli import main
from chs_ocp.control.pathfollow import offset_state
from chs_ocp.control.trim import trim
from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mine.path import Straight, place_train
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC, MPCOptions
from chs_ocp.mpc.kinematic_model import (
    KinematicParams,
    geometry_function,
    identify_kinematics,
    kinematic_step,
)
from chs_ocp.mpc.program import MPCWeights
from chs_ocp.mpc.separation import obstacle, separating_planes
from chs_ocp.physics.model import load_model
from chs_ocp.runs.dispatch import run_scenario
from chs_ocp.runs.scenario import ScenarioError, load_scenario
from chs_ocp.sim.results import load_result

ROOT = Path(__file__).resolve().parents[1]
ONE = load_model(ROOT / "models" / "mbc_coal_dust.toml")
CHAIN = load_model(ROOT / "models" / "chs_3mbc.toml")
MAIN_JOB = ROOT / "problems" / "crosscut_turn_10m.toml"
STRAIGHT = MinePath.from_segments((0.0, 0.0, 0.0), [Straight(120.0)])


# ------------------------------------------------------------------------- prediction model
def test_identified_kinematics_reproduce_the_steady_turn():
    """The ICR coefficients identified at (0.5 m/s, R = 8 m) give back the trim's track
    speeds; the tracks slip as skid-steer theory says (chi > 1: effective tread wider than
    B; alpha < 1: forward slip), and at another radius (R = 12 m) the identified kinematics
    predict the full model's steady track speeds four times better than the no-slip
    kinematics."""
    kin = identify_kinematics(CHAIN, 0.5, 8.0)
    x, u = trim(CHAIN, 0.5, 8.0)
    body = np.asarray(x)[: CHAIN.n_plant].reshape(3, 6)
    speed = body[:, 3]
    kappa = body[:, 5] / speed
    np.testing.assert_allclose(kin.track_speeds(speed, kappa), u, rtol=1e-9)
    assert min(kin.chi) > 1.0 and max(kin.alpha) < 1.0
    x12, u12 = trim(CHAIN, 0.5, 12.0)
    body12 = np.asarray(x12)[: CHAIN.n_plant].reshape(3, 6)
    v12 = body12[:, 3]
    k12 = body12[:, 5] / v12
    identified = np.max(np.abs(kin.track_speeds(v12, k12) - u12))
    ideal = np.max(np.abs(KinematicParams.ideal(CHAIN).track_speeds(v12, k12) - u12))
    assert identified < 0.3 * ideal


def test_kinematic_step_is_the_exact_arc():
    """Constant track speeds move an MBC on a circular arc; one RK4 step of 0.2 s matches
    the closed form ``X1 = X0 + (vx (sin th1 - sin th0) + vy (cos th1 - cos th0)) / omega``."""
    kin = identify_kinematics(ONE, 0.5, 10.0)
    q0, u = np.array([1.0, -2.0, 0.3]), np.array([0.62, 0.41])
    q1 = np.asarray(kinematic_step(kin, 0.2)(q0, u)).ravel()
    vx = kin.alpha[0] * u.mean()
    omega = (u[0] - u[1]) / (kin.chi[0] * kin.tread[0])
    vy = kin.icr_offset[0] * omega
    th1 = q0[2] + 0.2 * omega
    exact = [q0[0] + (vx * (math.sin(th1) - math.sin(q0[2]))
                      + vy * (math.cos(th1) - math.cos(q0[2]))) / omega,
             q0[1] + (-vx * (math.cos(th1) - math.cos(q0[2]))
                      + vy * (math.sin(th1) - math.sin(q0[2]))) / omega, th1]
    np.testing.assert_allclose(q1, exact, atol=1e-8)


def test_geometry_matches_the_model_outputs():
    """Dolly positions of the prediction geometry equal the model's ``e_D`` outputs."""
    path = path_entry_to_crosscut(MineLayout(entry_width=10.0, crosscut_width=10.0), 1, 2,
                                  radius=8.0)
    x = place_train(CHAIN, path, 55.0, 0.5)
    e_d, _ = geometry_function(CHAIN)(x[: CHAIN.n_plant].reshape(3, 6)[:, :3].ravel())
    out = CHAIN.outputs()(x=x, u=np.zeros(6))
    np.testing.assert_allclose(np.asarray(e_d).ravel(),
                               [float(out["e_D_2"]), float(out["e_D_3"])], atol=1e-10)


def test_separating_planes_bound_the_exact_clearance():
    """The SAT gap of the separating line is a lower bound of the exact clearance, equal to
    it for a footprint parallel to a rib, negative when penetrating; every corner lies at
    least that gap beyond the line."""
    layout = MineLayout()
    obstacles = [obstacle(v) for v in layout.obstacles()]
    geometry = geometry_function(ONE)
    poses = [(0.0, 1.2, 0.0), (0.0, 0.5, 0.3), (12.0, 2.5, 0.1), (0.0, 2.0, 0.0)]
    for pose in poses:
        corners = np.asarray(geometry(np.array(pose))[1]).reshape(1, 1, 4, 2)
        planes, gaps = separating_planes(corners, obstacles, 2)
        exact = exact_clearances(ONE, layout, np.r_[pose, 0.0, 0.0, 0.0])["min_clearance"]
        assert gaps[0, 0] <= exact + 1e-9
        n, h = planes[0, 0, 0, :2], planes[0, 0, 0, 2]
        assert np.min(corners[0, 0] @ n) - h >= gaps[0, 0] - 1e-9
        if pose[2] == 0.0:
            assert gaps[0, 0] == pytest.approx(exact, abs=1e-9)
    corners = np.asarray(geometry(np.array([0.0, 2.0, 0.0]))[1]).reshape(1, 1, 4, 2)
    assert separating_planes(corners, obstacles, 1)[1][0, 0] < 0.0  # rib at y = 3


def test_options_are_validated():
    with pytest.raises(ValueError, match=r"MPCOptions\.period"):
        MPCOptions(period=0.0)
    with pytest.raises(ValueError, match=r"MPCOptions\.structure"):
        MPCOptions(structure="hierarchical")
    with pytest.raises(ValueError, match=r"MPCOptions\.horizon"):
        MPCOptions(horizon=2.5)
    with pytest.raises(ValueError, match=r"MPCWeights\.lateral"):
        MPCWeights(lateral=-1.0)


# ------------------------------------------------------------------------- closed loops
def _straight_start() -> np.ndarray:
    """The train on the straight path at 0.5 m/s, every MBC 0.3 m left of it."""
    return offset_state(CHAIN, STRAIGHT, place_train(CHAIN, STRAIGHT, 45.0, 0.5), 0.3)


def _straight_run(options: MPCOptions, t_final: float = 24.0):
    controller = NMPC(CHAIN, STRAIGHT, None, options)
    return run_nmpc(CHAIN, controller, _straight_start(), t_final), controller


@functools.cache
def _ipopt_straight_run():
    """The default controller (centralized, IPOPT) on the straight, computed once."""
    return _straight_run(MPCOptions())


STRAIGHT_CONTROLLERS = {
    "centralized": MPCOptions(),
    "decentralized": MPCOptions(structure="decentralized"),
    "rti": MPCOptions(rti=True),
    "sqp-qpoases": MPCOptions(solver="sqp", qp_solver="qpoases"),
    "sqp-qrqp": MPCOptions(solver="sqp", qp_solver="qrqp"),
    "hard": MPCOptions(soft=False),
}
SAME_PROGRAM = ("sqp-qpoases", "sqp-qrqp", "hard")
"""Controllers that solve the centralized IPOPT program to convergence (the slacks are
zero at its optimum on the straight: no pillar, dollies far from their limits)."""


@pytest.mark.parametrize("name", list(STRAIGHT_CONTROLLERS))
def test_straight_tracking_converges_from_an_offset(name):
    """From 0.3 m left of a straight path at 0.5 m/s, every MBC is brought back to it: the
    final offsets are below 3 cm (the settling band) and the train moves at the reference
    speed within 0.03 m/s, with no fallback and the dollies within their travel; for every
    structure, solver and QP solver of the README, and with hard constraints.

    The first period must already converge (a full SQP that does not converge would fail
    every period, slowly). The full SQP solves (qpOASES, qrqp) and the hard program reach
    the optimum of the same program as IPOPT (KKT tolerance 1e-6 for both; no slack is
    used on the straight), so their closed loops agree with IPOPT's within 1e-4 m and
    1e-4 m/s: a track-speed difference of the order of the tolerance, 1e-6 m/s, displaces a
    centre by at most 1e-6 m/s x 24 s = 2.4e-5 m (measured: 7e-7 m, 1.2e-6 m/s); a
    solver stopped short of convergence differs by millimetres.
    """
    options = STRAIGHT_CONTROLLERS[name]
    probe = NMPC(CHAIN, STRAIGHT, None, options)
    probe.step(0.0, _straight_start())
    assert probe.log[0].fallback == "", probe.log[0].status
    res, controller = (_ipopt_straight_run() if name == "centralized"
                       else _straight_run(options))
    m = res.metrics
    assert max(abs(v) for v in m["final_lateral_offset_m"]) < 0.03
    assert m["fallbacks"] == 0 and m["min_dolly_margin_m"] > 0.0
    vx = np.column_stack([res.state(f"vx_{i}") for i in (1, 2, 3)])
    assert np.allclose(vx[-10:], 0.5, atol=0.03)
    assert len(controller.log) == res.t.size - 1
    if name in SAME_PROGRAM:
        reference = _ipopt_straight_run()[0]
        assert reference.metrics["max_slack_m"] == 0.0
        np.testing.assert_allclose(res.x, reference.x, rtol=0.0, atol=1e-4)
        np.testing.assert_allclose(res.u, reference.u, rtol=0.0, atol=1e-4)


@pytest.mark.parametrize("soft", [True, False], ids=["soft", "hard"])
def test_soft_false_fixes_every_slack_at_zero(soft):
    """``soft = false``: every slack of the dolly and clearance rows (2 per dolly and 1 per
    body at each node) is fixed at zero by its bounds, so no row can be relaxed (IPOPT
    removes fixed variables from its problem); ``soft = true`` leaves them free above
    zero."""
    layout = NMPC(CHAIN, STRAIGHT, None, MPCOptions(horizon=5, soft=soft))._agents[0].layout
    horizon, count = layout.variables.shapes["slack"]
    assert (horizon, count) == (5, 2 * 2 + 5)  # dollies 2 and 3; MBCs 1-3 and pigs 1-2
    low = layout.variables.view(layout.lbx, "slack")
    high = layout.variables.view(layout.ubx, "slack")
    assert np.all(low == 0.0)
    assert np.all(high == 0.0) if not soft else np.all(np.isinf(high))
    others = np.ones(layout.variables.size, bool)
    layout.variables.view(others, "slack")[...] = False
    assert np.all(layout.lbx[others] < layout.ubx[others])  # only the slacks are fixed


def test_turn_of_one_mbc_stays_clear():
    """Short turn (default suite): one MBC through a 90 deg turn into a 6 m crosscut of the
    default panel on a 6 m radius (laid on that path the footprint clears the ribs by only
    0.2 m) clears the pillars (exact clearance) and ends on the crosscut heading."""
    layout = MineLayout(entry_width=6.0, crosscut_width=6.0)
    path = path_entry_to_crosscut(layout, 1, 2, radius=6.0, exit=20.0)
    controller = NMPC(ONE, path, layout, MPCOptions(design_radius=6.0))
    res = run_nmpc(ONE, controller, place_train(ONE, path, 30.0, 0.5), 90.0, layout)
    m = res.metrics
    assert m["min_clearance_m"] > 0.0 and m["fallbacks"] == 0
    assert m["route_completed"] and res.success
    assert math.degrees(res.state("theta_1")[-1]) == pytest.approx(90.0, abs=2.0)


CHAIN_TURN_MARGIN = 0.5
"""Clearance margin of the short chain turn [m]: above the 0.40 m that following the path
leaves the first pig at the inner corner (measured with the main job's 0.1 m margin, where
no clearance row is active), so the controller has to leave the path to keep it."""


@pytest.mark.parametrize("controller", [{}, {"mpc.rti": True},
                                        {"mpc.structure": "decentralized"},
                                        {"mpc.soft": False}],
                         ids=["centralized", "rti", "decentralized", "hard"])
def test_chain_turn_short_stays_clear(controller):
    """Short chain turn (default suite): the 3-MBC train of the main job from MBC 1 in the
    turn, 30 s, while the first pig sweeps past the inner pillar corner, with a 0.5 m
    clearance margin that the path alone does not give (0.40 m): every body keeps the
    margin (exact clearance), the first pig is the one held at it, the dollies stay within
    their travel, no fallback (decentralized: at most one shifted plan); for every
    controller structure and with hard constraints (which then use no slack at all).

    Tolerance 0.03 m below the margin: the rows hold on the prediction at the nodes, from
    measured poses with 1 cm position noise (3 sigma), with the kinematic model's error
    between nodes (measured shortfall 0.003-0.011 m on the seed's plant, 0.006-0.017 m on
    the relaxed one, whose slip builds over its relaxation length; 0.002 m without noise).
    The first pig within 0.03 m above the margin: the constraint is active, the controller
    does not stand off farther than it must. A decentralized agent's solve now and then
    stops at the 50-iteration limit (measured on noise seeds 1-5: one period in one of five
    runs on either plant), which the shifted plan covers.
    """
    scenario = load_scenario(MAIN_JOB, {"initial.s_head": 62.0, "mpc.t_final": 30.0,
                                        "mpc.initial_offset": 0.0, "mpc.compile": "none",
                                        "mpc.margin": CHAIN_TURN_MARGIN, **controller})
    from chs_ocp.runs.mpc import run_mpc

    res = run_mpc(scenario)
    m = res.metrics
    allowed = 1 if controller.get("mpc.structure") == "decentralized" else 0
    assert m["fallbacks"] <= allowed and m["fallback_kinds"]["stop"] == 0
    assert m["min_dolly_margin_m"] > 0.0
    assert m["min_clearance_m"] >= CHAIN_TURN_MARGIN - 0.03
    assert m["min_clearance_per_body_m"]["clearance_pig_1"] <= CHAIN_TURN_MARGIN + 0.03
    if controller.get("mpc.soft") is False:
        assert m["max_slack_m"] == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("mismatch", [{"model.terrain.mu_y": 0.35},
                                      {"model.terrain.friction_angle_deg": 21.0},
                                      {"model.terrain.shear_modulus": 0.0325}])
def test_main_job_is_clear_with_terrain_mismatch(mismatch):
    """The main job with the plant's floor 30% off the controller's model (lateral
    resistance, friction angle, shear modulus): still clear of the pillars, dollies within
    travel, route completed, no fallback."""
    from chs_ocp.runs.mpc import run_mpc

    res = run_mpc(load_scenario(MAIN_JOB, {"mpc.compile": "none", **mismatch}))
    m = res.metrics
    assert res.success and m["fallbacks"] == 0 and m["min_clearance_m"] > 0.0


# ------------------------------------------------------------------------- fallback
class _Failing:
    """A solver that throws (what a crashed solve looks like to the controller)."""

    def __call__(self, *args, **kwargs):
        raise RuntimeError("forced failure")

    def stats(self):
        return {}


def test_fallback_uses_the_shifted_plan_then_stops():
    """After a good step the solver fails for good: the controller applies the rest of its
    last plan, then ramps every track to rest at the acceleration limit, counting every
    fallback; it never raises."""
    options = MPCOptions(horizon=5)
    controller = NMPC(CHAIN, STRAIGHT, None, options)
    x = place_train(CHAIN, STRAIGHT, 45.0, 0.5)
    controller.step(0.0, x)
    plan = controller._agents[0].plan_u.copy()
    for agent in controller._agents:
        agent.layout = agent.layout._replace(solver=_Failing())
    applied = [controller.step(0.2 * (k + 1), x) for k in range(12)]
    kinds = [r.fallback for r in controller.log[1:]]
    assert kinds == ["shifted_plan"] * 4 + ["stop"] * 8
    np.testing.assert_allclose(applied[:4], plan[1:5])
    rate = options.track_accel_max * options.period
    speeds = np.max(np.abs(applied[3:]), axis=1)
    assert np.all(np.diff(speeds) >= -rate - 1e-12) and speeds[-1] == 0.0
    assert controller.fallbacks == 12
    assert controller.log[-1].status == "error: RuntimeError: forced failure"


def test_closed_loop_with_a_failing_solver_stops_the_train():
    """With the solver failing at every period from the start, the run completes (no
    crash), reports every period as a fallback and ramps the moving train's tracks from
    their speed to rest at the acceleration limit."""
    options = MPCOptions(horizon=5)
    controller = NMPC(CHAIN, STRAIGHT, None, options)
    for agent in controller._agents:
        agent.layout = agent.layout._replace(solver=_Failing())
    x0 = place_train(CHAIN, STRAIGHT, 45.0, 0.5)
    res = run_nmpc(CHAIN, controller, x0, 6.0)
    assert res.metrics["fallbacks"] == res.t.size - 1
    assert res.metrics["fallback_kinds"]["stop"] == res.t.size - 1
    plant = x0[: CHAIN.n_plant]
    steps = np.abs(np.diff(np.vstack([controller.kinematics.tracks_for(plant[3::6], plant[5::6]),
                                      res.u[:-1]]), axis=0))
    rate = options.track_accel_max * options.period
    assert np.max(steps) == pytest.approx(rate) and np.all(steps <= rate + 1e-12)
    assert np.max(np.abs(res.x[-1, 3 : CHAIN.n_plant : 6])) < 0.02
    assert not res.success


def test_a_solver_that_does_not_converge_is_a_fallback():
    """IPOPT stopped after one iteration reports failure: the period is a fallback whose
    status names the reason, and the train keeps moving on the shifted plan."""
    controller = NMPC(CHAIN, STRAIGHT, None, MPCOptions(horizon=5))
    x = place_train(CHAIN, STRAIGHT, 45.0, 0.5)
    controller.step(0.0, x)
    for agent in controller._agents:  # the same program, one iteration allowed
        agent.layout = agent.layout._replace(solver=_one_iteration(agent.layout))
    controller.step(0.2, x)
    record = controller.log[-1]
    assert record.fallback == "shifted_plan" and "Maximum_Iterations" in record.status


def _one_iteration(layout):
    """The layout's solver rebuilt with IPOPT's iteration limit at 1 (it cannot converge)."""
    opts = {"ipopt": {"max_iter": 1, "print_level": 0, "sb": "yes"}, "print_time": False}
    limited = ca.nlpsol("one_iteration", "ipopt", layout.solver.solver.oracle(), opts)
    return type(layout.solver)(limited, layout.solver.order)


def test_rti_rejects_the_output_of_a_failed_qp():
    """A real-time iteration reports 'Maximum_Iterations_Exceeded' whatever happened; a
    step far outside the bounds (what a failed QP returns) is not accepted."""
    from chs_ocp.mpc.options import accepted

    controller = NMPC(CHAIN, STRAIGHT, None, MPCOptions(horizon=5, rti=True))
    x = place_train(CHAIN, STRAIGHT, 45.0, 0.5)
    controller.step(0.0, x)
    layout = controller._agents[0].layout
    good = layout.solver.stats()
    sol = {"x": layout.variables.pack(q=0.0, u=0.5, slack=0.0), "g": np.clip(
        np.zeros_like(layout.lbg), layout.lbg, layout.ubg), "lam_g": np.zeros_like(layout.lbg)}
    assert good["return_status"] == "Maximum_Iterations_Exceeded"
    assert accepted(controller.options, good, sol, layout)
    sol["x"] = sol["x"] * 1.0e9
    assert not accepted(controller.options, good, sol, layout)


# ------------------------------------------------------------------------- scenario files
def test_noise_is_reproducible():
    """Same seed, same measurement noise; another seed, another sequence."""
    def first_input(seed: int) -> np.ndarray:
        noise = NoiseSpec(position=0.05, heading_deg=1.0, seed=seed)
        controller = NMPC(CHAIN, STRAIGHT, None, MPCOptions(horizon=5))
        res = run_nmpc(CHAIN, controller, place_train(CHAIN, STRAIGHT, 45.0, 0.5), 0.4,
                       noise=noise)
        return res.u[0]

    np.testing.assert_allclose(first_input(3), first_input(3), rtol=1e-10, atol=1e-12)
    assert not np.allclose(first_input(3), first_input(4))


def test_main_job_short_run_round_trips(tmp_path):
    """A 3 s run of the main job writes every file; the result loads back equal and its
    summary has the metrics the issue lists."""
    sets = {"mpc.t_final": 3.0, "mpc.compile": "none"}
    res = run_scenario(load_scenario(MAIN_JOB, sets), tmp_path)
    back = load_result(tmp_path)
    np.testing.assert_array_equal(back.x, res.x)
    np.testing.assert_array_equal(back.outputs["mpc_solve_time_s"],
                                  res.outputs["mpc_solve_time_s"])
    m = back.metrics
    for key in ("control_period_s", "min_clearance_m", "max_lateral_offset_m",
                "rms_lateral_offset_m", "min_dolly_margin_m", "fallbacks"):
        assert key in m
    assert len(m["max_lateral_offset_m"]) == 3
    assert set(m["solve_time_s"]) >= {"median", "p95", "max"}
    assert back.metadata["mine"]["pillars"] and back.metadata["model_file"].endswith(
        "chs_3mbc.toml")
    assert not back.success and "route" in back.message  # 3 s do not finish the route
    for name in ("path.png", "tracking.png", "clearances.png", "controller.png",
                 "animation.gif"):
        assert (tmp_path / name).is_file()


def test_set_model_keys_change_the_plant_only():
    """``--set model.*`` is a plant-model mismatch: the controller keeps the file's value."""
    scenario = load_scenario(MAIN_JOB, {"model.terrain.mu_y": 0.35})
    assert scenario.load_model().params.terrain.mu_y == 0.35
    assert scenario.load_nominal_model().params.terrain.mu_y == CHAIN.params.terrain.mu_y


@pytest.mark.parametrize(("key", "value", "match"), [
    ("mpc.horizn", 10, "mpc.horizn.*unknown key"),
    ("mpc.horizon", 2.5, "mpc.horizon.*integer"),
    ("mpc.period", -0.2, "mpc.period"),
    ("mpc.structure", "hierarchical", "mpc.structure"),
    ("mpc.weights", {"lateral": "big"}, "mpc.weights.lateral.*number"),
    ("mpc.noise", {"position": -1.0}, "mpc.noise.position"),
    ("mpc.rti", 1, "mpc.rti.*true or false"),
])
def test_bad_mpc_tables_name_the_key(key, value, match):
    from chs_ocp.runs.mpc import mpc_spec

    with pytest.raises(ScenarioError, match=match):
        mpc_spec(load_scenario(MAIN_JOB, {key: value}))


def test_cli_reports_bad_input_with_exit_code_2(capsys, tmp_path):
    code = main(["run", str(MAIN_JOB), "--out", str(tmp_path), "--set", "mpc.horizon=0",
                 "--quiet"])
    assert code == 2
    assert "mpc.horizon" in capsys.readouterr().err


def test_weights_change_the_behaviour():
    """A heavier lateral weight removes an offset faster (the weights reach the program):
    a smaller RMS lateral offset of every MBC over the run."""
    soft = _straight_run(MPCOptions(weights=replace(MPCWeights(), lateral=2.0)), 8.0)[0]
    hard = _straight_run(MPCOptions(weights=replace(MPCWeights(), lateral=200.0)), 8.0)[0]
    assert all(h < 0.9 * s for h, s in zip(hard.metrics["rms_lateral_offset_m"],
                                           soft.metrics["rms_lateral_offset_m"], strict=True))


# ------------------------------------------------------------------------- compiled code
def _require_c_compiler() -> None:
    """Skip without a C compiler on PATH; fail instead under CI (``CI`` set, non-empty),
    where the compiled path must not go untested silently."""
    from chs_ocp.mpc.options import compile_options

    with warnings.catch_warnings():  # "no C compiler": what this guard reports
        warnings.simplefilter("ignore", RuntimeWarning)
        if compile_options("auto"):
            return
    if os.environ.get("CI"):
        pytest.fail("CI is set but no C compiler (cc, gcc, clang) is on PATH: the "
                    "JIT-compiled NMPC cannot be tested")
    pytest.skip("no C compiler on PATH")


@pytest.mark.parametrize("ci", ["", "true"], ids=["local", "ci"])
def test_a_missing_compiler_skips_locally_and_fails_under_ci(monkeypatch, ci):
    """The JIT test's guard: no compiler is a skip on a developer's machine, a failure
    under CI."""
    from chs_ocp.sim import codegen

    monkeypatch.setattr(codegen.shutil, "which", lambda name: None)
    monkeypatch.setenv("CI", ci)
    outcome = pytest.fail.Exception if ci else pytest.skip.Exception
    with pytest.raises(outcome, match="no C compiler"):
        _require_c_compiler()


def test_jit_compiled_controller_agrees_with_the_virtual_machine():
    """The JIT-compiled program (system C compiler) gives the same plan as CasADi's VM."""
    _require_c_compiler()
    x = offset_state(ONE, STRAIGHT, place_train(ONE, STRAIGHT, 45.0, 0.5), 0.2)
    plans = [NMPC(ONE, STRAIGHT, None, MPCOptions(horizon=5, compile=mode)).step(0.0, x)
             for mode in ("none", "jit")]
    np.testing.assert_allclose(plans[0], plans[1], atol=1e-8)


def test_without_a_compiler_auto_falls_back_to_the_virtual_machine(monkeypatch):
    """``compile = "auto"`` with no C compiler warns and runs; ``"jit"`` is an error."""
    from chs_ocp.sim import codegen

    monkeypatch.setattr(codegen.shutil, "which", lambda name: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        controller = NMPC(ONE, STRAIGHT, None, MPCOptions(horizon=5, compile="auto"))
    assert np.all(np.isfinite(controller.step(0.0, place_train(ONE, STRAIGHT, 45.0, 0.5))))
    with pytest.raises(RuntimeError, match="no C compiler"):
        NMPC(ONE, STRAIGHT, None, MPCOptions(horizon=5, compile="jit"))


@pytest.mark.parametrize(("key", "value"), [("mpc.speed", 0.95), ("mpc.dolly_margin", 1.5),
                                            ("mpc.design_radius", 1.0)])
def test_options_that_do_not_fit_the_train_name_the_key(key, value):
    """A speed the tracks cannot reach in the tightest turn, a dolly margin of half the
    travel, a design radius without a steady turn: errors naming the [mpc] key."""
    from chs_ocp.runs.mpc import run_mpc

    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        run_mpc(load_scenario(MAIN_JOB, {key: value, "mpc.t_final": 0.2}))
