"""The README's headline trajectory optimization in the default run: the 3-MBC crosscut turn.

`problems/crosscut_turn_min_time_10m.toml` is solved once for the module, as `chs-ocp optimize` does
it (:func:`chs_ocp.runs.ocp.run_ocp`: the closed-loop NMPC warm start, IPOPT to convergence,
the re-simulations on the nominal model and on the optimizer's), and the README's figures are
checked against it.

The scenario optimizes the model file's model with the dollies' Coulomb law as complementarity
constraints (``[ocp] dolly_friction = "complementarity"``, docs/formulation.md) and stops at
IPOPT's scaled NLP error of 1e-2 (``tol``), then re-simulates on the model file's model.

Spread of the figures (measured on a 2-core machine): with the NMPC warm start at 0.80, 0.83
and 0.85 m/s (the scenario's), IPOPT stops at 55.775, 55.515 and 55.47 s (spread 0.55 %: the
early stop of L-BFGS, whose last iterations crawl); the open-loop re-simulation over 55 s on the
model file's model is 0.109 / 0.073 / 0.065 m off in the largest MBC-centre error, 0.23 / 0.21
/ 0.29 deg in heading, 0.019 / 0.007 / 0.009 m in the dollies, and keeps 0.187 / 0.1995 /
0.200 m from the pillars. With casadi 3.8.2, numpy 2.4.6 and scipy 1.17.1 (2026-12-22) the
same scenario stops at 55.43 s after 128 iterations, its re-simulation 0.046 m off and
0.145 m from the pillars (a body passes closer between two nodes, 1.4 s apart, than at
them). The thresholds below are the README's figures (those of the scenario's warm start)
widened to cover that spread, so that a different but equivalent local optimum (another BLAS,
another machine, other package versions) passes.

Duration: about 20-35 s of IPOPT, 10-20 s of NMPC warm start and 25-55 s of re-simulations
(the larger figures on a loaded machine).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.mine.clearance import clearance_names, exact_clearances
from chs_ocp.runs.ocp import run_ocp
from chs_ocp.runs.ocp_problem import ocp_spec, optimizer_model
from chs_ocp.runs.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]

# the module fixture (up to about 2 min on a loaded 2-core machine) is paid by the first test
pytestmark = pytest.mark.timeout(600)

DOCUMENTED_FINAL_TIME = 55.47
"""README: minimum time of the 3-MBC crosscut turn [s]."""


@pytest.fixture(scope="module")
def crosscut():
    """``(scenario, spec, optimizer model, result)`` of the crosscut turn, solved once."""
    scenario = load_scenario(ROOT / "problems" / "crosscut_turn_min_time_10m.toml")
    spec = ocp_spec(scenario)
    result = run_ocp(scenario)
    return scenario, spec, optimizer_model(scenario, spec), result


def test_crosscut_turn_reaches_the_documented_minimum_time(crosscut):
    """Minimum-time 90 deg turn of the 3-MBC train into a 10 m crosscut, from the NMPC warm
    start: solved, every constraint satisfied, final time 55.47 s.

    Tolerance 1 %, the issue's: twice the spread over warm starts (0.55 %, module docstring).
    The terminal alignment and the re-simulation on the nominal model (``success``) hold too.
    """
    _, _, _, res = crosscut
    assert res.success, res.message
    assert res.metadata["warm_start_used"] == "nmpc"
    assert res.metrics["final_time_s"] == pytest.approx(DOCUMENTED_FINAL_TIME, rel=1e-2)
    # every inequality group within IPOPT's constr_viol_tol (1e-4; the scenario's tol = 1e-2
    # is on the scaled NLP error; measured: below 4e-9, the interior point keeps them)
    assert max(res.metrics["constraint_violation"].values()) < 1e-4


def test_crosscut_turn_every_body_keeps_and_uses_the_margin(crosscut):
    """Every MBC and pig keeps the 0.2 m margin from the pillar ribs at every node (exact
    clearance), and the constraint is active for each of them: the minimum-time train hugs
    the inner corner with every body in turn.

    1 mm either way: the smooth clearance of the optimizer is satisfied to IPOPT's 1e-4, and
    at the active contacts (a vertex against a rib) it equals the exact one (measured:
    every body's minimum is 0.2 m to 7e-5); 1 mm is 1/200 of the margin.
    """
    scenario, spec, model, res = crosscut
    assert spec.margin == 0.2
    clearances = exact_clearances(model, scenario.mine, res.x)
    for name in clearance_names(model):
        assert spec.margin - 1e-3 <= np.min(clearances[name]) <= spec.margin + 1e-3, name


def test_crosscut_turn_dollies_keep_their_margin(crosscut):
    """Both dollies stay within their travel and ``dolly_margin`` (0.3 m, the end-zone width)
    inside it at every node, and the margin is binding: the optimum rides each dolly on it
    (the minimum-time turn would use the end zones). The re-simulated dollies, within their
    documented error of the optimum, stay within the travel too.

    1e-6 m: the bound is a simple inequality IPOPT's interior point keeps; binding within 1 mm
    (measured: both dollies reach 0.8 m = 0.5 + 0.3 to 1.3e-5).
    """
    _, spec, model, res = crosscut
    dolly = model.params.dolly
    low, high = dolly.travel_min + spec.dolly_margin, dolly.travel_max - spec.dolly_margin
    assert spec.dolly_margin == 0.3
    for k in range(2, model.n_mbc + 1):
        e_d = res.outputs[f"e_D_{k}"]
        assert np.all((e_d >= low - 1e-6) & (e_d <= high + 1e-6)), f"e_D_{k}"
        assert min(e_d.min() - low, high - e_d.max()) < 1e-3, f"e_D_{k} margin not binding"
    error = res.metrics["resimulation"]["max_dolly_error_m"]
    assert dolly.travel_min < low - error and high + error < dolly.travel_max


def test_crosscut_turn_resimulation_within_the_documented_error(crosscut):
    """The optimal track speeds re-simulated open loop (CVODES, 55 s) reproduce the optimum.

    README: on the model file's model within 0.07 m (MBC centres), heading 0.3 deg, dollies
    0.01 m, and 0.145-0.20 m from the pillars (the margin is kept at the nodes only).
    Thresholds: these widened to the spread over warm starts and package versions (module
    docstring, rounded up): 0.15 m, 0.4 deg, 0.03 m, > 0.1 m (the NMPC's margin).
    The optimizer's model is the model file's: there is no second re-simulation.
    """
    _, _, _, res = crosscut
    assert res.success, res.message  # the re-simulations run on a solution only
    nominal = res.metrics["resimulation"]
    assert nominal["success"], nominal["message"]
    assert max(nominal["max_position_error_m"]) < 0.15  # [m]
    assert nominal["max_heading_error_deg"] < 0.4
    assert nominal["max_dolly_error_m"] < 0.03  # [m]
    assert nominal["min_clearance_m"] > 0.1  # [m]
    assert "resimulation_optimizer_model" not in res.metrics
