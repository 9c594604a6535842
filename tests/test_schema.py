"""The JSON Schemas of the input files (``chs_ocp.runs.schema``, ``chs-ocp schema``): the
shipped TOML files validate against them, the schemas and the loaders agree on single keys,
and the committed schemas and key tables are what the declarations generate."""

from __future__ import annotations

import copy
import functools
import json
import math
import os
import tomllib
import warnings
from pathlib import Path
from typing import Annotated, Any

import pydantic
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from chs_ocp.cli import EXIT_BAD_INPUT, EXIT_OK, main
from chs_ocp.config.declare import fields_of
from chs_ocp.config.model_file import ModelFile, ModelFileError, params_from_dict
from chs_ocp.runs.schema import DRAFT, FILE_KINDS, generated_files, json_schema, schema_file

ROOT = Path(__file__).resolve().parents[1]
REGENERATE = "run `.venv/bin/python -m chs_ocp.runs.schema` from the repository root"
SHIPPED = [pytest.param(kind, path, id=str(path.relative_to(ROOT)))
           for kind, file_kind in FILE_KINDS.items()
           for path in sorted(ROOT.glob(file_kind.files))]
BASE_FILE = ROOT / "models" / "mbc_coal_dust.toml"  # a valid model file, terrain inline
with BASE_FILE.open("rb") as _file:
    BASE = tomllib.load(_file)


@functools.cache
def validator(kind: str) -> Draft202012Validator:
    return Draft202012Validator(json_schema(kind))


def schema_errors(kind: str, data: Any) -> list[str]:
    """Messages of every schema violation of ``data``, with their JSON paths."""
    return [f"{e.json_path}: {e.message}" for e in validator(kind).iter_errors(data)]


