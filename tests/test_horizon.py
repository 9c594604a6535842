"""Moving-horizon estimation of the floor (chs_ocp.estimate.horizon): the estimate of a
simulated run against the floor that made it, a floor that changes along the run, the
arrival cost, bad options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.config.declare import ParameterError
from chs_ocp.estimate.horizon import HorizonOptions, MovingHorizonEstimator
from chs_ocp.physics.model import load_model
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate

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


def _estimate(t, x, u, **options) -> MovingHorizonEstimator:
    mhe = MovingHorizonEstimator(load_model(ONE), HorizonOptions(keys=KEYS, **options),
                                 PERIOD)
    rng = np.random.default_rng(3)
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
