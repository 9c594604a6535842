"""Maneuver planning by continuation in the opening width, accepted by re-simulation (issue 14)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import layout_from_dict
from chs_ocp.runs.ocp import run_ocp
from chs_ocp.runs.plan import continuation_layouts, plan_by_continuation
from chs_ocp.runs.scenario import ScenarioError, load_scenario


def _narrower(layout, width: float, cut: float = 0.0):
    mine = {**layout.to_dict(), "entry_width": width, "crosscut_width": width}
    if cut:
        mine["corner_cuts"] = [{"entry": 1, "crosscut": 2, "size": cut}]
    return layout_from_dict(mine)


def test_continuation_layouts_step_to_the_target():
    start = load_scenario("problems/crosscut_turn_min_time_10m.toml").mine
    target = _narrower(start, 6.096, cut=1.0)
    layouts = continuation_layouts(start, target, 3)
    np.testing.assert_allclose([m.entry_width for m in layouts], [8.699, 7.397, 6.096],
                               atol=1e-3)
    np.testing.assert_allclose([m.corner_cuts[0].size for m in layouts], [1 / 3, 2 / 3, 1.0])
    assert layouts[-1] == target
    with pytest.raises(ValueError, match="crosscut_angle_deg differs"):
        continuation_layouts(start, dataclasses.replace(target, crosscut_angle_deg=60.0), 2)


def test_one_mbc_turn_planned_into_narrower_openings():
    """The 1-MBC minimum-time turn, planned from 6 m down to 5 m openings: every step's
    optimum re-simulated on the nominal model clears the pillars by 5 cm, and the narrower
    turn takes longer."""
    scenario = load_scenario("problems/mbc_turn_min_time.toml")
    target = _narrower(scenario.mine, 5.0)
    plan = plan_by_continuation(scenario, target, steps=2, accept_margin=0.05)
    assert plan.accepted, plan.message
    assert [round(s.layout.entry_width, 3) for s in plan.steps] == [6.0, 5.5, 5.0]
    times = [s.result.metrics["final_time_s"] for s in plan.steps]
    assert times[-1] > times[0]
    final = plan.steps[-1]
    assert final.check["min_clearance_m"] >= 0.05
    # independent check: the optimum's own states are clear of the target's pillars
    own = exact_clearances(scenario.load_model(), target, final.result.x)
    assert own["min_clearance"].min() >= 0.0


def test_a_plan_is_accepted_only_if_its_resimulation_keeps_the_margin():
    """The same 1-MBC optimum, re-simulated 0.1 m clear, is refused when 1 m is asked: the
    continuation stops at its first step and says why."""
    scenario = load_scenario("problems/mbc_turn_min_time.toml")
    plan = plan_by_continuation(scenario, _narrower(scenario.mine, 5.0), steps=2,
                                accept_margin=1.0)
    assert not plan.accepted and plan.maneuver is None
    assert len(plan.steps) == 1
    step = plan.steps[0]
    assert step.result.success and 0.0 < step.check["min_clearance_m"] < 1.0
    assert "re-simulated clearance" in plan.message and "6.000 m" in plan.message


@pytest.mark.slow
@pytest.mark.timeout(1200)  # four OCP solves of a 2-MBC turn: several minutes
def test_two_mbc_turn_planned_into_20_ft_openings():
    """Two MBCs and one pig: planned from 10 m to 20 ft openings with 1.5 m chamfers (without
    them the link cannot keep more than 0.012 m), as the shipped 3-MBC plan: re-simulated
    clear."""
    scenario = load_scenario("problems/crosscut_turn_min_time_10m.toml", {"model.n_mbc": 2})
    plan = plan_by_continuation(scenario, _narrower(scenario.mine, 6.096, cut=1.5), steps=3,
                                ocp={"intervals": 80, "margin": 0.15})
    assert plan.accepted, plan.message
    assert plan.steps[-1].check["min_clearance_m"] >= 0.0


def test_ocp_run_by_continuation_records_its_steps(tmp_path):
    """``[ocp] warm_start = "continuation"``: the 1-MBC turn of a 5 m panel, solved from 6 m
    openings in two steps; the run's result is the last step's optimum (the same time as the
    planner's), its re-simulation clear of the 5 m panel's pillars, every step recorded, and
    the narrowest step the slowest."""
    sets = {"mine.entry_width": 5.0, "mine.crosscut_width": 5.0,
            "ocp.warm_start": "continuation", "ocp.continuation_from_width": 6.0,
            "ocp.continuation_steps": 2}
    scenario = load_scenario("problems/mbc_turn_min_time.toml", sets)
    result = run_ocp(scenario, tmp_path)
    assert result.success, result.message
    steps = result.metadata["continuation"]
    assert [round(s["entry_width_m"], 3) for s in steps] == [6.0, 5.5, 5.0]
    assert all(s["accepted"] for s in steps)
    assert result.metadata["warm_start_used"] == "continuation"
    assert steps[-1]["final_time_s"] > steps[0]["final_time_s"]
    assert result.metrics["final_time_s"] == pytest.approx(steps[-1]["final_time_s"])
    assert result.metrics["resimulation"]["min_clearance_m"] >= 0.0
    own = exact_clearances(scenario.load_model(), scenario.mine, result.x)
    assert own["min_clearance"].min() >= 0.0


def test_continuation_needs_a_turn():
    """A continuation steps the openings of a turn: on another problem it is bad input naming
    the key."""
    with pytest.raises(ScenarioError, match=r"ocp\.warm_start.*problem = 'turn'"):
        load_scenario("problems/straight_run.toml", {"ocp.warm_start": "continuation"})


@pytest.mark.slow
@pytest.mark.timeout(1800)  # four OCP solves of the 3-MBC turn at 80 intervals: about 6 min
def test_three_mbc_turn_in_20_ft_openings_by_continuation(tmp_path):
    """``problems/crosscut_turn_min_time.toml`` as shipped: the 3-MBC minimum-time turn in
    20 ft openings with 1.5 m chamfers, by continuation from 10 m. README: 60.43 s, 0.2 m at
    the nodes, 0.182 m re-simulated; bands: 1 % on the time (the early stop of L-BFGS at
    tol 1e-2), the 0.1 m the NMPC needs in the re-simulation."""
    scenario = load_scenario("problems/crosscut_turn_min_time.toml")
    result = run_ocp(scenario, tmp_path)
    assert result.success, result.message
    assert [round(s["entry_width_m"], 3) for s in result.metadata["continuation"]] == [
        10.0, 8.699, 7.397, 6.096]
    assert result.metrics["final_time_s"] == pytest.approx(60.43, rel=0.01)
    assert result.metrics["resimulation"]["min_clearance_m"] >= 0.1
    own = exact_clearances(scenario.load_model(), scenario.mine, result.x)
    assert own["min_clearance"].min() >= 0.2 - 1e-3