def loader_accepts(data: dict[str, Any]) -> bool:
    """Whether the model-file loader accepts ``data`` (warnings of unusual values ignored)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            params_from_dict(data, source="<test>")
        except ModelFileError:
            return False
    return True


def with_value(keys: tuple[str, ...], value: Any) -> dict[str, Any]:
    """:data:`BASE` with the dotted key ``keys`` set to ``value``."""
    data = copy.deepcopy(BASE)
    (data.setdefault(keys[0], {}) if len(keys) == 2 else data)[keys[-1]] = value
    return data


@pytest.mark.parametrize("kind", list(FILE_KINDS))
def test_schema_is_a_draft_2020_12_schema(kind):
    schema = json_schema(kind)
    Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == DRAFT
    assert schema["title"].startswith("chs-ocp ")
    assert "$id" not in json.dumps(schema)


@pytest.mark.parametrize(("kind", "path"), SHIPPED)
def test_shipped_file_validates(kind, path):
    with path.open("rb") as file:
        assert schema_errors(kind, tomllib.load(file)) == []


@pytest.mark.parametrize(("kind", "path"), SHIPPED)
def test_shipped_file_names_its_schema(kind, path):
    """The first line is the ``#:schema`` directive of taplo / Even Better TOML, relative to
    the file."""
    schema = Path(os.path.relpath(ROOT / schema_file(kind), path.parent)).as_posix()
    assert path.read_text().splitlines()[0] == f"#:schema {schema}"


def test_committed_files_are_generated():
    stale = [str(path.relative_to(ROOT)) for path, text in generated_files(ROOT).items()
             if not path.is_file() or path.read_text() != text]
    assert stale == [], f"out of date: {', '.join(stale)}; {REGENERATE}"


def test_units_and_annotations_come_from_the_declarations():
    """Every declared leaf of the model file keeps its unit, usual range and ``added``
    default in the schema, and shows the unit in its description."""
    defs = json_schema("model")["$defs"]
    checked = 0
    for table in ("terrain", "mbc", "pig", "dolly", "smoothing"):
        declaration = ModelFile.model_fields[table].annotation
        for key, info in fields_of(declaration).items():
            prop = defs[declaration.__name__]["properties"][key]
            extra = info.json_schema_extra
            assert prop["unit"] == extra["unit"]
            assert prop["description"] == f"{info.description} [{extra['unit']}]"
            assert prop.get("usual") == extra.get("usual")
            assert prop.get("added") == extra.get("added")
            checked += 1
    assert checked == 5 + 10 + 4 + 7 + 3
    assert defs["SmoothingParams"]["properties"]["dolly_velocity"]["added"] == 1e-4
    assert "dolly_velocity" not in defs["SmoothingParams"]["required"]


def test_terrain_is_a_table_or_a_preset_path():
    assert schema_errors("model", with_value(("terrain",), "terrain/dry_sand.toml")) == []
    assert schema_errors("model", with_value(("terrain",), 3))


BAD = {
    "unknown top-level key": (("colour",), "red"),
    "unknown key in a table": (("mbc", "colour"), "red"),
    "string mass": (("mbc", "mass"), "20000"),
    "negative mass": (("mbc", "mass"), -1.0),
    "bool for a number": (("terrain", "mu_y"), True),
    "phi at 90 deg": (("terrain", "friction_angle_deg"), 90.0),
    "integer 1 for a bool": (("tail",), 1),
    "fractional n_mbc": (("n_mbc",), 2.5),
    "terrain neither table nor path": (("terrain",), 3),
    "mistyped override": (("mbc_overrides",), [{"index": 1, "mass": "heavy"}]),
    "override without index": (("mbc_overrides",), [{"mass": 21000.0}]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_schema_and_loader_reject(case):
    data = with_value(*BAD[case])
    assert schema_errors("model", data)
    assert not loader_accepts(data)


def test_schema_and_loader_reject_a_missing_table():
    data = copy.deepcopy(BASE)
    del data["pig"]
    assert schema_errors("model", data)
    assert not loader_accepts(data)


def leaves() -> list[tuple[tuple[str, ...], pydantic.fields.FieldInfo]]:
    """Every scalar key of a model file (dotted, as a tuple) with its declaration."""
    found = []
    for name, info in fields_of(ModelFile).items():
        for key, leaf in (fields_of(info.annotation) or {None: info}).items():
            if leaf.annotation in (float, int, bool, str):
                found.append(((name,) if key is None else (name, key), leaf))
    return found


def near_bounds(info: pydantic.fields.FieldInfo) -> st.SearchStrategy[float]:
    """The bounds of a field and the floats just beside them (0 for a field without)."""
    bounds = [float(getattr(m, a)) for m in info.metadata for a in ("gt", "ge", "lt", "le")
              if hasattr(m, a)]
    return st.sampled_from([x for b in bounds for x in (math.nextafter(b, -math.inf), b,
                                                       math.nextafter(b, math.inf))] or [0.0])


@pytest.mark.parametrize(("keys", "info"), [pytest.param(k, i, id=".".join(k))
                                            for k, i in leaves()])
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_schema_agrees_with_the_declaration(keys, info, data):
    """For any value of one key (in a valid file), the schema accepts it exactly when the
    key's declaration does, and the loader accepts only what the schema accepts (the
    loader also checks cross-field rules). The one known difference: JSON counts an
    integral float as an integer (``n_mbc = 2.0``), pydantic's strict int does not."""
    value = data.draw(st.one_of(
        near_bounds(info), st.floats(allow_nan=False, allow_infinity=False),
        st.integers(-10**7, 10**7), st.booleans(), st.text(max_size=3)))
    declared = pydantic.TypeAdapter(Annotated[info.annotation, info])
    try:
        declared.validate_python(value)
        declared_ok = True
    except pydantic.ValidationError:
        declared_ok = False
    doc = with_value(keys, value)
    schema_ok = not schema_errors("model", doc)
    if info.annotation is int and isinstance(value, float) and value.is_integer():
        assert not declared_ok
    else:
        assert schema_ok == declared_ok
    assert schema_ok or not loader_accepts(doc)


@pytest.mark.parametrize("kind", list(FILE_KINDS))
def test_cli_prints_the_schema(kind, capsys):
    assert main(["schema", kind]) == EXIT_OK
    assert json.loads(capsys.readouterr().out) == json_schema(kind)


def test_cli_writes_the_schema(tmp_path):
    out = tmp_path / "model.schema.json"
    assert main(["schema", "model", "--out", str(out)]) == EXIT_OK
    assert out.read_text() == (ROOT / schema_file("model")).read_text()


@pytest.mark.parametrize("where", ["directory", "missing directory", "empty"])
def test_cli_rejects_a_bad_out_path(where, tmp_path, capsys):
    out = {"directory": str(tmp_path), "missing directory": str(tmp_path / "no" / "x.json"),
           "empty": ""}[where]
    assert main(["schema", "model", "--out", out]) == EXIT_BAD_INPUT
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("chs-ocp: error: ") and captured.err.count("\n") == 1


def test_cli_rejects_an_unknown_kind(capsys):
    assert main(["schema", "bogus"]) == EXIT_BAD_INPUT
    assert "invalid choice" in capsys.readouterr().err
