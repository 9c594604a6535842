"""Model files (TOML): loading, validation, terrain presets and dotted-key overrides.

A model file (schema in ``DESIGN.md``, sources of the shipped values in ``models/README.md``)
describes the train and its floor; each table becomes a dataclass of :mod:`chs_ocp.config.params`::

    name, n_mbc, tail
    [terrain]           c, phi, K, mu_x, mu_y        (eqs. 4.1, 4.18, 4.19)
    [mbc]               one MBC, shared by all        (eqs. 4.24-4.29)
    [[mbc_overrides]]   index = k plus keys of [mbc] that differ for MBC k (optional)
    [pig]               piggyback conveyor            (eqs. 4.30-4.41)
    [dolly]             dolly and its end zones       (sec. 4.4)
    [smoothing]         scales of the smooth sign/abs

Instead of a ``[terrain]`` table a model file may say ``terrain = "terrain/dry_sand.toml"``:
a path, relative to the model file, of a TOML file holding one ``[terrain]`` table (a terrain
preset). Overrides are applied on top of the preset.

:class:`ModelFile` declares the file (the tables are the declared dataclasses of
:mod:`chs_ocp.config.params`; :class:`TerrainPreset` a terrain preset file); its JSON Schema
is ``chs-ocp schema model``. :func:`load_params` and :func:`params_from_dict` report every
problem (unknown, missing or mistyped keys, values outside their plausible range, broken
cross-field rules) as a :class:`ModelFileError` naming the file and the dotted key, and warn
(:class:`chs_ocp.config.declare.PlausibilityWarning`) about values outside their usual range.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import pydantic
from pydantic import BaseModel, ValidationError, model_validator

from chs_ocp.config.declare import (
    TABLE_CONFIG,
    ParameterError,
    PlausibilityWarning,
    RuleError,
    added_keys,
    fields_of,
    integer,
    option,
    problem_of,
    table,
    unusual_values,
)
from chs_ocp.config.errors import InputFileError, read_toml
from chs_ocp.config.params import (
    MAX_MBC,
    DollyParams,
    FormulationParams,
    MBCParams,
    ModelParams,
    PigParams,
    SmoothingParams,
    TerrainParams,
)

__all__ = ["ADDED_KEYS", "MBCOverride", "ModelFile", "ModelFileError", "Overrides",
           "SchemaNotice", "TerrainPreset", "flatten_overrides", "load_params",
           "params_from_dict", "with_overrides"]


def flatten_overrides(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables to dotted keys: ``{"terrain": {"mu_y": 0.6}}`` -> ``{"terrain.mu_y": 0.6}``."""
    flat: dict[str, Any] = {}
    for name, value in table.items():
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(value, Mapping):
            flat.update(flatten_overrides(value, key))
        else:
            flat[key] = value
    return flat


Overrides = Annotated[dict[str, Any], pydantic.AfterValidator(flatten_overrides)]
"""A table of model overrides in a scenario file: dotted model keys (``"terrain.mu_y" = 0.6``)
or nested tables (``terrain.mu_y = 0.6``), flattened to dotted keys; the keys and values are
validated when the model is loaded with them."""


class SchemaNotice(UserWarning):
    """A model file lacks a key added after the published schema; its default is used."""


class ModelFileError(InputFileError):
    """A model file (or model dictionary) is invalid.

    The message names the file and the dotted key, e.g.
    ``"models/x.toml: key 'terrain.mu_y': must be >= 0 [-] (plausible range [0, 2]), got
    -0.1"``. Values set through ``overrides`` are reported with the source
    ``"<file> (override)"`` (see :class:`chs_ocp.config.errors.InputFileError`).
    """


def _optional(info: pydantic.fields.FieldInfo) -> tuple[Any, Any]:
    """``(float | None, field)``: the field of ``[mbc]`` as an optional per-MBC change."""
    changed = copy.copy(info)
    changed.default = None
    return float | None, changed


MBCOverride = pydantic.create_model(
    "MBCOverride",
    __config__=TABLE_CONFIG,
    __doc__="One ``[[mbc_overrides]]`` entry: the MBC's 1-based index and the keys of [mbc] "
            "that differ for it.",
    index=(int, integer("1-based number of the MBC that differs", ge=1, le=MAX_MBC)),
    **{name: _optional(info) for name, info in fields_of(MBCParams).items()},
)


