"""Track-terrain interaction (eqs. 4.1-4.23) against independent computations."""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

from chs_ocp.config.params import GRAVITY
from chs_ocp.physics import smooth
from chs_ocp.physics.model import load_model
from chs_ocp.physics.terrain import TRACK_FORCE_OUTPUTS, pressure, track_forces, tractive_effort

MODEL = load_model("models/mbc_coal_dust.toml")
TERRAIN = MODEL.params.terrain
MBC = MODEL.params.mbcs[0]
L, W_TRACK, B = MBC.track_length, MBC.track_width, MBC.tread


def traction_function(eps, method="closed_form", terrain=TERRAIN, mbc=MBC):
    s0, s1, vt, v = (ca.SX.sym(n) for n in ("s0", "s1", "vt", "v"))
    expr = tractive_effort(terrain, mbc, s0, s1, vt, v, eps, method, 48)
    return ca.Function("F", [s0, s1, vt, v], [expr])


def traction_quad(sigma0, sigma1, vt, v, terrain=TERRAIN):
    """Eq. 4.16 by adaptive quadrature, with the slip of eq. 4.14 and j of eq. 4.15."""
    slip = abs(1.0 - v / vt)
    tan_phi = math.tan(terrain.friction_angle)

    def integrand(x):
        j = slip * (0.5 * L - math.copysign(1.0, vt) * x)
        return (terrain.cohesion + (sigma0 + sigma1 * x) * tan_phi) * -math.expm1(
            -j / terrain.shear_modulus)

    val, _ = quad(integrand, -0.5 * L, 0.5 * L, epsabs=0.0, epsrel=1e-13, limit=400)
    return math.copysign(1.0, vt - v) * W_TRACK * val if vt != v else 0.0


def random_pressures(rng, n):
    sigma0 = rng.uniform(2e4, 2e5, n)
    sigma1 = rng.uniform(-1.9, 1.9, n) * sigma0 / L  # keeps sigma > 0 at both ends
    return sigma0, sigma1


@pytest.mark.parametrize("seed", range(3))
def test_pressure_equilibrium(seed):
    """Eqs. 4.3, 4.4, 4.7: the pressures carry the load and balance the moments."""
    rng = np.random.default_rng(seed)
    mbc = MBC.__class__(**{**MBC.__dict__, "cg_offset_x": rng.uniform(-0.2, 0.2),
                           "cg_offset_y": rng.uniform(-0.1, 0.1)})
    weight = mbc.mass * GRAVITY
    loads = [(-rng.uniform(0, 3e4), rng.uniform(0.5, 3.5)), (-rng.uniform(0, 3e4), -3.2)]
    p = pressure(mbc, weight, loads)

    def integral(fn):
        return quad(fn, -0.5 * L, 0.5 * L, epsabs=1e-6, epsrel=1e-12)[0]

    right = integral(lambda x: W_TRACK * (p.sigma0_R + p.sigma1_R * x))
    left = integral(lambda x: W_TRACK * (p.sigma0_L + p.sigma1_L * x))
    moment_y = integral(lambda x: -x * W_TRACK * (p.sigma0_R + p.sigma0_L
                                                  + (p.sigma1_R + p.sigma1_L) * x))
    total_fz = sum(fz for fz, _ in loads)
    assert right + left + total_fz - weight == pytest.approx(0.0, abs=1e-8 * weight)
    pin_moment = sum(-fz * x for fz, x in loads)
    assert moment_y + pin_moment + weight * mbc.cg_offset_x == pytest.approx(0.0, abs=1e-6 * weight)
    # moment about x: right track at y = -B/2, left at +B/2, weight at y = e_y
    moment_x = 0.5 * B * (left - right) - weight * mbc.cg_offset_y
    assert moment_x == pytest.approx(0.0, abs=1e-8 * weight)


def test_traction_matches_quadrature():
    """Eq. 4.16 (closed form) vs adaptive quadrature: relative 1e-6, forward and reverse."""
    rng = np.random.default_rng(42)
    n = 300
    sigma0, sigma1 = random_pressures(rng, n)
    vt = rng.choice([-1.0, 1.0], n) * rng.uniform(0.05, 2.0, n)
    slip = np.where(rng.uniform(size=n) < 0.5, rng.uniform(-1.5, 1.0, n),
                    rng.choice([-1.0, 1.0], n) * 10 ** rng.uniform(-7, -1, n))
    v = vt * (1.0 - slip)
    exact = traction_function(0.0)
    for args in zip(sigma0, sigma1, vt, v, strict=True):
        ref = traction_quad(*args)
        assert float(exact(*args)) == pytest.approx(ref, rel=1e-6, abs=1e-9)


