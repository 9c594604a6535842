"""Tests of chs_ocp.runs.scenario: shipped scenarios, validation errors, --set overrides,
schedule."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.runs.scenario import RunKind, ScenarioError, load_scenario
from chs_ocp.runs.simulate import run_simulation
from chs_ocp.sim.simulate import Method, time_grid

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "problems").glob("*.toml"))
MODEL_1 = (ROOT / "models" / "mbc_coal_dust.toml").as_posix()

GOOD = f"""
name = "tiny"
model = "{MODEL_1}"
run = "simulate"
[simulate]
t_final = 2.0
[[controls]]
t = 0.0
VtR = [0.0]
VtL = [0.0]
[[controls]]
t = 1.0
VtR = [1.0]
VtL = [0.5]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load_and_fit_their_models(path):
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    model = scenario.load_model()
    model.initial_state()  # the placement is possible
    assert scenario.initial.state(model, scenario.path).shape == (model.nx,)
    if scenario.run is RunKind.LINEARIZE:
        assert scenario.linearize is not None and scenario.linearize.speed > 0
        return
    if scenario.run is RunKind.OCP:
        from chs_ocp.runs.ocp_problem import ocp_spec

        assert ocp_spec(scenario).problem in ("turn", "straight_run", "tracking")
        return
    if scenario.run is RunKind.MPC:
        from chs_ocp.runs.mpc import mpc_spec

        assert mpc_spec(scenario).t_final > 0
        return
    if scenario.run is RunKind.FEASIBILITY:
        assert scenario.mine is not None and scenario.feasibility is not None
        assert scenario.feasibility.crosscut <= scenario.mine.n_crosscuts
        return
    assert scenario.run is RunKind.SIMULATE
    sim = scenario.simulate
    u = scenario.controls_array(sim.dt, sim.t_final, model.nu)
    assert u.shape == (time_grid(sim.t_final, sim.dt).size - 1, model.nu)
    assert np.all(np.isfinite(u))


def test_good_scenario_defaults(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    assert s.simulate.dt == 0.05 and s.simulate.method is None
    assert (s.initial.x, s.initial.y, s.initial.theta_deg, s.initial.speed) == (0, 0, 0, 0)
    assert s.initial.e_d is None and s.description == "" and s.model_overrides == {}
    assert s.to_dict()["controls"][1] == {"t": 1.0, "VtR": [1.0], "VtL": [0.5]}


BAD = [
    # (replace this, with that, key named in the error)
    ('name = "tiny"', 'name = "tiny"\ncolour = "red"', "colour"),
    ('name = "tiny"\n', "", "name"),
    ('name = "tiny"', 'name = "a/b"', "name"),
    ('run = "simulate"', 'run = "fly"', "run"),
    ('run = "simulate"\n', "", "run"),
    (f'model = "{MODEL_1}"', 'model = "no_such_model.toml"', "model"),
    ("t_final = 2.0", 't_final = "2"', "simulate.t_final"),
    ("t_final = 2.0", "t_final = -1.0", "simulate.t_final"),
    ("t_final = 2.0", "t_final = true", "simulate.t_final"),
    ("t_final = 2.0", "dt = 0.1", "simulate.t_final"),
    ("t_final = 2.0", "t_final = 2.0\ndt = 0.0", "simulate.dt"),
    ("t_final = 2.0", 't_final = 2.0\nmethod = "euler"', "simulate.method"),
    ("t_final = 2.0", "t_final = 2.0\nsubsteps = 3", "simulate.substeps"),
    ("[simulate]", "[initial]\nphi = 1.0\n[simulate]", "initial.phi"),
    ("[simulate]", "[initial]\nspeed = nan\n[simulate]", "initial.speed"),
    ("t = 1.0", "t = 0.0", "controls[1].t"),
    ("t = 0.0", "t = 0.5", "controls[0].t"),
    ("VtR = [1.0]", "VtR = [1.0, 1.0]", "controls[1].VtR"),
    ("VtL = [0.5]", "VtL = []", "controls[1].VtL"),
    ("VtL = [0.5]", 'VtL = ["fast"]', "controls[1].VtL[0]"),
    ("VtL = [0.5]", "VtL = [0.5]\nVtX = [0.5]", "controls[1].VtX"),
    ("VtL = [0.5]\n", "", "controls[1].VtL"),
    ("[simulate]\nt_final = 2.0", "", "simulate"),
]


@pytest.mark.parametrize(("old", "new", "key"), BAD, ids=[b[2] + "|" + b[1][:20] for b in BAD])
def test_bad_scenarios_name_file_and_key(tmp_path, old, new, key):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.key == key
    assert str(path) in str(info.value) and f"'{key}'" in str(info.value)


def test_invalid_toml(tmp_path):
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(write(tmp_path, GOOD + "\n[[controls]\n"))


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "none.toml")


