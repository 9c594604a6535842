"""Tests of chs_ocp.scenario: shipped scenarios, validation errors, --set overrides, schedule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chs_ocp.runs import run_simulation
from chs_ocp.scenario import RunKind, ScenarioError, load_scenario
from chs_ocp.simulate import Method, time_grid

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
    assert scenario.run is RunKind.SIMULATE
    model = scenario.load_model()
    sim = scenario.simulate
    u = scenario.controls_array(sim.dt, sim.t_final, model.nu)
    assert u.shape == (time_grid(sim.t_final, sim.dt).size - 1, model.nu)
    assert np.all(np.isfinite(u))
    model.initial_state()  # the placement is possible
    assert scenario.initial.state(model).shape == (model.nx,)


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
