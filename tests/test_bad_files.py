"""Bad files and arguments get a clear one-line error naming the file or the argument."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chs_ocp.cli import EXIT_BAD_INPUT, EXIT_OK, main
from chs_ocp.config.model_file import ModelFileError
from chs_ocp.physics.model import load_model
from chs_ocp.runs.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "chs_3mbc.toml"
SCENARIO = ROOT / "problems" / "mbc_turn.toml"


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("chs-ocp: error:"), err
    return err


@pytest.mark.parametrize("encode", [
    lambda text: text.replace("# Three-MBC", "# Trois MBC \u00e9").encode("latin-1"),
    lambda text: text.encode("utf-16"),
    lambda text: bytes(range(256)),
], ids=["latin-1-comment", "utf-16", "binary"])
def test_model_file_that_is_not_utf8_is_an_input_error(encode, tmp_path):
    bad = tmp_path / "model.toml"
    bad.write_bytes(encode(MODEL.read_text()))
    with pytest.raises(ModelFileError, match=r"not UTF-8|invalid TOML") as exc:
        load_model(bad)
    assert str(bad) in str(exc.value)


def test_scenario_that_is_not_utf8_is_exit_2(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_bytes(SCENARIO.read_text().encode("utf-16"))
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(bad)
    assert main(["run", str(bad), "--quiet"]) == EXIT_BAD_INPUT
    assert str(bad) in one_line_error(capsys)


@pytest.mark.parametrize("overrides", [["terrain.mu_y", 0.6], "terrain.mu_y=0.6", 0.6],
                         ids=["list", "string", "number"])
def test_overrides_that_are_not_a_mapping_are_named(overrides):
    with pytest.raises(ModelFileError, match="overrides must be a mapping"):
        load_model(MODEL, overrides=overrides)


@pytest.mark.parametrize("damage", ["summary", "npz", "summary-shape"])
def test_show_of_a_damaged_result_is_reported(damage, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", str(SCENARIO), "--out", str(out), "--quiet",
                 "--set", "simulate.t_final=0.5"]) == EXIT_OK
    if damage == "summary":
        text = (out / "summary.json").read_text()
        (out / "summary.json").write_text(text[: len(text) // 2])
    elif damage == "npz":
        (out / "result.npz").write_bytes(b"not a zip file")
    else:
        (out / "summary.json").write_text(json.dumps([1, 2, 3]))
    capsys.readouterr()
    assert main(["show", str(out)]) == EXIT_BAD_INPUT
    assert "not a readable chs-ocp result" in one_line_error(capsys)


def test_out_must_name_a_directory(tmp_path, capsys):
    """``--out ''`` and ``--out FILE`` are refused before anything runs."""
    assert main(["simulate", str(SCENARIO), "--out", "", "--quiet"]) == EXIT_BAD_INPUT
    assert "--out" in one_line_error(capsys)
    file = tmp_path / "a_file"
    file.write_text("keep me")
    assert main(["simulate", str(SCENARIO), "--out", str(file), "--quiet"]) == EXIT_BAD_INPUT
    assert "not a directory" in one_line_error(capsys)
    assert file.read_text() == "keep me"


def test_a_new_run_leaves_no_figure_of_an_older_one(tmp_path):
    """An NMPC run's controller.png does not survive a simulation into the same directory;
    files that are not a run's outputs are kept."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    (out / "controller.png").write_bytes(b"old figure")
    (out / "notes.txt").write_text("mine")
    assert main(["simulate", str(SCENARIO), "--out", str(out), "--quiet",
                 "--set", "simulate.t_final=0.5"]) == EXIT_OK
    assert not (out / "controller.png").exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "path.png").stat().st_size > 0


def test_bad_input_leaves_an_older_result_untouched(tmp_path, capsys):
    """A run that stops on bad input (here a dolly position outside the travel, found when
    the train is placed) removes nothing of the older result and writes nothing."""
    out = tmp_path / "run"
    assert main(["simulate", str(SCENARIO), "--out", str(out), "--quiet",
                 "--set", "simulate.t_final=0.5"]) == EXIT_OK
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    capsys.readouterr()
    code = main(["run", str(ROOT / "problems" / "open_loop_turn.toml"), "--out", str(out),
                 "--quiet", "--set", "initial.e_d=9.0"])
    assert code == EXIT_BAD_INPUT
    assert "initial.e_d" in one_line_error(capsys)
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before


@pytest.mark.parametrize(("items", "key", "scenario"), [
    (["mpc.t_final=-5"], "mpc.t_final", SCENARIO),
    (["ocp.problem='turn'", "ocp.intervals=0"], "ocp.intervals", SCENARIO),
    (["ocp.intervals=10000000"], "ocp.problem", ROOT / "problems" / "open_loop_turn.toml"),
], ids=["mpc", "ocp", "ocp-created-by-set"])
def test_tables_the_run_does_not_use_are_validated_too(items, key, scenario, tmp_path,
                                                         capsys):
    """A simulate run with a bad [mpc] or [ocp] value (set on the command line): exit 2, one
    line naming the key and the --set (also for a key missing from a table that the --set
    created), nothing written."""
    out = tmp_path / "out"
    sets = [arg for item in items for arg in ("--set", item)]
    assert main(["simulate", str(scenario), "--out", str(out), "--quiet", *sets]) \
        == EXIT_BAD_INPUT
    err = one_line_error(capsys)
    assert f"key '{key}'" in err and "(--set)" in err
    assert not out.exists()
