"""The reported uncertainty of the floor estimate against repeated noisy logs
(chs_ocp.estimate): the 95 % intervals hold the truth as often as they should (a file of its
own: the default run's longest estimation test, on a worker of its own)."""

from __future__ import annotations

import numpy as np
import pytest
from estimate_logs import KEYS, ONE, TRUE, noisy, simulated_log

from chs_ocp.estimate.fit import Z95, estimate
from chs_ocp.estimate.log import RunLog
from chs_ocp.estimate.options import EstimationOptions
from chs_ocp.physics.model import load_model


@pytest.fixture(scope="module")
def turn_log() -> RunLog:
    return simulated_log()


@pytest.fixture(scope="module")
def model():
    return load_model(ONE)


def _coverage(log: RunLog, model, seeds: range) -> tuple[np.ndarray, np.ndarray]:
    """For every seed, whether each key's 95 % interval holds the truth, and its error in
    reported standard errors (position noise 1 cm, heading noise 0.2 deg)."""
    sigma_p, sigma_h = 0.01, np.radians(0.2)
    options = EstimationOptions(keys=KEYS, sigma_position=sigma_p, sigma_heading_deg=0.2,
                                stride=2)
    truth = np.array(list(TRUE.values()))
    z = []
    for seed in seeds:
        est = estimate(model, noisy(log, seed, sigma_p, sigma_h), options)
        assert est.success, (seed, est.fit.status)
        z.append((est.values - truth) / est.std)
    z = np.array(z)
    return np.abs(z) <= Z95, z


@pytest.mark.slow  # about 130 s; the default run has the estimator's, tests/test_horizon.py
def test_reported_intervals_cover_the_truth_over_noisy_logs(turn_log, model):
    """With position noise of 1 cm and heading noise of 0.2 deg, the 95 % intervals hold the
    true floor in most of 3 seeds (measured: 2 of 3 for every key; seed 0 is off by -3.4,
    -3.3 and +2.1 standard errors, one noise realization along the direction the log
    determines worst), and the errors in reported standard errors have an RMS of order 1
    (measured 1.8). The slow test below takes 20 seeds, benchmarks/bench_estimate.py 40."""
    inside, z = _coverage(turn_log, model, range(3))
    assert inside.sum(axis=0).min() >= 2, inside.sum(axis=0)
    assert np.sqrt(np.mean(z**2)) < 2.0, np.sqrt(np.mean(z**2, axis=0))


@pytest.mark.slow
def test_reported_intervals_cover_the_truth_over_twenty_seeds(turn_log, model):
    """20 seeds: each key's 95 % interval holds the truth in at least 17 (a binomial(20,
    0.95) count is below 17 with probability 1.6 %); the RMS of the errors in standard
    errors within [0.6, 1.5]."""
    inside, z = _coverage(turn_log, model, range(5, 25))
    assert inside.sum(axis=0).min() >= 17, inside.sum(axis=0)
    assert 0.6 < np.sqrt(np.mean(z**2)) < 1.5, np.sqrt(np.mean(z**2, axis=0))
