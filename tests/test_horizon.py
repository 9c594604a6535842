"""Moving-horizon estimation of the floor (chs_ocp.estimate.horizon): the estimate of a
simulated run against the floor that made it (over seeds: its intervals hold the truth as
often as those of the offline fit of the whole run), a floor that changes along the run, a
window that starts in motion, the estimator beside the NMPC, bad options."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.config.declare import ParameterError
from chs_ocp.estimate.horizon import HorizonOptions, MovingHorizonEstimator
from chs_ocp.estimate.log import RunLog
from chs_ocp.estimate.problem import build_problem, solve
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import place_train
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC, MPCOptions
from chs_ocp.physics.model import load_model
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate
from chs_ocp.viz.plots import plot_result

ROOT = Path(__file__).resolve().parents[1]
ONE = ROOT / "models" / "mbc_coal_dust.toml"
KEYS = ("terrain.mu_y", "terrain.friction_angle_deg", "terrain.shear_modulus")
FLOOR_A = {"terrain.mu_y": 0.62, "terrain.friction_angle_deg": 26.0,
           "terrain.shear_modulus": 0.03}
FLOOR_B = {"terrain.mu_y": 0.40, "terrain.friction_angle_deg": 26.0,
           "terrain.shear_modulus": 0.03}
PERIOD = 0.2
SIGMA_POSITION, SIGMA_HEADING = 0.01, np.radians(0.1)


def _commands(t: np.ndarray) -> np.ndarray:
    """Track speeds of a weaving MBC: left and right turns of 4 s in turn."""
    u = np.full((t.size, 2), 0.6)
    left = np.sin(2 * np.pi * t / 8.0) > 0
    u[left & (t > 1)] = [0.8, 0.4]
    u[~left & (t > 1)] = [0.4, 0.8]
    return u


def _run(floors: list[dict], t_each: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, states and commands of a run at the control period over one floor after the
    other (``t_each`` seconds each; the state carried over)."""
    ts, xs, us = [], [], []
    x0, t0 = None, 0.0
    for floor in floors:
        plant = load_model(ONE, floor)
        x0 = plant.initial_state() if x0 is None else x0
        t = t0 + np.arange(round(t_each / PERIOD)) * PERIOD
        u = _commands(t)
        result = simulate(plant, x0, u, t_each, dt=PERIOD,
                          options=SimOptions(reltol=1e-10, abstol=1e-10))
        assert result.success
        ts.append(result.t[:-1] + t0)
        xs.append(result.x[:-1])
        us.append(u)
        x0, t0 = result.x[-1], t0 + t_each
    return np.concatenate(ts), np.vstack(xs), np.vstack(us)


def _estimate(t, x, u, seed: int = 3, **options) -> MovingHorizonEstimator:
    mhe = MovingHorizonEstimator(load_model(ONE), HorizonOptions(keys=KEYS, **options),
                                 PERIOD)
    rng = np.random.default_rng(seed)
    for k in range(t.size):
        measured = x[k].copy()
        measured[:2] += SIGMA_POSITION * rng.standard_normal(2)
        measured[2] += SIGMA_HEADING * rng.standard_normal()
        mhe.update(t[k], measured, u[k])
    return mhe


@pytest.fixture(scope="module")
def steady_floor():
    return _estimate(*_run([FLOOR_A], 20.0), window=4.0, every=5)


def test_the_estimate_finds_the_floor_of_the_run(steady_floor):
    """On a run over one floor other than the model file's, the last window's estimate holds
    the true floor within three of its standard deviations, every key far tighter than its
    prior, and nearly every window's solve is usable."""
    mhe = steady_floor
    truth = np.array(list(FLOOR_A.values()))
    history = mhe.history()
    assert history["t"].size == 16  # the windows ending at 4, 5, ..., 19 s
    assert history["success"].mean() >= 0.9
    assert np.median(history["noise_ratio"]) == pytest.approx(1.0, abs=0.2)  # declared noise
    z = (mhe.theta - truth) / mhe.std
    assert np.all(np.abs(z) < 3.0), (mhe.theta, mhe.std)
    prior = mhe.problem.theta_scales
    assert np.all(mhe.std < 0.2 * prior)
    moved = np.abs(mhe.file_values - truth) > 3.0 * mhe.std  # mu_y and phi had to move
    assert moved[:2].all()


def test_the_intervals_hold_the_floor_as_often_as_expected():
    """Over eight noise seeds of a 16 s weaving run, the estimate after the fourth 4 s window
    (each window's arrival cost the posterior of the one before, first node and keys
    together) is within its 95 % interval of the true floor in at least six (expected 7.6;
    the offline RK4 fit of the whole run, 9 of 10 seeds, 1.1 RMS standard deviations off),
    and its errors are about one standard deviation: RMS below 1.6 (an arrival cost on the
    keys alone left such chains 1.6-3.3 standard deviations from the truth)."""
    t, x, u = _run([FLOOR_A], 16.2)
    truth = np.array(list(FLOOR_A.values()))
    z = np.array([(mhe.theta - truth) / mhe.std
                  for mhe in (_estimate(t, x, u, seed=seed, window=4.0) for seed in range(8))])
    assert np.all((np.abs(z) < 1.96).sum(axis=0) >= 6), z
    assert np.all(np.sqrt(np.mean(z**2, axis=0)) < 1.6), z


