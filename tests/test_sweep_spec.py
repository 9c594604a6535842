"""The cases of a sweep (chs_ocp.runs.sweep_table, chs_ocp.sweep.cases): axes, draws, seeds, keys,
and the one-line errors of bad sweep input. No run here (tests/test_sweep.py runs them)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from chs_ocp.cli import main, parse_set
from chs_ocp.config.errors import InputFileError
from chs_ocp.runs.scenario import ScenarioError, load_scenario
from chs_ocp.runs.sweep_table import (
    Distribution,
    GridAxis,
    SweepError,
    SweepSpec,
    SweepSpecError,
    SweepTable,
    is_sweep_file,
    load_sweep_file,
    parse_distribution,
    parse_grid,
    parse_values,
)
from chs_ocp.sweep.cases import prepare_cases, toml_literal
from chs_ocp.sweep.execute import flat_metrics
from chs_ocp.sweep.table import SweepResult

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
SIMULATE = PROBLEMS / "open_loop_turn.toml"
NMPC = PROBLEMS / "crosscut_turn_10m.toml"


def test_grid_includes_both_ends_and_the_product_runs_grid_first():
    assert GridAxis(start=0.4, stop=0.8, n=5).values() == [0.4, 0.5, 0.6, 0.7, 0.8]
    assert GridAxis(start=2.0, stop=9.0, n=1).values() == [2.0]
    spec = SweepSpec.build(grid=["model.terrain.mu_y=0.4:0.6:2"],
                           values=["mpc.prediction=kinematic,dynamic"])
    assert spec.count == 4
    assert [c.values for c in spec.cases()] == [
        {"model.terrain.mu_y": 0.4, "mpc.prediction": "kinematic"},
        {"model.terrain.mu_y": 0.4, "mpc.prediction": "dynamic"},
        {"model.terrain.mu_y": 0.6, "mpc.prediction": "kinematic"},
        {"model.terrain.mu_y": 0.6, "mpc.prediction": "dynamic"}]
    assert [c.index for c in spec.cases()] == [0, 1, 2, 3]


def test_values_are_toml_or_plain_strings():
    assert parse_values("a.b=1, 2.5, 'x'") == ("a.b", [1, 2.5, "x"])
    assert parse_values("mpc.prediction=kinematic,dynamic")[1] == ["kinematic", "dynamic"]
    assert parse_values("initial.xy=[1, 2], [3, 4]")[1] == [[1, 2], [3, 4]]
    for value in (0.1 + 0.2, "kinematic", [1, 2.5], True, 3):  # read back as --set reads
        assert parse_set(f"k={toml_literal(value)}") == ("k", value)


def test_the_command_line_replaces_the_files_entry_of_a_key():
    table = load_scenario(SIMULATE, {"sweep.values": {"simulate.t_final": [1.0, 2.0]},
                                     "sweep.seed": 7}).sweep
    spec = SweepSpec.build(table, values=["simulate.t_final=5.0"])
    assert spec.axes == (("simulate.t_final", (5.0,)),)
    assert spec.seed == 7
    assert SweepSpec.build(table, seed=3).seed == 3


def test_draws_are_reproducible_and_each_key_has_its_own_stream():
    one = SweepSpec.build(sample=["model.terrain.mu_y=uniform(0.4, 0.8)"], samples=50, seed=1)
    two = SweepSpec.build(sample=["model.terrain.mu_y=uniform(0.4, 0.8)",
                                  "initial.speed=normal(0.5, 0.1)"], samples=50, seed=1)
    mu = [c.values["model.terrain.mu_y"] for c in one.cases()]
    assert mu == [c.values["model.terrain.mu_y"] for c in one.cases()]
    assert mu == [c.values["model.terrain.mu_y"] for c in two.cases()]  # a new key: same draws
    other = SweepSpec.build(sample=["model.terrain.mu_y=uniform(0.4, 0.8)"], samples=50, seed=2)
    assert mu != [c.values["model.terrain.mu_y"] for c in other.cases()]


def test_every_grid_point_sees_the_same_draws_and_seeds():
    spec = SweepSpec.build(values=["mpc.prediction=kinematic,dynamic"],
                           sample=["model.terrain.mu_y=uniform(0.4, 0.8)"], samples=3)
    cases = spec.cases()
    kinematic, dynamic = cases[:3], cases[3:]
    assert [c.values["model.terrain.mu_y"] for c in kinematic] == \
        [c.values["model.terrain.mu_y"] for c in dynamic]
    assert [c.seed for c in kinematic] == [c.seed for c in dynamic]
    assert len({c.seed for c in kinematic}) == 3
    assert [c.sample for c in cases] == [0, 1, 2, 0, 1, 2]


@pytest.mark.parametrize(("text", "reference"), [
    ("uniform(0.4, 0.8)", stats.uniform(0.4, 0.4)),
    ("loguniform(0.01, 1.0)", stats.loguniform(0.01, 1.0)),
    ("normal(30, 2)", stats.norm(30, 2)),
    ("truncnormal(30, 4, 27, 33)", stats.truncnorm(-0.75, 0.75, loc=30, scale=4)),
])
def test_draws_follow_their_distribution(text, reference):
    """Kolmogorov-Smirnov against scipy's distribution of the same parameters (2000 draws)."""
    draws = parse_distribution(text).draw(np.random.default_rng(5), 2000)
    assert stats.kstest(draws, reference.cdf).pvalue > 1e-3
    assert reference.support()[0] <= min(draws) and max(draws) <= reference.support()[1]


