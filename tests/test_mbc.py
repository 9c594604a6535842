"""One MBC (eqs. 4.24-4.29) and the simulator on it: known answers and symmetries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

import chs_ocp as chs
from chs_ocp.config.params import GRAVITY

MODEL = chs.load_model("models/mbc_coal_dust.toml")


def seed_accelerations(model, x, u):
    """Eqs. 4.24-4.29 as printed (global frame, CG offset), from the model's force outputs."""
    m = model.params.mbcs[0]
    out = {k: float(v) for k, v in model.outputs()(x=x, u=u).items()}
    theta, vx, vy, om = x[2], x[3], x[4], x[5]
    fx = out["F_R_1"] + out["F_L_1"] - out["R_R_1"] - out["R_L_1"]
    fy = out["F_lat_1"]
    moment = 0.5 * m.tread * (out["F_R_1"] - out["F_L_1"] - out["R_R_1"] + out["R_L_1"])
    moment += out["M_r_1"]
    c, s = math.cos(theta), math.sin(theta)
    agx = (fx * c - fy * s) / m.mass  # 4.24
    agy = (fx * s + fy * c) / m.mass  # 4.25
    ex, ey = m.cg_offset_x, m.cg_offset_y
    e, beta = math.hypot(ex, ey), theta + math.atan2(ey, ex)
    alpha = (moment + m.mass * agx * e * math.sin(beta)
             - m.mass * agy * e * math.cos(beta)) / m.yaw_inertia  # 4.26
    ax = agx + alpha * (ex * s + ey * c) - om**2 * (ey * s - ex * c)  # 4.27
    ay = agy + alpha * (ey * s - ex * c) + om**2 * (ex * s + ey * c)  # 4.28
    # body-frame rates of the geometric-centre velocity
    return np.array([c * ax + s * ay + om * vy, -s * ax + c * ay - om * vx, alpha])  # 4.29


@pytest.mark.parametrize("formulation", ["seed", "relaxed"])
@pytest.mark.parametrize("offsets", [(0.0, 0.0), (0.15, 0.0), (-0.1, 0.06)])
def test_body_frame_equations_match_seed(offsets, formulation):
    """The body-frame mass-matrix form equals eqs. 4.24-4.29 written in the global frame, with
    the model's own ground forces: the seed's, and the relaxed formulation's at slip and
    filter states away from their fixed points."""
    model = chs.load_model("models/mbc_coal_dust.toml", overrides={
        "mbc.cg_offset_x": offsets[0], "mbc.cg_offset_y": offsets[1],
        "formulation.name": formulation})
    rng = np.random.default_rng(5)
    f = model.dynamics()
    for _ in range(20):
        plant = np.array([rng.normal(), rng.normal(), rng.uniform(-3, 3),
                          rng.uniform(-0.5, 1.5), rng.normal(0, 0.05), rng.normal(0, 0.2)])
        u = rng.uniform(-1.5, 1.5, 2)
        x = model.extend(plant, u)
        x[6:] += rng.normal(0.0, 0.05, model.nx - 6)  # relaxed: off the fixed point
        xdot = np.array(f(x, u)).ravel()[:6]
        c, s = math.cos(x[2]), math.sin(x[2])
        assert xdot[:3] == pytest.approx([c * x[3] - s * x[4], s * x[3] + c * x[4], x[5]])
        np.testing.assert_allclose(xdot[3:], seed_accelerations(model, x, u), rtol=1e-9,
                                   atol=1e-9)


def straight_slip_balance(model):
    """Steady straight slip solved independently: 2 F(i) = 2 R (eqs. 4.16, 4.18), quadrature."""
    m, ter = model.params.mbcs[0], model.params.terrain
    weight = m.mass * GRAVITY
    sigma = weight / (2 * m.track_width * m.track_length)
    tau = ter.cohesion + sigma * math.tan(ter.friction_angle)
    half = 0.5 * m.track_length

    def traction(slip):
        return m.track_width * quad(
            lambda x: tau * -math.expm1(-slip * (half - x) / ter.shear_modulus), -half, half,
            epsabs=0, epsrel=1e-13)[0]

    resistance = ter.mu_x * weight / 2
    return brentq(lambda i: traction(i) - resistance, 1e-9, 0.5, xtol=1e-14)


