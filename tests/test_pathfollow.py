"""Path-following metrics on synthetic trajectories with known errors (chs_ocp.control.pathfollow).

The poses are placed exactly at a prescribed lateral offset and heading error from a path (a
straight line, a circle, a mine path with clothoid transitions), so every metric has an
analytic value: the maximum and RMS of the sampled offset profile (closed-form sums), the
settling time of a decaying exponential, the heading error, the dolly margin and the track
speed. :func:`chs_ocp.control.pathfollow.path_metrics` (closed loops, NMPC) and
:func:`chs_ocp.runs.common.path_metrics` (scenario runs) are two implementations of the offsets and
must both give them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.control.pathfollow import path_metrics, track
from chs_ocp.control.trim import ReferencePath
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mine.path import Straight
from chs_ocp.physics.model import load_model
from chs_ocp.runs import common as runs
from chs_ocp.sim.results import Result

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")
CHAIN = load_model(MODELS / "chs_3mbc.toml")

DT = 0.1  # sample period [s]
T_END = 20.0  # [s]
SPEED = 0.5  # progress rate along the path [m/s]
E0, TAU = 0.3, 4.0  # exponential offset e0 exp(-t / tau) [m], [s]
# the projection is Newton on the exact geometry: offsets come back to round-off
EXACT = 1e-9


def straight_path():
    """A mine path: one straight along +x from (5, -2), the other frame than the origin."""
    return MinePath.from_segments((5.0, -2.0, 0.4), [Straight(60.0)])


def circle_path():
    """A circle of radius 20 m to the left, from the origin along +x (a trim's reference)."""
    return ReferencePath(curvature=1.0 / 20.0)


def crosscut_path():
    """The 60 deg entry-to-crosscut path (clothoid-arc-clothoid turn, R = 12 m)."""
    layout = MineLayout(entry_width=8.0, crosscut_width=8.0, crosscut_angle_deg=60.0)
    return path_entry_to_crosscut(layout, 1, 2, "left", exit=45.0, radius=12.0,
                                  transition_length=4.0)


PATHS = {"straight": straight_path, "circle": circle_path, "crosscut": crosscut_path}


def place(path, s, lateral, heading_err):
    """Poses ``(X, Y, theta)`` at progress ``s``, offset ``lateral`` left of the path.

    On the circle the geometry is written out (centre, radius); on a mine path it uses
    :meth:`chs_ocp.mine.path.Path.point` (tested in test_path.py) and the left normal.
    """
    if isinstance(path, ReferencePath):
        radius = 1.0 / path.curvature
        phi = s / radius  # angle turned about the centre (0, R)
        r = radius - lateral  # left of a left turn: towards the centre
        return r * np.sin(phi), radius - r * np.cos(phi), phi + heading_err
    px, py, psi, _ = path.point(s)
    return px - lateral * np.sin(psi), py + lateral * np.cos(psi), psi + heading_err


def synthetic(path, model, lateral, heading_err, s_start=10.0, u=None, outputs=None):
    """A Result of ``model`` whose MBC centres follow the offset profiles exactly.

    Parameters
    ----------
    lateral, heading_err : callable
        ``f(t) -> (n, N)`` offsets [m] and heading errors [rad] of every MBC.
    s_start : float
        Progress of MBC 1 at t = 0 [m]; MBC i is 20 m behind MBC i - 1 (any spacing: the
        metrics use the centres only).
    """
    t = np.arange(0.0, T_END + 0.5 * DT, DT)
    n = model.n_mbc
    s = s_start + SPEED * t[:, None] - 20.0 * np.arange(n)[None, :]
    x = np.zeros((t.size, model.nx))  # relaxed: extra states 0 (the metrics do not use them)
    plant = x[:, : model.n_plant]
    plant[:, 0::6], plant[:, 1::6], plant[:, 2::6] = place(path, s, lateral(t), heading_err(t))
    plant[:, 3::6] = SPEED
    u = np.full((t.size, model.nu), SPEED) if u is None else u
    return Result(t, x, u, model.state_names, model.input_names, outputs=outputs or {})


def exponential(t, n=1):
    """``e0 exp(-t / tau)`` for every MBC (n columns), MBC i scaled by (-1)^i (both sides)."""
    signs = (-1.0) ** np.arange(n)
    return E0 * np.exp(-t[:, None] / TAU) * signs[None, :]


def exponential_rms(n_samples):
    """RMS of ``e0 exp(-t_k / tau)``, ``t_k = k dt``, k < n: a geometric series in
    ``r = exp(-2 dt / tau)``: ``mean = (1 - r^n) / (n (1 - r))`` times ``e0^2``."""
    r = math.exp(-2.0 * DT / TAU)
    return E0 * math.sqrt((1.0 - r**n_samples) / (n_samples * (1.0 - r)))


@pytest.mark.parametrize("name", sorted(PATHS))
def test_constant_offset_known_max_rms_and_heading(name):
    """A constant offset c and heading error eps: max = RMS = final = |c|, heading |eps|,
    settling never (outside the band to the end), on a line, a circle and a clothoid turn."""
    path = PATHS[name]()
    c, eps = 0.12, math.radians(-4.0)
    res = synthetic(path, ONE, lambda t: np.full((t.size, 1), c),
                    lambda t: np.full((t.size, 1), eps))
    m = path_metrics(res, ONE, path, band=0.1)
    assert m["max_lateral_offset_m"][0] == pytest.approx(c, abs=EXACT)
    assert m["rms_lateral_offset_m"][0] == pytest.approx(c, abs=EXACT)
    assert m["final_lateral_offset_m"][0] == pytest.approx(c, abs=EXACT)
    assert m["max_heading_error_deg"][0] == pytest.approx(4.0, abs=1e-7)
    assert m["settling_time_s"] == [None]  # |c| > band at the last sample
    assert path_metrics(res, ONE, path, band=0.13)["settling_time_s"] == [0.0]  # never out
    assert m["min_dolly_margin_m"] is None  # one MBC: no dolly
    if isinstance(path, MinePath):  # the scenario metrics: the other implementation
        other = runs.path_metrics(res, ONE, path)
        assert other["max_lateral_offset_m"][0] == pytest.approx(c, abs=EXACT)
        assert other["rms_lateral_offset_m"][0] == pytest.approx(c, abs=EXACT)


@pytest.mark.parametrize("name", sorted(PATHS))
def test_decaying_offset_known_settling_time_and_rms(name):
    """``e(t) = e0 exp(-t/tau)``: settles into the band b at ``t* = tau ln(e0 / b)``, reported
    as the first sample at or after it (the metric is sampled: within one period ``dt``); the
    RMS over the samples is the closed-form geometric sum; the maximum is ``e0`` at t = 0."""
    path = PATHS[name]()
    res = synthetic(path, CHAIN, lambda t: exponential(t, 3),
                    lambda t: np.zeros((t.size, 3)),
                    outputs={f"e_D_{k}": np.full(round(T_END / DT) + 1, 2.0)
                             for k in (2, 3)})
    for band in (0.03, 0.01):
        m = path_metrics(res, CHAIN, path, band=band)
        t_star = TAU * math.log(E0 / band)
        for settle in m["settling_time_s"]:
            assert t_star <= settle < t_star + DT + 1e-9
    m = path_metrics(res, CHAIN, path)
    rms = exponential_rms(res.t.size)
    np.testing.assert_allclose(m["rms_lateral_offset_m"], rms, atol=EXACT)
    np.testing.assert_allclose(m["max_lateral_offset_m"], E0, atol=EXACT)
    np.testing.assert_allclose(m["final_lateral_offset_m"],
                               E0 * math.exp(-T_END / TAU) * np.array([1.0, -1.0, 1.0]),
                               atol=EXACT)
    # dollies at 2.0 m on a 0.5 .. 3.5 m travel: 1.5 m from either limit
    assert m["min_dolly_margin_m"] == pytest.approx(1.5, abs=1e-12)
    if isinstance(path, MinePath):
        other = runs.path_metrics(res, CHAIN, path)
        np.testing.assert_allclose(other["rms_lateral_offset_m"], rms, atol=EXACT)
        np.testing.assert_allclose(other["max_lateral_offset_m"], E0, atol=EXACT)


def test_tracked_progress_and_heading_error_are_the_placed_ones():
    """``track`` recovers the progress and the heading error the poses were placed with, on
    the clothoid turn (the heading error a sine of 3 deg amplitude)."""
    path = crosscut_path()
    amplitude = math.radians(3.0)
    res = synthetic(path, ONE, lambda t: 0.2 * np.sin(0.3 * t)[:, None],
                    lambda t: amplitude * np.sin(0.5 * t)[:, None], s_start=30.0)
    e = track(ONE, path, res.x)
    np.testing.assert_allclose(e.s[:, 0], 30.0 + SPEED * res.t, atol=1e-9)
    np.testing.assert_allclose(e.lateral[:, 0], 0.2 * np.sin(0.3 * res.t), atol=EXACT)
    np.testing.assert_allclose(e.heading_err[:, 0], amplitude * np.sin(0.5 * res.t), atol=1e-12)
    m = path_metrics(res, ONE, path, errors=e)
    sampled = np.max(np.abs(np.sin(0.5 * res.t)))  # the sampled peak of the sine (<= 1)
    assert m["max_heading_error_deg"][0] == pytest.approx(3.0 * sampled, rel=1e-9)


def test_dolly_margin_and_track_speed_are_the_extremes():
    """Dolly margin: the smallest distance of any dolly to either limit over the run; track
    speed: the largest ``|u|`` (a reverse track counts by its magnitude)."""
    path = straight_path()
    n = round(T_END / DT) + 1
    lo, hi = CHAIN.params.dolly.travel_min, CHAIN.params.dolly.travel_max
    e_d2 = np.full(n, 2.0)
    e_d3 = np.full(n, 2.0)
    e_d2[50] = hi - 0.37  # dolly 2 near its front limit once
    e_d3[150] = lo + 0.41  # dolly 3 near its rear limit, farther
    u = np.full((n, CHAIN.nu), 0.5)
    u[120, 3] = -1.25
    res = synthetic(path, CHAIN, lambda t: np.zeros((t.size, 3)),
                    lambda t: np.zeros((t.size, 3)), u=u,
                    outputs={"e_D_2": e_d2, "e_D_3": e_d3})
    m = path_metrics(res, CHAIN, path)
    assert m["min_dolly_margin_m"] == pytest.approx(0.37, abs=1e-12)
    assert m["max_track_speed_m_s"] == pytest.approx(1.25, abs=1e-15)
    assert m["settling_time_s"] == [0.0, 0.0, 0.0]  # always on the path
