"""Tests of the chs-ocp command line (short runs; the problem scripts: test_problems.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chs_ocp.cli import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, main, parse_set

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
SHORT = ["--set", "simulate.t_final=2", "--quiet"]
COMMON = ["result.npz", "summary.json", "path.png", "speeds.png", "slips.png", "forces.png",
          "animation.gif"]
TRAIN = ["dollies.png", "normal_forces.png", "pin_forces.png"]
# MBC 1 pivots hard while the others stand: dolly 2 leaves its travel after about 2.4 s
PIVOT = ["--set", "controls=[{t = 0.0, VtR = [1.0, 0.0, 0.0], VtL = [-1.0, 0.0, 0.0]}]",
         "--set", "initial.speed=0", "--set", "simulate.t_final=5", "--quiet"]


def strict_json(path: Path) -> dict:
    """Parse ``path`` refusing NaN and infinities (not JSON)."""
    def refuse(name):
        raise ValueError(f"{path}: non-standard JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``chs-ocp simulate`` on a 2 s version of each shipped scenario: name -> (code, dir)."""
    out = {}
    for name in ("mbc_turn", "open_loop_turn"):
        directory = tmp_path_factory.mktemp(name)
        out[name] = main(["simulate", str(PROBLEMS / f"{name}.toml"), "--out", str(directory),
                          *SHORT]), directory
    return out


@pytest.mark.parametrize("name", ["mbc_turn", "open_loop_turn"])
def test_simulate_writes_every_file(runs, name):
    code, directory = runs[name]
    assert code == EXIT_OK
    expected = COMMON + (TRAIN if name == "open_loop_turn" else [])
    for file in expected:
        assert (directory / file).stat().st_size > 0, file
    summary = strict_json(directory / "summary.json")
    assert summary["success"] is True
    meta = summary["metadata"]
    assert Path(meta["model_file"]).is_file()
    assert meta["model"]["n_mbc"] == (3 if name == "open_loop_turn" else 1)
    assert meta["scenario"]["name"] == name
    assert meta["scenario"]["simulate"]["t_final"] == 2.0
    assert {"python", "casadi", "numpy"} <= set(meta["software"])
    metrics = summary["metrics"]
    assert metrics["t_end_s"] == 2.0
    assert {"final_X_m", "final_Y_m", "final_theta_deg", "max_abs_slip"} <= set(metrics)
    assert ("min_dolly_margin_m" in metrics) == (name == "open_loop_turn")


