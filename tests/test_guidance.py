"""Pure pursuit on its own (chs_ocp.control.guidance): geometry, skid-steer track speeds, closed
loop.

Known answers: the commanded curvature is the curvature of the circle through the MBC centre,
tangent to its heading, through the lookahead point (``kappa = 2 sin(alpha) / L_d``, computed
here from the circle's geometry); the track speeds are the no-slip skid-steer kinematics of
that curvature; on a circle a kinematic vehicle on it is commanded exactly the circle's
curvature; from a lateral offset on a straight the nonlinear MBC follows the linear theory of
pure pursuit (damped second order) with the yaw gain of the model's steady turns.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from chs_ocp.control.guidance import PurePursuit, PursuitOptions
from chs_ocp.control.pathfollow import track
from chs_ocp.control.steady import steady_state
from chs_ocp.control.trim import ReferencePath
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mine.path import Straight
from chs_ocp.physics.model import load_model
from chs_ocp.physics.relaxed import relaxation_length
from chs_ocp.sim.simulate import simulate

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")
CHAIN = load_model(MODELS / "chs_3mbc.toml")
TREAD = ONE.params.mbcs[0].tread
LINE = MinePath.from_segments((0.0, 0.0, 0.0), [Straight(200.0)])


def commanded_curvature(u, tread=TREAD) -> float:
    """Curvature of the track speeds of one MBC under the no-slip skid-steer kinematics:
    ``v = (V_R + V_L) / 2``, ``omega = (V_R - V_L) / B``, ``kappa = omega / v``."""
    right, left = u
    return (right - left) / tread / (0.5 * (right + left))


def circle_curvature(pose, goal) -> float:
    """Signed curvature of the circle through ``pose[:2]``, tangent to ``pose[2]``, through
    ``goal``: its centre ``c = p + R n`` (n the left normal) is as far from the goal as from
    p, ``|d - R n|^2 = R^2``, so ``1/R = 2 (d . n) / |d|^2``."""
    d = np.asarray(goal, dtype=float) - np.asarray(pose[:2], dtype=float)
    normal = np.array([-math.sin(pose[2]), math.cos(pose[2])])
    return 2.0 * float(d @ normal) / float(d @ d)


def one_mbc_state(x, y, theta, speed=0.5):
    state = np.zeros(6)
    state[:4] = x, y, theta, speed
    return state


@pytest.mark.parametrize(("lookahead", "x", "y", "theta_deg"), [
    (4.0, 3.0, 0.5, 0.0),      # left of the line: steer right
    (4.0, -2.0, -0.8, 10.0),   # right of it, heading away further left
    (2.5, 10.0, 0.0, -20.0),   # on it, heading right: steer left
    (6.0, 0.0, 1.5, 35.0),     # far off, heading away: a tight right command
])
def test_straight_path_curvature_is_the_pure_pursuit_formula(lookahead, x, y, theta_deg):
    """On a line along +x the lookahead point is ``(x + L, 0)``; the commanded curvature is
    ``2 sin(alpha) / L_d`` (alpha its bearing in the MBC frame, L_d its distance) and equals
    the tangent circle's (two independent forms of the geometry); the mean track speed is
    the commanded speed (no saturation here)."""
    theta = math.radians(theta_deg)
    controller = PurePursuit(ONE, LINE, PursuitOptions(speed=0.5, lookahead=lookahead,
                                                       max_track_speed=5.0))
    u = controller.step(0.0, one_mbc_state(x, y, theta))
    goal = (x + lookahead, 0.0)
    alpha = math.atan2(goal[1] - y, goal[0] - x) - theta
    distance = math.hypot(goal[0] - x, goal[1] - y)
    expected = 2.0 * math.sin(alpha) / distance
    assert expected == pytest.approx(circle_curvature((x, y, theta), goal), rel=1e-12)
    # round-off only: the controller and this test do the same arithmetic differently
    assert commanded_curvature(u) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert 0.5 * (u[0] + u[1]) == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize("radius", [8.0, -12.0, 30.0])
@pytest.mark.parametrize("lookahead", [2.0, 4.0, 7.0])
@pytest.mark.parametrize("offset", [0.0, 0.4, -0.7])
def test_circle_curvature_is_the_pure_pursuit_formula(radius, lookahead, offset):
    """On a circle (centre ``(0, R)``, from the origin along +x) the lookahead point is the
    circle point ``L`` of arc ahead of the MBC's projection. On the circle and tangent to it
    (offset 0: the steady state of a kinematic vehicle) the command is exactly the circle's
    curvature: the chord to the point subtends ``L / R`` at the centre, so ``alpha = L / 2R``,
    ``L_d = 2 R sin(L / 2R)`` and ``2 sin(alpha) / L_d = 1 / R``."""
    circle = ReferencePath(curvature=1.0 / radius)
    phi = 0.3 * np.sign(radius)  # the MBC 0.3 rad around the circle, offset to its left
    r = radius - offset
    pose = (r * math.sin(phi), radius - r * math.cos(phi), phi + 0.05)
    controller = PurePursuit(ONE, circle, PursuitOptions(speed=0.5, lookahead=lookahead,
                                                         max_track_speed=5.0))
    u = controller.step(0.0, one_mbc_state(*pose))
    ahead = phi + lookahead / radius
    goal = (radius * math.sin(ahead), radius - radius * math.cos(ahead))
    assert commanded_curvature(u) == pytest.approx(circle_curvature(pose, goal), rel=1e-9)
    tangent = (radius * math.sin(phi), radius - radius * math.cos(phi), phi)
    on_circle = PurePursuit(ONE, circle, PursuitOptions(speed=0.5, lookahead=lookahead))
    kappa = commanded_curvature(on_circle.step(0.0, one_mbc_state(*tangent)))
    assert kappa == pytest.approx(1.0 / radius, rel=1e-9)


def test_saturation_keeps_the_curvature():
    """A command beyond the track-speed limit scales both tracks: the faster one at the
    limit, the curvature (their ratio) unchanged."""
    pose = (0.0, 2.0, math.radians(30.0))  # far left, heading away: a hard right turn
    free = PurePursuit(ONE, LINE, PursuitOptions(speed=0.9, max_track_speed=10.0))
    limited = PurePursuit(ONE, LINE, PursuitOptions(speed=0.9, max_track_speed=1.0))
    u_free = free.step(0.0, one_mbc_state(*pose))
    u_limited = limited.step(0.0, one_mbc_state(*pose))
    assert np.max(np.abs(u_free)) > 1.0  # the case saturates
    assert np.max(np.abs(u_limited)) == pytest.approx(1.0, rel=1e-12)
    assert commanded_curvature(u_limited) == pytest.approx(commanded_curvature(u_free),
                                                           rel=1e-12)


def test_followers_speed_up_for_a_pushed_dolly():
    """Straight train on the line, every dolly 0.6 m ahead of mid-travel (its MBC lags): MBC 1
    runs at the commanded speed, each follower at ``V + k (e_D - e_mid)``, straight ahead."""
    dolly = CHAIN.params.dolly
    mid = 0.5 * (dolly.travel_min + dolly.travel_max)
    x = CHAIN.initial_state(x=30.0, speed=0.5, e_d=mid + 0.6)
    options = PursuitOptions(speed=0.5, dolly_gain=0.3)
    u = PurePursuit(CHAIN, LINE, options).step(0.0, x).reshape(3, 2)
    expected = [0.5, 0.5 + 0.3 * 0.6, 0.5 + 0.3 * 0.6]
    np.testing.assert_allclose(u[:, 0], expected, rtol=1e-9)
    np.testing.assert_allclose(u[:, 1], expected, rtol=1e-9)  # on the line: no turn


def pursuit_on_a_straight(model, speed, v, chi, lookahead) -> np.ndarray:
    """System matrix of pure pursuit on a straight, linearized: state ``[e_y, e_psi]``, and
    for the relaxed formulation the lag state ``w`` of the yaw rate.

    Quasi-static yaw (the seed's slip): ``e_y' = v e_psi``, ``e_psi' = omega = g (e_y / L +
    e_psi)`` with ``g = -2 V / (chi L)`` (``omega = V kappa / chi``, ``kappa = -2 (e_y / L +
    e_psi) / L``). The relaxed slip builds over the relaxation length: with the yaw moment
    in balance with the viscous turning resistance near straight, the differential slip
    obeys ``sigma_r ds' = dV_t - B omega - D ds`` (``D = sqrt(V_t^2 + eps_v^2)``) and the yaw
    rate follows the traction at ``s + T_d s'`` (``T_d`` the slip damping time),
    ``omega = (G / B) (ds + T_d ds')``, where ``G = D / (chi - 1)`` gives the steady gain
    ``1 / chi``. Hence ``omega = g (...) (1 + T_d p) / (1 + tau p)``, ``tau = (sigma_r + G
    T_d) / (G + D)`` (1.24 s here), realized as ``tau w' = g (...) - w``, ``omega = w +
    (T_d / tau) (g (...) - w)``.
    """
    g = -2.0 * speed / (chi * lookahead)
    if not model.relaxed:
        return np.array([[0.0, v], [g / lookahead, g]])
    formulation = model.params.formulation
    d = math.hypot(speed, model.params.smoothing.velocity)
    gain, damping = d / (chi - 1.0), formulation.slip_damping_time
    tau = (relaxation_length(formulation, model.params.mbcs[0]) + gain * damping) / (gain + d)
    r = damping / tau
    return np.array([[0.0, v, 0.0], [r * g / lookahead, r * g, 1.0 - r],
                     [g / (lookahead * tau), g / tau, -1.0 / tau]])


@pytest.mark.parametrize("formulation", ["seed", "relaxed"])
@pytest.mark.parametrize(("lookahead", "offset"), [(4.0, 0.1), (6.0, 0.3)])
def test_straight_path_offset_decays_as_the_linear_theory(lookahead, offset, formulation):
    """One MBC starts ``e0`` left of a straight, on its heading. Linearized, pure pursuit
    gives ``e_y' = v e_psi``, ``e_psi' = omega = V kappa / chi``, ``kappa = -2 (e_y / L +
    e_psi) / L``: a damped second order with poles at ``-0.093 +- 0.121i`` 1/s (L = 4 m);
    the relaxed formulation adds the lag of its slip (:func:`pursuit_on_a_straight`).
    The skid factor ``chi`` (kinematic over actual yaw rate, 1.34 near straight: the smoothed
    turning resistance is viscous there) and the body speed ``v`` are taken from the model's
    steady turn at a small curvature (``steady_state``), not from the simulation.

    Tolerance 1 % of e0 on the whole 60 s response (measured 0.2 % / 0.1 %, relaxed 0.2 % /
    0.06 %; without the slip lag the relaxed response is 4 % / 2.5 % off): the linear
    theory drops terms of order ``(e0 / L)^2`` (0.3 %), the change of ``chi`` with the
    curvature (0.1 % up to 0.04 1/m) and the yaw and lateral lags of the body.
    """
    model = load_model(MODELS / "mbc_coal_dust.toml", overrides={"formulation.name": formulation})
    speed = 0.5
    kappa = 0.01
    steady, _ = steady_state(model.seed(), [speed * (1 + kappa * TREAD / 2),  # = relaxed
                                            speed * (1 - kappa * TREAD / 2)])
    chi, v = speed * kappa / steady[5], steady[3]
    x0 = model.initial_state(0.0, offset, 0.0, speed=v)
    controller = PurePursuit(model, LINE, PursuitOptions(speed=speed, lookahead=lookahead))
    res = simulate(model, x0, controller, 60.0, dt=0.05)
    assert res.success, res.message
    lateral = track(model, LINE, res.x).lateral[:, 0]
    a = pursuit_on_a_straight(model, speed, v, chi, lookahead)
    start = np.zeros(len(a))
    start[0] = offset
    linear = np.array([(expm(a * t) @ start)[0] for t in res.t])
    assert np.max(np.abs(lateral - linear)) < 0.01 * offset
    assert abs(lateral[-1]) < 0.02 * offset  # and it has converged: e^(-60 sigma) < 2 %


@pytest.mark.parametrize("radius", [10.0, -20.0])
def test_circle_closed_loop_steady_turn(radius):
    """One MBC on a circle, 80 s: it settles into a steady turn concentric with the path. The
    radius it runs on, ``R - e_y``, is the radius ``V / omega`` of the model's own steady
    turn at the final track speeds (``steady_state``, an independent computation). A skid-
    steered MBC turns less than its tracks' kinematic curvature (``chi > 1``), so the
    follower settles outside the circle (``e_y`` towards the outside) and commands more than
    the circle's curvature; it is the pure-pursuit curvature of its steady pose.

    Tolerance on the radius 1 mm: the two radii differ by 0.05 mm (R = 10 m) and 0.4 mm
    (R = 20 m, slower to settle; seed's formulation 0.04 and 0.3 mm). At 60 s the R = 20 m
    turn is still settling: 2.5 mm, and 5.6 mm on the relaxed formulation, whose slip lags.
    """
    circle = ReferencePath(curvature=1.0 / radius)
    controller = PurePursuit(ONE, circle, PursuitOptions(speed=0.5, lookahead=4.0))
    x0 = ONE.initial_state(0.0, 0.0, 0.0, speed=0.5)
    res = simulate(ONE, x0, controller, 80.0, dt=0.05)
    assert res.success, res.message
    errors = track(ONE, circle, res.x)
    lateral = float(errors.lateral[-1, 0])
    u = res.u[-2]  # the last applied command (the final row repeats it)
    # the seed's steady turn: the relaxed one's (its fixed points are the seed's)
    steady, residual = steady_state(ONE.seed(), u, guess=res.x[-1, : ONE.n_plant])
    assert residual < 1e-8
    turn_radius = math.hypot(steady[3], steady[4]) / steady[5]
    assert turn_radius == pytest.approx(radius - lateral, abs=1e-3)
    assert lateral * np.sign(radius) < 0.0  # outside the circle
    assert commanded_curvature(u) * radius > 1.0  # more than the circle's curvature