def test_choice_draws_every_value():
    draws = parse_distribution("choice('kinematic', dynamic)").draw(
        np.random.default_rng(0), 200)
    assert set(draws) == {"kinematic", "dynamic"}
    assert 60 < draws.count("dynamic") < 140


@pytest.mark.parametrize(("build", "words"), [
    (lambda: parse_grid("model.terrain.mu_y=0.4:0.8:0"), ["mu_y", "n", ">= 1"]),
    (lambda: parse_grid("model.terrain.mu_y=0.4:0.8"), ["start:stop:n"]),
    (lambda: parse_grid("model.terrain.mu_y=0.4:0.8:2.5"), ["mu_y", "n"]),
    (lambda: parse_distribution("gauss(1, 2)", "model.terrain.mu_y"),
     ["mu_y", "unknown distribution 'gauss'", "uniform"]),
    (lambda: parse_distribution("uniform(0.8, 0.4)", "k.x"), ["low < high"]),
    (lambda: parse_distribution("normal(1)", "k.x"), ["normal(mean, std)"]),
    (lambda: parse_distribution("loguniform(0, 1)", "k.x"), ["low > 0"]),
    (lambda: Distribution("choice", ()), ["at least one"]),
    (lambda: SweepSpec.build(values=["a.b=1", "a.b=2"]), ["'a.b'", "twice"]),
    (lambda: SweepSpec.build(sample=["a.b=uniform(0, 1)"]), ["--samples"]),
    (lambda: SweepSpec.build(), ["nothing to sweep"]),
    (lambda: SweepSpec.build(values=["3x=1"]), ["'3x'", "dotted"]),
])
def test_bad_sweep_input_is_one_line_naming_the_key(build, words):
    with pytest.raises(SweepSpecError) as err:
        build()
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message


def test_a_bad_sweep_table_names_its_key():
    with pytest.raises(ScenarioError, match=r"sweep\.grid\.model\.terrain\.mu_y\.n.*>= 1"):
        load_scenario(SIMULATE, {"sweep.grid": {"model.terrain.mu_y":
                                                {"start": 0.4, "stop": 0.8, "n": 0}}})
    with pytest.raises(ScenarioError, match=r"sweep\.samples.*required with"):
        load_scenario(SIMULATE, {"sweep.sample": {"model.terrain.mu_y": "uniform(0.4, 0.8)"}})
    with pytest.raises(ScenarioError, match="unknown distribution 'beta'"):
        load_scenario(SIMULATE, {"sweep.sample": {"k.x": "beta(1, 2)"}, "sweep.samples": 2})