def test_show_prints_the_summary_and_replots(runs, capsys):
    _, directory = runs["open_loop_turn"]
    (directory / "path.png").unlink()
    assert main(["show", str(directory)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "open_loop_turn" in out and "min_dolly_margin_m" in out
    assert (directory / "path.png").stat().st_size > 0


def test_run_dispatches_to_simulate(tmp_path):
    assert main(["run", str(PROBLEMS / "mbc_turn.toml"), "--out", str(tmp_path),
                 "--set", "simulate.t_final=0.5", "--method", "rk4", "--quiet"]) == EXIT_OK
    assert strict_json(tmp_path / "summary.json")["stats"]["method"] == "rk4"


def test_early_stop_writes_everything_and_exits_1(tmp_path, capsys):
    code = main(["simulate", str(PROBLEMS / "open_loop_turn.toml"), "--out", str(tmp_path),
                 *PIVOT])
    assert code == EXIT_FAILED
    assert "dolly 2" in capsys.readouterr().err
    for file in COMMON + TRAIN:
        assert (tmp_path / file).stat().st_size > 0, file
    summary = strict_json(tmp_path / "summary.json")
    assert summary["success"] is False and summary["stats"]["stop_reason"] == "event"
    assert summary["metrics"]["t_end_s"] < 5.0


@pytest.mark.parametrize(("args", "named"), [
    (["simulate", "no_such_file.toml"], "no_such_file.toml"),
    (["simulate", str(PROBLEMS / "mbc_turn.toml"), "--set", "simulate.tfinal=2"],
     "simulate.tfinal"),
    (["simulate", str(PROBLEMS / "mbc_turn.toml"), "--set", "model.terrain.mu_y=-1"],
     "terrain.mu_y"),
    (["simulate", str(PROBLEMS / "mbc_turn.toml"), "--set", "model.terrain.bogus=1"],
     "terrain.bogus"),
    (["simulate", str(PROBLEMS / "mbc_turn.toml"), "--set", "no-equals-sign"],
     "no-equals-sign"),
    (["simulate", str(PROBLEMS / "mbc_turn.toml"), "--method", "euler"], "simulate.method"),
    (["simulate", str(PROBLEMS / "open_loop_turn.toml"), "--set", "initial.e_d=9"],
     "initial.e_d"),
    (["show", "no_such_dir"], "no_such_dir"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, named):
    out = tmp_path / "out"
    extra = ["--out", str(out), "--quiet"] if args[0] == "simulate" else []
    assert main([*args, *extra]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert named in err and "Traceback" not in err and err.count("\n") == 1
    assert not out.exists()


def test_usage_errors_exit_2(capsys):
    assert main(["fly"]) == EXIT_BAD_INPUT
    assert main(["simulate"]) == EXIT_BAD_INPUT
    assert "usage: chs-ocp" in capsys.readouterr().err
    assert main(["--help"]) == EXIT_OK


def test_run_mpc_without_an_mpc_table_exit_2(tmp_path, capsys):
    text = (PROBLEMS / "mbc_turn.toml").read_text().replace('run = "simulate"', 'run = "mpc"')
    model = (ROOT / "models" / "mbc_coal_dust.toml").as_posix()
    text = text.replace('model = "../models/mbc_coal_dust.toml"', f'model = "{model}"')
    path = tmp_path / "mpc.toml"
    path.write_text(text)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "mpc" in err and "required when run = 'mpc'" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("item", "expected"), [
    ("simulate.t_final=30", ("simulate.t_final", 30)),
    ("model.terrain.mu_y = 0.6", ("model.terrain.mu_y", 0.6)),
    ("simulate.method=rk4", ("simulate.method", "rk4")),
    ('description="a b"', ("description", "a b")),
    ("controls=[{t = 0.0, VtR = [1], VtL = [1]}]",
     ("controls", [{"t": 0.0, "VtR": [1], "VtL": [1]}])),
])
def test_parse_set_reads_toml_values(item, expected):
    assert parse_set(item) == expected


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mbc_turn", "open_loop_turn"])
def test_full_scenarios_complete_and_stay_valid(tmp_path, name):
    assert main(["simulate", str(PROBLEMS / f"{name}.toml"), "--out", str(tmp_path),
                 "--quiet"]) == EXIT_OK
    metrics = strict_json(tmp_path / "summary.json")["metrics"]
    if name == "open_loop_turn":
        assert metrics["min_dolly_margin_m"] > 0.5
        assert all(40.0 < h < 50.0 for h in metrics["final_theta_deg"])
    else:
        assert abs(metrics["final_theta_deg"][0]) < 5.0


def test_show_rebuilds_the_model_with_its_options(tmp_path):
    """A tail train saved with its rail pose: ``show`` re-plots with the same rail."""
    from chs_ocp import load_model, load_result, simulate
    from chs_ocp.runs.saved import saved_model

    model = load_model(ROOT / "models" / "chs_3mbc.toml", overrides={"tail": True})
    model = model.with_tail_rail(-5.0, 2.0, 0.3)
    simulate(model, model.initial_state(), [0.1] * 6, 0.2).save(tmp_path)
    meta = strict_json(tmp_path / "summary.json")["metadata"]
    assert meta["model_options"]["tail_rail"] == [-5.0, 2.0, 0.3]
    rebuilt = saved_model(load_result(tmp_path), tmp_path)
    assert rebuilt.options == model.options and rebuilt.params == model.params
    assert main(["show", str(tmp_path)]) == EXIT_OK
    assert (tmp_path / "path.png").stat().st_size > 0


def test_mine_scenario_writes_clearance_path_metrics_and_pillars(tmp_path):
    code = main(["run", str(PROBLEMS / "entry_to_crosscut_sim.toml"), "--out", str(tmp_path),
                 "--set", "simulate.t_final=1", "--quiet"])
    assert code == EXIT_OK
    for file in COMMON + TRAIN:
        assert (tmp_path / file).stat().st_size > 0, file
    summary = strict_json(tmp_path / "summary.json")
    metrics, mine = summary["metrics"], summary["metadata"]["mine"]
    # a 2.8 m wide MBC centred in a 6 m entry: 1.6 m to either rib
    assert metrics["min_clearance_m"] == pytest.approx(1.6, abs=1e-3)
    assert len(metrics["max_lateral_offset_m"]) == len(metrics["rms_lateral_offset_m"]) == 3
    assert max(metrics["max_lateral_offset_m"]) < 1e-6
    assert len(mine["pillars"]) == 8 and all(len(p) == 4 for p in mine["pillars"])
    assert mine["layout"]["entry_width"] == 6.0
    assert summary["metadata"]["scenario"]["initial"]["s_head"] == 20.0


def test_linearize_command_writes_the_linear_models(tmp_path):
    assert main(["linearize", str(PROBLEMS / "linearize_straight.toml"), "--out",
                 str(tmp_path), "--quiet"]) == EXIT_OK
    for file in ("linear_global.mat", "linear_path.json", "linear_path_zoh.mat",
                 "key_bode.png", "result.npz", "summary.json"):
        assert (tmp_path / file).stat().st_size > 0, file
    meta = json.loads((tmp_path / "summary.json").read_text())["metadata"]
    assert meta["scenario"]["linearize"] == {"speed": 0.5, "radius": "inf", "dt": 0.05}
    assert meta["model_options"]["tail_rail"] == [0.0, 0.0, 0.0]
    assert main(["show", str(tmp_path)]) == EXIT_OK


def test_optimize_without_ocp_table_is_exit_2(tmp_path, capsys):
    """A scenario without an [ocp] table: one line naming the key, exit 2, nothing written."""
    assert main(["optimize", str(PROBLEMS / "entry_to_crosscut_sim.toml"), "--out",
                 str(tmp_path / "out"), "--quiet"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "key 'ocp'" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("name", "table"), [("mbc_turn", "simulate"), ("crosscut_turn", "mpc")])
def test_script_t_final_sets_the_run_tables_t_final(monkeypatch, name, table):
    """A problem script's --t-final shortens the run its scenario declares (simulate or mpc)."""
    from chs_ocp import cli

    seen = []
    monkeypatch.setattr(cli, "main", lambda argv: seen.append(argv) or EXIT_OK)
    assert cli.main_for_scenario(PROBLEMS / f"{name}.toml", ["--t-final", "3"]) == EXIT_OK
    assert f"{table}.t_final=3.0" in seen[0]


def test_script_t_final_of_an_optimization_is_bad_input(capsys):
    """--t-final has no meaning for an OCP scenario: one line, exit 2, nothing run."""
    from chs_ocp.cli import main_for_scenario

    code = main_for_scenario(PROBLEMS / "crosscut_turn_min_time_10m.toml", ["--t-final", "1"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT and "--t-final" in err and err.count("\n") == 1