def test_a_window_that_starts_in_motion_gives_the_floor():
    """A noise-free 4 s window from the middle of the weaving run, fitted without a prior:
    the floor within 0.5 % (the collocation's error at 0.2 s samples, 2e-3). The tracks run
    at its start, so that the solve starts twice: without slip (right for a log that starts
    from rest; here it alone led the solver to a floor without friction at the keys'
    bounds) and with the slips at their fixed point for the first command."""
    t, x, u = _run([FLOOR_A], 8.2)
    log = RunLog(t[20:41], u[20:40], x[20:41, :3], source="window in motion")
    model = load_model(ONE)
    options = replace(HorizonOptions(keys=KEYS, window=4.0).fit_options(), prior=False)
    problem = build_problem(model, log, options)
    assert problem.running_tracks(model, log).all()  # the two starts: no slip, steady
    guess, _ = problem.first_guess(model, log, steady=True)
    np.testing.assert_allclose(guess[0, 6:8], model.extend(guess[0, :6], u[20])[6:8])
    fit = solve(problem, model, log)
    assert fit.success
    np.testing.assert_allclose(fit.theta, list(FLOOR_A.values()), rtol=5e-3)


def test_the_estimate_follows_a_floor_that_changes():
    """Half-way along the run the floor's lateral resistance drops from 0.62 to 0.40: the
    windows across the change are misfits (no one floor explains them; or their solves fail)
    and leave the estimate alone; past them the estimate is the new floor's."""
    mhe = _estimate(*_run([FLOOR_A, FLOOR_B], 12.0), window=4.0, every=5, drift=0.1)
    history = mhe.history()
    before = history["t"] <= 12.0
    theta, std = history["theta"][before][-1, 0], history["std"][before][-1, 0]
    assert abs(theta - 0.62) < 3.0 * std
    across = [r for r in mhe.records if 12.0 < r.t < 16.0]
    assert across and not any(r.success for r in across)
    assert any(r.status == "misfit" and r.noise_ratio > 1.5 for r in across)
    np.testing.assert_array_equal([r.theta[0] for r in across], theta)  # left alone
    assert abs(mhe.theta[0] - 0.40) < 3.0 * mhe.std[0], history["theta"][:, 0]
    assert abs(mhe.theta[0] - 0.40) < abs(mhe.theta[0] - 0.62) / 5


def test_nothing_is_estimated_before_the_first_full_window():
    t, x, u = _run([FLOOR_A], 2.0)
    mhe = _estimate(t, x, u, window=4.0)
    assert mhe.records == [] and mhe.problem is None
    np.testing.assert_array_equal(mhe.theta, mhe.file_values)
    assert mhe.summary()["solves"] == 0


def test_bad_options_name_the_field():
    with pytest.raises(ParameterError, match="keys"):
        HorizonOptions(keys=("terrain.soil",))
    with pytest.raises(ParameterError, match="window"):
        HorizonOptions(window=-1.0)
    with pytest.raises(ParameterError, match="every"):
        HorizonOptions(every=0)
    with pytest.raises(ParameterError, match=r"every: 3 control periods do not divide .* 20"):
        MovingHorizonEstimator(load_model(ONE), HorizonOptions(window=4.0, every=3), PERIOD)


def test_the_estimator_beside_the_nmpc_records_its_estimate(tmp_path):
    """One MBC through a 90 deg turn under the NMPC, on a plant whose floor is not the
    controller's: the estimator beside it is fed the noisy measurements and the applied
    commands (one 8 s window after the other), its estimate over time is in the result's
    outputs (the model file's before the first window, then each window's), its summary
    against the plant's floor in the metrics and its figure among the run's plots; the turn
    tells it about mu_y (its standard deviation below half the prior's), whose last estimate
    holds the plant's value within three standard deviations (0.624 +- 0.068 against 0.62)."""
    nominal, plant = load_model(ONE), load_model(ONE, FLOOR_A)
    layout = MineLayout(entry_width=6.0, crosscut_width=6.0)
    path = path_entry_to_crosscut(layout, 1, 2, radius=6.0, exit=10.0)
    controller = NMPC(nominal, path, layout, MPCOptions(design_radius=6.0))
    estimator = MovingHorizonEstimator(nominal, HorizonOptions(keys=KEYS, window=8.0),
                                       PERIOD)
    noise = NoiseSpec(position=SIGMA_POSITION, heading_deg=np.degrees(SIGMA_HEADING), seed=2)
    res = run_nmpc(plant, controller, place_train(plant, path, 12.0, 0.5), 40.0, layout,
                   noise, estimator=estimator)
    summary = res.metrics["estimation"]
    assert summary["solves"] == 4 and summary["every_s"] == pytest.approx(8.0)
    assert summary["plant_values"] == list(FLOOR_A.values())
    assert summary["final_std"][0] < 0.5 * estimator.problem.theta_scales[0]
    np.testing.assert_allclose(summary["final_error"],
                               np.array(summary["final"]) - list(FLOOR_A.values()))
    assert abs(summary["final_error_in_std"][0]) < 3.0
    floor = res.outputs["floor_mu_y"]
    assert floor[0] == nominal.params.terrain.mu_y and floor.size == res.t.size
    assert floor[-1] == summary["final"][0] and np.unique(floor).size == 5  # file, 4 windows
    assert np.all(res.outputs["plant_mu_y"] == FLOOR_A["terrain.mu_y"])
    written = plot_result(res, plant, tmp_path)
    assert tmp_path / "floor_estimate.png" in written
