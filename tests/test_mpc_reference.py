"""What the NMPC tracks: a planned maneuver (chs_ocp.mpc.reference) and the main job on it.

Known answers: interpolation and holds of a planned motion; a lead-in that is a straight run at
the plan's initial speed and joins the plan continuously; the phase as the nearest plan time,
never running back; an NMPC tracking the nominal model's own open-loop motion from its start
(plant = model, no noise) stays on it. Bad input of ``[mpc] plan``: one-line errors naming
the key.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.mpc.closedloop import run_nmpc
from chs_ocp.mpc.controller import NMPC
from chs_ocp.mpc.options import MPCOptions
from chs_ocp.mpc.reference import PlannedMotion, PlanReference, planned_motion
from chs_ocp.runs.common import initial_state
from chs_ocp.runs.mpc import run_mpc
from chs_ocp.runs.scenario import ScenarioError, load_scenario
from chs_ocp.sim.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
MAIN_JOB = ROOT / "problems" / "crosscut_turn.toml"


def _straight(speed=0.8, heading_deg=30.0, n=2, duration=10.0, dt=0.1) -> PlannedMotion:
    """``n`` bodies 10 m apart moving straight along ``heading_deg`` at ``speed``."""
    t = np.arange(0.0, duration + 1e-9, dt)
    h = math.radians(heading_deg)
    along = np.array([math.cos(h), math.sin(h)])
    poses = np.empty((t.size, n, 3))
    for i in range(n):
        poses[:, i, :2] = (speed * t[:, None] - 10.0 * i) * along
        poses[:, i, 2] = h
    tracks = np.full((t.size, 2 * n), speed)
    return PlannedMotion(t, poses, tracks, np.full((t.size, n - 1), 2.0))


def test_motion_interpolates_holds_its_ends_and_rests_after_them():
    """Between samples the poses are linear in time; before the start and after the end they
    hold; the track speeds are held on each sample step and zero after the end."""
    motion = _straight()
    poses, dollies, tracks = motion.at(np.array([2.55, -1.0, 10.0, 12.0]))
    np.testing.assert_allclose(poses[0, 0, :2], 0.8 * 2.55 * np.array(
        [math.cos(math.pi / 6), math.sin(math.pi / 6)]), atol=1e-12)
    np.testing.assert_allclose(poses[1], motion.poses[0])
    np.testing.assert_allclose(poses[3], motion.poses[-1])
    np.testing.assert_allclose(dollies, 2.0)
    np.testing.assert_allclose(tracks[:2], 0.8)
    np.testing.assert_allclose(tracks[2:], 0.0)


def test_lead_in_is_a_straight_run_at_the_initial_speed():
    """5 m of lead-in at 0.8 m/s: 6.25 s more, starting 5 m back along the heading, the
    original start reached at t = 6.25 s, at the same speed throughout."""
    motion = _straight()
    longer = motion.with_lead_in(5.0)
    assert longer.lead_in_s == pytest.approx(5.0 / 0.8)
    assert longer.duration == pytest.approx(motion.duration + 5.0 / 0.8)
    assert longer.t[0] == 0.0 and np.all(np.diff(longer.t) > 0)
    back = motion.poses[0, :, :2] - longer.poses[0, :, :2]
    np.testing.assert_allclose(np.hypot(*back.T), 5.0, atol=1e-12)
    joined, _, _ = longer.at(np.array([longer.lead_in_s]))
    np.testing.assert_allclose(joined[0], motion.poses[0], atol=1e-12)
    speed = np.hypot(*np.diff(longer.poses[:, 0, :2], axis=0).T) / np.diff(longer.t)
    np.testing.assert_allclose(speed, 0.8, rtol=1e-9)
    assert motion.with_lead_in(0.0) is motion


def test_lead_in_needs_a_straight_start_ahead():
    """A plan that starts turning cannot be extended backwards; a train placed ahead of the
    plan's start gets a negative lead-in: both are refused with the reason."""
    motion = _straight()
    turning = PlannedMotion(motion.t, motion.poses.copy(), motion.tracks, motion.dollies)
    turning.poses[:, 1, 2] += math.radians(5.0)
    with pytest.raises(ValueError, match="does not start straight"):
        turning.with_lead_in(1.0)
    with pytest.raises(ValueError, match="ahead of the plan"):
        motion.with_lead_in(-1.0)


