"""LQR and PID path following: margins, and closed loop on the nonlinear one-MBC model."""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest

from chs_ocp.lincontrol import (
    PIDController,
    closed_loop,
    design_lqr,
    design_pid,
    loop_margins,
    pid_transfer,
    reduced_path_model,
)
from chs_ocp.linearize import path_error_model
from chs_ocp.model import load_model
from chs_ocp.trim import trim

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")


@pytest.mark.parametrize("radius", [math.inf, 25.0])
def test_lqr_margins_and_closed_loop(radius):
    """Continuous LQR: >= 60 deg phase margin per input; the sampled (dlqr, ZOH at the
    control period) design removes 0.3 m and 3 deg on the nonlinear plant."""
    tr = trim(ONE, 0.5, radius)
    continuous, plant = design_lqr(ONE, tr)
    margins = loop_margins(plant, continuous.transfer())
    assert all(m["phase_margin"] >= 60.0 and m["gain_margin"] > 2.0 for m in margins)
    assert margins[0]["closed_loop_max_real"] < 0.0
    controller, _ = design_lqr(ONE, tr, dt=0.05)
    res = closed_loop(ONE, tr, controller, 20.0, band=0.03)
    assert res.success
    metrics = res.metrics
    assert metrics["max_lateral_offset_m"][0] < 0.35
    assert metrics["settling_time_s"][0] is not None and metrics["settling_time_s"][0] < 15.0
    assert abs(metrics["final_lateral_offset_m"][0]) < 0.01
    assert metrics["max_track_speed_m_s"] <= controller.max_track_speed


def test_pid_closed_loop_respects_saturation():
    """PID with a tight track-speed limit: saturates, stays within it, still converges."""
    tr = trim(ONE, 0.5)
    gains = design_pid(ONE, tr, pole=0.3)
    controller = PIDController(ONE, tr, gains, max_track_speed=0.6)
    res = closed_loop(ONE, tr, controller, 40.0)
    assert res.success
    assert res.metrics["max_track_speed_m_s"] == pytest.approx(0.6)
    assert abs(res.metrics["final_lateral_offset_m"][0]) < 0.01
    plant = reduced_path_model(path_error_model(ONE, tr))
    idx = [plant.state_labels.index(n) for n in ("ey_1", "epsi_1")]
    measured = control.ss(plant.A, plant.B, plant.C[idx], plant.D[idx])
    margins = loop_margins(measured, pid_transfer(gains))
    assert margins[0]["closed_loop_max_real"] < 0.0
    assert all(m["phase_margin"] > 45.0 for m in margins)


def test_pid_design_places_the_kinematic_poles():
    """The kinematic loop s^3 + k_psi/B s^2 + V k_y/B s + V k_i/B has a triple pole at -p."""
    tr = trim(ONE, 0.5)
    (g,) = design_pid(ONE, tr, pole=0.4)
    tread = ONE.params.mbcs[0].tread
    roots = np.roots([1.0, g.heading / tread, 0.5 * g.offset / tread, 0.5 * g.integral / tread])
    np.testing.assert_allclose(roots, -0.4, atol=1e-4)
