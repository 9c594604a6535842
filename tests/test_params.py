"""Tests of chs_ocp.config.params: model files, validation, overrides, presets, round trip."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from chs_ocp.config.declare import PlausibilityWarning
from chs_ocp.config.errors import InputFileError
from chs_ocp.config.model_file import (
    ModelFileError,
    load_params,
    params_from_dict,
    with_overrides,
)
from chs_ocp.config.params import (
    GRAVITY,
    MAX_MBC,
    DollyParams,
    MBCParams,
    ModelParams,
    ParameterError,
    PigParams,
    SmoothingParams,
    TerrainParams,
)

MODELS = Path(__file__).resolve().parents[1] / "models"
MODEL_FILES = sorted(MODELS.glob("*.toml"))
PRESET_FILES = sorted((MODELS / "terrain").glob("*.toml"))


def _base() -> dict[str, Any]:
    """A valid 3-MBC model dictionary (the chs_3mbc values with an inline terrain table)."""
    data = load_params(MODELS / "chs_3mbc.toml").to_dict()
    data["mbc_overrides"] = [{"index": 2, "mass": 21000.0}]
    return data


def _write(tmp_path: Path, data: dict[str, Any], name: str = "bad.toml") -> Path:
    """Write ``data`` as TOML (tables and arrays of tables of scalars only)."""

    def scalar(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {scalar(v)}" for k, v in data.items() if not isinstance(v, dict | list)
             or (isinstance(v, list) and not all(isinstance(x, dict) for x in v))]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {scalar(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for entry in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {scalar(vv)}" for kk, vv in entry.items()]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _set(data: dict[str, Any], dotted: str, value: object) -> None:
    """Set a dotted key (``"a.b"`` or ``"mbc_overrides[0].mass"``) in ``data``."""
    head, _, tail = dotted.partition(".")
    if head.endswith("]"):
        name, index = head[:-1].split("[")
        target = data[name][int(index)]
    elif tail:
        target = data[head]
    else:
        data[head] = value
        return
    target[tail] = value


def _delete(data: dict[str, Any], dotted: str) -> None:
    head, _, tail = dotted.partition(".")
    if tail:
        del data[head][tail]
    else:
        del data[head]


# --------------------------------------------------------------------------------------------
# shipped files
# --------------------------------------------------------------------------------------------


def test_all_model_files_present() -> None:
    names = {p.name for p in MODEL_FILES}
    assert {"mbc_coal_dust.toml", "chs_3mbc.toml", "frictionless_3mbc.toml"} <= names
    assert {p.name for p in PRESET_FILES} >= {"coal_dust.toml", "dry_sand.toml", "wet_clay.toml"}


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: p.name)
def test_model_file_loads(path: Path) -> None:
    p = load_params(path)
    assert isinstance(p, ModelParams)
    assert len(p.mbcs) == p.n_mbc >= 1
    assert p.source == str(path)
    assert p == params_from_dict(p.to_dict())


@pytest.mark.parametrize("preset", PRESET_FILES, ids=lambda p: p.name)
def test_terrain_preset_loads(preset: Path) -> None:
    p = load_params(MODELS / "chs_3mbc.toml", overrides={"terrain": f"terrain/{preset.name}"})
    with open(preset, "rb") as fh:
        raw = tomllib.load(fh)["terrain"]
    assert p.terrain.cohesion == raw["cohesion"]
    assert p.terrain.friction_angle == pytest.approx(math.radians(raw["friction_angle_deg"]))


def test_shipped_values() -> None:
    one = load_params(MODELS / "mbc_coal_dust.toml")
    three = load_params(MODELS / "chs_3mbc.toml")
    free = load_params(MODELS / "frictionless_3mbc.toml")
    assert one.n_mbc == 1 and three.n_mbc == 3 and not three.tail
    assert three.mbcs[0].body_length == 7.6 and three.pig.length == 12.2
    assert one.terrain == three.terrain  # inline table == coal-dust preset
    # yaw inertias: uniform box / slender bar (stated in the files)
    m = three.mbcs[0]
    assert m.yaw_inertia == pytest.approx(m.mass * (m.body_length**2 + m.body_width**2) / 12,
                                          rel=1e-6)
    assert three.pig.yaw_inertia == pytest.approx(three.pig.mass * three.pig.length**2 / 12,
                                                  rel=1e-6)
    t = free.terrain
    assert (t.cohesion, t.friction_angle, t.mu_x, t.mu_y) == (0.0, 0.0, 0.0, 0.0)
    assert free.dolly.friction == free.dolly.end_zone_friction == 0.0
    assert free.mbcs == three.mbcs and free.pig == three.pig
    assert GRAVITY == 9.80665


# --------------------------------------------------------------------------------------------
# presets, overrides, round trip
# --------------------------------------------------------------------------------------------


def test_preset_include_with_overrides_on_top() -> None:
    base = load_params(MODELS / "chs_3mbc.toml")
    p = load_params(MODELS / "chs_3mbc.toml",
                    overrides={"terrain.mu_y": 0.6, "terrain.friction_angle_deg": 25})
    assert p.terrain.mu_y == 0.6
    assert p.terrain.friction_angle == pytest.approx(math.radians(25.0))
    assert p.terrain.cohesion == base.terrain.cohesion  # rest from the preset


def test_preset_include_relative_to_model_file(tmp_path: Path) -> None:
    (tmp_path / "floors").mkdir()
    (tmp_path / "floors" / "mud.toml").write_text(
        "[terrain]\ncohesion = 5000\nfriction_angle_deg = 10\nshear_modulus = 0.05\n"
        "mu_x = 0.2\nmu_y = 0.3\n")
    data = _base()
    data["terrain"] = "floors/mud.toml"
    p = load_params(_write(tmp_path, data), overrides={"terrain.mu_x": 0.25})
    assert p.terrain.cohesion == 5000.0 and p.terrain.mu_x == 0.25


@pytest.mark.parametrize(("content", "key"), [
    ("[terrain]\ncohesion = 1\nfriction_angle_deg = 10\nshear_modulus = 0.05\nmu_x = 0\n",
     "terrain.mu_y"),
    ("[terrain]\ncohesion = 1\nfriction_angle_deg = 10\nshear_modulus = 0.05\nmu_x = 0\n"
     "mu_y = 0\nsand = 1\n", "terrain.sand"),
    ("[terrain]\ncohesion = -1\nfriction_angle_deg = 10\nshear_modulus = 0.05\nmu_x = 0\n"
     "mu_y = 0\n", "terrain.cohesion"),
    ("name = 'x'\n[terrain]\n", "name"),
])
def test_bad_preset_names_preset_file(tmp_path: Path, content: str, key: str) -> None:
    (tmp_path / "preset.toml").write_text(content)
    data = _base()
    data["terrain"] = "preset.toml"
    with pytest.raises(ModelFileError) as info:
        load_params(_write(tmp_path, data))
    assert "preset.toml" in str(info.value) and f"'{key}'" in str(info.value)


def test_missing_preset_is_model_file_error(tmp_path: Path) -> None:
    data = _base()
    data["terrain"] = "nowhere.toml"
    with pytest.raises(ModelFileError, match=r"bad\.toml: key 'terrain'.*nowhere\.toml"):
        load_params(_write(tmp_path, data))


def test_overrides() -> None:
    p = load_params(MODELS / "chs_3mbc.toml", overrides={
        "terrain.mu_y": 0.6, "mbc.mass": 21000, "smoothing.velocity": 0.005, "n_mbc": 5,
        "terrain.friction_angle_deg": 25})
    assert p.n_mbc == 5 and len(p.mbcs) == 5
    assert all(m.mass == 21000.0 for m in p.mbcs)
    assert p.smoothing.velocity == 0.005 and p.terrain.mu_y == 0.6


def test_shared_override_keeps_per_mbc_override(tmp_path: Path) -> None:
    path = _write(tmp_path, _base(), name="m.toml")  # MBC 2 has mass 21000 in [[mbc_overrides]]
    p = load_params(path, overrides={"mbc.mass": 19000, "mbc.tread": 2.3})
    assert [m.mass for m in p.mbcs] == [19000.0, 21000.0, 19000.0]
    assert all(m.tread == 2.3 for m in p.mbcs)


def test_overrides_do_not_modify_input() -> None:
    data = _base()
    frozen = copy.deepcopy(data)
    params_from_dict(data, overrides={"terrain.mu_y": 0.7, "n_mbc": 4})
    assert data == frozen


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: p.name)
def test_round_trip_json(path: Path) -> None:
    p = load_params(path, overrides={"terrain.friction_angle_deg": 27.3})
    text = json.dumps(p.to_dict())
    q = params_from_dict(json.loads(text))
    assert q == p and hash(q) == hash(p)
    assert q.to_dict()["terrain"]["friction_angle_deg"] == 27.3


def test_round_trip_with_mbc_overrides() -> None:
    p = params_from_dict(_base())
    assert p.mbcs[1].mass == 21000.0 and p.mbcs[0].mass == p.mbcs[2].mass
    d = p.to_dict()
    assert d["mbc_overrides"] == [{"index": 2, "mass": 21000.0}]
    assert params_from_dict(d) == p


def test_replace_and_with_overrides() -> None:
    p = load_params(MODELS / "chs_3mbc.toml")
    q = p.replace(terrain=p.terrain.replace(mu_y=0.7))
    assert q.terrain.mu_y == 0.7 and p.terrain.mu_y == 0.5
    five = p.replace(n_mbc=5)
    assert len(five.mbcs) == 5
    assert with_overrides(p, {"terrain.mu_y": 0.7}) == q
    with pytest.raises(ValueError, match="mu_y"):
        p.terrain.replace(mu_y=-1.0)


def test_frozen() -> None:
    p = load_params(MODELS / "chs_3mbc.toml")
    for obj, name in [(p, "n_mbc"), (p.terrain, "mu_y"), (p.mbcs[0], "mass"), (p.pig, "length"),
                      (p.dolly, "friction"), (p.smoothing, "force")]:
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, name, 1.0)
    assert isinstance(p.mbcs, tuple)


# --------------------------------------------------------------------------------------------
# valid extremes
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("changes", [
    {"terrain.cohesion": 0}, {"terrain.friction_angle_deg": 0}, {"terrain.mu_x": 0},
    {"terrain.mu_y": 0}, {"dolly.end_zone_friction": 0, "dolly.friction": 0},
    {"dolly.friction": 0, "formulation.name": "seed"},  # relaxed: the bristle needs friction
    # > 0 where end_zone_friction > 0 (tests/test_relaxed.py)
    {"mbc.cg_offset_x": 0, "mbc.cg_offset_y": 0}, {"mbc.cg_offset_x": -0.2,
                                                    "mbc.cg_offset_y": -0.1},
    {"terrain.friction_angle_deg": 89.9}, {"mbc.track_length": 7.6},
    {"mbc.rear_pin_offset": 3.8}, {"dolly.travel_max": 3.8}, {"n_mbc": 2}, {"n_mbc": 32},
    {"tail": True}, {"pig.length": 3.9},  # 3.2 + 3.9 + 0.5 = 7.6: just reaches
])
def test_valid_extremes_accepted(changes: dict[str, object]) -> None:
    p = params_from_dict(_base(), overrides=changes)
    assert isinstance(p, ModelParams)


# --------------------------------------------------------------------------------------------
# bad files: one case per class of error; message names the file and the dotted key
# --------------------------------------------------------------------------------------------

BAD_VALUES = [
    # unknown keys at every level
    ("colour", "red", "colour"),
    ("terrain.sand", 1.0, "terrain.sand"),
    ("mbc.wheels", 4, "mbc.wheels"),
    ("mbc_overrides[0].wheels", 4, "mbc_overrides[0].wheels"),
    # wrong types
    ("terrain.mu_y", True, "terrain.mu_y"),
    ("mbc.mass", "20 t", "mbc.mass"),
    ("pig.length", [12.2], "pig.length"),
    ("n_mbc", 3.0, "n_mbc"),
    ("n_mbc", True, "n_mbc"),
    ("tail", 0, "tail"),
    ("name", 3, "name"),
    ("smoothing", 0.01, "smoothing"),
    ("mbc_overrides[0].index", "2", "mbc_overrides[0].index"),
    # non-positive masses, inertias, lengths, widths, K, tread, smoothing scales
    ("mbc.mass", 0.0, "mbc.mass"),
    ("pig.mass", -5.0, "pig.mass"),
    ("dolly.mass", 0, "dolly.mass"),
    ("mbc.yaw_inertia", 0.0, "mbc.yaw_inertia"),
    ("pig.yaw_inertia", -1.0, "pig.yaw_inertia"),
    ("dolly.yaw_inertia", 0.0, "dolly.yaw_inertia"),
    ("mbc.track_length", 0.0, "mbc.track_length"),
    ("pig.length", -12.2, "pig.length"),
    ("mbc.body_length", 0.0, "mbc.body_length"),
    ("mbc.track_width", 0.0, "mbc.track_width"),
    ("pig.width", 0.0, "pig.width"),
    ("mbc.body_width", -2.8, "mbc.body_width"),
    ("mbc.tread", 0.0, "mbc.tread"),
    ("terrain.shear_modulus", 0.0, "terrain.shear_modulus"),
    ("smoothing.velocity", 0.0, "smoothing.velocity"),
    ("smoothing.force", -100.0, "smoothing.force"),
    ("mbc_overrides[0].mass", -1.0, "mbc_overrides[0].mass"),
    ("n_mbc", 0, "n_mbc"),
    # friction angle, negative friction coefficients and cohesion
    ("terrain.friction_angle_deg", 90.0, "terrain.friction_angle_deg"),
    ("terrain.friction_angle_deg", -1.0, "terrain.friction_angle_deg"),
    ("terrain.mu_x", -0.01, "terrain.mu_x"),
    ("terrain.mu_y", -0.1, "terrain.mu_y"),
    ("dolly.friction", -0.1, "dolly.friction"),
    ("dolly.end_zone_friction", -2.0, "dolly.end_zone_friction"),
    ("dolly.end_zone_friction", 0.05, "dolly.end_zone_friction"),  # below friction 0.1
    ("terrain.cohesion", -1.0, "terrain.cohesion"),
    ("terrain.cohesion", float("nan"), "terrain.cohesion"),
    ("mbc.cg_offset_x", float("inf"), "mbc.cg_offset_x"),
    # geometry
    ("dolly.travel_min", 3.5, "dolly.travel_min"),  # empty travel range
    ("dolly.travel_max", 0.4, "dolly.travel_min"),  # reversed travel range
    ("dolly.travel_max", 3.9, "dolly.travel_max"),  # beyond body_length / 2
    ("dolly.travel_min", -3.9, "dolly.travel_min"),
    ("dolly.end_zone_width", 1.5, "dolly.end_zone_width"),  # = half of 3 m travel
    ("dolly.end_zone_width", 0.0, "dolly.end_zone_width"),
    ("pig.length", 3.8, "pig.length"),  # 3.2 + 3.8 + 0.5 < 7.6: MBCs would overlap
    ("mbc.track_width", 2.2, "mbc.track_width"),  # = tread: tracks overlap
    ("mbc.track_length", 7.7, "mbc.track_length"),  # longer than the body
    ("mbc.rear_pin_offset", 3.81, "mbc.rear_pin_offset"),  # beyond body_length / 2
    ("mbc.rear_pin_offset", -0.1, "mbc.rear_pin_offset"),
    ("mbc_overrides[0].tread", 0.3, "mbc_overrides[0].tread"),  # overlap in MBC 2 only
    ("mbc.body_width", 2.5, "mbc.body_width"),  # < tread + track_width = 2.65 m
    ("mbc_overrides[0].body_width", 2.0, "mbc_overrides[0].body_width"),
    # mbc_overrides index
    ("mbc_overrides[0].index", 4, "mbc_overrides[0].index"),
    ("mbc_overrides[0].index", 0, "mbc_overrides[0].index"),
]


IMPLAUSIBLE = [
    ("mbc.mass", 1e300), ("mbc.mass", 1e-300), ("pig.mass", 1e300), ("dolly.mass", 1e-300),
    ("mbc.track_length", 1e300), ("pig.length", 1e-300), ("terrain.mu_y", 1e300),
    ("terrain.cohesion", 1e300), ("dolly.friction", 1e300), ("smoothing.velocity", 1e-300),
    ("smoothing.dolly_velocity", 1e300), ("terrain.shear_modulus", 1e-300),
    ("n_mbc", 1000), ("n_mbc", MAX_MBC + 1),
]


@pytest.mark.parametrize(("dotted", "value"), IMPLAUSIBLE,
                         ids=[f"{d}={v!r}" for d, v in IMPLAUSIBLE])
def test_implausible_value_is_an_error_quoting_the_range(tmp_path: Path, dotted: str,
                                                          value: object) -> None:
    data = _base()
    _set(data, dotted, value)
    with pytest.raises(ModelFileError) as info:
        load_params(_write(tmp_path, data))
    message = str(info.value)
    assert f"key '{dotted}'" in message and "plausible range [" in message, message


def test_unusual_value_warns_naming_file_and_key(tmp_path: Path) -> None:
    data = _base()
    _set(data, "dolly.friction", 0.9)  # possible (dry steel on steel: ~0.6-0.8), unusual
    path = _write(tmp_path, data)
    with pytest.warns(PlausibilityWarning, match=r"bad\.toml: key 'dolly\.friction': 0\.9 "
                                                 r"\[-\] is unusual"):
        p = load_params(path)
    assert p.dolly.friction == 0.9


def test_shipped_model_files_are_usual(recwarn) -> None:
    for path in MODEL_FILES:
        load_params(path)
    assert not [w for w in recwarn if issubclass(w.category, PlausibilityWarning)]


@pytest.mark.parametrize(("dotted", "value", "key"), BAD_VALUES,
                         ids=[f"{d}={v!r}" for d, v, _ in BAD_VALUES])
def test_bad_value(tmp_path: Path, dotted: str, value: object, key: str) -> None:
    data = _base()
    _set(data, dotted, value)
    with pytest.raises(ModelFileError) as info:
        load_params(_write(tmp_path, data))
    message = str(info.value)
    assert "bad.toml" in message and f"key '{key}'" in message
    assert info.value.key == key


@pytest.mark.parametrize("dotted", [
    "name", "n_mbc", "tail", "terrain", "mbc", "pig", "dolly", "smoothing",
    "terrain.mu_y", "terrain.friction_angle_deg", "mbc.tread", "pig.length",
    "dolly.end_zone_width", "smoothing.force", "mbc_overrides[0].index",
])
def test_missing_key(tmp_path: Path, dotted: str) -> None:
    data = _base()
    if dotted.startswith("mbc_overrides"):
        del data["mbc_overrides"][0]["index"]
    else:
        _delete(data, dotted)
    with pytest.raises(ModelFileError, match=rf"bad\.toml: key '{_re(dotted)}': missing"):
        load_params(_write(tmp_path, data))


def _re(text: str) -> str:
    return text.replace(".", r"\.").replace("[", r"\[").replace("]", r"\]")


def test_duplicate_mbc_override_index(tmp_path: Path) -> None:
    data = _base()
    data["mbc_overrides"].append({"index": 2, "tread": 2.3})
    with pytest.raises(ModelFileError, match=r"bad\.toml: key 'mbc_overrides\[1\]\.index'.*dup"):
        load_params(_write(tmp_path, data))


def test_mbc_override_index_checked_after_n_mbc_override(tmp_path: Path) -> None:
    path = _write(tmp_path, _base())
    with pytest.raises(ModelFileError, match=r"'mbc_overrides\[0\]\.index'.*1\.\.1"):
        load_params(path, overrides={"n_mbc": 1})


@pytest.mark.parametrize(("overrides", "key"), [
    ({"terrain.sand": 1.0}, "terrain.sand"),
    ({"mbc_overrides": []}, "mbc_overrides"),
    ({"wheel.mass": 1.0}, "wheel.mass"),
    ({"mbc.mass.kg": 1.0}, "mbc.mass.kg"),
    ({"terrain.friction_angle": 0.5}, "terrain.friction_angle"),  # file key is *_deg
    ({"terrain.mu_y": -0.1}, "terrain.mu_y"),  # known key, bad value
    ({"mbc.mass": "heavy"}, "mbc.mass"),
])
def test_bad_override(overrides: dict[str, object], key: str) -> None:
    path = MODELS / "chs_3mbc.toml"
    with pytest.raises(ModelFileError) as info:
        load_params(path, overrides=overrides)
    assert "chs_3mbc.toml (override)" in str(info.value)
    assert f"key '{key}'" in str(info.value)


def test_invalid_toml(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("name = \n")
    with pytest.raises(ModelFileError, match=r"broken\.toml: invalid TOML"):
        load_params(path)


def test_missing_file_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_params(tmp_path / "absent.toml")


# --------------------------------------------------------------------------------------------
# dataclasses built in code
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("cls", "kwargs", "field_name", "unit"), [
    (TerrainParams, {"cohesion": -1.0}, "cohesion", "Pa"),
    (TerrainParams, {"friction_angle_deg": 90.0}, "friction_angle_deg", "deg"),
    (TerrainParams, {"shear_modulus": 0.0}, "shear_modulus", "[m]"),
    (MBCParams, {"mass": True}, "mass", "kg"),
    (MBCParams, {"track_width": 3.0}, "track_width", " m"),
    (PigParams, {"length": "long"}, "length", "m"),
    (DollyParams, {"travel_min": 4.0}, "travel_min", " m"),
    (SmoothingParams, {"velocity": 0.0}, "velocity", "m/s"),
])
def test_dataclass_validation(cls: type, kwargs: dict[str, object], field_name: str,
                              unit: str) -> None:
    p = load_params(MODELS / "chs_3mbc.toml")
    existing = {TerrainParams: p.terrain, MBCParams: p.mbcs[0], PigParams: p.pig,
                DollyParams: p.dolly, SmoothingParams: p.smoothing}[cls]
    with pytest.raises(ParameterError) as info:
        dataclasses.replace(existing, **kwargs)
    assert isinstance(info.value, ValueError)
    assert f"{cls.__name__}.{field_name}" in str(info.value) and unit in str(info.value)


def test_ints_become_floats_and_model_params_checks() -> None:
    p = load_params(MODELS / "chs_3mbc.toml")
    s = SmoothingParams(velocity=1, force=2, dolly_velocity=1)
    assert isinstance(s.velocity, float) and s == SmoothingParams(velocity=1.0, force=2.0,
                                                                  dolly_velocity=1.0)
    with pytest.raises(ParameterError, match="mbcs"):
        p.replace(mbcs=p.mbcs[:2])
    with pytest.raises(ParameterError, match="n_mbc"):
        p.replace(n_mbc=0)
    built = ModelParams(name="t", n_mbc=2, tail=True, terrain=p.terrain,
                        mbcs=[p.mbcs[0], p.mbcs[0]],
                        pig=p.pig, dolly=p.dolly, smoothing=p.smoothing)
    assert built.source == "" and isinstance(built.mbcs, tuple) and built.n_pig == 2
    assert built == params_from_dict(built.to_dict())


def test_input_file_errors_share_one_base_and_message_format():
    from chs_ocp.mine.layout import MineError, layout_from_dict
    from chs_ocp.runs.scenario import ScenarioError

    with pytest.raises(ModelFileError) as model_error:
        params_from_dict(_base(), source="m.toml", overrides={"terrain.mu_y": -1.0})
    with pytest.raises(MineError) as mine_error:
        layout_from_dict({"entry_width": 6.0}, source="s.toml")
    for info in (model_error, mine_error):
        exc = info.value
        assert isinstance(exc, InputFileError) and isinstance(exc, ValueError)
        assert str(exc) == f"{exc.source}: key '{exc.key}': {exc.detail}"
    assert issubclass(ScenarioError, InputFileError)
    assert str(InputFileError("f.toml", "", "invalid TOML")) == "f.toml: invalid TOML"



PUBLISHED_SCHEMA = """
name = "three-MBC CHS on coal-dust floor"
n_mbc = 3
tail = false