@pytest.mark.parametrize("exact", [False, True])
def test_straight_line_steady_slip(exact):
    """Equal track speeds: steady slip = the slip balancing traction and resistance.

    Starts moving (the exact model's Coulomb resistance is discontinuous at rest). The exact
    model's lateral Coulomb terms are discontinuous at ``v_y = omega = 0``, where a stiff
    integrator's Newton iterates chatter; the explicit fixed-step method keeps those exactly 0.
    """
    model = MODEL.exact() if exact else MODEL
    method = "rk4" if exact else None
    res = chs.simulate(model, model.initial_state(speed=0.9), [1.0, 1.0], 30.0, method=method)
    assert res.success, res.message
    slip = 1.0 - res.state("vx_1")[-1] / 1.0
    expected = straight_slip_balance(model)
    assert slip == pytest.approx(expected, rel=1e-6 if exact else 2e-3)
    assert res.outputs["slip_R_1"][-1] == pytest.approx(slip, rel=1e-3)
    assert np.max(np.abs(res.state("Y_1"))) < 1e-9
    assert np.max(np.abs(res.state("theta_1"))) < 1e-9


def test_pivot_turn_about_centre():
    """Counter-rotating tracks: the MBC spins in place and B/2 (F_R - F_L - R_R + R_L) = M_r."""
    res = chs.simulate(MODEL, MODEL.initial_state(), [0.4, -0.4], 30.0)
    assert res.success, res.message
    assert np.max(np.hypot(res.state("X_1"), res.state("Y_1"))) < 1e-6
    omega = res.state("omega_1")[-1]
    assert omega > 0.0
    out = {k: v[-1] for k, v in res.outputs.items()}
    m, ter = MODEL.params.mbcs[0], MODEL.params.terrain
    drive = 0.5 * m.tread * (out["F_R_1"] - out["F_L_1"] - out["R_R_1"] + out["R_L_1"])
    expected = ter.mu_y * m.mass * GRAVITY * m.track_length / 4  # eq. 4.21 at d = 0
    assert drive == pytest.approx(expected, rel=2e-3)
    assert -out["M_r_1"] == pytest.approx(expected, rel=2e-3)


def test_mirror_symmetry():
    """Swapping the tracks mirrors the motion: Y, theta, vy, omega change sign (relaxed: the
    two tracks' slips swap, the filtered vy and omega change sign)."""
    x0 = MODEL.initial_state()
    left = chs.simulate(MODEL, x0, [0.7, 0.4], 20.0)
    right = chs.simulate(MODEL, x0, [0.4, 0.7], 20.0)
    mirror = {"X_1": ("X_1", 1), "Y_1": ("Y_1", -1), "theta_1": ("theta_1", -1),
              "vx_1": ("vx_1", 1), "vy_1": ("vy_1", -1), "omega_1": ("omega_1", -1),
              "s_R_1": ("s_L_1", 1), "s_L_1": ("s_R_1", 1), "vyf_1": ("vyf_1", -1),
              "wf_1": ("wf_1", -1)}
    names = MODEL.state_names
    source = [names.index(mirror[name][0]) for name in names]
    sign = np.array([mirror[name][1] for name in names])
    np.testing.assert_allclose(right.x, left.x[:, source] * sign, atol=1e-7)
    assert left.state("omega_1")[-1] > 0.0  # faster right track turns left (counter-clockwise)


def test_left_turn_direction_and_radius():
    """A faster right track turns left (omega > 0); steady radius between the kinematic ones."""
    res = chs.simulate(MODEL, MODEL.initial_state(), [1.0, 0.6], 40.0)
    assert res.success
    vx, omega = res.state("vx_1")[-1], res.state("omega_1")[-1]
    assert omega > 0.0
    kinematic_radius = MODEL.params.mbcs[0].tread / 2 * (1.0 + 0.6) / (1.0 - 0.6)
    assert abs(vx / omega) > kinematic_radius  # skid-steering slips widen the turn
