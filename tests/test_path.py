"""Paths: arc length, continuity, turn geometry, splines, Frenet offsets, projection, placement."""

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import Path, Straight, Turn, place_train
from chs_ocp.physics.model import load_model

MODEL = "models/chs_3mbc.toml"


@pytest.fixture(scope="module")
def s_curve() -> Path:
    return Path.from_segments((1.0, -2.0, 0.3), [
        Straight(10.0), Turn(90.0, 10.0, 5.0), Straight(4.0), Turn(-60.0, 8.0, 8.0 * math.pi / 3),
        Straight(6.0)])


def test_length_is_the_integral_of_the_speed(s_curve):
    """Arc length vs quadrature of |dr/ds| of the exact geometry (central differences)."""
    h = 1e-5

    def speed(s):
        x1, y1, _, _ = s_curve.point(s + h)
        x0, y0, _, _ = s_curve.point(s - h)
        return math.hypot(x1 - x0, y1 - y0) / (2 * h)

    # a turn is |angle| radius + transition_length long (the clothoids turn by half as much
    # as an arc of their length); the second turn has no arc
    ramp = 8.0 * math.pi / 3
    joints = np.cumsum([0.0, 10.0, 5.0, 10.0 * math.pi / 2 - 5.0, 5.0, 4.0, ramp, ramp, 6.0])
    assert s_curve.length == pytest.approx(joints[-1])
    total = sum(quad(speed, a, b)[0] for a, b in itertools.pairwise(joints))
    assert total == pytest.approx(joints[-1], rel=1e-7)


def test_heading_and_curvature_continuous_and_consistent(s_curve):
    s = np.linspace(-5.0, s_curve.length + 5.0, 20001)
    x, y, heading, kappa = s_curve.point(s)
    ds = s[1] - s[0]
    assert np.max(np.abs(np.diff(heading))) < 1.01 * ds / 8.0  # |kappa| <= 1/8: no jumps
    assert np.max(np.abs(np.diff(kappa))) < 1.01 * ds * (1 / 10.0) / 5.0  # ramp rate bound
    # the tangent of the position is the heading, the rate of the heading is the curvature
    tangent = np.arctan2(np.gradient(y, ds), np.gradient(x, ds))
    assert np.max(np.abs(np.angle(np.exp(1j * (tangent - heading)))[1:-1])) < 1e-6
    assert np.max(np.abs(np.gradient(heading, ds) - kappa)[1:-1]) < 1e-4
    assert heading[-1] == pytest.approx(0.3 + math.radians(30.0))
    assert kappa[0] == 0.0 and kappa[-1] == 0.0


def test_quarter_turn_end_pose_known_answer():
    """A 90 degree clothoid-arc-clothoid from the origin: end heading pi/2, symmetric tangents."""
    radius, ramp = 10.0, 4.0
    path = Path.from_segments((0.0, 0.0, 0.0), [Turn(90.0, radius, ramp)])
    x, y, heading, kappa = (float(v) for v in path.point(path.length))
    assert path.length == pytest.approx(radius * math.pi / 2 + ramp)
    assert heading == pytest.approx(math.pi / 2) and kappa == 0.0
    assert x == pytest.approx(y, abs=1e-12)  # symmetric about the bisector
    # clothoid shift: the arc's centre lies R + R_shift above the start line, where
    # x_c = ramp/2 - ramp^3/(240 R^2) + ..., shift = ramp^2/(24 R) - ...
    x_c = ramp / 2 - ramp**3 / (240 * radius**2)
    shift = ramp**2 / (24 * radius) - ramp**4 / (2688 * radius**3)
    assert x == pytest.approx(x_c + radius + shift, abs=1e-5)


def test_splines_match_the_exact_geometry_and_derivatives(s_curve):
    fn = s_curve.functions().path
    s = np.linspace(-20.0, s_curve.length + 20.0, 997)
    values = np.array(fn.map(len(s))(s)).reshape(4, -1)
    exact = np.array(s_curve.point(s))
    assert np.max(np.abs(values[:2] - exact[:2])) < 1e-6
    assert np.max(np.abs(values[2] - exact[2])) < 1e-4
    assert np.max(np.abs(values[3] - exact[3])) < 1e-3
    sym = ca.SX.sym("s")
    out = fn(sym)
    jac = ca.Function("path_rates", [sym], [ca.jacobian(ca.vertcat(*out[:3]), sym)])
    for si in (3.0, 17.0, 30.0):
        _, _, heading, kappa = s_curve.point(si)
        assert np.array(jac(si)).ravel() == pytest.approx(
            [math.cos(heading), math.sin(heading), float(kappa)], abs=2e-4)


