"""Every problem script run end to end as a subprocess, at reduced settings of the same scenario.

Each test runs ``python problems/<name>.py --out DIR ...`` (``MPLBACKEND=Agg``), checks the exit
code, the files its kind of run writes, and at least one physical quantity of the result that
shows the run did its job. The reductions keep the scenario and the pipeline (model, controller
or optimizer, re-simulation, figures, animation): a shorter simulated time, a start further
along the path, fewer OCP intervals, no JIT compilation, ``lqr_design.py --quick``.

Cost (seconds on the shared 2-core VM, lightly loaded; the animation of up to 120 frames at
0.1-0.3 s each is a large part): mbc_turn 17, open_loop_turn 18, crosscut_turn_10m 27,
crosscut_turn (20 ft, 8 s) 30, crosscut_turn_mismatch (nominal floor) 20,
mbc_turn_min_time 13, path_tracking 32, crosscut_turn_min_time_10m 77, lqr_design 24 (210 in all).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.control.pathfollow import track
from chs_ocp.control.steady import steady_state
from chs_ocp.mine.clearance import clearance_names, exact_clearances
from chs_ocp.mine.layout import MineLayout
from chs_ocp.physics.model import load_model
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.sim.results import load_result

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
MODELS = ROOT / "models"
SIMULATION_FILES = ("result.npz", "summary.json", "path.png", "speeds.png", "slips.png",
                    "forces.png", "animation.gif")
TRAIN_FILES = ("dollies.png", "normal_forces.png", "pin_forces.png")
MPC_FILES = ("clearances.png", "controller.png", "tracking.png")
OCP_MINE_FILES = ("clearances.png",)  # exact clearances of the optimum and its re-simulation


def run_script(name: str, out: Path, *args: str, timeout: float = 280.0,
               expect: int = 0) -> None:
    """Run ``problems/<name>.py --out out *args`` headless; fail with its stderr if its exit
    code is not ``expect``."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(PROBLEMS / f"{name}.py"), "--out", str(out),
                           *args], capture_output=True, text=True, timeout=timeout,
                          check=False, env=env, cwd=ROOT)
    assert proc.returncode == expect, f"{name}: exit {proc.returncode}\n{proc.stderr[-3000:]}"


def assert_files(directory: Path, *names: str) -> None:
    """Every named file exists and is not empty."""
    for name in names:
        path = directory / name
        assert path.is_file() and path.stat().st_size > 0, f"missing or empty: {path}"


def final_pose_on_exit(result, n_mbc: int, layout: MineLayout, entry: int, crosscut: int):
    """Final lateral offsets from the crosscut centreline [m] and headings [deg] per MBC.

    The crosscut runs at the layout's crosscut angle through the intersection of the entry and
    the crosscut (``MineLayout.intersection``): the signed distance of a point from that line
    is the lateral offset, independent of any path object.
    """
    cx, cy = layout.intersection(entry, crosscut)
    angle = math.radians(layout.crosscut_angle_deg)
    final = np.asarray(result.x[-1])[: 6 * n_mbc].reshape(n_mbc, 6)
    offsets = -(final[:, 0] - cx) * math.sin(angle) + (final[:, 1] - cy) * math.cos(angle)
    return offsets, np.degrees(final[:, 2])


def exit_tolerances(scenario) -> tuple[float, float]:
    """Lateral [m] and heading [deg] tolerances of the OCP's terminal constraint, measured
    from the crosscut centreline.

    The OCP's exit line (``ocp_problems.exit_line``) starts at the last path grid node where
    the curvature is not zero (``ocp_scenario._end_of_turn``), up to one grid step ``ds``
    before the end of the clothoid, where the heading is short of the straight's by up to
    ``tilt = kappa' ds^2 / 2`` (``kappa' = 1 / (R l_t)``; 1.6e-4 rad for the train, 6.3e-4
    rad for one MBC): the tolerances ``lateral_tol`` and ``heading_tol_deg`` of that line
    become ``lateral_tol + exit tilt`` and ``heading_tol_deg + tilt`` on the centreline.
    """
    table = scenario.to_dict()["path"]
    ocp = scenario.to_dict()["ocp"]
    tilt = 0.5 * scenario.path.resolution**2 / (table["radius"] * table["transition_length"])
    return (ocp.get("lateral_tol", 0.5) + table["exit"] * tilt,
            ocp.get("heading_tol_deg", 5.0) + math.degrees(tilt))


