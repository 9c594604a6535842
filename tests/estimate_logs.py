"""Simulated logs of one MBC on a known floor, shared by the estimation tests
(tests/test_estimate.py, tests/test_estimate_coverage.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chs_ocp.estimate.log import RunLog, log_from_result
from chs_ocp.physics.model import load_model
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
ONE = ROOT / "models" / "mbc_coal_dust.toml"
THREE = ROOT / "models" / "chs_3mbc.toml"
TRUE = {"terrain.mu_y": 0.62, "terrain.friction_angle_deg": 26.0,
        "terrain.shear_modulus": 0.03}
KEYS = tuple(TRUE)


def commands(t: np.ndarray, straight: bool) -> np.ndarray:
    """Track speeds: start, then (unless straight) a left and a right turn."""
    u = np.full((t.size, 2), 0.6)
    if not straight:
        u[(t >= 3) & (t < 8)] = [0.8, 0.35]
        u[t >= 8] = [0.35, 0.75]
    return u


def simulated_log(straight: bool = False, t_final: float = 12.0) -> RunLog:
    plant = load_model(ONE, TRUE)
    dt = 0.1
    t = np.arange(round(t_final / dt)) * dt
    accurate = SimOptions(reltol=1e-12, abstol=1e-12)  # the log's error below the fit's
    result = simulate(plant, plant.initial_state(), commands(t, straight), t_final, dt=dt,
                      options=accurate)
    assert result.success
    return log_from_result(result)


def noisy(log: RunLog, seed: int, sigma_position: float, sigma_heading: float) -> RunLog:
    rng = np.random.default_rng(seed)
    poses = log.poses.copy()
    for j in range(log.n_mbc):
        poses[:, 3 * j : 3 * j + 2] += sigma_position * rng.standard_normal((log.t.size, 2))
        poses[:, 3 * j + 2] += sigma_heading * rng.standard_normal(log.t.size)
    return RunLog(log.t, log.u, poses, source=f"{log.source} (noise seed {seed})")
