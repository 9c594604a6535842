"""The README's headline trajectory optimization in the default run: the 3-MBC crosscut turn.

`problems/crosscut_turn_min_time.toml` is solved once for the module, as `chs-ocp optimize` does
it (:func:`chs_ocp.runs.ocp.run_ocp`: the closed-loop NMPC warm start, IPOPT to convergence,
the re-simulations on the nominal model and on the optimizer's), and the README's figures are
checked against it.

The scenario optimizes on the relaxed model with a 25x softer dolly mounting (its
``optimizer_overrides``; on the model file's rail IPOPT stalls, docs/formulation.md) and
re-simulates on the model file's model.

Spread of the figures (measured on a 2-core machine): with the NMPC warm start at 0.80, 0.83,
0.84 and 0.85 m/s (the scenario's), the final time is 55.3103, 55.3226, 55.3285 and 55.3103 s
(spread 0.034 %); the open-loop re-simulation over 55 s on the model file's model (the rail
25x stiffer than the optimizer's) is 0.325 / 0.263 / 0.322 / 0.324 m off in the largest
MBC-centre error, 0.90 / 1.07 / 0.98 / 0.90 deg in heading, 0.092 / 0.122 / 0.091 / 0.092 m
in the dollies, and keeps 0.016 / 0.015 / 0.017 / 0.016 m from the pillars; on the optimizer's
model the centre error is 0.138 / 0.145 / 0.144 / 0.138 m and the clearance 0.050 / 0.038 /
0.050 / 0.050 m. The thresholds below are the README's figures (those of the scenario's warm
start) widened to cover that spread, so that a different but equivalent local optimum
(another BLAS, another machine) passes.

Duration: about 20-35 s of IPOPT, 10-20 s of NMPC warm start and 25-55 s of re-simulations
(the larger figures on a loaded machine).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.mine.clearance import clearance_names, exact_clearances
from chs_ocp.runs.ocp import ocp_spec, optimizer_model, run_ocp
from chs_ocp.runs.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]

# the module fixture (up to about 2 min on a loaded 2-core machine) is paid by the first test
pytestmark = pytest.mark.timeout(600)

DOCUMENTED_FINAL_TIME = 55.31
"""README: minimum time of the 3-MBC crosscut turn [s]."""


@pytest.fixture(scope="module")
def crosscut():
    """``(scenario, spec, optimizer model, result)`` of the crosscut turn, solved once."""
    scenario = load_scenario(ROOT / "problems" / "crosscut_turn_min_time.toml")
    spec = ocp_spec(scenario)
    result = run_ocp(scenario)
    return scenario, spec, optimizer_model(scenario, spec), result


def test_crosscut_turn_reaches_the_documented_minimum_time(crosscut):
    """Minimum-time 90 deg turn of the 3-MBC train into a 10 m crosscut, from the NMPC warm
    start: solved, every constraint satisfied, final time 55.31 s.

    Tolerance 0.2 %: six times the spread over warm starts (0.034 %, module docstring), and
    five times tighter than the issue's 1 %. The terminal alignment and the re-simulation on
    the nominal model (``success``) hold too.
    """
    _, _, _, res = crosscut
    assert res.success, res.message
    assert res.metadata["warm_start_used"] == "nmpc"
    assert res.metrics["final_time_s"] == pytest.approx(DOCUMENTED_FINAL_TIME, rel=2e-3)
    # every inequality group within IPOPT's constr_viol_tol (1e-4; the scenario's tol = 1e-3
    # is on the scaled NLP error; measured: every group 0, the interior point keeps them)
    assert max(res.metrics["constraint_violation"].values()) < 1e-4


def test_crosscut_turn_every_body_keeps_and_uses_the_margin(crosscut):
    """Every MBC and pig keeps the 0.2 m margin from the pillar ribs at every node (exact
    clearance), and the constraint is active for each of them: the minimum-time train hugs
    the inner corner with every body in turn.

    1 mm either way: the smooth clearance of the optimizer is satisfied to IPOPT's 1e-4, and
    at the active contacts (a vertex against a rib) it equals the exact one (measured:
    every body's minimum is 0.2 m to 3e-6); 1 mm is 1/200 of the margin.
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

    1e-6 m: the bound is a simple inequality IPOPT's interior point keeps (measured: inside it
    by 6e-7 and 9e-7 m); binding within 1 mm (measured: both dollies reach 0.8 m = 0.5 + 0.3
    to 1e-6).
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

    README: on the model file's model within 0.32 m (MBC centres), heading 0.9 deg, dollies
    0.09 m, and 0.016 m from the pillars; on the optimizer's model (the transcription error of
    40 intervals alone) within 0.14 m and 0.05 m from the pillars. Thresholds: these widened
    to the spread over warm starts (module docstring, rounded up): 0.4 m, 1.3 deg, 0.15 m,
    > 0.01 m; 0.2 m, > 0.02 m.
    """
    _, _, _, res = crosscut
    assert res.success, res.message  # the re-simulations run on a solution only
    nominal = res.metrics["resimulation"]
    assert nominal["success"], nominal["message"]
    assert max(nominal["max_position_error_m"]) < 0.4  # [m]
    assert nominal["max_heading_error_deg"] < 1.3
    assert nominal["max_dolly_error_m"] < 0.15  # [m]
    assert nominal["min_clearance_m"] > 0.01  # [m]
    same = res.metrics["resimulation_optimizer_model"]
    assert same["success"], same["message"]
    assert max(same["max_position_error_m"]) < 0.2  # [m]
    assert same["min_clearance_m"] > 0.02  # [m]
