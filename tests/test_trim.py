"""Trim (steady straight running and turning) of one MBC and of the 3-MBC train."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.control.trim import ReferencePath, TrimError, TrimOptions, trim
from chs_ocp.physics.model import load_model
from chs_ocp.sim.simulate import SimOptions, simulate

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")
CHAIN = load_model(MODELS / "chs_3mbc.toml")


@pytest.mark.parametrize("model", [ONE, CHAIN], ids=["one", "chain"])
def test_straight_trim(model):
    """Straight running: zero yaw rates, equal track speeds, no side-slip, steady (relaxed:
    the extra states at rest too)."""
    x, u = trim(model, 0.5)
    plant = x[: model.n_plant]
    np.testing.assert_allclose(plant[5::6], 0.0, atol=1e-12)
    np.testing.assert_allclose(u[0::2], u[1::2], atol=1e-12)
    np.testing.assert_allclose(plant[4::6], 0.0, atol=1e-12)
    xdot = np.asarray(model.dynamics()(x, u)).ravel()
    np.testing.assert_allclose(xdot[[6 * j + k for j in range(model.n_mbc) for k in (3, 4, 5)]],
                               0.0, atol=1e-9)
    np.testing.assert_allclose(xdot[model.n_plant :], 0.0, atol=1e-9)
    assert np.all(u > 0.5)  # track slip against the longitudinal resistance


@pytest.mark.parametrize("radius", [25.0, -12.0])
def test_chain_turn_is_a_rigid_rotation(radius):
    """Every MBC on the circle, tangent velocity, yaw rate V/R, dollies at e_D."""
    tr = trim(CHAIN, 0.5, radius)
    x, u = tr
    np.testing.assert_allclose(x[5 : CHAIN.n_plant : 6], 0.5 / radius, rtol=1e-12)
    for j in range(3):
        _, e_y, e_psi = tr.path.coordinates(*x[6 * j : 6 * j + 3])
        assert abs(e_y) < 1e-9 and e_psi == pytest.approx(-tr.sideslip[j], abs=1e-12)
        assert math.hypot(x[6 * j + 3], x[6 * j + 4]) == pytest.approx(0.5, rel=1e-12)
    _, e_d = CHAIN.functions().reach(x)
    np.testing.assert_allclose(np.asarray(e_d).ravel(), tr.e_d, atol=1e-9)
    assert tr.residual < 1e-9
    outer = 0 if radius > 0 else 1  # right track outside a left turn
    assert np.all(u[outer::2] > u[1 - outer :: 2])


def test_one_mbc_turn_matches_long_simulation():
    """The turning trim is the steady state a 60 s simulation settles to."""
    tr = trim(ONE, 0.5, 10.0)
    res = simulate(ONE, ONE.initial_state(speed=0.5), tr.u, 60.0, dt=0.5,
                   options=SimOptions(reltol=1e-10, abstol=1e-10))
    np.testing.assert_allclose(res.x[-1, 3:], tr.x[3:], rtol=1e-6, atol=1e-9)
    assert tr.x[5] == pytest.approx(0.05, rel=1e-12)


def test_no_trim_errors():
    """A track speed beyond the limit, a circle the train cannot fit, tracks too weak."""
    with pytest.raises(TrimError, match="max_track_speed"):
        trim(ONE, 1.0, 0.5, TrimOptions(max_track_speed=1.5))
    with pytest.raises(TrimError, match="does not fit"):
        trim(CHAIN, 0.5, 5.0)
    sticky = load_model(MODELS / "mbc_coal_dust.toml", overrides={"terrain.mu_y": 1.2})
    with pytest.raises(TrimError, match="did not converge"):
        trim(sticky, 0.5, 0.5)  # mu_y W l/4 > B F_max: no pivot-like turn possible


@pytest.mark.parametrize("curvature", [0.0, 0.04, -0.1])
def test_path_coordinates_invert_the_pose(curvature):
    """coordinates(pose(s, e_y, e_psi)) = (s, e_y, e_psi) on lines and circles."""
    path = ReferencePath(x0=1.0, y0=-2.0, heading=0.3, curvature=curvature)
    for s, e_y, e_psi in [(0.0, 0.0, 0.0), (5.0, 0.3, 0.05), (-7.0, -0.4, -0.1)]:
        back = [float(v) for v in path.coordinates(*path.pose(s, e_y, e_psi))]
        np.testing.assert_allclose(back, [s, e_y, e_psi], atol=1e-12)
