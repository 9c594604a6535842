"""Trajectory optimization of the 3-MBC train: the DAE form, path tracking.

The minimum-time crosscut turn of the train (the README's headline) is in test_ocp_headline.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import chs_ocp as chs
from chs_ocp.control.guidance import PurePursuit, PursuitOptions
from chs_ocp.control.pathfollow import offset_state, track
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import Path, Straight, place_train
from chs_ocp.ocp.problem import OCP, Guess, SolverOptions, TrackLimits, solve
from chs_ocp.ocp.problems import tracking_problem
from chs_ocp.ocp.transcription import DirectCollocation
from chs_ocp.runs.ocp_problem import ocp_spec
from chs_ocp.runs.scenario import load_scenario

MBC = chs.load_model("models/mbc_coal_dust.toml")
TRAIN = chs.load_model("models/chs_3mbc.toml")
LIMITS = TrackLimits(speed=1.0, acceleration=0.5)


def test_dae_form_is_the_models_dynamics():
    """The free-body equations with the model's accelerations and constraint forces hold (the
    residual vanishes) and give back the model's state derivative, in a turn with sliding
    dollies."""
    layout = MineLayout(entry_width=10.0, crosscut_width=10.0)
    path = path_entry_to_crosscut(layout, 1, 2, "left", radius=8.0)
    x = place_train(TRAIN, path, s_head=45.0, speed=0.6)
    x[4 : TRAIN.n_plant : 6] += 0.02  # some lateral sliding
    vt = np.array([0.9, 0.5, 0.7, 0.6, 0.65, 0.6])
    problem = OCP(model=TRAIN, x0=x, u0=vt)
    dae = problem.augmented_dae()
    z, a = np.r_[x, vt], np.full(TRAIN.nu, 0.1)
    w = dae.guess(z, a)
    assert abs(float(TRAIN.outputs()(x=x, u=vt)["v_D_2"])) > 1e-3  # the dolly slides
    assert np.max(np.abs(np.array(dae.alg(z, a, w)))) < 1e-6  # rows scaled to order one
    np.testing.assert_allclose(np.array(dae.rhs(z, a, w)).ravel(),
                               np.array(problem.augmented_dynamics()(z, a)).ravel(),
                               rtol=1e-9, atol=1e-12)


def straight_tracking(intervals=20, duration=20.0, offset=0.3, speed=0.5, model=MBC):
    path = Path.from_segments((0.0, 0.0, 0.0), [Straight(120.0)])
    x0 = offset_state(model, path, place_train(model, path, s_head=60.0, speed=speed), offset)
    u0 = np.full(model.nu, speed)
    problem = tracking_problem(model, path, x0, u0, LIMITS, speed, duration, intervals)
    follower = PurePursuit(model, path, PursuitOptions(speed=speed))
    warm = chs.simulate(model, x0, follower, duration, dt=0.5)
    res = solve(problem, DirectCollocation(intervals=intervals, implicit=True),
                SolverOptions(max_iter=300), Guess.from_result(warm))
    return path, res


def test_tracking_on_a_straight_path_removes_the_offset_at_the_prescribed_speed():
    """An MBC starts 0.3 m left of a straight path: the optimum steers it back onto it (the
    offset decays) while it keeps the prescribed 0.5 m/s (it ends next to its reference
    point, which has moved 10 m). (The 3-MBC train's tracking problem does not converge yet:
    see the README.)"""
    speed, duration, offset = 0.5, 20.0, 0.3
    path, res = straight_tracking(duration=duration, offset=offset, speed=speed)
    assert res.success, res.message
    e = track(MBC, path, res.x)
    assert np.allclose(e.lateral[0], offset)
    assert np.all(np.abs(e.lateral[-1]) < 0.25 * offset)  # decayed
    half = res.t >= duration / 2
    assert np.all(np.max(np.abs(e.lateral[half]), axis=0) < 0.6 * offset)
    progress = e.s[-1] - e.s[0]
    np.testing.assert_allclose(progress, speed * duration, atol=0.1)  # [m]
    assert np.max(np.abs(res.u)) <= LIMITS.speed + 1e-6


def test_tracking_quadrature_converges():
    """The trapezoidal quadrature of the tracking cost: doubling the grid changes the
    optimal cost by little (second order), far less than the cost itself.

    On the seed's formulation until the OCP converges on the relaxed one: on 40 intervals
    IPOPT stops at its 300 iterations there (20 and 80 intervals converge: 0.321, 0.313)."""
    results = [straight_tracking(intervals=n, model=MBC.seed())[1] for n in (20, 40)]
    assert all(res.success for res in results), [res.message for res in results]
    assert results[1].cost == pytest.approx(results[0].cost, rel=0.05)


@pytest.mark.slow
def test_path_tracking_scenario_follows_the_turn_at_the_prescribed_speed(tmp_path):
    """`problems/path_tracking.toml`: the train laid on the path tracks it through the turn
    at the prescribed speed (MBC 1 covers speed x duration along it) with lateral offsets
    far below the clearance to the ribs, and the re-simulation on the nominal model agrees."""
    from chs_ocp.runs.ocp import run_ocp

    scenario = load_scenario("problems/path_tracking.toml")
    spec = ocp_spec(scenario)
    res = run_ocp(scenario, tmp_path)
    assert res.success, res.message
    e = track(TRAIN, scenario.path, res.x)
    assert e.curvature[:, 0].max() > 0.9 / scenario.path.segments[1].radius  # in the turn
    np.testing.assert_allclose(e.s[-1] - e.s[0], spec.speed * spec.duration, atol=0.1)
    assert np.max(np.abs(e.lateral)) < 0.05  # [m]
    assert max(res.metrics["resimulation"]["max_position_error_m"]) < 0.05
    assert (tmp_path / "clearances.png").stat().st_size > 0
