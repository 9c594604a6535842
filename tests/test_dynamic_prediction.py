"""The NMPC's dynamic prediction model (:mod:`chs_ocp.mpc.dynamic_model`): the model file's
chain over one control period, against the simulator and the rigid motion of a steady turn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.control.trim import trim
from chs_ocp.mpc.dynamic_model import dynamic_step
from chs_ocp.physics.model import load_model
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate

MODELS = Path(__file__).resolve().parents[1] / "models"
TRAIN = load_model(MODELS / "chs_3mbc.toml", overrides={"formulation.name": "relaxed"})
PERIOD = 0.2


def test_one_period_of_a_steady_turn_is_its_rigid_rotation():
    """A trim (R = 25 m, 0.5 m/s) is a rigid rotation about the turn centre: after one period
    every pose is rotated by ``omega T`` (``omega = V / R``), velocities and extra states
    unchanged (to the trim's and RK4's accuracy)."""
    tr = trim(TRAIN, 0.5, 25.0)
    x0 = TRAIN.extend(tr.x, tr.u)
    x1 = np.asarray(dynamic_step(TRAIN, PERIOD)(x0, tr.u)).ravel()
    path = tr.path
    centre = np.array([path.x0 - np.sin(path.heading) / path.curvature,
                       path.y0 + np.cos(path.heading) / path.curvature])
    angle = float(x0[5]) * PERIOD  # the common yaw rate of a rigid motion
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    for j in range(TRAIN.n_mbc):
        xy0, xy1 = x0[6 * j : 6 * j + 2], x1[6 * j : 6 * j + 2]
        np.testing.assert_allclose(xy1, centre + rotation @ (xy0 - centre), atol=1e-6)
        assert x1[6 * j + 2] - x0[6 * j + 2] == pytest.approx(angle, abs=1e-8)
        np.testing.assert_allclose(x1[6 * j + 3 : 6 * j + 6], x0[6 * j + 3 : 6 * j + 6],
                                   atol=1e-7)
    np.testing.assert_allclose(x1[TRAIN.n_plant :], x0[TRAIN.n_plant :], atol=1e-7)


def test_prediction_over_a_horizon_agrees_with_the_simulator():
    """20 periods (a 4 s horizon) of a step into a turn, held track speeds: RK4 at 20 ms
    agrees with CVODES at tolerance 1e-10 to 1e-5 m in every pose."""
    x = TRAIN.initial_state(speed=0.5)
    speeds = np.tile([0.56, 0.44], TRAIN.n_mbc)  # right track faster: a left turn
    step = dynamic_step(TRAIN, PERIOD)
    predicted = [x]
    for _ in range(20):
        predicted.append(np.asarray(step(predicted[-1], speeds)).ravel())
    reference = simulate(TRAIN, x, speeds, 20 * PERIOD, dt=PERIOD,
                         options=SimOptions(reltol=1e-10, abstol=1e-10))
    assert reference.success
    poses = [k for k in range(TRAIN.n_plant) if k % 6 < 3]
    error = np.abs(np.array(predicted)[:, poses] - reference.x[:, poses]).max()
    assert error < 1e-5
    assert np.abs(np.array(predicted)[-1, 2] - x[2]) > 0.1  # it did turn


def test_seed_formulation_needs_the_implicit_method():
    """The seed's formulation (modes to -3.6e4 1/s) with RK4 at 20 ms does not hold its
    straight trim over a 4 s horizon (the speeds drift by ~9 %, or it blows up); Radau
    collocation (4 elements per period) holds it."""
    seed = TRAIN.seed()
    tr = trim(seed, 0.5)
    explicit = dynamic_step(seed, PERIOD)
    implicit = dynamic_step(seed, PERIOD, steps=4, method="collocation")
    xe = xi = tr.x
    for _ in range(20):
        xe = np.asarray(explicit(xe, tr.u)).ravel()
        xi = np.asarray(implicit(xi, tr.u)).ravel()
    assert not np.all(np.isfinite(xe)) or np.abs(xe[3::6] - tr.x[3::6]).max() > 0.02
    np.testing.assert_allclose(xi[3::6], tr.x[3::6], atol=1e-6)
    np.testing.assert_allclose(xi[0], tr.x[0] + 20 * PERIOD * tr.x[3], atol=1e-5)


@pytest.mark.parametrize("kwargs", [{"period": 0.0}, {"period": 0.2, "steps": 0},
                                    {"period": 0.2, "method": "euler"}])
def test_bad_arguments_are_named(kwargs):
    with pytest.raises(ValueError, match="dynamic_step"):
        dynamic_step(TRAIN, **kwargs)
