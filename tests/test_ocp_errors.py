"""Failure paths of trajectory optimization: ``[ocp]`` errors, re-simulation, warm start.

``[ocp]`` errors: every key, one line naming it, exit code 2.

The README promises that a bad scenario value is reported in one line naming its key, without a
traceback, and that ``chs-ocp optimize`` then exits 2 (bad input) before any computation. The
table's keys are those of its declaration (``chs_ocp.ocp.options.OcpOptions``); the
parametrization below must cover every one of them (checked by
:func:`test_every_ocp_key_has_a_bad_value_case`), so that a key added to the declaration without
a validation test fails the suite.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.cli import EXIT_BAD_INPUT, EXIT_FAILED, main
from chs_ocp.config.declare import fields_of
from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.ocp.options import OcpOptions
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.sim.results import load_result

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
TURN = PROBLEMS / "mbc_turn_min_time.toml"
"""A turn scenario: every key of ``[ocp]`` applies to it (or is validated anyway)."""

BAD_VALUES = {
    # choices
    "problem": "circle",
    "transcription": "shooting",
    "integrator": "euler",
    "solver": "snopt",
    "hessian": "bfgs",
    "warm_start": "lqr",
    "dolly_friction": '"viscous"',
    # integers: a fraction, a negative, zero
    "intervals": "2.5",
    "degree": "-1",
    "substeps": "0",
    "max_iter": "10.5",
    "continuation_steps": "0",
    # positive numbers: negative, zero, infinite, not a number, a string
    "track_speed_max": "-1.0",
    "track_accel_max": "0",
    "lateral_tol": '"wide"',
    "heading_tol_deg": "inf",
    "speed": "-0.5",
    "distance": "0",
    "duration": "nan",
    "tol": "0",
    "complementarity": "0",
    "lookahead": "0.0",
    "s_exit": "-5.0",
    "continuation_from_width": "-10.0",
    # may be zero, not negative
    "margin": "-0.1",
    "dolly_margin": "-0.3",
    # booleans: an integer is not a boolean
    "implicit": '"yes"',
    "resimulate": "1",
    # a table of model keys
    "optimizer_overrides": "3",
}
"""One bad value (as written after ``--set ocp.<key>=``) for every key of ``[ocp]``."""


def run_optimize(capsys, scenario: Path, out: Path, *sets: str,
                 quiet: bool = True) -> tuple[int, str]:
    """``chs-ocp optimize`` with ``--set`` items: exit code and stderr."""
    args = ["optimize", str(scenario), "--out", str(out)] + (["--quiet"] if quiet else [])
    for item in sets:
        args += ["--set", item]
    code = main(args)
    return code, capsys.readouterr().err


def assert_one_line_naming(err: str, key: str) -> None:
    """One line on stderr, the ``chs-ocp: error:`` of bad input, naming ``key``; no traceback."""
    assert err.count("\n") == 1, err
    assert err.startswith("chs-ocp: error: "), err
    assert f"key '{key}'" in err, err
    assert "Traceback" not in err


def test_every_ocp_key_has_a_bad_value_case():
    """The parametrization covers exactly the keys the declaration knows."""
    assert set(BAD_VALUES) == set(fields_of(OcpOptions))


@pytest.mark.parametrize("key", sorted(BAD_VALUES))
def test_bad_ocp_value_names_its_key(key, tmp_path, capsys):
    """A bad value of ``ocp.<key>``: exit 2, one line naming ``ocp.<key>``, nothing written
    (it is rejected before the warm start or the solve)."""
    out = tmp_path / "out"
    code, err = run_optimize(capsys, TURN, out, f"ocp.{key}={BAD_VALUES[key]}")
    assert code == EXIT_BAD_INPUT
    assert_one_line_naming(err, f"ocp.{key}")
    assert not out.exists()


@pytest.mark.parametrize(("item", "key", "detail"), [
    ("ocp.bogus=1", "ocp.bogus", "unknown key"),
    # valid as a number, but not below half the dolly travel (1.5 m): rejected by the OCP
    # itself, reported under the scenario key
    ("ocp.dolly_margin=2.0", "ocp.dolly_margin", "half the dolly travel"),
    # a table, but of an unknown model key: named as the model key it is
    ('ocp.optimizer_overrides={"terrain.nope" = 1}', "terrain.nope", "unknown override key"),
    # the initial track speeds (the train's speed) above the limit: the limit's key, not the
    # OCP's internal field name u0
    ("ocp.track_speed_max=0.3", "ocp.track_speed_max", "track speed limit"),
    # the complementarity form of the dolly friction: only in the DAE form, only with dollies
    ('ocp.dolly_friction="complementarity"', "ocp.dolly_friction", "implicit = true"),
    ('ocp.dolly_friction="complementarity" --set ocp.implicit=true', "ocp.dolly_friction",
     "relaxed model with dollies"),
], ids=["unknown-key", "dolly-margin-too-large", "unknown-override", "speed-limit-below-start",
        "complementarity-explicit", "complementarity-one-mbc"])
def test_other_ocp_errors_name_their_key(item, key, detail, tmp_path, capsys):
    """Errors found after the table's own checks name the offending key too."""
    out = tmp_path / "out"
    code, err = run_optimize(capsys, TURN, out, *item.split(" --set "))
    assert code == EXIT_BAD_INPUT
    assert_one_line_naming(err, key)
    assert detail in err
    assert not out.exists()


