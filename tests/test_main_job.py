"""The easy case of the main job, whole route: ``chs-ocp run problems/crosscut_turn_10m.toml``.

Closed-loop centralized NMPC (IPOPT) of the 3-MBC train on the full nonlinear plant, 150 s,
through the 90 deg turn into the crosscut, from 0.3 m off the path with the file's measurement
noise (seed 1). The only change to the file is ``mpc.compile = "none"``: the JIT costs about
20 s of compilation and gives the same plans (README; compared in test_mpc.py). The run goes
through the command line once per module (result files, figures, animation), and every claim
of the README is checked on what it wrote, against quantities recomputed here from the result
arrays by independent means (shapely distances of the body outlines; a brute-force projection
on a 1 cm sampling of the path).

Measured spreads behind the bands (this machine, ``mpc.compile = "none"``; the README's
table: its controllers and +-30 % terrain mismatch):

======================  ======  ===============  ========  ===============
quantity                seed 1  noise seeds 1-6  no noise  README table
======================  ======  ===============  ========  ===============
min clearance [m]       0.392   0.392 - 0.407    0.401     0.389 - 0.414
RMS lateral t > 10 s    0.0065  0.0046 - 0.0072  0.0066    0.006 - 0.0175
max lateral, MBC 3 [m]  0.323   0.3226 - 0.3235  0.323     0.310 - 0.324
min dolly margin [m]    1.180   1.180 - 1.197    1.197     1.154 - 1.180
fallbacks               0       0                0         0
======================  ======  ===============  ========  ===============
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from job_checks import Job, run_job, shapely_clearances
from scipy.spatial import cKDTree

from chs_ocp.cli import EXIT_OK

ROOT = Path(__file__).resolve().parents[1]
MAIN_JOB = ROOT / "problems" / "crosscut_turn_10m.toml"
SETS = {"mpc.compile": "none"}
FILES = ("result.npz", "summary.json", "path.png", "tracking.png", "clearances.png",
         "controller.png", "dollies.png", "animation.gif")
SETTLED = 10.0
"""Time after which the initial 0.3 m offset is removed [s] (README: "about 5 s")."""


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Job:
    """The main job, run once through the command line."""
    return run_job(MAIN_JOB, SETS, tmp_path_factory.mktemp("crosscut_turn"))


@pytest.fixture(scope="module")
def frenet(job):
    """Lateral offset and heading error (n, 3) of every MBC centre, by brute force: the
    nearest of the path's points sampled every 1 cm (a k-d tree), not ``Path.project``.

    With 1 cm samples the nearest one is within 5 mm along the path, which on the 8 m arc
    misplaces the lateral offset by at most (5 mm)^2 / (2 x 8 m) = 1.6e-6 m.
    """
    res, scenario = job.result, job.scenario
    path = scenario.path
    s = np.linspace(0.0, path.length, math.ceil(path.length / 0.01) + 1)
    px, py, psi, _ = path.point(s)
    tree = cKDTree(np.column_stack([px, py]))
    lateral, heading = [], []
    for i in (1, 2, 3):
        x, y, theta = (res.state(f"{name}_{i}") for name in ("X", "Y", "theta"))
        k = tree.query(np.column_stack([x, y]))[1]
        lateral.append(-np.sin(psi[k]) * (x - px[k]) + np.cos(psi[k]) * (y - py[k]))
        heading.append(np.angle(np.exp(1j * (theta - psi[k]))))
    return np.column_stack(lateral), np.column_stack(heading)


@pytest.fixture(scope="module")
def outlines(job):
    """Exact clearance (n, 5) of MBCs 1-3 and pigs 1-2 by shapely (GEOS distances), and the
    largest loop-closure error of the pigs [m] (:func:`job_checks.shapely_clearances`)."""
    return shapely_clearances(job.result, job.scenario)


def test_the_route_is_completed_without_fallback(job):
    """Exit 0, success, every control period solved (no fallback of any kind), and the
    train really at the end of the route: MBC 1 within the 1 m route tolerance of the
    path's end, every MBC on the crosscut straight, headed along it (90 deg) within 1 deg
    (heading noise 0.1 deg; no sideslip on a straight), and back on the path within the
    3 cm settling band."""
    code, _, res, summary, scenario = job
    m = summary["metrics"]
    assert code == EXIT_OK and summary["success"] is True and res.success
    assert m["route_completed"] is True and m["success"] is True
    assert m["fallbacks"] == 0 and m["fallback_kinds"] == {"shifted_plan": 0, "stop": 0}
    assert m["steps"] == 750 and res.t[-1] == pytest.approx(150.0)
    assert np.all(res.outputs["mpc_fallback"] == 0.0)
    path = scenario.path
    end = np.array(path.point(path.length)[:2]).ravel()
    assert math.hypot(res.state("X_1")[-1] - end[0], res.state("Y_1")[-1] - end[1]) < 1.0
    exit_start = path.length - scenario.to_dict()["path"]["exit"]  # the crosscut straight
    for i in (1, 2, 3):
        assert m["final_progress_m"][i - 1] > exit_start
        assert math.degrees(res.state(f"theta_{i}")[-1]) == pytest.approx(90.0, abs=1.0)
        assert abs(m["final_lateral_offset_m"][i - 1]) < m["settling_band_m"]


def test_every_file_is_written(job):
    """The run leaves what the README lists: result, summary and every figure."""
    out, summary = job.out, job.summary
    for name in FILES:
        assert (out / name).stat().st_size > 0, name
    assert summary["kind"] == "mpc"
    assert summary["metadata"]["mpc"]["options"]["compile"] == "none"


def test_min_clearance_is_the_documented_one(job, outlines):
    """Minimum clearance 0.39 m, at a pig passing the inner corner (README).

    Band [0.37, 0.43] m: the measured range over noise seeds 1-6 and without noise
    (0.392-0.407 m) and over the README's controllers and +-30 % terrain mismatch
    (0.389-0.414 m), widened by 2 cm (twice the 1 cm position noise) on each side. The
    summary's figures must be the exact clearances: shapely's distances of the outlines
    agree to 1e-9 m (measured 1e-14), and the recorded dolly positions close the loop (pin
    one pig length from the dolly)."""
    res, m = job.result, job.summary["metrics"]
    clearance, closure = outlines
    assert closure < 1e-9
    names = ["clearance_mbc_1", "clearance_mbc_2", "clearance_mbc_3", "clearance_pig_1",
             "clearance_pig_2"]
    np.testing.assert_allclose(clearance, np.column_stack([res.outputs[n] for n in names]),
                               rtol=0.0, atol=1e-9)
    np.testing.assert_allclose([m["min_clearance_per_body_m"][n] for n in names],
                               clearance.min(axis=0), rtol=0.0, atol=1e-9)
    assert m["min_clearance_m"] == pytest.approx(clearance.min(), abs=1e-9)
    assert 0.37 <= m["min_clearance_m"] <= 0.43
    assert np.argmin(clearance.min(axis=0)) >= 3  # a pig, not an MBC, is the closest body


def test_lateral_offset_after_settling(job, frenet):
    """After the initial offset is removed, every MBC stays within 1 cm RMS of the path
    (README: 0.007 m, "under 2 cm").

    What remains after 10 s is mostly the tracking error in the turn (largest there, from
    what the kinematic prediction leaves out), not the measurement noise: 0.0049-0.0066 m
    without noise, 0.0046-0.0072 m over noise seeds 1-6. The bound 0.01 m is that worst
    case plus 40 %: a controller tracking the turn half as well fails it (the README's
    2 cm covers a floor 30 % off the model, 0.0175 m, not run here). Every MBC settles
    into the 3 cm band before 10 s (measured 4.2-5.6 s) and stays in it. The summary's
    offsets, RMS and maxima (whole run) agree with the brute-force projection to 1e-5 m
    (its error: 1.6e-6 m, :func:`frenet`).
    """
    res, m = job.result, job.summary["metrics"]
    lateral, _ = frenet
    np.testing.assert_allclose(np.column_stack([res.outputs[f"ey_{i}"] for i in (1, 2, 3)]),
                               lateral, rtol=0.0, atol=1e-5)
    np.testing.assert_allclose(m["rms_lateral_offset_m"], np.sqrt(np.mean(lateral**2, axis=0)),
                               rtol=0.0, atol=1e-5)
    np.testing.assert_allclose(m["max_lateral_offset_m"], np.max(np.abs(lateral), axis=0),
                               rtol=0.0, atol=1e-5)
    band = m["settling_band_m"]
    for i, settle in enumerate(m["settling_time_s"]):
        assert settle is not None and settle <= SETTLED
        assert np.all(np.abs(lateral[res.t >= settle, i]) <= band + 1e-5)
    rms = np.sqrt(np.mean(lateral[res.t > SETTLED] ** 2, axis=0))
    assert np.all(rms <= 0.01)


def test_the_initial_offset_is_not_overshot(job, frenet):
    """Max lateral offset: the initial 0.3 m, exceeded only where skid-steer kinematics
    must exceed it.

    On the entry straight ``d e_y / dt = v_x sin e_psi + v_y cos e_psi`` with ``v_y = d
    omega`` (the ICR offset ``d`` the controller identifies): while an MBC heads back to the
    path (``e_psi <= 0`` from the left) the first term only reduces ``e_y``, and the second
    integrates to ``d e_psi``. An MBC with ``d >= 0`` (MBCs 1 and 2: 0.46 m, 0.10 m) never
    passes its initial offset: its maximum is the initial 0.3 m. With ``d < 0`` (MBC 3:
    -0.37 m; its centre moves out while it yaws in) the excursion is at most
    ``|d| max |e_psi|`` (0.066 m; measured 0.023 m, the README's 0.32 m).
    """
    m = job.summary["metrics"]
    lateral, heading = frenet
    icr = job.summary["metadata"]["controller"]["kinematics"]["icr_offset"]
    for i, d in enumerate(icr):
        start = lateral[0, i]
        assert start == pytest.approx(0.3, abs=1e-5)
        worst = np.max(np.abs(lateral[1:, i]))
        if d >= 0.0:
            assert worst < start
            assert m["max_lateral_offset_m"][i] == pytest.approx(start, abs=1e-5)
        else:
            assert start < worst <= start + abs(d) * np.max(np.abs(heading[:, i]))


def test_dolly_margin_is_the_documented_one(job):
    """Minimum dolly margin 1.18 m (README): the dollies, started at mid-travel (1.5 m from
    either limit), stay well inside their travel and out of the 0.3 m end zones.

    Band [1.14, 1.22] m: the measured range over noise seeds 1-6 and without noise
    (1.180-1.197 m) and over the README's controllers and terrain mismatch (1.154-1.180 m),
    widened by 1.5 cm. The summary's
    figure is that of the recorded dolly positions (whose loop closure
    ``test_min_clearance_is_the_documented_one`` checks) and the model file's travel.
    """
    res, summary = job.result, job.summary
    dolly = job.scenario.load_model().params.dolly
    e_d = np.column_stack([res.outputs["e_D_2"], res.outputs["e_D_3"]])
    margin = np.minimum(e_d - dolly.travel_min, dolly.travel_max - e_d)
    np.testing.assert_allclose(margin[0], 0.5 * (dolly.travel_max - dolly.travel_min),
                               atol=1e-6)
    assert summary["metrics"]["min_dolly_margin_m"] == pytest.approx(margin.min(), abs=1e-12)
    assert 1.14 <= margin.min() <= 1.22