def test_sets_override_scenario_and_model(tmp_path):
    text = GOOD.replace('run = "simulate"', 'run = "simulate"\n[model_overrides]\n'
                        'terrain.mu_x = 0.07\n"mbc.mass" = 21000.0')
    s = load_scenario(write(tmp_path, text), {
        "simulate.t_final": 30, "simulate.method": "rk4", "initial.theta_deg": 90,
        "model.terrain.mu_y": 0.6, "model.mbc.mass": 22000.0,
    })
    assert s.simulate.t_final == 30.0 and s.simulate.method is Method.RK4
    assert s.initial.theta_deg == 90.0
    assert s.model_overrides == {"terrain.mu_x": 0.07, "mbc.mass": 22000.0, "terrain.mu_y": 0.6}
    params = s.load_model().params
    assert (params.terrain.mu_x, params.terrain.mu_y, params.mbcs[0].mass) == (0.07, 0.6, 22000.0)
    assert s.to_dict()["sets"]["simulate.t_final"] == 30


def test_set_whole_schedule(tmp_path):
    s = load_scenario(write(tmp_path, GOOD),
                      {"controls": [{"t": 0.0, "VtR": [0.3], "VtL": [0.2]}]})
    assert len(s.controls) == 1 and s.controls[0].VtL == (0.2,)


@pytest.mark.parametrize(("key", "value", "named"), [
    ("simulate.tfinal", 3.0, "simulate.tfinal"),
    ("solver.tol", 1.0, "solver.tol"),
    ("simulate.t_final", "soon", "simulate.t_final"),
    ("controls.0.t", 1.0, "controls"),
    ("name.first", "x", "name"),
])
def test_bad_sets_are_attributed_to_set(tmp_path, key, value, named):
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, GOOD), {key: value})
    assert info.value.key == named and info.value.source.endswith("(--set)")


