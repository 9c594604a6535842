"""JSON Schemas and key tables of the input files, generated from their declarations.

Every file kind of :data:`FILE_KINDS` (``model``: :class:`chs_ocp.config.model_file.ModelFile`;
``terrain``: a terrain preset, :class:`chs_ocp.config.model_file.TerrainPreset`; ``scenario``:
:class:`chs_ocp.runs.scenario_tables.ScenarioFile`; ``sweep``: a sweep file,
:class:`chs_ocp.runs.sweep_table.SweepFile`) has

- a JSON Schema (draft 2020-12, :func:`json_schema`; ``chs-ocp schema KIND``) for editors: the
  repository ships it as ``schemas/<kind>.schema.json`` and every shipped TOML file names it
  in its first line (``#:schema ../schemas/model.schema.json``, read by taplo and Even Better
  TOML). Each property keeps the declaration's unit (``"unit"``), usual range (``"usual"``)
  and, for keys added after the published schema, their default (``"added"``); the unit is
  also appended to the description (``"mass m [kg]"``), which editors show;
- markdown key tables (:func:`key_tables`: key, type, unit, default, plausible range, usual
  range, description), one per table of the file, which the docs of :data:`DOCS` hold between
  ``<!-- generated: <kind>-file keys -->`` and ``<!-- end generated -->``.

The schema checks what a single key can be (types, plausible ranges, unknown and missing keys);
the cross-field rules of the declarations (e.g. ``track_width < tread``, the pig's reach) and
the usual ranges are left to the loaders. TOML has no null: a key whose declaration allows
``None`` (not given) is optional in the schema and never null. JSON has no NaN and counts
``2.0`` as an integer: such TOML values pass the schema, not the loaders.

``python -m chs_ocp.runs.schema``, run from the repository root, rewrites every generated
repository file (:func:`generated_files`); a test holds them equal to what the code generates.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from chs_ocp.config.model_file import ModelFile, TerrainPreset
from chs_ocp.runs.scenario_tables import ScenarioFile
from chs_ocp.runs.sweep_table import SweepFile

__all__ = ["DOCS", "DRAFT", "FILE_KINDS", "FileKind", "generated_files", "json_schema",
           "key_tables", "schema_file", "schema_text", "with_key_tables"]

DRAFT = "https://json-schema.org/draft/2020-12/schema"
"""The JSON Schema dialect of the generated schemas (``$schema``)."""

END_MARKER = "<!-- end generated -->"

_FIRST = ("description", "type", "properties", "required", "additionalProperties")
"""Keys of a schema written before its ``$defs`` (for readers of the schema files)."""


def _terrain_or_preset(schema: dict[str, Any]) -> None:
    """``terrain`` of a model file is a ``[terrain]`` table or the path of a terrain preset."""
    terrain = schema["properties"]["terrain"]
    terrain["anyOf"] = [{"$ref": terrain.pop("$ref")},
                        {"type": "string", "description": "path of a terrain preset file "
                         "(e.g. \"terrain/dry_sand.toml\"), relative to the model file"}]


@dataclasses.dataclass(frozen=True)
class FileKind:
    """One kind of input file.

    Attributes
    ----------
    declaration : type
        The pydantic model that validates a whole parsed file.
    title : str
        Title of its JSON Schema.
    files : str
        Glob of the shipped files of this kind, relative to the repository root.
    adjust : callable, optional
        Changes the generated schema in place where the loader accepts more than pydantic's
        schema says (the model file's ``terrain``: a preset path instead of a table).
    """

    declaration: type[BaseModel]
    title: str
    files: str
    adjust: Callable[[dict[str, Any]], None] | None = None


FILE_KINDS: dict[str, FileKind] = {
    "model": FileKind(ModelFile, "chs-ocp model file", "models/*.toml", _terrain_or_preset),
    "terrain": FileKind(TerrainPreset, "chs-ocp terrain preset", "models/terrain/*.toml"),
    "scenario": FileKind(ScenarioFile, "chs-ocp scenario file", "problems/*.toml"),
    "sweep": FileKind(SweepFile, "chs-ocp sweep file", "problems/sweeps/*.toml"),
}
"""The file kinds, by the name ``chs-ocp schema`` takes."""

DOCS: dict[str, str] = {"models/README.md": "model", "problems/README.md": "scenario",
                        "problems/sweeps/README.md": "sweep"}
"""Docs (relative to the repository root) holding generated key tables: path -> file kind."""


def schema_file(kind: str) -> str:
    """Path of the shipped schema of ``kind``, relative to the repository root."""
    return f"schemas/{kind}.schema.json"


# --------------------------------------------------------------------------------------------
# schemas
# --------------------------------------------------------------------------------------------


def _objects(schema: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The root object schema and every object of its ``$defs``."""
    yield schema
    yield from schema.get("$defs", {}).values()


def _properties(schema: dict[str, Any]) -> Iterator[dict[str, Any]]:
    for obj in _objects(schema):
        yield from obj.get("properties", {}).values()


def _summary(text: str) -> str:
    """The first paragraph of a docstring, on one line, with markdown code quotes (no
    ``:class:`` roles)."""
    return re.sub(r":\w+:`", "`", " ".join(text.split("\n\n")[0].split()).replace("``", "`"))


def _without_null(prop: dict[str, Any]) -> None:
    """Drop the ``null`` branch (and the ``None`` default) of an optional property."""
    if prop.get("default", ...) is None:
        del prop["default"]
    branches = [b for b in prop.get("anyOf", []) if b != {"type": "null"}]
    if "anyOf" in prop and len(branches) == 1:
        del prop["anyOf"]
        prop.update(branches[0])
    elif "anyOf" in prop:
        prop["anyOf"] = branches


def _declared(kind: str) -> dict[str, Any]:
    """The schema of ``kind`` as declared (and adjusted), descriptions without units."""
    file_kind = FILE_KINDS[kind]
    schema = file_kind.declaration.model_json_schema()
    for obj in _objects(schema):
        if "description" in obj:
            obj["description"] = _summary(obj["description"])
    for prop in _properties(schema):
        prop.pop("title", None)  # made from the key by pydantic ("Cg Offset X"): noise
        _without_null(prop)
    if file_kind.adjust is not None:
        file_kind.adjust(schema)
    return schema


def json_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a file kind of :data:`FILE_KINDS`.

    Parameters
    ----------
    kind : str
        ``"model"``, ``"terrain"`` or ``"scenario"``.

    Returns
    -------
    dict
        With ``$schema`` and ``title``, without ``$id``; every property with a unit says it in
        its description (``"mass m [kg]"``) and keeps ``unit``, ``usual`` and ``added``. A
        default of ``inf`` is left out (JSON has no infinity).
    """
    schema = _declared(kind)
    for prop in _properties(schema):
        if isinstance(prop.get("default"), float) and not math.isfinite(prop["default"]):
            del prop["default"]  # JSON has no inf; the description says it
        unit = f"[{prop['unit']}]" if "unit" in prop else ""
        if not prop.get("description", "").endswith(unit):
            prop["description"] = f"{prop.get('description', '')} {unit}".lstrip()
    schema.pop("title", None)
    first = {key: schema.pop(key) for key in _FIRST if key in schema}
    return {"$schema": DRAFT, "title": FILE_KINDS[kind].title, **first, **schema}


def schema_text(kind: str) -> str:
    """:func:`json_schema` as the text of a schema file (JSON, indent 2, final newline)."""
    return json.dumps(json_schema(kind), indent=2, allow_nan=False) + "\n"


# --------------------------------------------------------------------------------------------
# key tables
# --------------------------------------------------------------------------------------------


def _number(x: float) -> str:
    """``20``, ``0.001``, ``1e5`` (an exponent below 1e-3 and from 1e4 on), ``inf``."""
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x != 0 and not 1e-3 <= abs(x) < 1e4:
        mantissa, exponent = f"{x:.6e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{x:.6g}"


def _value(value: Any) -> str:
    """A default as it is written in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return _number(value)
    if isinstance(value, list):
        return f"[{', '.join(_value(v) for v in value)}]"
    return json.dumps(value)


def _branches(prop: dict[str, Any]) -> list[dict[str, Any]]:
    """The alternatives of a property (``anyOf``, ``oneOf``), or the property itself."""
    return prop.get("anyOf") or prop.get("oneOf") or [prop]


def _target(defs: dict[str, Any], prop: dict[str, Any]) -> dict[str, Any]:
    """The ``$defs`` entry a property refers to, or the property itself."""
    return defs[prop["$ref"].rsplit("/", 1)[-1]] if "$ref" in prop else prop


def _held_tables(defs: dict[str, Any], prop: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The tables (object schemas of ``$defs``) a property holds, itself or as its items."""
    for branch in (*_branches(prop), *_branches(prop.get("items", {}))):
        target = _target(defs, branch)
        if target is not branch and target.get("type") == "object":
            yield target


def _type(defs: dict[str, Any], prop: dict[str, Any]) -> str:
    """``number``, ``table or string``, ``one of `a`, `b` ``, ``array of 1-20 numbers``."""
    prop = _target(defs, prop)
    if "anyOf" in prop or "oneOf" in prop:
        return " or ".join(dict.fromkeys(_type(defs, b) for b in _branches(prop)))
    if "enum" in prop:
        return "one of " + ", ".join(f"`{_value(v)}`" for v in prop["enum"])
    if "const" in prop:
        return f"`{_value(prop['const'])}`"
    kind = prop.get("type", "any")
    if kind != "array":
        return "table" if kind == "object" else kind
    items = [prop["items"]] if "items" in prop else prop.get("prefixItems", [{}])
    item = " or ".join(dict.fromkeys(_type(defs, i) for i in items))
    low, high = prop.get("minItems", 0), prop.get("maxItems")
    count = (f"{low} " if low == high else f"{low}-{high} " if high else
             f"{low} or more " if low else "")
    return f"array of {count}" + ("tables" if item == "table" else f"{item}s")


def _interval(prop: dict[str, Any]) -> str:
    """``[0, 90)`` from the bounds of a property (or of its items), ``""`` without bounds."""
    low = (f"[{_number(prop['minimum'])}" if "minimum" in prop else
           f"({_number(prop['exclusiveMinimum'])}" if "exclusiveMinimum" in prop else None)
    high = (f"{_number(prop['maximum'])}]" if "maximum" in prop else
            f"{_number(prop['exclusiveMaximum'])})" if "exclusiveMaximum" in prop else None)
    if low is None and high is None:
        if isinstance(prop.get("items"), dict):
            return _interval(prop["items"])
        bounded = [b for b in _branches(prop) if b is not prop and _interval(b)]
        return _interval(bounded[0]) if bounded else ""  # e.g. a length: number or "20 ft"
    return f"{low or '(-inf'}, {high or 'inf)'}"


def _row(defs: dict[str, Any], key: str, prop: dict[str, Any], required: bool) -> str:
    default = ("required" if required else
               _value(prop["default"]) if "default" in prop else "optional")
    usual = prop.get("usual")
    description = prop.get("description", "")
    if "added" in prop:
        description += " (added after the published schema)"
    cells = [f"`{key}`", _type(defs, prop), prop.get("unit", ""), default, _interval(prop),
             _interval({"minimum": usual[0], "maximum": usual[1]}) if usual else "",
             description.replace("|", "\\|")]
    return "| " + " | ".join(cells) + " |"


def _tables(defs: dict[str, Any], obj: dict[str, Any], header: str,
            dotted: str = "") -> Iterator[str]:
    """The table of ``obj`` (at the dotted key ``dotted``) under ``header``, then those of the
    tables it holds (each form of a table that has several)."""
    required = set(obj.get("required", ()))
    props = obj.get("properties", {})
    yield (f"**{header}** {obj.get('description', '')}\n\n"
           "| key | type | unit | default | plausible range | usual range | description |\n"
           "|---|---|---|---|---|---|---|\n"
           + "\n".join(_row(defs, key, prop, key in required) for key, prop in props.items()))
    for key, prop in props.items():
        inner = f"{dotted}{key}"
        name = f"`[[{inner}]]`" if prop.get("type") == "array" else f"`[{inner}]`"
        for table in _held_tables(defs, prop):
            yield from _tables(defs, table, name, f"{inner}.")


def key_tables(kind: str) -> str:
    """Markdown tables of the keys of a file kind: the top level, then one per table.

    Columns: key, type, unit, default (``required`` for a required key, ``optional`` for one
    without default), plausible range (values outside are errors), usual range (values
    outside are warned about), description.
    """
    schema = _declared(kind)
    return "\n\n".join(_tables(schema.get("$defs", {}), schema, "Top level.")) + "\n"


def _start_marker(kind: str) -> str:
    return f"<!-- generated: {kind}-file keys -->"


def with_key_tables(text: str, kind: str) -> str:
    """``text`` (a markdown document) with the block between the markers of ``kind`` replaced
    by :func:`key_tables`.

    Raises
    ------
    ValueError
        If ``text`` lacks the start marker, or the end marker after it.
    """
    start = text.find(_start_marker(kind))
    end = text.find(END_MARKER, start)
    if start < 0 or end < 0:
        raise ValueError(f"no '{_start_marker(kind)}' ... '{END_MARKER}' block")
    head = text[:start + len(_start_marker(kind))]
    return f"{head}\n\n{key_tables(kind)}\n{text[end:]}"


def generated_files(root: Path) -> dict[Path, str]:
    """Every generated file of the repository at ``root`` with the text it must have: the
    shipped schemas (``schemas/<kind>.schema.json``) and the docs of :data:`DOCS` with their
    key tables."""
    files = {root / schema_file(kind): schema_text(kind) for kind in FILE_KINDS}
    for doc, kind in DOCS.items():
        files[root / doc] = with_key_tables((root / doc).read_text(), kind)
    return files


def main() -> None:
    """Rewrite the generated files of the repository in the current directory."""
    for path, text in generated_files(Path.cwd()).items():
        if not path.is_file() or path.read_text() != text:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