def dolly_margin(result, model) -> float:
    """Smallest distance of a dolly from a travel limit over the result's samples [m]."""
    dolly = model.params.dolly
    e_d = np.column_stack([result.outputs[f"e_D_{k}"] for k in range(2, model.n_mbc + 1)])
    return float(np.min(np.minimum(e_d - dolly.travel_min, dolly.travel_max - e_d)))


def test_mbc_turn_reaches_the_steady_states_of_its_schedule(tmp_path):
    """One MBC, first 30 s of mbc_turn.toml: 9 s straight at 0.8 m/s, then 18 s turning at
    0.9 / 0.7 m/s. Both phases end in the steady state that CASADI's rootfinder gives for the
    same track speeds (``steady_state`` of the seed's equations, whose steady states are the
    relaxed formulation's: body velocities with zero acceleration); the tolerance 1e-7 is ten
    times the integrator's (1e-8). The heading turned in the last 9 s of steady turning is
    the steady yaw rate times 9 s: the slowest mode of the turn decays at 1.75 1/s (the
    relaxed slip; the seed's at 23 1/s), so 9 s after the ramp the transient is below 1e-8
    (measured 2e-9 rad/s)."""
    run_script("mbc_turn", tmp_path, "--t-final", "30", "--quiet")
    assert_files(tmp_path, *SIMULATION_FILES)
    res = load_result(tmp_path)
    model = load_model(MODELS / "mbc_coal_dust.toml").seed()
    assert res.success and res.t[-1] == pytest.approx(30.0)
    k_straight, k_start, k_end = (int(np.argmin(np.abs(res.t - t))) for t in (10.0, 20.0, 29.0))
    straight, _ = steady_state(model, [0.8, 0.8])
    turning, _ = steady_state(model, [0.9, 0.7])
    np.testing.assert_allclose(res.x[k_straight, 3:6], straight[3:6], atol=1e-7)
    np.testing.assert_allclose(res.x[k_end, 3:6], turning[3:6], atol=1e-7)
    heading = res.state("theta_1")
    assert heading[k_end] - heading[k_start] == pytest.approx(turning[5] * 9.0, rel=1e-6)
    assert math.degrees(turning[5] * 17.0) > 70.0  # it is the documented left turn (90 deg)


def test_open_loop_turn_train_runs_straight_then_mbc1_turns(tmp_path):
    """Three MBCs, first 20 s of open_loop_turn.toml: straight at 0.8 m/s to 8 s, then MBC 1
    turns for 8 s at 0.92 / 0.68 m/s while MBC 2 and 3 go straight.

    - At 7.9 s every MBC has nearly the steady straight velocities of the chain at its poses
      (``steady_state`` of the seed's equations: the relaxed formulation's steady states);
      tolerance 2e-4 m/s: the relaxed chain's slowest modes at 0.8 m/s, -0.05 and -0.12
      1/s (the dollies' rail bristles, 5e5 N/m, against the tracks' slip compliance; the
      seed's formulation has none slower than -115 1/s, and 6e-8 m/s left at 7.9 s), leave
      9e-5 m/s on MBC 3.
    - MBC 1's heading change is below the no-slip skid-steer yaw, ``(V_R - V_L) / B`` over
      the 8 s of the schedule (7 s plus two half ramps): slip and lateral resistance only
      reduce the yaw. It is within 10 % of a lone MBC's steady turn at these track speeds
      (``steady_state`` of mbc_coal_dust, the same MBC; measured +4.5 %, seed's formulation
      +4.8 %: the pig's pin force helps MBC 1 round). MBC 2 and 3 have not turned
      (< 0.1 deg).
    """
    run_script("open_loop_turn", tmp_path, "--t-final", "20", "--quiet")
    assert_files(tmp_path, *SIMULATION_FILES, *TRAIN_FILES)
    res = load_result(tmp_path)
    chain = load_model(MODELS / "chs_3mbc.toml").seed()
    assert res.success and res.t[-1] == pytest.approx(20.0)
    k = int(np.argmin(np.abs(res.t - 7.9)))
    plant = res.x[k, : chain.n_plant]
    steady, residual = steady_state(chain, [0.8] * 6, guess=plant)
    assert residual < 1e-8
    np.testing.assert_allclose(plant, steady, atol=2e-4)
    tread = chain.params.mbcs[0].tread
    kinematic = (0.92 - 0.68) / tread * 8.0
    lone, _ = steady_state(load_model(MODELS / "mbc_coal_dust.toml").seed(), [0.92, 0.68])
    turned = res.state("theta_1")[-1] - res.state("theta_1")[0]
    assert turned < kinematic
    assert turned == pytest.approx(lone[5] * 8.0, rel=0.1)
    assert np.max(np.abs(np.degrees(res.x[-1][[8, 14]]))) < 0.1