def test_controls_array_samples_midpoints_of_the_linear_schedule(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    u = s.controls_array(0.25, 2.0, 2)
    mid = np.arange(8) * 0.25 + 0.125
    ramp = np.clip(mid, 0.0, 1.0)
    np.testing.assert_allclose(u, np.column_stack((ramp, 0.5 * ramp)), atol=1e-15)
    with pytest.raises(ScenarioError, match="3 MBC"):
        s.controls_array(0.25, 2.0, 6)


def test_time_grid_matches_the_simulator_rule():
    assert time_grid(60.0, 0.05).size == 1201
    np.testing.assert_allclose(time_grid(1.0, 0.3), [0.0, 0.3, 0.6, 0.9, 1.0])


def test_initial_e_d_outside_travel_is_a_scenario_error():
    s = load_scenario(ROOT / "problems" / "open_loop_turn.toml", {"initial.e_d": 5.0})
    with pytest.raises(ScenarioError) as info:
        run_simulation(s)
    assert info.value.key == "initial.e_d" and info.value.source.endswith("(--set)")


MINE = """
[mine]
entry_width = 6.0
crosscut_width = 6.0
pillar_length = 24.0
pillar_width = 18.0
crosscut_angle_deg = 90.0
n_entries = 3
n_crosscuts = 3
"""
ENTRY_PATH = """
[path]
entry = 1
crosscut = 2
"""
MODEL_3 = (ROOT / "models" / "chs_3mbc.toml").as_posix()
TRAIN = GOOD.replace(MODEL_1, MODEL_3).replace("[0.0]", "[0.0, 0.0, 0.0]").replace(
    "[1.0]", "[1.0, 1.0, 1.0]").replace("[0.5]", "[0.5, 0.5, 0.5]")


def test_entry_to_crosscut_scenario_places_the_train_on_the_path():
    s = load_scenario(ROOT / "problems" / "entry_to_crosscut_sim.toml")
    assert s.mine.entry_width == 6.0 and s.mine.crosscut_angle_deg == 90.0
    assert s.initial.s_head == 20.0 and s.path.length > 70.0
    model = s.load_model()
    x0 = s.initial.state(model, s.path)
    proj = s.path.project(x0[0 : model.n_plant : 6], x0[1 : model.n_plant : 6])
    np.testing.assert_allclose(proj.lateral, 0.0, atol=1e-9)
    assert proj.s[0] == pytest.approx(20.0) and np.all(np.diff(proj.s) < -15.0)
    assert s.to_dict()["path"]["crosscut"] == 2 and s.to_dict()["mine"]["n_entries"] == 3


def test_segment_path_linearize_and_ocp_tables(tmp_path):
    text = TRAIN.replace('run = "simulate"', 'run = "linearize"') + """
[path]
start = [0.0, 0.0, 90.0]
[[path.segments]]
kind = "straight"
length = 30.0
[[path.segments]]
kind = "turn"
angle_deg = -90.0
radius = 12.0
transition_length = 4.0
[linearize]
speed = 0.5
radius = 25
[ocp]
problem = "straight_run"
distance = 25
"""
    s = load_scenario(write(tmp_path, text))
    x, y, heading, _ = s.path.point(s.path.length)
    assert heading == pytest.approx(0.0, abs=1e-12) and x > 12.0 and y > 30.0
    assert (s.linearize.speed, s.linearize.radius, s.linearize.dt) == (0.5, 25.0, 0.05)
    assert (s.ocp.problem, s.ocp.distance, s.ocp.intervals) == ("straight_run", 25.0, 60)
    with pytest.raises(ScenarioError, match=r"key 'ocp\.horizon': unknown key"):
        load_scenario(write(tmp_path, text.replace("distance = 25", "horizon = 40")))
    inf = load_scenario(write(tmp_path, text), {"linearize.radius": "inf"})
    assert inf.linearize.radius == float("inf") and inf.to_dict()["linearize"]["radius"] == "inf"


@pytest.mark.parametrize(("extra", "key"), [
    (MINE.replace("entry_width", "entry_wdith"), "mine.entry_wdith"),
    (MINE.replace("pillar_width = 18.0", "pillar_width = -1.0"), "mine.pillar_width"),
    (MINE.replace("n_crosscuts = 3\n", ""), "mine.n_crosscuts"),
    (MINE + ENTRY_PATH + "radius = 0.0\n", "path.radius"),
    (MINE + ENTRY_PATH + "sde = 'left'\n", "path.sde"),
    (MINE + ENTRY_PATH.replace("crosscut = 2", "crosscut = 7"), "path.crosscut"),
    (MINE + ENTRY_PATH + "side = 'right'\n", "path.side"),
    (ENTRY_PATH, "path.entry"),
    (MINE + ENTRY_PATH + "start = [0.0, 0.0, 0.0]\n", "path.entry"),
    ("[path]\nstart = [0.0, 0.0]\n[[path.segments]]\nkind = 'straight'\nlength = 5.0\n",
     "path.start"),
    ("[path]\nstart = [0, 0, 0]\n[[path.segments]]\nkind = 'spiral'\n",
     "path.segments[0].kind"),
    ("[path]\nstart = [0, 0, 0]\n[[path.segments]]\nkind = 'straight'\nlength = -5\n",
     "path.segments[0].length"),
    ("[path]\nstart = [0, 0, 0]\n[[path.segments]]\nkind = 'turn'\nangle_deg = 10\n"
     "radius = 5\ntransition_length = 4\n", "path.segments[0].transition_length"),
    ("[linearize]\nspeed = 0.5\nradius = 'straight'\n", "linearize.radius"),
    ("[linearize]\nradius = 10\n", "linearize.speed"),
    ("ocp = 3\n", "ocp"),
])
def test_bad_mine_path_linearize_tables_name_the_key(tmp_path, extra, key):
    text = TRAIN.replace('run = "simulate"\n', 'run = "simulate"\n' + (
        extra if extra.startswith("ocp") else "")) + ("" if extra.startswith("ocp") else extra)
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    assert info.value.key == key, str(info.value)
    assert str(info.value).startswith(f"{tmp_path / 'scenario.toml'}: key '{key}'")


@pytest.mark.parametrize(("initial", "key"), [
    ("[initial]\ns_head = 20.0\nx = 1.0\n", "initial.x"),
    ("[initial]\ns_head = 20.0\n", "initial.s_head"),
])
def test_s_head_needs_a_path_and_excludes_x_y_theta(tmp_path, initial, key):
    extra = MINE + ENTRY_PATH if key == "initial.x" else ""
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, TRAIN + extra + initial))
    assert info.value.key == key


def test_linearize_run_needs_its_table(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, GOOD), {"run": "linearize"})
    assert info.value.key == "linearize"


CROSSCUT = ROOT / "problems" / "crosscut_turn_10m.toml"
PANEL = {"entry_width": 10.0, "crosscut_width": 10.0, "pillar_length": 24.0,
         "pillar_width": 18.0, "crosscut_angle_deg": 90.0, "n_entries": 3, "n_crosscuts": 1}