[terrain]
cohesion = 1000.0
friction_angle_deg = 30.0
shear_modulus = 0.025
mu_x = 0.06
mu_y = 0.5

[mbc]
mass = 20000.0
yaw_inertia = 110000.0
track_length = 3.0
track_width = 0.45
tread = 2.2
cg_offset_x = 0.0
cg_offset_y = 0.0
rear_pin_offset = 3.2
body_length = 7.6
body_width = 2.8

[pig]
mass = 5000.0
yaw_inertia = 62000.0
length = 12.2
width = 1.2

[dolly]
mass = 500.0
yaw_inertia = 100.0
travel_min = 0.5
travel_max = 3.5
friction = 0.1
end_zone_width = 0.3
end_zone_friction = 2.0

[smoothing]
velocity = 0.01
force = 100.0
"""
"""The model file of DESIGN.md's published schema, verbatim (without its comments)."""


def test_published_schema_file_loads_with_the_added_keys_defaults(tmp_path):
    """A file written to the published schema (no smoothing.dolly_velocity, added later)
    loads with the documented default and one notice naming the file and the key."""
    from chs_ocp.config.model_file import ADDED_KEYS, SchemaNotice

    path = tmp_path / "published.toml"
    path.write_text(PUBLISHED_SCHEMA)
    with pytest.warns(SchemaNotice) as notices:
        params = load_params(path)
    assert params.smoothing.dolly_velocity == ADDED_KEYS["smoothing.dolly_velocity"] == 1e-4
    assert len(notices) == 1
    message = str(notices[0].message)
    assert str(path) in message and "smoothing.dolly_velocity" in message
    assert "\n" not in message


def test_added_key_notice_is_one_line_on_the_command_line(tmp_path, capsys):
    """``chs-ocp simulate`` of a scenario whose model file is of the published schema runs,
    and the notice is one line on stderr."""
    from chs_ocp.cli import EXIT_OK, main

    (tmp_path / "published.toml").write_text(PUBLISHED_SCHEMA)
    scenario = tmp_path / "s.toml"
    scenario.write_text('name = "s"\nmodel = "published.toml"\nrun = "simulate"\n'
                        '[simulate]\nt_final = 0.2\n[[controls]]\nt = 0.0\n'
                        'VtR = [0.1, 0.1, 0.1]\nVtL = [0.1, 0.1, 0.1]\n')
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == EXIT_OK
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "SchemaNotice" in line]
    assert len(lines) == 1 and "smoothing.dolly_velocity" in lines[0]