def test_traction_at_zero_track_speed_is_fmax():
    """Eq. 4.17: V_t = 0, V != 0 gives F_max = sign(-V) w int tau_max dx; V = V_t = 0 gives 0."""
    sigma0, sigma1 = 8e4, 1e4
    f_max = W_TRACK * quad(lambda x: TERRAIN.cohesion + (sigma0 + sigma1 * x)
                           * math.tan(TERRAIN.friction_angle), -0.5 * L, 0.5 * L)[0]
    exact = traction_function(0.0)
    assert float(exact(sigma0, sigma1, 0.0, 0.4)) == pytest.approx(-f_max, rel=1e-9)
    assert float(exact(sigma0, sigma1, 0.0, -0.4)) == pytest.approx(f_max, rel=1e-9)
    assert float(exact(sigma0, sigma1, 0.0, 0.0)) == 0.0
    smoothed = traction_function(0.01)
    assert float(smoothed(sigma0, sigma1, 0.0, 0.4)) == pytest.approx(-f_max, rel=1e-3)
    assert float(smoothed(sigma0, sigma1, 0.0, 0.0)) == 0.0


def test_uniform_pressure_closed_form():
    """Uniform pressure: F = A tau_max [1 - K/(i l)(1 - exp(-i l/K))] (Wong)."""
    sigma0 = 7e4
    tau_max = TERRAIN.cohesion + sigma0 * math.tan(TERRAIN.friction_angle)
    k = TERRAIN.shear_modulus
    exact = traction_function(0.0)
    for slip in (1e-6, 1e-3, 0.02, 0.1, 0.5, 1.0):
        expected = W_TRACK * L * tau_max * (1 - k / (slip * L) * -math.expm1(-slip * L / k))
        assert float(exact(sigma0, 0.0, 1.0, 1.0 - slip)) == pytest.approx(expected, rel=1e-10)


def test_gauss_traction_converges_to_closed_form():
    """The Gauss-Legendre option agrees with the closed form at moderate slip."""
    exact, gauss = traction_function(0.0), traction_function(0.0, "gauss")
    for slip in (0.005, 0.03, 0.1):
        args = (6e4, 5e3, 1.0, 1.0 - slip)
        assert float(gauss(*args)) == pytest.approx(float(exact(*args)), rel=1e-6)


def forces(eps, v, vt, sigma):
    fn = track_forces(TERRAIN, MBC, eps)
    return dict(zip(TRACK_FORCE_OUTPUTS, (float(o) for o in fn(v, vt, sigma)), strict=True))


def uniform_sigma():
    weight = MBC.mass * GRAVITY
    return weight, pressure(MBC, weight).as_list()


def test_turning_moment_pivot():
    """M_r = mu_y W l / 4 at d = 0 (eq. 4.21 with the IC at the centre), F_lat = 0."""
    weight, sigma = uniform_sigma()
    expected = TERRAIN.mu_y * weight * L / 4
    out = forces(0.0, [0.0, 0.0, 0.2], [0.5, -0.5], sigma)
    assert out["M_r"] == pytest.approx(-expected, rel=1e-12)
    assert out["F_lat"] == pytest.approx(0.0, abs=1e-9 * weight)
    assert out["d"] == 0.0
    out = forces(1e-5, [0.0, 0.0, 0.2], [0.5, -0.5], sigma)
    assert out["M_r"] == pytest.approx(-expected, rel=1e-6)


def lateral_quad(p0, p1, vy, omega):
    """Seed's piecewise form (4.20-4.21) with the clamp of 4.22, by quadrature."""
    h = 0.5 * L

    def f(x):
        return TERRAIN.mu_y * (p0 + p1 * x)

    if omega == 0.0:
        sgn = -math.copysign(1.0, vy)
        return (sgn * quad(f, -h, h)[0], sgn * quad(lambda x: x * f(x), -h, h)[0])
    d = min(max(-vy / omega, -h), h)
    s = math.copysign(1.0, omega)
    lat = s * (quad(f, -h, d)[0] - quad(f, d, h)[0])
    mom = s * (quad(lambda x: x * f(x), -h, d)[0] - quad(lambda x: x * f(x), d, h)[0])
    return lat, mom


def test_lateral_resistance_matches_seed_piecewise_form():
    """Eqs. 4.19-4.22: integral form == the seed's piecewise form, incl. omega = 0 and clamp."""
    rng = np.random.default_rng(7)
    sigma0, sigma1 = random_pressures(rng, 60)
    cases = [(0.1, 0.0), (-0.05, 0.0), (0.0, 0.1), (0.3, 0.05), (-0.01, -0.2)]
    cases += list(zip(rng.normal(0, 0.1, 55), rng.normal(0, 0.1, 55), strict=True))
    for (vy, om), s0, s1 in zip(cases, sigma0, sigma1, strict=True):
        sigma = [s0, s1, s0 * 0.9, s1 * 1.1]
        p0 = W_TRACK * (sigma[0] + sigma[2])
        p1 = W_TRACK * (sigma[1] + sigma[3])
        lat, mom = lateral_quad(p0, p1, vy, om)
        out = forces(0.0, [0.3, vy, om], [0.3, 0.3], sigma)
        scale = TERRAIN.mu_y * p0 * L
        assert out["F_lat"] == pytest.approx(lat, abs=1e-9 * scale)
        assert out["M_r"] == pytest.approx(mom, abs=1e-9 * scale * L)


