"""Tests of chs_ocp.sim.results: round trip, strict JSON, deterministic and atomic files."""

from __future__ import annotations

import json
import math
import os
import zipfile
from enum import Enum
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.sim.results import (
    Result,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_npz,
    load_result,
    software_versions,
    to_jsonable,
)


class Color(Enum):
    RED = "red"


def make_result(n: int = 5, u_rows: int | None = None) -> Result:
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, n)
    return Result(
        t=t,
        x=rng.normal(size=(n, 3)),
        u=rng.normal(size=(n if u_rows is None else u_rows, 2)),
        state_names=("X_1", "Y_1", "theta_1"),
        input_names=("VtR_1", "VtL_1"),
        outputs={"F_R_1": rng.normal(size=n), "slip_R_1": np.arange(n, dtype=np.float32)},
        success=False,
        message="event: pig cannot reach",
        cost=12.5,
        stats={"wall_time_s": np.float64(0.25), "iterations": np.int64(7), "nan": math.nan},
        metadata={"model": {"mass": 2.0e4, "tags": ("a", "b")}, "model_file": Path("m.toml")},
        metrics={"min_clearance_m": 0.4, "worst": -math.inf},
        kind="ocp",
    )


def test_round_trip_reproduces_arrays_and_names_exactly(tmp_path):
    res = make_result()
    path = res.save(tmp_path / "nested" / "run")
    assert path == tmp_path / "nested" / "run"
    assert sorted(p.name for p in path.iterdir()) == ["result.npz", "summary.json"]
    back = load_result(path)
    for name in ("t", "x", "u"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
        assert getattr(back, name).dtype == getattr(res, name).dtype
    assert back.outputs.keys() == res.outputs.keys()
    for name, value in res.outputs.items():
        np.testing.assert_array_equal(back.outputs[name], value)
        assert back.outputs[name].dtype == value.dtype
    assert back.state_names == res.state_names and back.input_names == res.input_names
    assert (back.kind, back.success, back.message, back.cost) == ("ocp", False, res.message, 12.5)
    assert back.stats == {"wall_time_s": 0.25, "iterations": 7, "nan": None}
    assert back.metrics == {"min_clearance_m": 0.4, "worst": None}
    expected = to_jsonable(res.metadata) | {"software": software_versions()}
    assert back.metadata == expected
    assert "software" not in res.metadata  # saving does not modify the result


def test_npz_loads_without_pickle_and_has_every_array(tmp_path):
    res = make_result()
    res.save(tmp_path)
    with np.load(tmp_path / "result.npz", allow_pickle=False) as data:
        assert data.files == ["t", "x", "u", "F_R_1", "slip_R_1"]
        np.testing.assert_array_equal(data["F_R_1"], res.outputs["F_R_1"])


def test_summary_is_strict_json_with_documented_keys(tmp_path):
    res = make_result()
    res.save(tmp_path)

    def no_constants(token: str) -> None:
        raise AssertionError(f"non-standard JSON constant {token}")

    summary = json.loads((tmp_path / "summary.json").read_text(), parse_constant=no_constants)
    assert {
        "kind",
        "success",
        "message",
        "cost",
        "stats",
        "metadata",
        "metrics",
        "state_names",
        "input_names",
        "output_names",
        "arrays",
    } <= summary.keys()
    assert summary["output_names"] == ["F_R_1", "slip_R_1"]
    assert summary["arrays"]["x"] == [5, 3]
    assert summary["metadata"]["model_file"] == "m.toml"
    assert set(summary["metadata"]["software"]) == {
        "python",
        "platform",
        "chs_ocp",
        "casadi",
        "numpy",
        "scipy",
        "matplotlib",
        "control",
    }


def test_saving_twice_gives_identical_bytes(tmp_path):
    res = make_result()
    res.save(tmp_path / "a")
    res.save(tmp_path / "b")
    for name in ("result.npz", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    with zipfile.ZipFile(tmp_path / "a" / "result.npz") as archive:
        assert {info.date_time for info in archive.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_saved_versions_are_kept(tmp_path):
    res = make_result()
    res.metadata["software"] = {"casadi": "3.6.0"}
    assert load_result(res.save(tmp_path)).metadata["software"] == {"casadi": "3.6.0"}


def test_result_with_one_input_row_less(tmp_path):
    res = make_result(n=4, u_rows=3)
    back = load_result(res.save(tmp_path))
    assert back.u.shape == (3, 2)
    np.testing.assert_array_equal(back.input("VtL_1"), res.u[:, 1])


def test_to_jsonable_conversions():
    value = {
        1: np.array([1.0, np.nan, np.inf]),
        "b": (np.bool_(True), np.int32(3), np.float32(0.5)),
        "c": {Color.RED, Color.RED},
        "p": Path("/tmp/x"),
    }
    assert to_jsonable(value) == {
        "1": [1.0, None, None],
        "b": [True, 3, 0.5],
        "c": ["red"],
        "p": "/tmp/x",
    }


def test_unserialisable_metadata_is_refused_before_writing(tmp_path):
    res = make_result()
    res.metadata["solver"] = object()
    with pytest.raises(TypeError, match=r"summary\['metadata'\]\['solver'\]"):
        res.save(tmp_path / "run")
    assert list((tmp_path / "run").iterdir()) == []


def test_state_and_input_accessors():
    res = make_result()
    np.testing.assert_array_equal(res.state("theta_1"), res.x[:, 2])
    np.testing.assert_array_equal(res.input("VtR_1"), res.u[:, 0])
    assert res.output_names == ("F_R_1", "slip_R_1")
    with pytest.raises(KeyError, match=r"unknown state 'vx_9'.*X_1, Y_1, theta_1"):
        res.state("vx_9")
    with pytest.raises(KeyError, match="unknown input"):
        res.input("X_1")


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"t": np.zeros((5, 1))}, r"Result.t must have shape \(n,\)"),
        ({"x": np.zeros((5, 2))}, r"Result.x must have shape"),
        ({"u": np.zeros((3, 2))}, r"Result.u must have shape"),
        ({"u": np.zeros((5, 3))}, r"Result.u must have shape"),
        ({"outputs": {"F": np.zeros(4)}}, r"Result.outputs\['F'\] must have 5 samples"),
        ({"outputs": {"x": np.zeros(5)}}, "reserved"),
    ],
)
def test_inconsistent_result_is_rejected(change, match):
    base = make_result()
    fields = {
        "t": base.t,
        "x": base.x,
        "u": base.u,
        "state_names": base.state_names,
        "input_names": base.input_names,
        "outputs": base.outputs,
    }
    with pytest.raises(ValueError, match=match):
        Result(**(fields | change))


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a saved chs-ocp result"):
        load_result(tmp_path / "missing")
    make_result().save(tmp_path)
    atomic_write_json(tmp_path / "summary.json", {"format": "other"})
    with pytest.raises(ValueError, match="unsupported format"):
        load_result(tmp_path)


def test_atomic_write_replaces_and_leaves_no_temporary_files(tmp_path):
    target = tmp_path / "f.json"
    atomic_write_json(target, {"a": 1})
    atomic_write_json(target, {"a": np.float64(2.0)})
    assert json.loads(target.read_text()) == {"a": 2.0}
    assert os.listdir(tmp_path) == ["f.json"]
    assert target.stat().st_mode & 0o777 == 0o644


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"old")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["f.bin"]


def test_atomic_write_npz_refuses_object_arrays(tmp_path):
    with pytest.raises(ValueError, match="pickle"):
        atomic_write_npz(tmp_path / "a.npz", bad=np.array([{"a": 1}], dtype=object))
    atomic_write_npz(tmp_path / "b.npz", path=np.arange(3))  # 'path' is a valid array name
    with np.load(tmp_path / "b.npz", allow_pickle=False) as data:
        np.testing.assert_array_equal(data["path"], np.arange(3))
