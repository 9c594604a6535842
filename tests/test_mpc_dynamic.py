"""The NMPC's dynamic prediction: the model file's chain in the program, its limits, the
summary of the limits a run met, the fatrop solver on the stage-wise program."""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from chs_ocp.control.pathfollow import offset_state
from chs_ocp.control.trim import trim
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mine.path import Straight, place_train
from chs_ocp.mpc.closedloop import run_nmpc
from chs_ocp.mpc.controller import NMPC, MPCOptions
from chs_ocp.mpc.prediction import DynamicPrediction, slip_limit, traction_usage
from chs_ocp.physics.model import load_model
from chs_ocp.runs.mpc import mpc_spec
from chs_ocp.runs.scenario import ScenarioError, load_scenario
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
CHAIN = load_model(ROOT / "models" / "chs_3mbc.toml")
MAIN_JOB = ROOT / "problems" / "crosscut_turn_10m.toml"
STRAIGHT = MinePath.from_segments((0.0, 0.0, 0.0), [Straight(120.0)])
PERIOD = 0.2


def _one_period(prediction: DynamicPrediction, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The end state of one period of the collocation equations, solved by Newton."""
    f = prediction.stage_function()
    unknown = ca.MX.sym("unknown", prediction.n_extra + prediction.n_state)
    c, q_next = unknown[: prediction.n_extra], unknown[prediction.n_extra :]
    q = prediction.measured(x)
    gap, path = f(q, u, c, q_next)
    solve = ca.rootfinder("period", "newton", {"x": unknown, "g": ca.vertcat(gap, path)},
                          {"abstol": 1e-12, "max_iter": 30})
    guess = np.concatenate([prediction.extra_guess(q, u, q), q])
    end = np.asarray(solve(x0=guess)["x"]).ravel()[prediction.n_extra :]
    return end * prediction.scale


@functools.cache
def _turning_state() -> tuple[np.ndarray, np.ndarray]:
    """The 3-MBC train in its steady 8 m turn at 0.5 m/s (the trim, settled for 20 s on the
    model: the dolly bristles at their sticking deflection), and its track speeds."""
    x, u = trim(CHAIN, 0.5, 8.0)
    u = np.asarray(u, dtype=float)
    settled = simulate(CHAIN, np.asarray(x, dtype=float), u, 20.0, dt=0.5, method="cvodes")
    return np.asarray(settled.x)[-1], u


@pytest.mark.parametrize(("degree", "pose_error"), [(1, 3e-3), (2, 5e-4)])
def test_one_period_of_the_prediction_matches_the_simulator(degree, pose_error):
    """One control period of the Radau collocation of the free-body DAE (the program's
    stage equations) against ``simulate`` (CVODES, reltol 1e-10) of the model, from the
    settled steady turn with the tracks changed by up to 0.1 m/s (a transient in every
    state). The prediction holds the dolly bristles (:mod:`chs_ocp.mpc.prediction`): the
    simulated dollies start to slide and their bristles take 5 mm of deflection (3 kN of
    friction) within the period, which the prediction leaves out. Measured pose errors:
    2.1e-3 m with one point (implicit Euler), 3.1e-4 m with two, 1.9e-4 m with three (the
    held bristles' share); the velocities within 15, 4 and 2.6 mm/s."""
    x, u = _turning_state()
    u = u + np.array([0.1, -0.1, 0.05, -0.05, 0.0, 0.1])
    prediction = DynamicPrediction(CHAIN, PERIOD, degree, 0.9, None)
    predicted = _one_period(prediction, x, u)
    sim = simulate(CHAIN, x, u, PERIOD, dt=PERIOD, method="cvodes",
                   options=SimOptions(reltol=1e-10, abstol=1e-12))
    reference = np.asarray(sim.x)[-1]
    poses = prediction.pose_cols
    assert np.max(np.abs(predicted[poses] - reference[poses])) < pose_error
    velocities = np.concatenate([np.arange(6 * i + 3, 6 * i + 6) for i in range(3)])
    assert np.max(np.abs(predicted[velocities] - reference[velocities])) < 10 * pose_error
    bristles = slice(CHAIN.n_plant + 12, CHAIN.nx)
    np.testing.assert_array_equal(predicted[bristles], x[bristles])  # held


def test_the_collocation_converges_with_its_degree():
    """The transcription converges: the end state of one period changes by less from two to
    three collocation points than from one to two (the model it converges to is the chain
    with the bristles held)."""
    x, u = _turning_state()
    u = u + np.array([0.1, -0.1, 0.05, -0.05, 0.0, 0.1])
    ends = [_one_period(DynamicPrediction(CHAIN, PERIOD, d, 0.9, None), x, u)
            for d in (1, 2, 3)]
    poses = DynamicPrediction(CHAIN, PERIOD, 1, 0.9, None).pose_cols
    first = np.max(np.abs(ends[1][poses] - ends[0][poses]))
    second = np.max(np.abs(ends[2][poses] - ends[1][poses]))
    assert second < 0.25 * first  # measured 3.4e-4 against 2.2e-3 m


def test_slip_limit_inverts_the_traction_usage():
    """Wong's 4.16 under uniform pressure: the slip at which a track develops a fraction of
    its maximum thrust, and back; the usage grows with the slip towards 1."""
    s = slip_limit(0.9, 0.025, 3.0)
    assert traction_usage(s, 0.025, 3.0) == pytest.approx(0.9, abs=1e-12)
    assert traction_usage(2 * s, 0.025, 3.0) > 0.9
    assert 0.0 < traction_usage(1e-3, 0.025, 3.0) < 0.1
    with pytest.raises(ValueError, match="fraction"):
        slip_limit(1.0, 0.025, 3.0)


def _straight_start() -> np.ndarray:
    """The train on the straight path at 0.5 m/s, every MBC 0.3 m left of it."""
    return offset_state(CHAIN, STRAIGHT, place_train(CHAIN, STRAIGHT, 45.0, 0.5), 0.3)


def _first_plan_slips(traction: float) -> tuple[np.ndarray, NMPC]:
    """Largest |slip| of the first dynamic plan at every node (K+1,), and the controller."""
    options = MPCOptions(prediction="dynamic", horizon=8, collocation_degree=1,
                         traction_limit=traction)
    controller = NMPC(CHAIN, STRAIGHT, None, options)
    controller.step(0.0, _straight_start())
    agent = controller._agents[0]
    cols, scale = agent.prediction.slip_cols, agent.prediction.scale
    return np.abs(agent.plan_q[:, cols] * scale[cols]).max(axis=1), controller


def test_traction_limit_is_active_and_respected():
    """Steering back from a 0.3 m offset, the outer tracks of the free plan (limit 0.95 of
    the floor's maximum thrust) slip up to 3 % (73 % of the maximum thrust). With the limit
    at 50 % (slip 1.33 %) the plan rides the limit for the rest of the horizon, with no
    slack."""
    free, _ = _first_plan_slips(0.95)
    usage = traction_usage(free.max(), CHAIN.params.terrain.shear_modulus,
                           CHAIN.params.mbcs[0].track_length)
    assert usage > 0.6
    held, controller = _first_plan_slips(0.5)
    limit = controller._agents[0].prediction.slip_max
    assert limit == pytest.approx(slip_limit(0.5, CHAIN.params.terrain.shear_modulus,
                                             CHAIN.params.mbcs[0].track_length))
    assert held.max() <= limit * (1 + 1e-6)
    assert held.max() >= limit * (1 - 1e-6)  # active
    assert controller.log[-1].max_slack < 1e-6
    assert controller.log[-1].fallback == ""


def test_dynamic_nmpc_steers_back_to_the_path_and_reports_its_limits():
    """The closed loop with the dynamic prediction (the model itself, held bristles) on the
    full plant: every period's solve is accepted, the lateral offset falls from 0.3 m, and
    the summary carries the time at every limit."""
    options = MPCOptions(prediction="dynamic", horizon=8, collocation_degree=1)
    controller = NMPC(CHAIN, STRAIGHT, None, options)
    result = run_nmpc(CHAIN, controller, _straight_start(), 12.0)
    assert controller.fallbacks == 0
    offsets = [np.abs(result.outputs[f"ey_{i + 1}"]) for i in range(3)]
    assert max(o[-1] for o in offsets) < 0.4 * 0.3
    limits = result.metrics["limits"]
    assert set(limits) >= {"track_speed", "track_rate", "traction", "dolly_end_zone"}
    assert result.metrics["time_at_traction_limit_s"] == limits["traction"]["time_s"]


def test_the_summary_names_the_active_track_speed_limit():
    """A kinematic controller whose track-speed limit is barely above the reference speed
    rides it while it steers back from the offset: the summary gives the time at the limit
    and the track, and a run too short for the route says so with the limit. A pin rating
    of 1 N (every pin pulls more) is exceeded all the time."""
    options = MPCOptions(horizon=10, track_speed_max=0.52, pin_force_max=1.0)
    controller = NMPC(CHAIN, STRAIGHT, None, options)
    result = run_nmpc(CHAIN, controller, _straight_start(), 6.0)
    entry = result.metrics["limits"]["track_speed"]
    assert entry["time_s"] > 0.5
    assert entry["signal"].startswith("Vt")
    pins = result.metrics["limits"]["pin"]
    assert pins["time_s"] == pytest.approx(6.0, abs=0.25)
    assert pins["signal"] in ("F_PM_1", "F_PM_2")
    assert not result.metrics["route_completed"]
    assert "limits active: track speed" in result.message


def test_fatrop_solves_the_same_stage_wise_program_as_ipopt():
    """The program's stage-wise layout is what fatrop's structure detection takes: its first
    plan (kinematic prediction) matches IPOPT's to 1e-4."""
    plans = []
    for solver in ("ipopt", "fatrop"):
        controller = NMPC(CHAIN, STRAIGHT, None, MPCOptions(solver=solver, horizon=10))
        controller.step(0.0, _straight_start())
        assert controller.log[-1].fallback == ""
        plans.append(controller._agents[0].plan_u)
    np.testing.assert_allclose(plans[1], plans[0], atol=1e-4)


@pytest.mark.parametrize(("key", "value", "match"), [
    ("mpc.prediction", "neural", "mpc.prediction"),
    ("mpc.pin_force_max", 0.0, "mpc.pin_force_max"),
    ("mpc.pin_force_max", -5.0, "mpc.pin_force_max"),
    ("mpc.traction_limit", 1.2, "mpc.traction_limit"),
])
def test_bad_dynamic_options_name_the_key(key, value, match):
    with pytest.raises(ScenarioError, match=match):
        mpc_spec(load_scenario(MAIN_JOB, {key: value, "mpc.prediction": "dynamic"}
                               if key != "mpc.prediction" else {key: value}))


@pytest.mark.parametrize(("overrides", "match"), [
    ({"mpc.horizon": 60}, "mpc.horizon.*dynamic prediction"),
    ({"mpc.structure": "decentralized"}, "mpc.prediction.*centralized"),
    ({"mpc.rti": True}, "mpc.prediction.*ipopt or fatrop"),
    ({"mpc.solver": "sqp"}, "mpc.prediction.*ipopt or fatrop"),
])
def test_what_the_dynamic_prediction_cannot_do_names_the_key(overrides, match):
    with pytest.raises(ScenarioError, match=match):
        mpc_spec(load_scenario(MAIN_JOB, {"mpc.prediction": "dynamic", **overrides}))


def test_the_dynamic_prediction_needs_the_relaxed_formulation():
    with pytest.raises(ValueError, match="relaxed"):
        DynamicPrediction(CHAIN.seed(), PERIOD, 2, 0.9, None)


def test_options_resolve_their_defaults_by_prediction():
    assert MPCOptions().iteration_limit() == 50
    assert MPCOptions(prediction="dynamic").iteration_limit() == 12
    assert MPCOptions(prediction="dynamic", max_iter=30).iteration_limit() == 30
    assert MPCOptions().hessian_approximation() == "exact"
    assert MPCOptions(prediction="dynamic").hessian_approximation() == "gauss-newton"
    assert MPCOptions(prediction="dynamic", solver="fatrop").hessian_approximation() == "exact"
    with pytest.raises(ValueError, match=r"MPCOptions\.solver"):
        MPCOptions(solver="fatrop", hessian="gauss-newton")
    assert replace(MPCOptions(), prediction="dynamic").prediction == "dynamic"
