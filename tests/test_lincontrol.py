"""LQR and PID path following: margins, closed loop on the nonlinear plant, mine paths.

The model files use the relaxed formulation (the LQR's nominal design); ``.seed()`` gives the
seed's (the free-dolly design)."""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest

from chs_ocp.control.feedback import sliding_deflections
from chs_ocp.control.lincontrol import (
    PIDController,
    closed_loop,
    design_lqr,
    design_pid,
    feedback_model,
    loop_margins,
    pid_transfer,
)
from chs_ocp.control.lqr import LQRController, reference_turns
from chs_ocp.control.pathfollow import PathTracker, follow_path
from chs_ocp.control.trim import trim
from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import place_train
from chs_ocp.physics.model import load_model

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")
CHAIN = load_model(MODELS / "chs_3mbc.toml")
SEED_CHAIN = CHAIN.seed()
# a panel the train fits through on the centreline: 60 deg crosscuts, 8 m openings
LAYOUT = MineLayout(entry_width=8.0, crosscut_width=8.0, crosscut_angle_deg=60.0)
MINE_PATH = path_entry_to_crosscut(LAYOUT, 1, 2, "left", exit=45.0, radius=12.0,
                                   transition_length=4.0)


@pytest.mark.parametrize("model", [ONE, ONE.seed()], ids=["relaxed", "seed"])
@pytest.mark.parametrize("radius", [math.inf, 25.0])
def test_lqr_margins_and_closed_loop(radius, model):
    """Continuous LQR: >= 60 deg phase margin per input; the sampled (dlqr, ZOH at the
    control period) design removes 0.3 m and 3 deg on the nonlinear plant. Relaxed: the
    design measures the track slips and lateral filter states too."""
    tr = trim(model, 0.5, radius)
    continuous, plant = design_lqr(model, tr)
    assert plant.nstates == model.nx - 1  # all but s_1
    margins = loop_margins(plant, continuous.transfer())
    assert all(m["phase_margin"] >= 60.0 and m["gain_margin"] > 2.0 for m in margins)
    assert margins[0]["closed_loop_max_real"] < 0.0
    controller, _ = design_lqr(model, tr, dt=0.05)
    res = closed_loop(model, tr, controller, 20.0, band=0.03)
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
    controller = PIDController(ONE, tr, 0.6, gains=gains)
    res = closed_loop(ONE, tr, controller, 40.0)
    assert res.success
    assert res.metrics["max_track_speed_m_s"] == pytest.approx(0.6)
    assert abs(res.metrics["final_lateral_offset_m"][0]) < 0.01
    plant = feedback_model(ONE, tr)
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


def test_train_lqr_nominal_design_in_a_turn():
    """Relaxed 3-MBC train, 25 m turn, the LQR of the nominal linearization (the default).

    The design model is the path-error model restricted to ``delta e_D = delta z`` (the
    sticking dolly's invariant removed): every state but ``s_1`` and the arc spacings, the
    dolly coordinate being the bristle deflection, weighted at 0.3 of its sliding deflection
    ``mu (|N| + W) / sigma0`` (5.9 mm). Linear: stable closed loop, >= 60 deg phase margin and
    > 2 gain margin per input. Nonlinear, from 0.3 m and 3 deg (where the seed's locked-dolly
    design drives dolly 3 into its travel limit): every MBC within 4 cm of the circle in 10 s,
    every dolly inside its travel, and the dollies stay where they are (measured: they slide
    1 cm; the free-dolly design lets them slide 23 cm: it regulates the spacing with the
    dolly friction as a disturbance).
    """
    tr = trim(CHAIN, 0.5, 25.0)
    continuous, plant = design_lqr(CHAIN, tr)
    assert {"z_2", "z_3", "s_R_1", "wf_3"} <= set(plant.state_labels)
    assert not any(name.startswith(("e_D", "ds")) for name in plant.state_labels)
    sliding = sliding_deflections(CHAIN, tr)
    capacity = CHAIN.params.dolly.friction * (CHAIN.params.dolly.mass
                                              + 0.5 * CHAIN.params.pig.mass) * 9.80665
    np.testing.assert_allclose(sliding, capacity / CHAIN.params.formulation.rail_stiffness,
                               rtol=0.02)  # |N| is small in a 25 m turn
    margins = loop_margins(plant, continuous.transfer())
    assert margins[0]["closed_loop_max_real"] < 0.0
    assert all(m["phase_margin"] >= 60.0 and m["gain_margin"] > 2.0 for m in margins)
    slides = {}
    for free in (False, True):
        controller, _ = design_lqr(CHAIN, tr, dt=0.05, free_dollies=free)
        res = closed_loop(CHAIN, tr, controller, 10.0)
        assert res.success, res.message
        assert max(map(abs, res.metrics["final_lateral_offset_m"])) < 0.04  # from 0.3 m in 10 s
        assert res.metrics["min_dolly_margin_m"] > 1.0
        slides[free] = max(np.ptp(res.outputs[f"e_D_{k}"]) for k in (2, 3))
    assert slides[False] < 0.03 and slides[True] > 0.1