@pytest.fixture(scope="module")
def turn():
    """The main job's train and path, and a motion of its three MBCs along the path (MBC
    centres 17.4 m apart at 0.8 m/s, the dollies at 2 m), sampled every 0.05 s for 30 s."""
    scenario = load_scenario(MAIN_JOB)
    model = scenario.load_model()
    path = scenario.path
    t = np.arange(0.0, 30.0 + 1e-9, 0.05)
    s = 36.0 + 0.8 * t[:, None] - 17.4 * np.arange(3)[None, :]
    x, y, psi, _ = path.point(s)
    poses = np.stack([x, y, psi], axis=-1)
    motion = PlannedMotion(t, poses, np.full((t.size, 6), 0.8), np.full((t.size, 2), 2.0))
    return model, path, motion


def test_phase_is_the_nearest_plan_time_and_never_runs_back(turn):
    """Measured poses on the plan at 7.3 s give the phase 7.3 s; poses of an earlier time
    leave it there; poses far ahead move it at most ``window`` on. The horizon is the plan at
    ``phase + rate k T_s``, the feed-forward scaled by the rate, and at rest after the end;
    every MBC stops where its planned motion ends."""
    model, path, motion = turn
    ref = PlanReference(model, motion, path, period=0.2, horizon=20, track_speed_max=1.0,
                        window=8.0, rate=0.5)
    pose_at = lambda tau: motion.at(np.array([tau]))[0][0].ravel()  # noqa: E731
    horizon = ref(pose_at(7.3))
    assert ref.phases[-1] == pytest.approx(7.3, abs=1e-9)
    expected, dollies, _ = motion.at(7.3 + 0.5 * 0.2 * np.arange(21))
    np.testing.assert_allclose(horizon.poses, expected, atol=1e-12)
    np.testing.assert_allclose(horizon.dollies, dollies)
    np.testing.assert_allclose(horizon.tracks, 0.4)
    ref(pose_at(5.0))
    assert ref.phases[-1] == pytest.approx(7.3, abs=1e-9)
    ref(pose_at(25.0))
    assert ref.phases[-1] == pytest.approx(15.3, abs=1e-9)
    ref.reset()  # a new run starts from the plan's beginning
    ref(pose_at(29.9))
    assert ref.phases[-1] == pytest.approx(8.0, abs=1e-9)
    for _ in range(4):
        end = ref(pose_at(30.0))
    assert ref.phases[-1] == pytest.approx(30.0)
    np.testing.assert_allclose(end.tracks, 0.0)
    np.testing.assert_allclose(end.poses, np.repeat(motion.poses[-1:], 21, axis=0))
    np.testing.assert_allclose(ref.stop_progress, 36.0 + 24.0 - 17.4 * np.arange(3),
                               atol=1e-3)


def test_a_train_far_from_its_plan_is_held(turn):
    """``deviation_max``: on the plan no reason to stop; MBC 2 moved 0.6 m off it (limit
    0.5 m) is named with its distance. Held, the phase stays where it was and the horizon is
    the planned poses there (checked clear), the tracks at rest; without a limit a plan
    reference never stops the train."""
    model, path, motion = turn
    ref = PlanReference(model, motion, path, 0.2, 20, 1.0, window=8.0, deviation_max=0.5)
    on_plan = motion.at(np.array([6.0]))[0][0]
    ref(on_plan.ravel())
    assert ref.halt(on_plan.ravel()) == ""
    off = on_plan.copy()
    off[1, 1] += 0.6
    reason = ref.halt(off.ravel())
    assert "MBC 2 is 0.60 m from its planned position" in reason
    ref.hold()
    held = ref(motion.at(np.array([9.0]))[0][0].ravel())
    assert ref.held and ref.phases == [pytest.approx(6.0), pytest.approx(6.0)]
    np.testing.assert_allclose(held.poses, np.repeat(motion.at(np.array([6.0]))[0], 21,
                                                     axis=0), atol=1e-12)
    np.testing.assert_allclose(held.tracks, 0.0)
    unlimited = PlanReference(model, motion, path, 0.2, 20, 1.0)
    unlimited(on_plan.ravel())
    assert unlimited.halt(off.ravel()) == ""


