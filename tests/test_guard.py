"""The steering guard (chs_ocp.mpc.guard): the NMPC's reference stopped before a turn the floor
cannot hold and released when it can; on a plan, the planned poses held at a phase; beside
the estimator in closed loop: on a floor past steerability (Wong's condition, see
tests/test_steerability.py) the MBC comes to rest before the turn, clear of the pillars, and
the summary says why; on the model file's floor it never stops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.estimate.horizon import HorizonOptions, MovingHorizonEstimator
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import place_train
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC, MPCOptions
from chs_ocp.mpc.guard import STOP_LEAD, SteeringGuard
from chs_ocp.mpc.reference import PlannedMotion, PlanReference
from chs_ocp.physics.model import load_model

ONE = load_model(Path(__file__).resolve().parents[1] / "models" / "mbc_coal_dust.toml")
KEYS = ("terrain.mu_y", "terrain.friction_angle_deg", "terrain.shear_modulus")
PAST = {"terrain.mu_y": 0.72, "terrain.friction_angle_deg": 21.0,
        "terrain.shear_modulus": 0.033}
"""Issue 13's three-key floor: every turn of the model on it is creep."""
FILE = {key: getattr(ONE.params.terrain, key.split(".")[1]) for key in KEYS}
LAYOUT = MineLayout(entry_width=6.0, crosscut_width=6.0)
PATH = path_entry_to_crosscut(LAYOUT, 1, 2, radius=6.0, exit=10.0)
PERIOD = 0.2


def _turn_start() -> float:
    s = np.linspace(0.0, PATH.length, 20001)
    return float(s[np.argmax(np.abs(PATH.point(s)[3]) > 1e-3)])


def test_the_path_reference_stops_before_the_turn_and_goes_on_when_the_floor_allows():
    controller = NMPC(ONE, PATH, LAYOUT, MPCOptions(design_radius=6.0))
    reference = controller.reference
    x0 = place_train(ONE, PATH, 25.0, 0.5)
    reference(x0[:3])
    route_stop = reference.stop_progress.copy()
    guard = SteeringGuard(ONE, reference, 0.5, 1.0)
    assert guard.check(1.0, FILE) is None  # the file's floor turns this MBC at 6 m
    event = guard.check(2.0, PAST)
    assert event.action == "stop" and event.steerability.creep is True
    assert event.turn_at == pytest.approx(_turn_start(), abs=0.1)
    expected = _turn_start() - 0.5 * ONE.params.mbcs[0].body_length - STOP_LEAD
    assert reference.stop_progress[0] == pytest.approx(expected, abs=0.1)
    assert guard.check(3.0, PAST) is None  # stopped already
    assert guard.summary()["stopped"]["stop_at"] == pytest.approx(expected, abs=0.1)
    resumed = guard.check(4.0, FILE)
    assert resumed.action == "resume" and guard.stopped is None
    np.testing.assert_array_equal(reference.stop_progress, route_stop)


def test_a_plan_stopped_at_a_phase_holds_the_planned_poses_there():
    """MBC 1's plan: 10 s straight at 0.5 m/s, then a 5 m arc; its curvature profile shows
    the arc; stopped at 8 s the reference goes no further than the plan's pose at 8 s, at
    rest; resumed, it runs on."""
    t = np.linspace(0.0, 20.0, 401)
    s = 0.5 * t
    straight = s <= 5.0
    angle = np.where(straight, 0.0, (s - 5.0) / 5.0)
    x = np.where(straight, s, 5.0 + 5.0 * np.sin(angle))
    y = np.where(straight, 0.0, 5.0 * (1.0 - np.cos(angle)))
    poses = np.stack([x, y, angle], axis=-1)[:, None, :]
    motion = PlannedMotion(t, poses, np.tile([0.55, 0.45], (t.size, 1)), np.zeros((t.size, 0)))
    reference = PlanReference(ONE, motion, PATH, PERIOD, 20, 1.0)
    coordinate, arc, kappa = reference.curvature_profile()
    np.testing.assert_allclose(coordinate, t)
    np.testing.assert_allclose(arc[-1], 10.0, rtol=1e-3)
    np.testing.assert_allclose(kappa[(t > 0.5) & (t < 9.5)], 0.0, atol=1e-9)
    np.testing.assert_allclose(kappa[(t > 10.5) & (t < 19.5)], 0.2, rtol=1e-3)
    for _ in range(3):  # the phase advances by at most its search window, 2 s, per call
        reference(poses[int(np.searchsorted(t, 6.0)), 0])
    assert reference.coordinate() == pytest.approx(6.0)
    reference.stop_at(8.0)
    horizon = reference(poses[int(np.searchsorted(t, 6.0)), 0])
    at_stop = poses[int(np.searchsorted(t, 8.0)), 0]
    np.testing.assert_allclose(horizon.poses[-1, 0], at_stop, atol=1e-9)
    assert np.all(horizon.tracks[10:] == 0.0) and np.all(horizon.tracks[:9] > 0.0)
    reference.resume()
    horizon = reference(poses[int(np.searchsorted(t, 6.0)), 0])
    assert horizon.poses[-1, 0, 0] > at_stop[0] + 0.5  # the pose at 10 s


@pytest.mark.parametrize("plant_floor, stops", [(PAST, True), (FILE, False)],
                         ids=["past-steerability", "file-floor"])
def test_beside_the_estimator_the_guard_stops_the_mbc_before_a_turn_it_cannot_make(
        plant_floor, stops):
    """One MBC 15 m before a 6 m turn under the NMPC with the estimator of three floor keys
    (4 s windows): on the three-key floor the first estimate already holds no turn (friction
    angle about 23 deg from the straight's slip, mu_y about the prior 0.5, near Wong's limit
    of about 0.55 for it: the tightest turn moves with the smoothing), the MBC comes to rest
    where the guard put the stop,
    clear of the pillars, and the summary gives the reason; on the model file's floor it
    drives on."""
    plant = load_model(ONE.params.source, plant_floor)
    controller = NMPC(ONE, PATH, LAYOUT, MPCOptions(design_radius=6.0))
    estimator = MovingHorizonEstimator(ONE, HorizonOptions(keys=KEYS, window=4.0), PERIOD)
    noise = NoiseSpec(position=0.01, heading_deg=0.1, seed=2)
    res = run_nmpc(plant, controller, place_train(plant, PATH, 25.0, 0.5), 30.0 if stops
                   else 20.0, LAYOUT, noise, estimator=estimator)
    guard = res.metrics["steering_guard"]
    assert guard["checks"] >= 4
    if not stops:
        assert guard["events"] == [] and res.x[-1, 3] > 0.4
        return
    stopped = guard["stopped"]
    assert stopped["t_s"] == pytest.approx(4.0) and stopped["creep"] is True
    assert res.outputs["s_1"][-1] == pytest.approx(stopped["stop_at"], abs=0.3)
    assert abs(res.x[-1, 3]) < 0.02 and res.metrics["min_clearance_m"] > 0.5
    assert not res.metrics["route_completed"] and not res.success
    assert res.message.startswith("at t = 4.0 s the floor") and "allows no turn" in res.message