def test_crosscut_turn_nmpc_completes_the_route(tmp_path):
    """The main job's scenario (centralized NMPC, noise, 0.3 m initial offset) from MBC 1 at
    100 m instead of 42 m (MBC 3 leaving the turn), 26 s, VM code instead of the JIT.

    Exit 0 means the route was completed, every body clear and every dolly within travel.
    Also: MBC 1 stopped within the route tolerance (1 m) of the end of the path, whose length
    is ``approach + |angle| R + transition + exit`` = 110.57 m; no fallback; the 0.3 m offset
    settles into 3 cm within 10 s (README: about 5 s; measured 4.2 - 5.4 s), after which the
    RMS lateral offset is under the README's 2 cm (measured 2.3 mm); clearance at least the
    NMPC's margin (0.1 m)."""
    run_script("crosscut_turn_10m", tmp_path, "--set", "initial.s_head=100",
               "--set", "mpc.t_final=26", "--set", "mpc.compile=none", "--quiet")
    assert_files(tmp_path, *SIMULATION_FILES, *TRAIN_FILES, *MPC_FILES)
    res = load_result(tmp_path)
    m = res.metrics
    assert m["route_completed"] and m["fallbacks"] == 0
    length = 50.0 + math.pi / 2 * 8.0 + 4.0 + 44.0
    assert m["final_progress_m"][0] == pytest.approx(length, abs=1.0)
    assert all(t is not None and t < 10.0 for t in m["settling_time_s"]), m["settling_time_s"]
    settled = res.t > 10.0
    lateral = np.column_stack([res.outputs[f"ey_{i}"] for i in (1, 2, 3)])[settled]
    assert np.max(np.sqrt(np.mean(lateral**2, axis=0))) < 0.02
    assert m["min_clearance_m"] >= 0.1


def test_crosscut_turn_in_20_ft_tracks_its_plan(tmp_path):
    """The main job's script (20 ft openings, the planned maneuver tracked), its first 8 s
    in CasADi's virtual machine (exit 1: the route is not completed in 8 s): the files of an
    NMPC run that tracks a plan, the initial 0.3 m off the plan removed to 15 cm by 8 s
    (README: about 4 s), no fallback."""
    run_script("crosscut_turn", tmp_path, "--t-final", "8", "--set", "mpc.compile=none",
               "--quiet", expect=1)
    assert_files(tmp_path, *SIMULATION_FILES, *TRAIN_FILES, *MPC_FILES, "plan_tracking.png")
    res = load_result(tmp_path)
    error = np.column_stack([res.outputs[f"plan_error_{i}"] for i in (1, 2, 3)])
    assert error[0].min() > 0.25 and error[-1].max() < 0.15
    assert res.metrics["fallbacks"] == 0 and res.metrics["halted"] is None