class ModelFile(BaseModel):
    """A model file (schema in ``DESIGN.md``): the train and its floor."""

    model_config = TABLE_CONFIG

    name: str = option("human-readable model name")
    n_mbc: int = integer("number of MBCs N", ge=1, le=MAX_MBC, usual=(1, 8))
    tail: bool = option("true: the last pig rides a dolly on a fixed belt tailpiece")
    terrain: TerrainParams = table("the floor (eqs. 4.1, 4.18, 4.19), or the path of a terrain "
                                   "preset relative to the model file")
    mbc: MBCParams = table("one MBC, shared by all (eqs. 4.24-4.29)")
    mbc_overrides: list[MBCOverride] = table(  # type: ignore[valid-type]
        "MBCs that differ from [mbc]", default_factory=list)
    pig: PigParams = table("piggyback conveyor (eqs. 4.30-4.41)")
    dolly: DollyParams = table("dolly and its end zones (sec. 4.4)")
    smoothing: SmoothingParams = table("scales of the smooth sign/abs")
    formulation: FormulationParams = table("contact formulation (default: the seed's)",
                                           default_factory=FormulationParams)

    @model_validator(mode="after")
    def _indices(self) -> ModelFile:
        seen: dict[int, int] = {}
        for pos, entry in enumerate(self.mbc_overrides):
            key = f"mbc_overrides[{pos}].index"
            if entry.index > self.n_mbc:
                raise RuleError(key, f"MBC index out of range: must be in 1..{self.n_mbc}, got "
                                     f"{entry.index}")
            if entry.index in seen:
                raise RuleError(key, f"duplicate MBC index {entry.index} (also in "
                                     f"mbc_overrides[{seen[entry.index]}])")
            seen[entry.index] = pos
        return self


class TerrainPreset(BaseModel):
    """A terrain preset file (``models/terrain/*.toml``): one ``[terrain]`` table."""

    model_config = TABLE_CONFIG

    terrain: TerrainParams = table("the floor (eqs. 4.1, 4.18, 4.19)")


_TABLES = ("terrain", "mbc", "pig", "dolly", "smoothing", "formulation")
_TOP_SCALARS = ("name", "n_mbc", "tail")
_OVERRIDABLE = (*_TOP_SCALARS, "terrain",
                *(f"{t}.{k}" for t in _TABLES for k in fields_of(ModelFile.model_fields[t]
                                                                 .annotation)))
#: Keys added after the published schema (DESIGN.md), with their documented defaults: a file
#: written to the published schema loads, with a one-line notice (:class:`SchemaNotice`).
ADDED_KEYS: dict[str, float] = added_keys(ModelFile)


class _Loader:
    """Load one raw model dictionary; remembers where each value came from."""

    def __init__(self, source: str, base_dir: Path) -> None:
        self.source = source
        self.base_dir = base_dir
        self.origin: dict[str, str] = {}  # dotted key (or table) -> file label

    def where(self, key: str) -> str:
        if key in self.origin:
            return self.origin[key]
        return self.origin.get(key.split(".")[0], self.source)

    def error(self, keys: tuple[str, ...], detail: str) -> ModelFileError:
        """The error of the first of ``keys`` that was overridden, else of the first."""
        key = next((k for k in keys if k in self.origin), keys[0])
        return ModelFileError(self.where(key), key, detail)

    def apply_overrides(self, data: dict[str, Any], overrides: Mapping[str, object],
                        stage: str) -> None:
        """Apply ``overrides`` to ``data``; ``stage`` 'table' does only 'terrain' itself."""
        label = f"{self.source} (override)"
        if not isinstance(overrides, Mapping):
            raise ModelFileError(label, "", "overrides must be a mapping of dotted keys to "
                                            f"values, got {type(overrides).__name__}")
        for key, value in overrides.items():
            if not isinstance(key, str) or key not in _OVERRIDABLE:
                raise ModelFileError(label, str(key), f"unknown override key (known: "
                                                      f"{', '.join(_OVERRIDABLE)})")
            if (key == "terrain") != (stage == "table"):
                continue
            if "." not in key:
                data[key] = copy.deepcopy(value)
            else:
                name, field = key.split(".")
                part = data.setdefault(name, {})
                if not isinstance(part, dict):
                    raise self.error((name,), f"must be a table to apply override '{key}', "
                                              f"got {type(part).__name__}")
                part[field] = copy.deepcopy(value)
            self.origin[key] = label

    def resolve_terrain_preset(self, data: dict[str, Any]) -> None:
        """Replace ``terrain = "file.toml"`` by the ``[terrain]`` table of that file."""
        ref = data.get("terrain")
        if not isinstance(ref, str):
            return
        path = Path(ref) if Path(ref).is_absolute() else self.base_dir / ref
        label = os.fspath(path)
        try:
            preset = read_toml(path, ModelFileError)
        except OSError as exc:
            raise self.error(("terrain",), f"cannot read terrain preset '{label}': "
                                           f"{exc.strerror or exc}") from exc
        try:
            TerrainPreset.model_validate(preset)
        except ValidationError as exc:
            problem = problem_of(exc, TerrainPreset)
            raise ModelFileError(label, problem.keys[0], problem.detail) from None
        data["terrain"] = preset["terrain"]
        self.origin["terrain"] = label

    def fill_added_keys(self, data: dict[str, Any]) -> None:
        """Give keys added after the published schema their default, with a notice."""
        for key, default in ADDED_KEYS.items():
            name, field = key.split(".")
            part = data.get(name)
            if isinstance(part, dict) and field not in part:
                part[field] = default
                unit = fields_of(ModelFile.model_fields[name].annotation)[field]
                warnings.warn(f"{self.where(key)}: key '{key}' is not set (added after the "
                              f"published schema): using its default {default} "
                              f"{unit.json_schema_extra['unit']}",  # type: ignore[index]
                              SchemaNotice, stacklevel=4)

    def build(self, data: dict[str, Any]) -> ModelParams:
        try:
            file = ModelFile.model_validate(data)
        except ValidationError as exc:
            problem = problem_of(exc, ModelFile)
            raise self.error(problem.keys, problem.detail) from None
        mbcs = []
        per_mbc = {e.index: (pos, e.model_dump(exclude_none=True))
                   for pos, e in enumerate(file.mbc_overrides)}
        for index in range(1, file.n_mbc + 1):
            pos, changes = per_mbc.get(index, (None, {"index": index}))
            del changes["index"]
            try:
                mbcs.append(dataclasses.replace(file.mbc, **changes))
            except ParameterError as exc:
                keys = tuple(f"mbc_overrides[{pos}].{f}" if f in changes else f"mbc.{f}"
                             for f in exc.fields)
                key = next((k for k in keys if "overrides" in k), keys[0])
                raise self.error((key,), f"(MBC {index}) {exc.detail}") from None
        try:
            params = ModelParams(name=file.name, n_mbc=file.n_mbc, tail=file.tail,
                                 terrain=file.terrain, mbcs=tuple(mbcs), pig=file.pig,
                                 dolly=file.dolly, smoothing=file.smoothing,
                                 formulation=file.formulation, source=self.source)
        except ParameterError as exc:
            raise self.error(exc.fields, exc.detail) from None
        for key, detail in unusual_values(file):
            warnings.warn(f"{self.where(key)}: key '{key}': {detail}", PlausibilityWarning,
                          stacklevel=4)
        return params