def test_keys_the_scenario_does_not_have_are_refused_before_anything_runs(tmp_path):
    def prepare(item):
        return prepare_cases(SIMULATE, SweepSpec.build(values=[item]), tmp_path)

    with pytest.raises(SweepError, match=r"'ocp\.intervals'.*no \[ocp\] table"):
        prepare("ocp.intervals=10,20")
    with pytest.raises(ScenarioError, match=r"'simulate\.t_fnal'.*unknown.*sweep case 0"):
        prepare("simulate.t_fnal=1.0,2.0")
    with pytest.raises(InputFileError, match=r"terrain\.mu_q"):
        prepare("model.terrain.mu_q=0.4,0.5")
    with pytest.raises(InputFileError, match=r"terrain\.mu_y.*sweep case 1"):
        prepare("model.terrain.mu_y=0.5,-1.0")
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("argv", [
    ["--grid", "model.terrain.mu_y=0.4:0.8:0"],
    ["--sample", "model.terrain.mu_y=weibull(2)", "--samples", "3"],
    ["--values", "simulate.t_fnal=1,2"],
    ["--values", "simulate.t_final=1,2", "--workers", "0"],
])
def test_bad_sweep_options_exit_2_with_one_line(argv, tmp_path, capsys):
    code = main(["sweep", str(SIMULATE), "--out", str(tmp_path / "s"), "--quiet", *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("chs-ocp: error:") and "\n" not in err
    assert not (tmp_path / "s").exists()


def test_case_keys_follow_the_effective_inputs(tmp_path):
    spec = SweepSpec.build(values=["model.terrain.mu_y=0.4,0.6"])
    first = prepare_cases(SIMULATE, spec, tmp_path)
    again = prepare_cases(SIMULATE, spec, tmp_path)
    assert [t.key for t in first] == [t.key for t in again]
    assert first[0].key != first[1].key
    assert all(Path(t.directory) == tmp_path.resolve() / "cases" / t.key for t in first)
    # the same case written another way has the same key: the default value made explicit
    default = load_scenario(SIMULATE).simulate.dt
    explicit = prepare_cases(SIMULATE, spec, tmp_path, sets={"simulate.dt": default})
    assert [t.key for t in explicit] == [t.key for t in first]
    # the model file's contents are part of the key
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "problems").mkdir()
    shutil.copytree(PROBLEMS.parent / "models", copy / "models")
    shutil.copy(SIMULATE, copy / "problems" / SIMULATE.name)
    copied = prepare_cases(copy / "problems" / SIMULATE.name, spec, tmp_path)
    assert [t.key for t in copied] == [t.key for t in first]
    model = next((copy / "models").glob("chs_3mbc.toml"))
    model.write_text(model.read_text() + "\n# a comment changes the file\n")
    changed = prepare_cases(copy / "problems" / SIMULATE.name, spec, tmp_path)
    assert [t.key for t in changed] != [t.key for t in first]


def test_an_nmpc_case_gets_its_seed_as_the_noise_seed(tmp_path):
    spec = SweepSpec.build(sample=["model.terrain.mu_y=uniform(0.45, 0.55)"], samples=2,
                           seed=11)
    tasks = prepare_cases(NMPC, spec, tmp_path)
    for task in tasks:
        assert f"seed = {task.case.seed}" in task.scenario_toml
    assert tasks[0].case.seed != tasks[1].case.seed


def test_flat_metrics_keeps_scalars_and_flattens_one_level():
    flat = flat_metrics({"min_clearance_m": 0.3, "solve_time_s": {"median": 0.01, "max": 0.05},
                         "rms_lateral_offset_m": [0.1, 0.3, 0.2], "route_completed": True,
                         "limits": {"track": {"time_s": 1.0}}, "halted": None,
                         "bad": float("nan")})
    assert flat == {"min_clearance_m": 0.3, "solve_time_s.median": 0.01,
                    "solve_time_s.max": 0.05, "rms_lateral_offset_m.min": 0.1,
                    "rms_lateral_offset_m.max": 0.3, "route_completed": True, "halted": None,
                    "bad": None}


def _sweep_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'name = "s"\nscenario = "{SIMULATE.as_posix()}"\n{text}')
    return path


def test_a_sweep_file_names_its_scenario_and_the_overrides_of_every_case(tmp_path):
    path = _sweep_file(tmp_path, '[set]\n"simulate.t_final" = 1.5\n'
                                 '[sweep.grid]\n"model.terrain.mu_y" = {start = 0.4, stop = 0.6, '
                                 'n = 2}\n[sweep.link]\n"model.terrain.mu_x" = '
                                 '"model.terrain.mu_y"\n')
    assert is_sweep_file(path) and not is_sweep_file(SIMULATE)
    table, scenario = load_sweep_file(path)
    assert scenario == SIMULATE
    spec = SweepSpec.build(table.sweep)
    tasks = prepare_cases(scenario, spec, tmp_path, sets=table.set)
    assert [t.case.values for t in tasks] == [
        {"model.terrain.mu_y": 0.4, "model.terrain.mu_x": 0.4},
        {"model.terrain.mu_y": 0.6, "model.terrain.mu_x": 0.6}]
    for task, mu in zip(tasks, (0.4, 0.6), strict=True):
        assert "t_final = 1.5" in task.scenario_toml
        # model keys of a sweep are the plant's (a controller keeps the model file's)
        assert f'"terrain.mu_x" = {mu}' in task.scenario_toml
        assert f'"terrain.mu_y" = {mu}' in task.scenario_toml


