"""The NMPC that adapts to the floor (issue 16, item 3): the kinematic coefficients are the
program's parameters, so coefficients identified at an estimated floor are predicted with at
once, exactly as by a program built with them, without building anything; beside the
moving-horizon estimator, on a floor it was not given, the adaptive controller tracks the
turn better than the fixed one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.estimate.horizon import HorizonOptions, MovingHorizonEstimator
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.mine.path import place_train
from chs_ocp.mpc.closedloop import NoiseSpec, run_nmpc
from chs_ocp.mpc.controller import NMPC, MPCOptions
from chs_ocp.mpc.kinematic_model import identify_kinematics
from chs_ocp.physics.model import load_model

ONE = load_model(Path(__file__).resolve().parents[1] / "models" / "mbc_coal_dust.toml")
KEYS = ("terrain.mu_y", "terrain.friction_angle_deg", "terrain.shear_modulus")
FLOOR = {"terrain.mu_y": 0.62, "terrain.friction_angle_deg": 26.0,
         "terrain.shear_modulus": 0.03}
"""A floor with more turning resistance and less thrust than the file's (0.5, 30, 0.025)."""
LAYOUT = MineLayout(entry_width=6.0, crosscut_width=6.0)
PATH = path_entry_to_crosscut(LAYOUT, 1, 2, radius=6.0, exit=10.0)
OPTIONS = MPCOptions(design_radius=6.0)


def test_new_coefficients_predict_as_a_program_built_with_them():
    """In the turn, the controller given the coefficients identified at another floor plans
    what a controller built with them plans, with the same solver object; reset brings the
    file floor's back."""
    other = identify_kinematics(ONE.with_terrain(FLOOR), 0.5, 6.0)
    built = NMPC(ONE, PATH, LAYOUT, OPTIONS, kinematics=other)
    adapted = NMPC(ONE, PATH, LAYOUT, OPTIONS, adaptive=True)
    solver = adapted._agents[0].layout.solver
    x = place_train(ONE, PATH, 42.0, 0.5)  # two metres into the turn
    file_u = adapted.step(0.0, x)
    adapted.reset()
    adapted.update_kinematics(other)
    assert adapted._agents[0].layout.solver is solver
    np.testing.assert_allclose(adapted.step(0.0, x), built.step(0.0, x), atol=1e-7)
    assert not np.allclose(adapted.step(0.0, x), file_u, atol=1e-3)
    adapted.reset()
    np.testing.assert_allclose(adapted.kinematics.coefficients(),
                               identify_kinematics(ONE, 0.5, 6.0).coefficients(), rtol=1e-9)
    np.testing.assert_allclose(adapted.step(0.0, x), file_u, atol=1e-7)
    with pytest.raises(ValueError, match="adaptive=False"):
        built.update_kinematics(identify_kinematics(ONE, 0.5, 6.0))


@pytest.fixture(scope="module")
def fixed_and_adaptive():
    plant = ONE.with_terrain(FLOOR)
    runs = {}
    for adapt in (False, True):
        estimator = MovingHorizonEstimator(
            ONE, HorizonOptions(keys=KEYS, window=4.0, adapt=adapt, guard=False), 0.2)
        runs[adapt] = run_nmpc(plant, NMPC(ONE, PATH, LAYOUT, OPTIONS, adaptive=adapt),
                               place_train(plant, PATH, 30.0, 0.5), 50.0, LAYOUT,
                               NoiseSpec(position=0.01, heading_deg=0.1, seed=2),
                               estimator=estimator)
    return runs


def _rms_lateral(res) -> float:
    ey = res.outputs["ey_1"][res.t > 5.0]
    return float(np.sqrt(np.mean(ey**2)))


def test_the_adaptive_nmpc_tracks_a_floor_it_was_not_given_better(fixed_and_adaptive):
    """One MBC through a 6 m turn on a floor it was not given (4 s windows): the adaptive
    controller takes the kinematics identified at every estimate (a larger effective tread:
    the floor resists turning more; the floor is near Wong's limit, about 0.65 for mu_y, so
    they move much with the estimate) and its RMS lateral offset is below 0.7 of the fixed
    one's (measured: 14.8 against 32.4 mm), both clear of the pillars."""
    fixed, adaptive = fixed_and_adaptive[False], fixed_and_adaptive[True]
    assert "adaptation" not in fixed.metrics
    adaptation = adaptive.metrics["adaptation"]
    # an estimate with no steady 6 m turn keeps the coefficients (measured: one of 12)
    assert adaptation["updates"] >= 8 and len(adaptation["kept"]) <= 2
    assert all("cannot hold this turn" in k["error"] for k in adaptation["kept"])
    file_kin = identify_kinematics(ONE, 0.5, 6.0)
    assert adaptation["last"]["chi"][0] > 1.3 * file_kin.chi[0]
    assert adaptive.metadata["controller"]["kinematics"]["chi"] == adaptation["last"]["chi"]
    assert _rms_lateral(adaptive) < 0.7 * _rms_lateral(fixed)
    assert min(fixed.metrics["min_clearance_m"], adaptive.metrics["min_clearance_m"]) > 0.1