def params_from_dict(data: Mapping[str, Any], source: str = "<dict>",
                     overrides: Mapping[str, object] | None = None) -> ModelParams:
    """Validate a model dictionary (the parsed TOML of a model file) into :class:`ModelParams`.

    Parameters
    ----------
    data : Mapping
        Model-file dictionary (schema in ``DESIGN.md``); not modified.
    source : str, optional
        Name used in error messages and stored as ``ModelParams.source``. If it names an
        existing file, a terrain preset path is resolved relative to that file's folder,
        otherwise relative to the current directory.
    overrides : Mapping[str, object], optional
        Dotted keys applied to ``data`` before validation, e.g. ``{"terrain.mu_y": 0.6,
        "mbc.mass": 21000, "n_mbc": 5}``. ``"mbc.X"`` sets the shared ``[mbc]`` table (MBCs
        that override ``X`` in ``[[mbc_overrides]]`` keep theirs); ``"terrain"`` with a string
        selects a terrain preset. Values are validated like file values (no string parsing).

    Returns
    -------
    ModelParams

    Raises
    ------
    ModelFileError
        On any invalid, unknown or missing key, naming the file and the dotted key.
    """
    base = Path(source)
    base_dir = base.parent if base.is_file() else Path.cwd()
    return _params_from_dict(data, source, base_dir, overrides)


def _params_from_dict(data: Mapping[str, Any], source: str, base_dir: Path,
                      overrides: Mapping[str, object] | None) -> ModelParams:
    if not isinstance(data, Mapping):
        raise ModelFileError(source, "", f"must be a table, got {type(data).__name__}")
    loader = _Loader(source, base_dir)
    raw: dict[str, Any] = copy.deepcopy(dict(data))
    overrides = {} if overrides is None else overrides
    loader.apply_overrides(raw, overrides, stage="table")
    loader.resolve_terrain_preset(raw)
    loader.apply_overrides(raw, overrides, stage="values")
    loader.fill_added_keys(raw)
    return loader.build(raw)


def load_params(path: str | os.PathLike[str],
                overrides: Mapping[str, object] | None = None) -> ModelParams:
    """Load and validate a TOML model file.

    Parameters
    ----------
    path : str or os.PathLike
        Model file, e.g. ``"models/chs_3mbc.toml"``.
    overrides : Mapping[str, object], optional
        Dotted-key overrides applied before validation (see :func:`params_from_dict`).

    Returns
    -------
    ModelParams
        With ``source`` set to ``str(path)``.

    Raises
    ------
    FileNotFoundError
        If the model file does not exist (other ``OSError`` subclasses likewise).
    ModelFileError
        If the file is not valid TOML or violates the schema or a physical rule.

    Examples
    --------
    >>> p = load_params("models/chs_3mbc.toml", overrides={"terrain.mu_y": 0.6})
    >>> p.n_mbc, p.terrain.mu_y
    (3, 0.6)
    """
    source = os.fspath(path)
    data = read_toml(source, ModelFileError)
    return _params_from_dict(data, source, Path(source).parent, overrides)


def with_overrides(params: ModelParams, overrides: Mapping[str, object]) -> ModelParams:
    """Return a copy of ``params`` with dotted-key ``overrides`` applied, as in
    :func:`load_params` (e.g. ``{"terrain.mu_y": 0.6, "n_mbc": 5}``)."""
    return params_from_dict(params.to_dict(), source=params.source or "<params>",
                            overrides=overrides)