def test_missing_problem_names_ocp_problem(tmp_path, capsys):
    """``[ocp]`` without its one required key ``problem``: named, exit 2."""
    text = (PROBLEMS / "straight_run.toml").read_text()
    text = text.replace('model = "../models/', f'model = "{ROOT}/models/')
    text = "\n".join(line for line in text.splitlines() if not line.startswith("problem ="))
    scenario = tmp_path / "no_problem.toml"
    scenario.write_text(text + "\n")
    code, err = run_optimize(capsys, scenario, tmp_path / "out")
    assert code == EXIT_BAD_INPUT
    assert_one_line_naming(err, "ocp.problem")
    assert "missing" in err


def test_resimulation_touching_a_pillar_fails_the_run(tmp_path, capsys):
    """README: the clearance is constrained at the grid nodes only, and a solution whose
    re-simulation touches a pillar fails the run (``chs-ocp optimize`` exits 1, the reason in
    the message).

    The one-MBC turn into the 6 m crosscut with no margin on 8 intervals (1.9 s apart): IPOPT
    converges with the MBC touching the inner corner at the nodes (exact clearance 0 to 1e-8;
    1e-3 m allows for the smooth clearance), the re-simulation reproduces the optimum at the
    nodes (measured 3 mm; 0.01 m) and cuts the corner between two of them (measured -0.039 m;
    the test asks for a penetration of 1 cm, four times its measured value in the former and a
    quarter in the latter).

    On the seed's formulation: on grids this coarse the relaxed model's re-simulation is off
    by 0.8-4.4 cm at the nodes (6-12 intervals; 2.4 cm on 8), as much as the corner cut, so
    the run would not tell the two apart (on the scenario's 40 intervals it is 1.8 mm).
    """
    out = tmp_path / "coarse"
    code, err = run_optimize(capsys, TURN, out, "ocp.margin=0", "ocp.intervals=8",
                             "model.formulation.name=seed")
    assert code == EXIT_FAILED
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["success"]
    assert summary["message"].startswith("Solve_Succeeded; the re-simulation fails: "
                                         "clearance to the pillars -")
    assert "the run stopped early" in err and "the re-simulation fails" in err
    check = summary["metrics"]["resimulation"]
    assert check["success"], check["message"]  # it ran to the end: the clearance failed it
    assert check["min_clearance_m"] < -0.01
    assert max(check["max_position_error_m"]) < 0.01
    scenario = load_scenario(TURN, {"model.formulation.name": "seed"})
    nodes = exact_clearances(scenario.load_model(), scenario.mine, load_result(out).x)
    assert np.min(nodes["min_clearance"]) > -1e-3


def test_unusable_warm_start_is_reported_and_recorded(tmp_path, capsys):
    """README: an unusable warm start (it stopped or touched a pillar) is reported and the
    problem is solved from a cold start, recorded as ``metadata.warm_start_used = "none"``.

    The 3-MBC crosscut turn warm-started by pure pursuit at 0.95 m/s: pure pursuit drives a
    dolly into its travel limit above 0.8 m/s (README), which stops the simulation. The cold
    start is then given one IPOPT iteration on 2 intervals (cheap; it fails, exit 1).
    """
    out = tmp_path / "cold"
    code, err = run_optimize(capsys, PROBLEMS / "crosscut_turn_min_time_10m.toml", out,
                             "ocp.warm_start=pursuit", "ocp.speed=0.95", "ocp.intervals=2",
                             "ocp.max_iter=1", quiet=False)
    assert "ocp: the pursuit warm start is not usable" in err
    assert "a cold start" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["metadata"]["warm_start_used"] == "none"
    assert summary["metadata"]["ocp"]["warm_start"] == "pursuit"
    assert code == EXIT_FAILED and "Maximum_Iterations_Exceeded" in summary["message"]