def test_projection_recovers_offsets(s_curve):
    s = np.linspace(-3.0, s_curve.length + 3.0, 400)
    x, y, heading, _ = s_curve.point(s)
    offset = np.linspace(-3.0, 3.0, s.size)
    px, py = x - offset * np.sin(heading), y + offset * np.cos(heading)
    for guess in (None, s + 1.0):
        proj = s_curve.project(px, py, heading + 0.2, s_guess=guess)
        assert np.max(np.abs(proj.s - s)) < 1e-9
        assert np.max(np.abs(proj.lateral - offset)) < 1e-9
        assert np.max(np.abs(proj.heading_err - 0.2)) < 1e-12
    assert s_curve.project(px[0], py[0]).heading_err is None


def test_frenet_expressions_match_projection(s_curve):
    x, y, theta, s = (ca.SX.sym(n) for n in ("x", "y", "theta", "s"))
    fr = s_curve.frenet(x, y, theta, s)
    fn = ca.Function("f", [x, y, theta, s], list(fr))
    rng = np.random.default_rng(1)
    points = rng.uniform([0, -2], [20, 14], size=(30, 2))
    proj = s_curve.project(points[:, 0], points[:, 1], 0.5)
    for (px, py), sp, lat, err in zip(points, proj.s, proj.lateral, proj.heading_err,
                                      strict=True):
        lateral, heading_err, along = (float(v) for v in fn(px, py, 0.5, sp))
        assert along == pytest.approx(0.0, abs=1e-5)
        assert lateral == pytest.approx(lat, abs=1e-5)
        assert heading_err == pytest.approx(err, abs=1e-4)


@pytest.mark.parametrize(("angle", "side", "entry"), [(90.0, "left", 1), (60.0, "left", 2),
                                                      (60.0, "right", 2)])
def test_entry_to_crosscut_joins_the_centrelines(angle, side, entry):
    layout = MineLayout(crosscut_angle_deg=angle)
    path = path_entry_to_crosscut(layout, entry, 2, side, approach=20.0, exit=15.0)
    x0, y0, h0, _ = path.point(0.0)
    assert (y0, h0) == pytest.approx((layout.entry_centreline(entry)[0][1], 0.0))
    assert path.point(20.0)[3] == 0.0 and path.point(20.1)[3] != 0.0  # the turn starts
    tangent = layout.intersection(entry, 2)[0] - x0 - 20.0
    x1, y1, h1, _ = (float(v) for v in path.point(path.length))
    point, heading = layout.crosscut_centreline(2)
    expected = heading if side == "left" else heading - math.pi
    assert h1 == pytest.approx(expected)
    # the end lies on the crosscut centreline, exit + tangent length from the crossing
    cross = (x1 - point[0]) * math.sin(heading) - (y1 - point[1]) * math.cos(heading)
    assert cross == pytest.approx(0.0, abs=1e-9)
    assert math.dist((x1, y1), layout.intersection(entry, 2)) == pytest.approx(tangent + 15.0)
    with pytest.raises(ValueError, match="solid coal"):
        path_entry_to_crosscut(layout, 1, 2, "right")


def test_place_train_on_a_turn():
    model = load_model(MODEL)
    path = path_entry_to_crosscut(MineLayout(), 1, 2)
    for s_head in (5.0, 55.0, path.length):
        x0 = place_train(model, path, s_head, speed=0.4)
        assert model.check_state(x0) is None
        poses = x0[: model.n_plant].reshape(-1, 6)
        proj = path.project(poses[:, 0], poses[:, 1], poses[:, 2])
        assert np.max(np.abs(proj.lateral)) < 1e-9
        assert np.max(np.abs(proj.heading_err)) < 1e-9
        assert proj.s[0] == pytest.approx(s_head)
        assert np.all(np.diff(proj.s) < 0.0)
        e_d = np.array(model.functions().reach(x0)[1]).ravel()
        dolly = model.params.dolly
        assert e_d == pytest.approx(0.5 * (dolly.travel_min + dolly.travel_max), abs=1e-9)
        assert poses[:, 3] == pytest.approx(0.4)
    straight = place_train(model, Path.from_segments((0, 0, 0), [Straight(50.0)]), 0.0)
    assert straight == pytest.approx(model.initial_state(), abs=1e-9)


@pytest.mark.parametrize(("segment", "match"), [
    (lambda: Straight(0.0), "Straight.length"),
    (lambda: Turn(0.0, 10.0, 1.0), "Turn.angle_deg"),
    (lambda: Turn(90.0, -1.0, 1.0), "Turn.radius"),
    (lambda: Turn(30.0, 10.0, 6.0), "Turn.transition_length"),
])
def test_segment_validation(segment, match):
    with pytest.raises(ValueError, match=match):
        segment()
