"""The declared ``[ocp]`` and ``[mpc]`` tables of scenario files (``OcpOptions``, ``MpcTable``).

Every shipped table validates; a bad value is an error whose dotted key, unit and plausible
range come from the declaration; the resource limits (grid size, prediction length, control
periods) are cross-field rules naming both keys.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pydantic
import pytest

from chs_ocp.config.declare import ParameterError, problem_of, unusual_values
from chs_ocp.mpc.closedloop import NoiseSpec
from chs_ocp.mpc.options import PREDICTION_MAX, MPCOptions, MPCStructure
from chs_ocp.mpc.program import MPCWeights
from chs_ocp.mpc.table import MAX_PERIODS, MpcTable
from chs_ocp.ocp.options import MAX_GRID, OcpOptions
from chs_ocp.ocp.transcription import DirectCollocation, MultipleShooting

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
TABLES = {"ocp": OcpOptions, "mpc": MpcTable}


def shipped(name: str) -> list[tuple[str, dict[str, Any]]]:
    """``(file name, table)`` of every shipped scenario with a ``[name]`` table."""
    found = []
    for path in sorted(PROBLEMS.glob("*.toml")):
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        if name in data:
            found.append((path.name, data[name]))
    return found


def validate(name: str, table: dict[str, Any]) -> Any:
    return pydantic.TypeAdapter(TABLES[name]).validate_python(table)


def problem(name: str, table: dict[str, Any]):
    """The :class:`chs_ocp.config.declare.Problem` of an invalid table (keys prefixed)."""
    with pytest.raises(pydantic.ValidationError) as info:
        validate(name, table)
    return problem_of(info.value, TABLES[name], name)


@pytest.mark.parametrize(("name", "file"), [(n, f) for n in TABLES for f, _ in shipped(n)])
def test_every_shipped_table_validates(name, file):
    table = dict(shipped(name))[file]
    value = validate(name, table)
    assert list(unusual_values(value)) == []  # the shipped values are the usual ones
    json.dumps(dataclasses.asdict(value))  # the metadata of a result is JSON


def test_the_shipped_files_have_both_tables():
    assert shipped("ocp") and shipped("mpc")


OCP = {"problem": "turn"}
MPC = {"t_final": 30.0}


@pytest.mark.parametrize(("name", "change", "key", "words"), [
    # out of the plausible range: the range and the unit are quoted
    ("ocp", {"duration": 1e300}, "ocp.duration", ["[s]", "plausible range (0, 3600]"]),
    ("ocp", {"intervals": 10_000_000}, "ocp.intervals", ["plausible range [1, 2000]"]),
    ("ocp", {"degree": 12}, "ocp.degree", ["plausible range [1, 9]"]),
    ("ocp", {"max_iter": 0}, "ocp.max_iter", ["plausible range [1, 100000]"]),
    ("ocp", {"margin": -0.1}, "ocp.margin", ["must be >= 0 [m]", "plausible range [0, 5]"]),
    ("ocp", {"dolly_margin": -0.3}, "ocp.dolly_margin", ["[m]", "plausible range [0, 10]"]),
    ("ocp", {"s_exit": -5.0}, "ocp.s_exit", ["must be > 0 [m]"]),
    ("ocp", {"speed": 100.0}, "ocp.speed", ["[m/s]", "plausible range (0, 5]"]),
    ("ocp", {"distance": 1e300}, "ocp.distance", ["[m]", "plausible range"]),
    ("ocp", {"heading_tol_deg": math.inf}, "ocp.heading_tol_deg", ["finite [deg]"]),
    ("mpc", {"t_final": 1e300}, "mpc.t_final", ["[s]", "plausible range (0, 3600]"]),
    ("mpc", {"period": 1e-7}, "mpc.period", ["[s]", "plausible range [0.01, 10]"]),
    ("mpc", {"horizon": 10_000}, "mpc.horizon", ["plausible range [1, 500]"]),
    ("mpc", {"speed": 100.0}, "mpc.speed", ["[m/s]", "plausible range (0, 5]"]),
    ("mpc", {"margin": -0.1}, "mpc.margin", ["[m]", "plausible range [0, 5]"]),
    ("mpc", {"dolly_margin": -1.0}, "mpc.dolly_margin", ["[m]"]),
    ("mpc", {"design_radius": 1e300}, "mpc.design_radius", ["[m]", "plausible range"]),
    ("mpc", {"initial_offset": 1e300}, "mpc.initial_offset", ["[m]", "plausible range"]),
    ("mpc", {"weights": {"lateral": -1.0}}, "mpc.weights.lateral", ["[1/m^2]"]),
    ("mpc", {"noise": {"position": -1.0}}, "mpc.noise.position", ["[m]", "[0, 10]"]),
    ("mpc", {"noise": {"seed": -1}}, "mpc.noise.seed", ["must be >= 0"]),
    # wrong types: a string where a number goes, a fraction for an integer, 1 for true
    ("ocp", {"speed": "fast"}, "ocp.speed", ["must be a number [m/s]", "'fast'"]),
    ("ocp", {"intervals": 2.5}, "ocp.intervals", ["must be an integer"]),
    ("ocp", {"resimulate": 1}, "ocp.resimulate", ["true or false"]),
    ("ocp", {"optimizer_overrides": 3}, "ocp.optimizer_overrides", ["must be a table"]),
    ("mpc", {"t_final": "long"}, "mpc.t_final", ["must be a number [s]"]),
    ("mpc", {"horizon": 2.5}, "mpc.horizon", ["must be an integer"]),
    ("mpc", {"rti": 1}, "mpc.rti", ["true or false"]),
    ("mpc", {"weights": {"lateral": "big"}}, "mpc.weights.lateral", ["must be a number"]),
    ("mpc", {"noise": 0.1}, "mpc.noise", ["must be a table"]),
    # choices
    ("ocp", {"problem": "circle"}, "ocp.problem", ["must be one of", "'straight_run'"]),
    ("ocp", {"hessian": "bfgs"}, "ocp.hessian", ["'limited-memory'"]),
    ("mpc", {"structure": "hierarchical"}, "mpc.structure", ["'decentralized'"]),
    ("mpc", {"qp_solver": "gurobi"}, "mpc.qp_solver", ["'qpoases'"]),
    # unknown keys, at the top and in a sub-table
    ("ocp", {"bogus": 1}, "ocp.bogus", ["unknown key"]),
    ("mpc", {"horizn": 10}, "mpc.horizn", ["unknown key"]),
    ("mpc", {"weights": {"lateal": 1.0}}, "mpc.weights.lateal", ["unknown key"]),
])
def test_a_bad_value_names_its_key_unit_and_range(name, change, key, words):
    found = problem(name, {**{"ocp": OCP, "mpc": MPC}[name], **change})
    assert found.keys[0] == key
    for word in words:
        assert word in found.detail, found.detail


@pytest.mark.parametrize(("name", "table", "key"), [
    ("ocp", {}, "ocp.problem"),
    ("mpc", {"period": 0.2}, "mpc.t_final"),
])
def test_the_required_keys(name, table, key):
    found = problem(name, table)
    assert found.keys == (key,)
    assert found.detail.startswith("missing required key")


@pytest.mark.parametrize(("table", "keys"), [
    ({"intervals": 2000, "degree": 9}, ("ocp.intervals", "ocp.degree")),
    ({"transcription": "multiple_shooting", "intervals": 1000, "substeps": 20},
     ("ocp.intervals", "ocp.substeps")),
])
def test_the_grid_size_is_limited(table, keys):
    found = problem("ocp", {**OCP, **table})
    assert found.keys == keys
    assert f"> {MAX_GRID}" in found.detail


def test_a_grid_within_the_limit_is_accepted():
    """The limit counts what the transcription builds: the degree does not count for
    multiple shooting, nor the substeps for collocation."""
    collocation = validate("ocp", {**OCP, "intervals": 2000, "substeps": 1000})
    assert collocation.intervals * collocation.degree <= MAX_GRID
    assert isinstance(collocation.transcription_method(), DirectCollocation)
    shooting = validate("ocp", {**OCP, "transcription": "multiple_shooting", "intervals": 500,
                                "substeps": 20, "degree": 9})
    method = shooting.transcription_method()
    assert isinstance(method, MultipleShooting)
    assert (method.intervals, method.substeps) == (500, 20)


def test_the_mpc_limits_of_time():
    """The prediction ``horizon * period`` and the number of control periods of the run."""
    found = problem("mpc", {**MPC, "horizon": 500, "period": 1.0})
    assert found.keys == ("mpc.horizon", "mpc.period")
    assert f"> {PREDICTION_MAX:g} s" in found.detail
    found = problem("mpc", {"t_final": 3600.0, "period": 0.1})
    assert found.keys == ("mpc.t_final", "mpc.period")
    assert f"> {MAX_PERIODS}" in found.detail


def test_optimizer_overrides_nested_or_quoted():
    quoted = validate("ocp", {**OCP, "optimizer_overrides": {"smoothing.dolly_velocity": 0.1,
                                                             "terrain.mu_y": 0.5}})
    nested = validate("ocp", {**OCP, "optimizer_overrides": {
        "smoothing": {"dolly_velocity": 0.1}, "terrain": {"mu_y": 0.5}}})
    assert quoted.optimizer_overrides == nested.optimizer_overrides == {
        "smoothing.dolly_velocity": 0.1, "terrain.mu_y": 0.5}


def test_the_defaults_of_the_ocp_table():
    options = validate("ocp", {"problem": "straight_run"})
    assert (options.transcription, options.intervals, options.degree) == ("collocation", 60, 3)
    assert options.s_exit is None and options.optimizer_overrides == {}
    assert options.resimulate and not options.implicit


def test_the_mpc_table_is_the_options_and_the_run():
    table = validate("mpc", {**MPC, "period": 0.1, "rti": True, "structure": "decentralized",
                             "weights": {"lateral": 2.0}, "noise": {"seed": 3},
                             "initial_offset": 0.3})
    options = table.options()
    assert type(options) is MPCOptions
    assert options.solver == "sqp"  # the real-time iteration is an SQP step
    assert options.structure is MPCStructure.DECENTRALIZED
    assert options.period == 0.1 and options.weights == MPCWeights(lateral=2.0)
    assert table.noise == NoiseSpec(seed=3)
    assert (table.t_final, table.initial_offset, table.initial_heading_deg) == (30.0, 0.3, 0.0)


def test_options_built_in_code_name_class_and_field():
    """Code that builds the options gets a ValueError naming ``Class.field``."""
    for build, name in ((lambda: MPCOptions(period=1e300), "MPCOptions.period"),
                        (lambda: MPCOptions(speed=-1.0), "MPCOptions.speed"),
                        (lambda: MPCOptions(n_planes=0), "MPCOptions.n_planes"),
                        (lambda: MPCWeights(terminal=math.nan), "MPCWeights.terminal"),
                        (lambda: NoiseSpec(velocity=-0.1), "NoiseSpec.velocity"),
                        (lambda: OcpOptions(problem="turn", lookahead=0.0),
                         "OcpOptions.lookahead")):
        with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
            build()
    assert MPCOptions(rti=True).solver == "sqp"


def test_unusual_values_are_listed():
    table = validate("mpc", {**MPC, "speed": 3.0})
    assert [key for key, _ in unusual_values(table)] == ["speed"]


@pytest.mark.parametrize("name", sorted(TABLES))
def test_the_tables_have_a_json_schema(name):
    schema = pydantic.TypeAdapter(TABLES[name]).json_schema()
    assert schema["additionalProperties"] is False
    required = {"ocp": ["problem"], "mpc": ["t_final"]}[name]
    assert schema["required"] == required
