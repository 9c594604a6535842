"""Radau IIA collocation (chs_ocp.sim.collocation) and the chain's free-body DAE with its
floor keys free (chs_ocp.physics.free_body), which the floor estimation collocates."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from chs_ocp.physics.free_body import free_body_dae, residual_rows
from chs_ocp.physics.model import load_model
from chs_ocp.sim.collocation import Radau

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "models" / "chs_3mbc.toml"


def _decay(degree: int, lam: float, h: float) -> float:
    """One Radau element of ``zdot = lam z`` from ``z0 = 1``, solved exactly (linear)."""
    radau = Radau(degree)
    z = ca.SX.sym("z", degree)
    points = [z[j] for j in range(degree)]
    end, rows = radau.equations(ca.SX(1.0), points, [lam * p for p in points], h)
    f = ca.Function("f", [z], [ca.vertcat(*rows), end])
    jac = ca.Function("j", [z], [ca.jacobian(ca.vertcat(*rows), z)])
    sol = -np.linalg.solve(np.array(jac(0)), np.array(f(np.zeros(degree))[0]).ravel())
    return float(f(sol)[1])


@pytest.mark.parametrize("degree", [1, 2, 3, 4])
def test_radau_is_of_order_two_degree_minus_one(degree):
    """Radau IIA of ``d`` points has order ``2 d - 1``: on ``zdot = -z`` halving the step
    divides the error of one element by about ``2^(2d)`` (local error ``O(h^(2d))``; steps
    in the asymptotic range and above round-off)."""
    h = 0.1 if degree < 4 else 0.4
    errors = [abs(_decay(degree, -1.0, step) - math.exp(-step)) for step in (h, h / 2)]
    assert math.log2(errors[0] / errors[1]) == pytest.approx(2 * degree, abs=0.35)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_radau_is_l_stable(degree):
    """A stiff mode (``lam h = -1e6``) is damped to nothing in one element, not amplified
    (L-stability: the stability function tends to 0 at infinity)."""
    assert abs(_decay(degree, -1e6, 1.0)) < 1e-5


def test_radau_rejects_a_bad_degree():
    with pytest.raises(ValueError, match="degree"):
        Radau(0)
    with pytest.raises(ValueError, match="2 points"):
        Radau(3).equations(ca.SX(0), [ca.SX(0)] * 2, [ca.SX(0)] * 2, 0.1)


def test_free_floor_dae_is_the_models_dae_at_the_file_values_and_others():
    """The free-body DAE (sec. 4.5-4.6 as ``A w = b``) with the floor keys as an input: equal
    to the model file's DAE at the file's values, and to the DAE of a model loaded with other
    values at those; its algebraic unknowns solve its residual to round-off."""
    keys = ("mu_y", "friction_angle_deg", "shear_modulus")
    model = load_model(THREE)
    x = model.initial_state(speed=0.3)
    x[3] += 0.05
    x[5] += 0.02
    u = np.array([0.4, 0.2, 0.35, 0.3, 0.3, 0.3])
    rows = residual_rows(model, x, u)
    free = free_body_dae(model.with_options(free_floor=keys), rows)
    assert free.rhs.name_in() == ["x", "u", "w", "floor"]
    values = {"mu_y": 0.72, "friction_angle_deg": 21.0, "shear_modulus": 0.033}
    for fixed, theta in [(model, [getattr(model.params.terrain, k) for k in keys]),
                         (load_model(THREE, {f"terrain.{k}": v for k, v in values.items()}),
                          list(values.values()))]:
        dae = free_body_dae(fixed, rows)
        w = np.array(dae.guess(x, u)).ravel()
        np.testing.assert_allclose(np.array(free.guess(x, u, theta)).ravel(), w, rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(np.array(free.rhs(x, u, w, theta)).ravel(),
                                   np.array(dae.rhs(x, u, w)).ravel(), rtol=1e-12, atol=1e-12)
        assert np.abs(np.array(free.alg(x, u, w, theta))).max() < 1e-9