def test_nmpc_tracks_the_models_own_motion(turn):
    """The plan is the nominal model's open-loop response to a gentle differential of the
    track speeds (a left curve); the plant is the same model, without noise, and starts on
    it. While the plan moves, the NMPC tracking it stays within 3 cm of the planned positions
    (measured 1.6 cm: what its kinematic prediction leaves out), reaches the plan's end on
    time and stops next to it, with no fallback."""
    model, path, _ = turn
    scenario = load_scenario(MAIN_JOB)
    x0 = initial_state(scenario, model)
    speeds = np.tile([0.82, 0.78], 3)
    motion = planned_motion(simulate(model, x0, np.tile(speeds, (200, 1)), 10.0, dt=0.05),
                            model)
    options = MPCOptions(speed=0.8, design_radius=8.0, compile="none")
    controller = NMPC(model, path, None, options,
                      reference=PlanReference(model, motion, path, 0.2, 20, 1.0))
    result = run_nmpc(model, controller, x0, 12.0)
    m = result.metrics
    assert m["fallbacks"] == 0 and m["route_completed"]
    moving = result.outputs["plan_phase_s"] < motion.duration
    error = np.column_stack([result.outputs[f"plan_error_{i}"] for i in (1, 2, 3)])
    assert np.max(error[moving]) < 0.03
    assert m["plan_end_reached_s"] == pytest.approx(10.0, abs=1.0)
    # the plan ends at 0.8 m/s, its reference then holds the final poses: the train stops
    # at the 0.5 m/s^2 track-rate limit, just past them
    planned_end = motion.poses[-1, :, :2]
    final = result.x[-1, : 18].reshape(3, 6)[:, :2]
    assert np.max(np.hypot(*(final - planned_end).T)) < 0.15


def _error(sets) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        run_mpc(load_scenario(MAIN_JOB, sets))
    return info.value


@pytest.mark.parametrize(("sets", "key", "words"), [
    ({"mpc.plan": "plans/none_here"}, "mpc.plan", "not found"),
    ({"initial.s_head": 50.0}, "initial.s_head", "ahead of the plan"),
    ({"mine.corner_cuts": []}, "mpc.plan", "enters the pillars"),
])
def test_bad_plans_are_named(sets, key, words):
    """A plan directory that holds no result; a train placed ahead of the plan's start; a
    plan whose re-simulation enters the pillars of the scenario's mine (the chamfers it was
    planned with removed): one line naming the key."""
    err = _error(sets)
    text = str(err)
    assert key in text and words in text and "\n" not in text


def test_a_result_that_is_not_a_plan_is_refused(tmp_path):
    """A saved simulation is no planned maneuver: one line naming ``mpc.plan``."""
    scenario = load_scenario(MAIN_JOB)
    model = scenario.load_model()
    x0 = initial_state(scenario, model)
    simulate(model, x0, np.full((10, 6), 0.8), 0.5, dt=0.05).save(tmp_path / "sim")
    err = _error({"mpc.plan": str(tmp_path / "sim")})
    assert "mpc.plan" in str(err) and "not a planned maneuver" in str(err)


def test_lead_in_accepts_headings_across_the_branch_cut():
    """A plan heading due west (theta = pi, travel atan2 = -pi + epsilon) or a full turn
    later (theta = 2 pi heading east) still starts straight."""
    for heading_deg in (180.0 + 1e-9, 360.0):
        motion = _straight(heading_deg=heading_deg)
        turned = PlannedMotion(motion.t, motion.poses.copy(), motion.tracks, motion.dollies)
        turned.poses[:, :, 2] = math.radians(heading_deg)
        assert turned.with_lead_in(2.0).lead_in_s == pytest.approx(2.0 / 0.8)


def test_a_plan_for_another_train_is_refused(tmp_path):
    """The plan was made on the model file's train; a scenario whose own model differs (a
    longer pig in [model_overrides]) is refused, naming the parameter."""
    text = MAIN_JOB.read_text().replace('run = "mpc"', 'run = "mpc"\n[model_overrides]\n'
                                        '"pig.length" = 12.5')
    text = text.replace('model = "../models/', f'model = "{ROOT}/models/').replace(
        'plan = "plans/', f'plan = "{ROOT}/problems/plans/')
    file = tmp_path / "other_train.toml"
    file.write_text(text)
    with pytest.raises(ScenarioError, match=r"mpc\.plan.*another train.*pig.*length"):
        run_mpc(load_scenario(file))