def test_instantaneous_centre_and_radius():
    """Eqs. 4.22-4.23: d = -v_y/omega clamped to the track, R_t = sqrt(d^2 + (v_x/omega)^2)."""
    _, sigma = uniform_sigma()
    out = forces(0.0, [0.5, -0.05, 0.1], [0.6, 0.4], sigma)
    assert out["d"] == pytest.approx(0.5)
    assert out["R_t"] == pytest.approx(math.hypot(0.5, 0.05) / 0.1)  # = sqrt(d^2 + (vx/om)^2)
    out = forces(0.0, [0.5, -1.0, 0.1], [0.6, 0.4], sigma)
    assert out["d"] == pytest.approx(0.5 * L)
    assert out["R_t"] == pytest.approx(math.hypot(0.5, 1.0) / 0.1)  # unclamped d
    assert math.isinf(forces(0.0, [0.5, 0.0, 0.0], [0.5, 0.5], sigma)["R_t"])


def test_slip_output_is_the_slip_the_traction_uses():
    """Eq. 4.14 regularized: a stopped track dragged along reports a large slip."""
    _, sigma = uniform_sigma()
    out = forces(0.01, [0.3, 0.0, 0.0], [0.6, 0.0], sigma)
    assert out["slip_R"] == pytest.approx(0.5, rel=1e-3)  # 1 - V/V_t
    assert out["slip_L"] == pytest.approx(-0.3 / 0.01, rel=1e-9)  # skidding, |i| >> 1
    assert out["V_R"] == pytest.approx(0.3) and out["V_L"] == pytest.approx(0.3)


@pytest.mark.parametrize("v", [[0.5, 0.01, 0.05], [0.3, -0.002, 0.004], [0.02, 0.0, -0.3]])
def test_smoothed_converges_to_exact(v):
    """Every track force converges to the exact one as the smoothing scale -> 0."""
    _, sigma = uniform_sigma()
    vt = [0.55, 0.3]
    exact = forces(0.0, v, vt, sigma)
    errors = []
    for eps in (1e-2, 1e-3, 1e-4, 1e-5):
        smoothed = forces(eps, v, vt, sigma)
        errors.append(max(abs(smoothed[k] - exact[k]) for k in ("F_R", "F_L", "R_R", "R_L",
                                                                 "F_lat", "M_r")))
    assert errors[-1] < 1e-3 * MBC.mass * GRAVITY * 1e-3
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(errors))


def test_smooth_sign_is_exact_away_from_zero():
    """The erf sign equals sign(v) to 1e-9 once |v| > 5 eps; slope 1/eps at zero."""
    v = ca.SX.sym("v")
    fn = ca.Function("s", [v], [smooth.sign(v, 0.01)])
    assert float(fn(0.05)) == pytest.approx(1.0, abs=1e-9)
    assert float(fn(-0.05)) == pytest.approx(-1.0, abs=1e-9)
    slope = ca.Function("ds", [v], [ca.jacobian(smooth.sign(v, 0.01), v)])
    assert float(slope(0.0)) == pytest.approx(100.0)


def test_sign_moments_against_quadrature():
    """Smoothed and exact sign moments vs quadrature of the integrand they define."""
    from scipy.special import erf

    v0, dv = ca.SX.sym("v0"), ca.SX.sym("dv")
    rng = np.random.default_rng(3)
    cases = [(0.0, 0.0), (1e-3, 0.0), (0.0, 1e-3), (0.05, 0.1), (2e-5, 4e-5), (0.2, -0.02)]
    cases += [tuple(rng.normal(size=2) * 10 ** rng.uniform(-4, 0)) for _ in range(100)]
    for eps in (0.0, 0.01):
        fn = ca.Function("g", [v0, dv], list(smooth.sign_moments(v0, dv, eps)))

        def sgn(v, eps=eps):
            return np.sign(v) if eps == 0 else erf(math.sqrt(math.pi) / 2 * v / eps)

        for a, b in cases:
            pts = [-a / b] if b != 0 and abs(a / b) < 0.5 else None
            ref = [quad(lambda s, k=k, a=a, b=b: s**k * sgn(a + b * s), -0.5, 0.5, points=pts,
                        epsabs=1e-12, limit=200)[0] for k in range(3)]
            got = [float(g) for g in fn(a, b)]
            assert got == pytest.approx(ref, abs=1e-10)