@pytest.mark.parametrize(("text", "words"), [
    ('[sweep.values]\n"simulate.t_final" = []\n', ["sweep.values", "no values"]),
    ('[sweep]\nsamples = 0\n', ["sweep.samples", ">= 1"]),
    ('[sweep.link]\n"a.b" = "3c"\n', ["'3c'", "dotted"]),
    ('[sweeps]\n', ["sweeps", "unknown"]),
])
def test_a_bad_sweep_file_names_the_file_and_key(tmp_path, text, words):
    path = _sweep_file(tmp_path, text)
    with pytest.raises(SweepError) as err:
        load_sweep_file(path)
    message = str(err.value)
    assert message.startswith(str(path)) and "\n" not in message
    for word in words:
        assert word in message


def test_a_sweep_file_whose_scenario_is_missing_is_refused(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('name = "s"\nscenario = "nowhere.toml"\n[sweep]\n')
    with pytest.raises(SweepError, match=r"key 'scenario'.*not found.*nowhere\.toml"):
        load_sweep_file(path)
    assert main(["sweep", str(path), "--quiet", "--values", "simulate.t_final=1"]) == 2


def test_a_link_to_a_key_that_is_not_swept_is_refused():
    with pytest.raises(SweepSpecError, match=r"linked to 'mine\.width', which is not swept"):
        SweepSpec.build(grid=["mine.entry_width=5.5:8:2"],
                        link=["mine.crosscut_width=mine.width"])


def test_listed_cases_are_an_axis_of_their_own():
    table = SweepTable.model_validate({
        "values": {"mpc.compile": ["none", "jit"]},
        "cases": [{"mpc.structure": "centralized"},
                  {"mpc.structure": "centralized", "mpc.rti": True}]})
    spec = SweepSpec.build(table)
    assert spec.count == 4
    assert spec.keys == ["mpc.compile", "mpc.structure", "mpc.rti"]
    assert [c.values for c in spec.cases()][:2] == [
        {"mpc.compile": "none", "mpc.structure": "centralized"},
        {"mpc.compile": "none", "mpc.structure": "centralized", "mpc.rti": True}]
    with pytest.raises(SweepSpecError, match=r"'mpc\.compile'.*twice"):
        SweepSpec(axes=(("mpc.compile", ("none",)),), listed=({"mpc.compile": "jit"},))
    with pytest.raises(ValueError, match="case 1 has no keys"):
        SweepTable.model_validate({"cases": [{}]})


def test_failure_rates_are_clopper_pearson_intervals(tmp_path):
    """Against the beta quantiles of the exact interval (independent of scipy's binomtest)."""
    cases = [{"index": i, "key": f"k{i}", "sample": i % 6, "seed": 0,
              "values": {"mpc.prediction": "kinematic" if i < 6 else "dynamic",
                         "model.terrain.mu_y": 0.4 + 0.01 * (i % 6)}} for i in range(12)]
    failed = {0, 3, 4, 7}
    records = {i: {"status": "stopped" if i in failed else "completed",
                   "success": i not in failed, "message": "", "metrics": {}}
               for i in range(11)}  # case 11 did not run
    result = SweepResult(tmp_path, cases, records, axes=["mpc.prediction"],
                         sampled=["model.terrain.mu_y"])
    rates = {r["group"]: r for r in result.failure_rates()}
    assert set(rates) == {"all", "mpc.prediction=kinematic", "mpc.prediction=dynamic"}
    for group, k, n in (("all", 4, 11), ("mpc.prediction=kinematic", 3, 6),
                        ("mpc.prediction=dynamic", 1, 5)):
        rate = rates[group]
        assert (rate["failed"], rate["cases"]) == (k, n)
        assert rate["ci_low"] == pytest.approx(stats.beta.ppf(0.025, k, n - k + 1))
        assert rate["ci_high"] == pytest.approx(stats.beta.ppf(0.975, k + 1, n - k))
    assert result.counts() == {"stopped": 4, "completed": 7, "not_run": 1}