def test_crosscut_turn_mismatch_writes_its_table(tmp_path):
    """The mismatch table's script on the nominal floor only: a JSON row and a markdown row
    with the run's own figures (clear by the 0.1 m the job must keep)."""
    proc = subprocess.run([sys.executable, str(PROBLEMS / "crosscut_turn_mismatch.py"),
                           "--floors", "nominal", "--out", str(tmp_path)], capture_output=True,
                          text=True, timeout=280, check=False, cwd=ROOT,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((tmp_path / "crosscut_turn_mismatch.json").read_text())["rows"]
    assert [r["floor"] for r in rows] == ["nominal"]
    assert rows[0]["route_completed"] and rows[0]["min_clearance_m"] >= 0.1
    table = (tmp_path / "crosscut_turn_mismatch.md").read_text()
    assert f"| nominal | yes | {rows[0]['min_clearance_m']:.3f} |" in table


def test_mbc_turn_min_time_documented_optimum(tmp_path):
    """One MBC, minimum-time turn into the 6 m crosscut, full settings (about 15 s).

    - Final time 14.95 s, to 0.01 s: IPOPT's tolerance (1e-8) moves it by far less (80
      intervals: 14.94 s). The seed's formulation gives 14.88 s (README; 80 intervals 14.87
      s): the relaxed slip, built over its relaxation length, turns the MBC with a lag.
    - The clearance constraint is active: 0.1 m at the inner corner to IPOPT's constraint
      tolerance (the exact clearance of the optimum, 1e-6); the re-simulation is clear.
    - The end is on the exit straight: within the 0.5 m lateral and 5 deg heading tolerances
      of the crosscut centreline (computed from the layout here; plus the tilt of the OCP's
      exit line, :func:`exit_tolerances`; measured 0.50002 m and 5.03 deg: both active).
    """
    run_script("mbc_turn_min_time", tmp_path, "--quiet")
    assert_files(tmp_path, *SIMULATION_FILES, *OCP_MINE_FILES)
    res = load_result(tmp_path)
    m = res.metrics
    assert m["final_time_s"] == pytest.approx(14.95, abs=0.01)
    assert m["min_clearance_m"] == pytest.approx(0.1, abs=1e-6)
    assert m["resimulation"]["success"] and m["resimulation"]["min_clearance_m"] > 0.0
    scenario = load_scenario(PROBLEMS / "mbc_turn_min_time.toml")
    offsets, headings = final_pose_on_exit(res, 1, scenario.mine, 1, 2)
    lateral_tol, heading_tol = exit_tolerances(scenario)
    assert np.all(np.abs(offsets) <= lateral_tol)
    assert np.all(np.abs(headings - 90.0) <= heading_tol)


def test_path_tracking_follows_the_reference_points(tmp_path):
    """Three MBCs tracking the path at 0.5 m/s, 20 s in 20 intervals (the scenario: 40 s in
    40, the same 1 s interval), MBC 1 from 6 m before the turn into its first clothoid.

    Laid on the path, the train can follow it almost exactly: every MBC keeps within 1 cm of
    its reference point moving at 0.5 m/s (measured 4 mm; the along-track offset is weighted
    0.1 of the lateral one) and within 1.5 cm of the path (measured 0.97 cm, 1.05 cm with the
    seed's formulation, at the final node, where the trapezoidal cost weighs the last offset
    half; 3.9 mm for the full scenario, README). The re-simulation on the nominal model stays
    within 1 cm of the optimum (measured 2e-5 m; 2.8 mm with the seed's formulation).
    """
    run_script("path_tracking", tmp_path, "--set", "ocp.duration=20",
               "--set", "ocp.intervals=20", "--quiet")
    assert_files(tmp_path, *SIMULATION_FILES, *TRAIN_FILES, *OCP_MINE_FILES)
    res = load_result(tmp_path)
    assert res.metrics["final_time_s"] == pytest.approx(20.0)
    scenario = load_scenario(PROBLEMS / "path_tracking.toml")
    chain = load_model(MODELS / "chs_3mbc.toml")
    e = track(chain, scenario.path, res.x)
    along = e.s - e.s[0] - 0.5 * res.t[:, None]
    assert np.max(np.abs(along)) < 0.01
    assert np.max(np.abs(e.lateral)) < 0.015
    assert e.s[-1, 0] > 41.0  # MBC 1 is in the turn (from 40 m, the approach)
    assert max(res.metrics["resimulation"]["max_position_error_m"]) < 0.01
    assert dolly_margin(res, chain) >= 0.3 - 1e-6  # the scenario's dolly_margin


@pytest.mark.timeout(600)  # 77 s lightly loaded, 112 s under load; 3x on a busy machine
def test_crosscut_turn_min_time_near_the_documented_optimum(tmp_path):
    """The 3-MBC minimum-time crosscut turn on 20 intervals instead of 40 (same NMPC warm start,
    implicit collocation with the dollies' complementarity form, L-BFGS, the re-simulation).

    - Final time within 2 % of the documented optimum 55.47 s (40 intervals): the coarser
      grid's transcription error and IPOPT's stop at a scaled NLP error of 1e-2 (measured
      56.04 s, +1.0 %).
    - Clearance of every body at least 0.2 m at the nodes after the first (the start is
      given), and the constraint active (0.2 m to 1e-3) for some body (measured: MBC 3 and
      both pigs; on this grid MBC 1 and 2 keep 0.47 and 0.52 m), dollies 0.3 m inside their
      travel at the nodes (the scenario's ``dolly_margin``), every MBC ends on the crosscut
      straight (0.5 m, 5 deg, :func:`exit_tolerances`), the re-simulation on the model file's
      model is clear (measured 0.12 m).
    """
    run_script("crosscut_turn_min_time_10m", tmp_path, "--set", "ocp.intervals=20", "--quiet",
               timeout=580.0)
    assert_files(tmp_path, *SIMULATION_FILES, *TRAIN_FILES, *OCP_MINE_FILES)
    res = load_result(tmp_path)
    m = res.metrics
    assert m["final_time_s"] == pytest.approx(55.47, rel=0.02)
    chain = load_model(MODELS / "chs_3mbc.toml")
    scenario = load_scenario(PROBLEMS / "crosscut_turn_min_time_10m.toml")
    nodes = exact_clearances(chain, scenario.mine, res.x[1:])  # the start is given, not bound
    lowest = [float(np.min(nodes[name])) for name in clearance_names(chain)]
    assert min(lowest) >= 0.2 - 1e-3 and min(lowest) == pytest.approx(0.2, abs=1e-3)
    assert dolly_margin(res, chain) >= 0.3 - 1e-6
    offsets, headings = final_pose_on_exit(res, 3, scenario.mine, 1, 2)
    lateral_tol, heading_tol = exit_tolerances(scenario)
    assert np.all(np.abs(offsets) <= lateral_tol)
    assert np.all(np.abs(headings - 90.0) <= heading_tol)
    assert m["resimulation"]["success"] and m["resimulation"]["min_clearance_m"] > 0.0
    assert res.metadata["warm_start_used"] == "nmpc"


def test_lqr_design_quick(tmp_path):
    """``lqr_design.py --quick``: the trims, linear models, the LQRs of the nominal and of the
    free-dolly design, the PID and their closed loops in three cases, 10 s each (relaxed
    model files).

    - One MBC, straight: LQR and PID remove 0.3 m / 3 deg; the nominal LQR is inside the 3 cm
      band by 10 s (measured 8.1 s; test_lincontrol: settling < 15 s).
    - Train in the 25 m turn: both LQRs bring every MBC within 4 cm of the circle in 10 s (as
      test_lincontrol); the nominal design holds the dollies (they slide 1 cm), the free-dolly
      design lets them slide (23 cm).
    - 90 deg crosscut (10 m openings), first 10 s on the entry: the pillars' ribs are the
      entry's straight sides (their corners lie on them), so an MBC (length l, width w) whose
      centre is ``e`` off the centreline and whose heading is ``eps`` off the path keeps at
      least ``W / 2 - w / 2 - e - (l / 2) sin(eps) - (w / 2) (1 - cos(eps))`` from them (its
      farthest corner); with the run's largest ``e`` and ``eps`` that is a lower bound of the
      exact clearance (2.49 m nominal LQR, 2.57 m PID against 2.66 m and 2.89 m measured).
      The pigs, narrower and inside the MBCs' track, keep more.
    """
    run_script("lqr_design", tmp_path, "--quick")
    tags = ("mbc_coal_dust_straight", "chs_3mbc_R25", "chs_3mbc_crosscut90_W10_R8")
    nominal, free = "LQR (nominal design)", "LQR (free-dolly design)"
    assert_files(tmp_path, "comparison.md", "comparison.json",
                 *(f"{tag}_{kind}.png" for tag in tags[:2] for kind in ("bode", "step")),
                 *(f"{tag}_closed_loop.png" for tag in tags),
                 *(f"{tags[2]}_{c}_topview.png" for c in ("lqr", "lqr_free", "pid")))
    rows = {(r["case"], r["controller"]): r
            for r in json.loads((tmp_path / "comparison.json").read_text())}
    assert {case for case, _ in rows} == set(tags)
    one = rows[(tags[0], nominal)]
    assert one["success"] and one["settling_time_s"][0] is not None
    assert one["settling_time_s"][0] < 10.0
    assert rows[(tags[0], "PID")]["success"]
    for label in (nominal, free):
        train = rows[(tags[1], label)]
        assert train["success"] and max(map(abs, train["final_lateral_offset_m"])) < 0.04
    assert rows[(tags[1], nominal)]["max_dolly_slide_m"] < 0.03
    assert rows[(tags[1], free)]["max_dolly_slide_m"] > 0.1
    body = load_model(MODELS / "chs_3mbc.toml").params.mbcs[0]
    for controller in (nominal, free, "PID"):
        mine = rows[(tags[2], controller)]
        assert mine["success"]
        eps = math.radians(max(mine["max_heading_error_deg"]))
        bound = (0.5 * (10.0 - body.body_width) - max(mine["max_lateral_offset_m"])
                 - 0.5 * body.body_length * math.sin(eps)
                 - 0.5 * body.body_width * (1.0 - math.cos(eps)))
        assert mine["min_clearance_m"] >= bound