def test_seed_train_lqr_in_a_turn_needs_the_free_dolly_design():
    """Seed formulation, 3-MBC train, 25 m turn: the LQR of the free-dolly model (the default
    for a seed model) removes 0.3 m and 3 deg; the same design on the seed's locked-dolly
    linearization drives dolly 3 into its travel limit."""
    tr = trim(SEED_CHAIN, 0.5, 25.0)
    controller, plant = design_lqr(SEED_CHAIN, tr, dt=0.05)
    assert "e_D_3" in plant.state_labels and plant.nstates == SEED_CHAIN.nx - 1
    res = closed_loop(SEED_CHAIN, tr, controller, 10.0)
    assert res.success, res.message
    assert max(map(abs, res.metrics["final_lateral_offset_m"])) < 0.04  # from 0.3 m in 10 s
    assert res.metrics["min_dolly_margin_m"] > 1.0
    locked, _ = design_lqr(SEED_CHAIN, tr, dt=0.05, free_dollies=False)
    failed = closed_loop(SEED_CHAIN, tr, locked, 3.0)
    assert not failed.success and "dolly 3" in failed.message


@pytest.mark.parametrize("model", [CHAIN, SEED_CHAIN], ids=["relaxed", "seed"])
def test_free_dolly_turn_spacing_mode_is_stabilized(model):
    """Free dollies in a turn have an unstable spacing mode; the LQR stabilizes it (the
    free-dolly design of a relaxed model is the seed formulation's: 6N - 1 states)."""
    tr = trim(model, 0.5, 25.0)
    sys = feedback_model(model, tr, free_dollies=True)
    assert sys.nstates == 6 * model.n_mbc - 1
    poles = np.linalg.eigvals(sys.A)
    assert np.max(poles.real) > 0.0  # free dollies in a turn: an unstable spacing mode
    gain = design_lqr(model, tr, free_dollies=True)[0].gain
    closed = np.asarray(sys.A) - np.asarray(sys.B) @ gain
    assert np.max(np.linalg.eigvals(closed).real) < 0.0


def test_lqr_reference_is_the_steady_turn():
    """The reference of an MBC at curvature kappa is the trim at kappa: at the R = 12 m trim
    the LQR designed at straight running (reference trims of the crosscut path: straight and
    R = 12 m) sees no error and commands its feed-forward. With the straight trim's reference
    (``turns=()``) the side slip, the lateral velocity and the slips of the turn read as
    errors."""
    straight, turn = trim(CHAIN, 0.5), trim(CHAIN, 0.5, 12.0)
    (found,) = reference_turns(CHAIN, straight, MINE_PATH)
    assert found.radius == pytest.approx(12.0)
    assert reference_turns(CHAIN, turn) == ()  # the trim's own circle
    errors = PathTracker(CHAIN, turn.path).errors(turn.x)
    omega = 0.5 * errors.curvature
    for turns, expected_zero in (((turn,), True), ((), False)):
        controller = design_lqr(CHAIN, straight, turns=turns)[0]
        assert isinstance(controller, LQRController)
        error = controller.coordinates(turn.x, errors) - controller.steady_coordinates(
            errors.curvature, omega)
        assert (np.max(np.abs(error)) < 1e-9) == expected_zero
    sideslip = error[[controller.states.index(f"epsi_{i}") for i in (1, 2, 3)]]
    np.testing.assert_allclose(sideslip, -turn.sideslip, rtol=1e-6)


def test_tracker_continues_the_progress_along_a_mine_path():
    """Projection with continuation: the progress of every MBC on the path, from a train laid
    on it, and a lateral offset that matches the displacement."""
    path = MINE_PATH
    x = place_train(CHAIN, path, 45.0, 0.5)
    tracker = PathTracker(CHAIN, path)
    e = tracker.errors(x)
    assert e.s[0] == pytest.approx(45.0, abs=1e-6)
    np.testing.assert_allclose(e.lateral, 0.0, atol=1e-6)
    assert e.curvature[0] > 0.0 and e.curvature[2] == 0.0  # MBC 1 in the turn, MBC 3 not
    assert np.all(np.diff(tracker.errors(x).s) < 0.0)


def test_mine_path_following_converges_on_the_straight():
    """Along a mine path (LQR gains of the straight trim): 0.3 m initial offset on the
    approach straight is removed, clear of the pillars."""
    tr = trim(CHAIN, 0.5)
    controller = design_lqr(CHAIN, tr, dt=0.05, reference=MINE_PATH)[0]
    res = follow_path(CHAIN, MINE_PATH, controller, 10.0, s_head=20.0, speed=0.5, offset=0.3,
                      layout=LAYOUT)
    assert res.success, res.message
    assert max(map(abs, res.metrics["final_lateral_offset_m"])) < 0.05
    assert res.metrics["min_clearance_m"] > 1.0