@pytest.mark.parametrize(("file", "sets", "key"), [
    # a table that the --set creates is the --set's (open_loop_turn has no [ocp])
    ("open_loop_turn.toml", {"ocp.intervals": 10}, "ocp.problem"),
    # a rule between keys names the one the --set changed, set by key or as a whole table
    ("crosscut_turn_10m.toml", {"mine.n_crosscuts": 1}, "mine.n_crosscuts"),
    ("crosscut_turn_10m.toml", {"mine": PANEL}, "mine.n_crosscuts"),
    ("crosscut_turn_10m.toml", {"path.crosscut": 4}, "path.crosscut"),
    # transition_length <= |angle| radius: the turn's key that was set
    ("crosscut_turn_10m.toml", {"path.radius": 0.6}, "path.radius"),
    ("crosscut_turn_10m.toml", {"path.transition_length": 100.0}, "path.transition_length"),
    ("open_loop_turn.toml", {"initial.s_head": 1.0}, "initial.s_head"),
])
def test_errors_caused_by_a_set_name_it_and_its_key(file, sets, key):
    path = ROOT / "problems" / file
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, sets)
    assert str(info.value).startswith(f"{path} (--set): key '{key}'"), str(info.value)


def test_rules_between_file_keys_name_the_file(tmp_path):
    text = TRAIN + MINE.replace("n_crosscuts = 3", "n_crosscuts = 1") + ENTRY_PATH
    with pytest.raises(ScenarioError, match=r"scenario.toml: key 'path.crosscut': path.crosscut "
                                            r"must be in 1..mine.n_crosscuts = 1, got 2"):
        load_scenario(write(tmp_path, text))
    with pytest.raises(ScenarioError, match=r"scenario.toml: key 'path.transition_length': "
                                            r"Turn.transition_length: must be <="):
        load_scenario(write(tmp_path, TRAIN + MINE + ENTRY_PATH + "radius = 0.6\n"))


def test_a_set_inside_a_created_table_is_remembered():
    s = load_scenario(ROOT / "problems" / "open_loop_turn.toml", {"mpc.t_final": 5.0})
    assert s.set_tables == ("mpc",)
    assert s.error("mpc.horizon", "x").source.endswith("(--set)")
    assert not s.error("simulate.dt", "x").source.endswith("(--set)")


def test_a_mine_too_large_to_run_is_an_error_with_the_reason():
    with pytest.raises(ScenarioError, match=r"\(--set\): key 'mine.n_crosscuts': too many "
                                            r"pillars: .* = 9849 > 400"):
        load_scenario(CROSSCUT, {"mine.n_entries": 50, "mine.n_crosscuts": 200})


def test_entry_keys_with_start_and_segments_say_so(tmp_path):
    text = TRAIN + MINE + ENTRY_PATH + "start = [0.0, 0.0, 0.0]\n"
    with pytest.raises(ScenarioError, match=r"key 'path.entry': cannot be combined with "
                                            r"path.start and path.segments"):
        load_scenario(write(tmp_path, text))


@pytest.mark.parametrize("radius", ["inf", "-inf", "'inf'", "'+inf'"])
def test_linearize_radius_inf_either_sign_is_straight(tmp_path, radius):
    text = GOOD.replace('run = "simulate"', 'run = "linearize"') + \
        f"[linearize]\nspeed = 0.5\nradius = {radius}\n"
    s = load_scenario(write(tmp_path, text))
    assert s.linearize.radius == float("inf") and s.to_dict()["linearize"]["radius"] == "inf"


def test_effective_inputs_do_not_repeat_the_model_warnings(tmp_path):
    """The run's own model load warns about an unusual value; writing the inputs does not."""
    from chs_ocp.config.declare import PlausibilityWarning
    from chs_ocp.runs.inputs import effective_inputs

    text = GOOD.replace('run = "simulate"', 'run = "simulate"\n[model_overrides]\n'
                        '"terrain.mu_x" = 0.5')
    s = load_scenario(write(tmp_path, text))
    with pytest.warns(PlausibilityWarning, match="terrain.mu_x"):
        s.load_nominal_model()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert effective_inputs(s)[1]["terrain"]["mu_x"] == 0.5


def test_nmpc_warm_start_period_is_at_least_the_declared_minimum():
    from chs_ocp.mpc.options import MPCOptions
    from chs_ocp.runs.ocp_problem import warm_start_period

    fine = warm_start_period(0.003)  # e.g. a 30 s horizon on 10000 intervals
    assert fine == 0.01
    MPCOptions(period=fine, horizon=round(4.0 / fine))
    with pytest.raises(ValueError, match=r"MPCOptions\.period"):
        MPCOptions(period=0.5 * fine)
    assert warm_start_period(0.25) == 0.25
