"""Physics of the smoothing study (issue 2) in a quick configuration, via chs_ocp.control.steady.

The full study is ``benchmarks/smoothing_study.py``; these tests check its core claims on two
ratios and two smoothing scales: smoothed steady turning converges to the exact model as
eps -> 0, the smoothed model turns faster than the exact one near straight running, the
recommended default is within 2% in a real turn, and the RK4 step limit shrinks with eps.

The study is one of the seed's equations (its smoothed quasi-static contacts), so it runs on
``model.seed()``; the relaxed formulation has the same steady states (tests/test_relaxed.py)
and none of the stiffness whose growth with 1/eps is checked here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.control.steady import (
    jacobian_eigenvalues,
    kinematic_guess,
    rk4_step_limit,
    stable_step,
    steady_state,
)
from chs_ocp.physics.model import Model, load_model

MODEL = Path(__file__).resolve().parents[1] / "models" / "mbc_coal_dust.toml"
#: Default velocity smoothing scale recommended by the study [m/s].
DEFAULT_EPS = 0.015
SPEED = 1.0
ROOT_TOL = 1e-8


def model(eps: float) -> Model:
    """The one-MBC model, the seed's formulation, with velocity smoothing ``eps`` [m/s]."""
    return load_model(MODEL, overrides={"smoothing.velocity": eps}).seed()


def yaw_rates(ratio: float, eps_values) -> tuple[list[float], float]:
    """Smoothed steady yaw rates (continuation from large to small eps) and the exact one."""
    u = np.array([SPEED, SPEED * ratio])
    guess = kinematic_guess(model(eps_values[0]), u)
    rates = []
    for eps in eps_values:
        guess, residual = steady_state(model(eps), u, guess)
        assert residual < ROOT_TOL
        rates.append(guess[5])
    exact, residual = steady_state(model(eps_values[0]).exact(), u, guess)
    assert residual < ROOT_TOL
    return rates, exact[5]


@pytest.fixture(scope="module")
def near_straight():
    """Yaw rates at ratio 0.95 for eps = 0.01 and 0.001 m/s, and the exact one."""
    return yaw_rates(0.95, (0.01, 0.001))


def test_steady_state_is_steady():
    """Newton's root has zero body accelerations and turns slower than the kinematic rate."""
    m = model(DEFAULT_EPS)
    u = np.array([1.0, 0.6])
    x, residual = steady_state(m, u)
    xdot = np.asarray(m.dynamics()(x, u)).ravel()
    assert residual < ROOT_TOL
    np.testing.assert_allclose(xdot[3:], 0.0, atol=ROOT_TOL)
    kinematic = 0.4 / m.params.mbcs[0].tread
    assert 0.8 * kinematic < x[5] < kinematic  # track slip: slower than kinematic
    assert x[3] > 0 and x[4] < 0  # centripetal force from a forward-shifted turning centre


def test_smoothed_converges_to_exact(near_straight):
    """The yaw-rate error falls as eps -> 0 (continuation in eps)."""
    rates, exact = near_straight
    errors = [abs(r - exact) / exact for r in rates]
    assert errors[1] < 0.2 * errors[0]
    assert errors[1] < 0.05


def test_smoothed_turns_faster_near_straight(near_straight):
    """Near straight the viscous smoothed resistance lets the MBC turn faster than Coulomb."""
    rates, exact = near_straight
    kinematic = 0.05 * SPEED / model(0.01).params.mbcs[0].tread
    assert all(r > exact for r in rates)
    assert exact < 0.5 * kinematic  # Coulomb turning resistance: far below kinematic yaw
    assert rates[0] > 1.5 * exact  # tens of percent of error at eps = 0.01 m/s


@pytest.mark.parametrize("speed", [1.0, 0.5])
def test_default_within_two_percent_in_a_turn(speed):
    """The README's claim at its worst case: at the default eps the steady yaw rate and the
    turning radius are within 2 % of the exact (Coulomb) model for track-speed ratios up to
    0.8, at 1 and 0.5 m/s; the error grows towards straight running, so 0.8 is the worst
    ratio of the claim (measured 0.47 % at 1 m/s, 1.8 % at 0.5 m/s), and at 0.9 it is no
    longer within 2 % (6.9 % and 18 %: the claim stops at 0.8 for a reason)."""
    errors = {}
    for ratio in (0.6, 0.8, 0.9):
        u = np.array([speed, ratio * speed])
        x, residual = steady_state(model(DEFAULT_EPS), u)
        exact, residual_exact = steady_state(model(DEFAULT_EPS).exact(), u, x)
        assert max(residual, residual_exact) < ROOT_TOL
        radius, radius_exact = (np.hypot(v[3], v[4]) / v[5] for v in (x, exact))
        errors[ratio] = max(abs(x[5] - exact[5]) / exact[5],
                            abs(radius - radius_exact) / radius_exact)
    assert errors[0.6] < errors[0.8] < 0.02
    assert errors[0.9] > 0.02


def test_rk4_step_limit_of_a_real_eigenvalue():
    """The RK4 stability interval on the negative real axis is [-2.785, 0]."""
    assert rk4_step_limit([-1.0]) == pytest.approx(2.7853, abs=1e-4)
    assert rk4_step_limit([-10.0, -100.0 + 0j]) == pytest.approx(0.027853, abs=1e-6)


def test_stiffness_grows_as_one_over_eps():
    """Near straight the lateral mode has the viscous-equivalent rate ~ mu_y g / eps."""
    u = np.array([1.0, 1.0])
    rates = []
    for eps in (1e-3, 1e-4):
        m = model(eps)
        x, _ = steady_state(m, u)
        rates.append(np.max(np.abs(jacobian_eigenvalues(m, x, u))))
        mu_g = m.params.terrain.mu_y * 9.80665
        assert rates[-1] == pytest.approx(mu_g / eps, rel=0.05)
    assert rates[1] / rates[0] == pytest.approx(10.0, rel=0.05)


def test_stable_step_shrinks_with_eps():
    """Measured RK4 stable step on a short near-straight run is ~ its linear limit."""

    def controls(t, x):
        return [1.0, 0.99]

    steps = []
    for eps in (0.03, 0.003):
        m = model(eps)
        h, error = stable_step(m, np.zeros(6), controls, 2.0)
        assert error <= 0.01
        steps.append(h)
        u = np.array([1.0, 0.99])
        x, _ = steady_state(m, u)
        assert 0.5 < h / rk4_step_limit(jacobian_eigenvalues(m, x, u)) < 2.0
    assert steps[1] < 0.3 * steps[0]
