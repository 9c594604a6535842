"""Effective inputs of a run (``scenario.toml``, ``model.toml`` in the result directory):
reading them back gives the same scenario, the same controller model and the same plant, and
running them repeats the run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.cli import EXIT_OK, main
from chs_ocp.runs.inputs import MODEL_FILE, SCENARIO_FILE, write_inputs
from chs_ocp.runs.mpc import mpc_spec
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.sim.results import load_result

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
PROVENANCE = ("source", "sets", "model", "model_overrides")


def _tables(scenario) -> dict:
    """The scenario's tables without provenance, a plan directory (``[mpc] plan``, relative
    to the scenario file) resolved."""
    tables = {k: v for k, v in scenario.to_dict().items() if k not in PROVENANCE}
    if (tables.get("mpc") or {}).get("plan") is not None:
        tables["mpc"] = {**tables["mpc"], "plan": str(mpc_spec(scenario).plan)}
    return tables


@pytest.mark.parametrize("file", sorted(PROBLEMS.glob("*.toml")), ids=lambda p: p.stem)
@pytest.mark.parametrize("sets", [{}, {"model.terrain.mu_y": 0.35, "initial.speed": 0.2}],
                         ids=["as-shipped", "with-set"])
def test_written_inputs_read_back_as_the_same_scenario(file, sets, tmp_path):
    """Every shipped scenario, as is and with a scenario and a plant-only ``--set``: the
    written files load as the same scenario (every table), the same nominal model and the same
    plant model."""
    if "initial.speed" in sets and load_scenario(file).initial.s_head is None:
        sets = {k: v for k, v in sets.items() if k != "initial.speed"}
    original = load_scenario(file, sets)
    write_inputs(original, tmp_path)
    again = load_scenario(tmp_path / SCENARIO_FILE)
    assert (tmp_path / MODEL_FILE).is_file()
    strip = _tables(original)
    assert _tables(again) == strip
    assert _values(again.load_nominal_model()) == _values(original.load_nominal_model())
    assert _values(again.load_model()) == _values(original.load_model())
    if sets.get("model.terrain.mu_y"):
        assert again.load_model().params.terrain.mu_y == 0.35
        assert again.load_nominal_model().params.terrain.mu_y != 0.35


def _values(model) -> dict:
    """The model's parameter values (not where they were read from)."""
    return model.params.to_dict()


def test_running_the_written_scenario_repeats_the_run(tmp_path):
    """``chs-ocp run results/x/scenario.toml`` gives the same trajectory as the original run."""
    first, second = tmp_path / "first", tmp_path / "second"
    sets = ["--set", "simulate.t_final=2", "--set", "model.terrain.mu_y=0.4"]
    assert main(["run", str(PROBLEMS / "mbc_turn.toml"), "--out", str(first), "--quiet",
                 *sets]) == EXIT_OK
    assert main(["run", str(first / SCENARIO_FILE), "--out", str(second), "--quiet"]) == EXIT_OK
    a, b = load_result(first), load_result(second)
    np.testing.assert_array_equal(a.x, b.x)
    assert b.metadata["scenario"]["model_overrides"] == {"terrain.mu_y": 0.4}