def crosscut_controller(kind: str, tr):
    """The LQR (gains of the straight trim) or the PID of the crosscut runs, on MINE_PATH."""
    if kind == "LQR":
        return design_lqr(CHAIN, tr, dt=0.05, reference=MINE_PATH)[0]
    return PIDController(CHAIN, tr, 1.5, MINE_PATH, gains=design_pid(CHAIN, tr))


@pytest.mark.timeout(200)  # about 5 s of CPU each on the relaxed plant; 2-3x on a loaded VM
@pytest.mark.parametrize("kind", ["LQR", "PID"])
def test_crosscut_turn_pig_passes_the_inner_corner(kind):
    """The crosscut turn of the slow test below, cut to its critical part: MBC 1 starts
    10 m before the turn (60 deg, 8 m openings, R = 12 m), 0.3 m off the path, and runs 70 s,
    until it is 10 m past the turn and pig 1 has passed the inner pillar corner (where the
    150 s run has its smallest clearance, 0.50 m LQR / 0.50 m PID) with MBC 2 in the turn.
    The LQR is the nominal design (relaxed plant).

    - Clearance: the train laid exactly on the path (``place_train``, MBC 1 from 45 m to
      65 m) comes closest to the corner with pig 1, 0.50 m. The controllers keep every MBC
      centre within ``offset_bound`` of the path once settled (asserted below), so the pig
      ends, hence the pig, come at most about that much closer to the corner.
    - Dolly margin: outside the end zones (``dolly.end_zone_width``), where the travel-stop
      friction acts (measured: 1.40 m LQR, 0.99 m PID; 1.5 m laid on the path).
    - Settled offsets: the PID's feed-forward is kinematic; the side slip ``beta`` of a
      skid-steered MBC in the turn (``trim``) enters ``e_y' = V (e_psi + beta)`` as a step
      disturbance. For the PID loop ``(s + p)^3`` its response is ``V beta exp(-pt) (t + p
      t^2)``, peak ``0.84 V beta / p`` (0.053 m for MBC 1, beta = 0.038 rad; measured
      0.035 m). The LQR's reference is the steady turn (the trim at R = 12 m, side slip
      included, ``reference_turns``): measured 0.010 m. The bound is 1.5 times the PID's
      peak: the pig forces couple the MBCs (MBC 3 of the 150 s run reaches 1.3 times its own
      single-MBC peak). After the turn MBC 1 is back within the 3 cm settling band (the LQR's
      never leaves it after 6.9 s; the PID's at 60 s), and so are MBC 2 and 3 (entering the
      turn / still on the entry).
    """
    tr = trim(CHAIN, 0.5)
    res = follow_path(CHAIN, MINE_PATH, crosscut_controller(kind, tr), 70.0, s_head=30.0,
                      speed=0.5, offset=0.3, layout=LAYOUT)
    assert res.success, res.message
    ey = np.column_stack([res.outputs[f"ey_{i}"] for i in (1, 2, 3)])
    s_1 = res.outputs["s_1"]
    assert s_1[0] < 40.0 and s_1[-1] > 60.0  # through the whole turn, 40.1 .. 56.5 m
    beta = abs(trim(CHAIN, 0.5, 12.0).sideslip[0])
    p = 0.3  # the PID's pole (design_pid's default); the LQR is held to the same bound
    offset_bound = 1.5 * 0.84 * 0.5 * beta / p
    settled = res.t >= 20.0  # 0.3 m removed: LQR 8 s, PID 18 s into the 3 cm band
    assert np.max(np.abs(ey[settled])) < offset_bound
    assert all(t is not None for t in res.metrics["settling_time_s"]), res.metrics
    laid = np.array([place_train(CHAIN, MINE_PATH, s, 0.5) for s in np.arange(45.0, 65.0, 0.25)])
    laid_clearance = float(np.min(exact_clearances(CHAIN, LAYOUT, laid)["min_clearance"]))
    assert res.metrics["min_clearance_m"] > laid_clearance - offset_bound
    assert res.metrics["min_dolly_margin_m"] > CHAIN.params.dolly.end_zone_width


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["LQR", "PID"])
def test_mine_crosscut_turn_closed_loop(kind):
    """The whole crosscut turn (60 deg, 8 m openings, 12 m radius): through the turn without
    touching a pillar, offsets below 0.1 m once settled, dollies within their travel.

    Measured (relaxed plant, about 10 s of CPU each): largest settled offset 0.015 m for the
    nominal LQR (0.105 m, MBC 3 in the arc, with the straight trim's reference, ``turns=()``),
    0.065 m for the PID; dolly margins 1.40 m and 0.94 m; clearances 0.50 m.
    """
    tr = trim(CHAIN, 0.5)
    res = follow_path(CHAIN, MINE_PATH, crosscut_controller(kind, tr), 150.0, s_head=20.0,
                      speed=0.5, offset=0.3, layout=LAYOUT)
    assert res.success, res.message
    assert res.metrics["min_clearance_m"] > 0.3
    assert res.metrics["min_dolly_margin_m"] > 0.3
    late = np.abs(np.column_stack([res.outputs[f"ey_{i}"] for i in (1, 2, 3)]))[res.t > 30.0]
    assert np.max(late) < 0.1
