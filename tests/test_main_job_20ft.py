"""The main job in the default run: ``chs-ocp run problems/crosscut_turn.toml``, whole route.

Closed-loop centralized NMPC (IPOPT, kinematic prediction) of the 3-MBC train on the full
nonlinear plant in a panel of 20 ft (6.096 m) openings with 1.5 m chamfers at the turn, every
MBC tracking the maneuver planned for that layout (``problems/plans/crosscut_turn_20ft``,
run at 0.9 of its speed), from 0.3 m off it with the file's measurement noise. The only
change to the file is ``mpc.compile = "none"`` (the same plans, without 16 s of
compilation). The claims of the README and of issue 14 are checked on what the command line
wrote, the clearances recomputed independently with shapely.

Measured (this machine; README table): min clearance 0.139 m nominal (0.108-0.136 m with
mu_y and K 30 % off, 0.108-0.145 m with phi 30 % high too); plan tracking RMS 4-6 cm,
including the initial 0.3 m; 0 fallbacks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from job_checks import Job, run_job, shapely_clearances

from chs_ocp.cli import EXIT_OK

ROOT = Path(__file__).resolve().parents[1]
MAIN_JOB = ROOT / "problems" / "crosscut_turn.toml"
SETS = {"mpc.compile": "none"}
REQUIRED = 0.1
"""Clearance the main job must keep from every pillar in the plant (issue 14) [m]."""


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Job:
    """The main job, run once through the command line."""
    return run_job(MAIN_JOB, SETS, tmp_path_factory.mktemp("crosscut_turn_20ft"))


def test_the_layout_is_a_real_mines(job):
    """20 ft openings (roof-control plans: at most 20 ft) with the corner cut of the plan."""
    mine = job.scenario.mine
    assert mine.entry_width == pytest.approx(6.096) and mine.crosscut_width == pytest.approx(6.096)
    assert [c.size for c in mine.corner_cuts] == [1.5]


def test_the_route_is_completed_clear_of_every_pillar(job):
    """Exit 0, the route completed without fallback, and every body at least 0.1 m from
    every pillar at every sample: the exact clearance of the summary is shapely's distance of
    the outlines (to 1e-9 m, with the recorded dollies closing the loop to 1e-9 m)."""
    code, out, res, summary, _ = job
    m = summary["metrics"]
    assert code == EXIT_OK and summary["success"] is True
    assert m["route_completed"] is True and m["fallbacks"] == 0
    clearance, closure = shapely_clearances(res, job.scenario)
    assert closure < 1e-9
    names = ["clearance_mbc_1", "clearance_mbc_2", "clearance_mbc_3", "clearance_pig_1",
             "clearance_pig_2"]
    np.testing.assert_allclose(clearance, np.column_stack([res.outputs[n] for n in names]),
                               rtol=0.0, atol=1e-9)
    assert m["min_clearance_m"] == pytest.approx(clearance.min(), abs=1e-9)
    assert clearance.min() >= REQUIRED
    assert m["min_dolly_margin_m"] > 0.0
    for name in ("path.png", "plan_tracking.png", "clearances.png", "animation.gif"):
        assert (out / name).stat().st_size > 0


def test_every_mbc_tracks_its_planned_motion(job):
    """Not the centreline: the plan leaves it by more than a metre in the intersection, and
    the train follows the plan (after the initial 0.3 m: within 15 cm of its planned
    positions, measured 12 cm), reaching its end within 2 s of the scheduled time."""
    res, m = job.result, job.summary["metrics"]
    error = np.column_stack([res.outputs[f"plan_error_{i}"] for i in (1, 2, 3)])
    assert error[0].max() == pytest.approx(0.3, abs=0.05)
    phase = res.outputs["plan_phase_s"]
    moving = (res.t > 10.0) & (phase < phase.max())  # settled, before the plan's end
    assert error[moving].max() < 0.15
    assert max(m["max_lateral_offset_m"]) > 1.0  # from the centreline: the plan leaves it
    assert m["plan_delay_s"] is not None and abs(m["plan_delay_s"]) < 2.0


@pytest.mark.slow  # about 60 s: the 3-MBC job on a floor past steerability
def test_a_floor_that_cannot_hold_the_plan_is_reported(tmp_path):
    """On a floor with a 21 deg friction angle (30 deg in the model file: 33 % less thrust)
    the tracks cannot hold the planned turn: MBC 3 falls behind its plan, the NMPC stops the
    plan once an MBC is 0.5 m off it and brings the train back to the planned poses there,
    and the summary says so, with the traction limit the plant's tracks were at. (The train
    touches the pillar before, by 5 cm: README.)"""
    job = run_job(MAIN_JOB, {**SETS, "model.terrain.friction_angle_deg": 21.0}, tmp_path)
    m, message = job.summary["metrics"], job.summary["message"]
    assert job.summary["success"] is False and not m["route_completed"]
    assert m["halted"] is not None and "from its planned position" in m["halted"]
    assert "the NMPC stopped the plan and held the train" in message and "traction" in message
    assert m["time_at_traction_limit_s"] > 10.0
    phase = job.result.outputs["plan_phase_s"]
    held = job.result.t > float(m["halted"].split("t = ")[1].split(" s")[0]) + 1.0
    assert np.ptp(phase[held]) == 0.0 and phase[-1] < m["plan_duration_s"] * 0.9 - 1.0
    res = job.result  # held: every MBC back inside the limit (measured: 0.31 m at most)
    error = np.column_stack([res.outputs[f"plan_error_{i}"] for i in (1, 2, 3)])
    assert error[-1].max() < 0.5
