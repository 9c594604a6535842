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

:func:`load_params` and :func:`params_from_dict` report every problem (unknown, missing or
mistyped keys, the dataclasses' :class:`chs_ocp.config.params.ParameterError`) as a
:class:`ModelFileError` naming the file and the dotted key.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from chs_ocp.config.errors import InputFileError, read_toml
from chs_ocp.config.params import (
    DollyParams,
    MBCParams,
    ModelParams,
    ParameterError,
    PigParams,
    SmoothingParams,
    TerrainParams,
    _fmt,
    _is_number,
)

__all__ = ["ADDED_KEYS", "ModelFileError", "SchemaNotice", "load_params", "params_from_dict",
           "with_overrides"]


class SchemaNotice(UserWarning):
    """A model file lacks a key added after the published schema; its default is used."""


class ModelFileError(InputFileError):
    """A model file (or model dictionary) is invalid.

    The message names the file and the dotted key, e.g.
    ``"models/x.toml: key 'terrain.mu_y': must be >= 0 [-], got -0.1"``. Values set through
    ``overrides`` are reported with the source ``"<file> (override)"`` (see
    :class:`chs_ocp.config.errors.InputFileError`).
    """


_TABLES: dict[str, tuple[str, ...]] = {
    "terrain": TerrainParams.FILE_KEYS,
    "mbc": tuple(f.name for f in dataclasses.fields(MBCParams)),
    "pig": tuple(f.name for f in dataclasses.fields(PigParams)),
    "dolly": tuple(f.name for f in dataclasses.fields(DollyParams)),
    "smoothing": tuple(f.name for f in dataclasses.fields(SmoothingParams)),
}
#: Keys added after the published schema (DESIGN.md), with their documented defaults: a file
#: written to the published schema loads, with a one-line notice (:class:`SchemaNotice`).
ADDED_KEYS: dict[str, float] = {"smoothing.dolly_velocity": 1e-4}
_TOP_SCALARS = ("name", "n_mbc", "tail")
_REQUIRED = (*_TOP_SCALARS, *_TABLES)
_OPTIONAL = ("mbc_overrides",)
_UNITS: dict[str, str] = {
    **{f"{t}.{f.name}": f.metadata["unit"]
       for t, cls in (("mbc", MBCParams), ("pig", PigParams), ("dolly", DollyParams),
                      ("smoothing", SmoothingParams), ("terrain", TerrainParams))
       for f in dataclasses.fields(cls)},
    "terrain.friction_angle_deg": "deg",
}


class _Loader:
    """Validate one raw model dictionary; remembers where each value came from."""

    def __init__(self, source: str, base_dir: Path) -> None:
        self.source = source
        self.base_dir = base_dir
        self.origin: dict[str, str] = {}  # dotted key (or table) -> file label

    def where(self, key: str) -> str:
        if key in self.origin:
            return self.origin[key]
        return self.origin.get(key.split(".")[0], self.source)

    def error(self, key: str, detail: str) -> ModelFileError:
        return ModelFileError(self.where(key), key, detail)

    # -- raw-dict stages -------------------------------------------------------------------

    def apply_overrides(self, data: dict[str, Any], overrides: Mapping[str, object],
                        stage: str) -> None:
        """Apply ``overrides`` to ``data``; ``stage`` 'table' does only 'terrain' itself."""
        label = f"{self.source} (override)"
        if not isinstance(overrides, Mapping):
            raise ModelFileError(label, "", "overrides must be a mapping of dotted keys to "
                                            f"values, got {type(overrides).__name__}")
        for key, value in overrides.items():
            if not isinstance(key, str):
                raise ModelFileError(label, str(key), "override keys must be strings")
            parts = key.split(".")
            if len(parts) == 1 and key in (*_TOP_SCALARS, "terrain"):
                if (key == "terrain") == (stage == "table"):
                    data[key] = copy.deepcopy(value)
                    self.origin[key] = label
                continue
            if len(parts) != 2 or parts[0] not in _TABLES or parts[1] not in _TABLES[parts[0]]:
                known = ", ".join([*_TOP_SCALARS, "terrain"]
                                  + [f"{t}.{k}" for t, keys in _TABLES.items() for k in keys])
                raise ModelFileError(label, key, f"unknown override key (known: {known})")
            if stage == "table":
                continue
            table = data.setdefault(parts[0], {})
            if not isinstance(table, dict):
                raise self.error(parts[0], "must be a table to apply override "
                                           f"'{key}', got {type(table).__name__}")
            table[parts[1]] = copy.deepcopy(value)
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
            raise self.error("terrain", f"cannot read terrain preset '{label}': "
                                        f"{exc.strerror or exc}") from exc
        unknown = sorted(set(preset) - {"terrain"})
        if unknown:
            raise ModelFileError(label, unknown[0],
                                 "unknown key (a terrain preset holds only a [terrain] table)")
        if "terrain" not in preset:
            raise ModelFileError(label, "terrain", "missing required table")
        data["terrain"] = preset["terrain"]
        self.origin["terrain"] = label

    def check_structure(self, data: dict[str, Any]) -> None:
        """Unknown keys, missing keys and types, at every level."""
        for key in data:
            if key not in _REQUIRED and key not in _OPTIONAL:
                raise self.error(key, "unknown key")
        for key in _REQUIRED:
            if key not in data:
                raise self.error(key, "missing required key")
        if not isinstance(data["name"], str):
            raise self.error("name", f"must be a string, got {type(data['name']).__name__}")
        n_mbc = data["n_mbc"]
        if isinstance(n_mbc, bool) or not isinstance(n_mbc, int):
            raise self.error("n_mbc", f"must be an integer [-], got {type(n_mbc).__name__} "
                                      f"{_fmt(n_mbc)}")
        if n_mbc < 1:
            raise self.error("n_mbc", f"must be >= 1 [-], got {n_mbc}")
        if not isinstance(data["tail"], bool):
            raise self.error("tail", f"must be a boolean, got {type(data['tail']).__name__}")
        for table, keys in _TABLES.items():
            self.check_table(data[table], table, keys, required=True)
        entries = data.get("mbc_overrides", [])
        if not isinstance(entries, list):
            raise self.error("mbc_overrides",
                             f"must be an array of tables, got {type(entries).__name__}")
        seen: dict[int, int] = {}
        for pos, entry in enumerate(entries):
            prefix = f"mbc_overrides[{pos}]"
            if not isinstance(entry, Mapping):
                raise self.error(prefix, f"must be a table, got {type(entry).__name__}")
            if "index" not in entry:
                raise self.error(f"{prefix}.index", "missing required key")
            rest = {k: v for k, v in entry.items() if k != "index"}
            self.check_table(rest, prefix, _TABLES["mbc"], required=False, unit_table="mbc")
            index = entry["index"]
            if isinstance(index, bool) or not isinstance(index, int):
                raise self.error(f"{prefix}.index", f"must be an integer (1-based MBC number), "
                                                    f"got {type(index).__name__} {_fmt(index)}")
            if not 1 <= index <= n_mbc:
                raise self.error(f"{prefix}.index",
                                 f"MBC index out of range: must be in 1..{n_mbc}, got {index}")
            if index in seen:
                raise self.error(f"{prefix}.index", f"duplicate MBC index {index} (also in "
                                                    f"mbc_overrides[{seen[index]}])")
            seen[index] = pos

    def check_table(self, table: object, prefix: str, keys: tuple[str, ...], *,
                    required: bool, unit_table: str | None = None) -> None:
        if not isinstance(table, Mapping):
            raise self.error(prefix, f"must be a table, got {type(table).__name__}")
        for key in table:
            if key not in keys:
                raise self.error(f"{prefix}.{key}", "unknown key")
        if required:
            for key in keys:
                dotted = f"{prefix}.{key}"
                if key in table:
                    continue
                if dotted not in ADDED_KEYS:
                    raise self.error(dotted, "missing required key")
                table[key] = ADDED_KEYS[dotted]
                warnings.warn(f"{self.where(dotted)}: key '{dotted}' is not set (added after "
                              f"the published schema): using its default {ADDED_KEYS[dotted]} "
                              f"{_UNITS[dotted]}", SchemaNotice, stacklevel=2)
        for key, value in table.items():
            if not _is_number(value):
                unit = _UNITS[f"{unit_table or prefix}.{key}"]
                raise self.error(f"{prefix}.{key}", f"must be a number [{unit}], got "
                                                    f"{type(value).__name__} {_fmt(value)}")

    # -- dataclass stage -------------------------------------------------------------------

    def build(self, data: dict[str, Any]) -> ModelParams:
        terrain_raw = dict(data["terrain"])
        phi_deg = terrain_raw.pop("friction_angle_deg")
        if not (math.isfinite(phi_deg) and 0.0 <= phi_deg < 90.0):
            raise self.error("terrain.friction_angle_deg",
                             f"must be in [0, 90) [deg], got {phi_deg:g}")
        terrain = self.make(TerrainParams, "terrain", friction_angle=math.radians(phi_deg),
                            **terrain_raw)
        shared = self.make(MBCParams, "mbc", **data["mbc"])
        per_mbc: dict[int, tuple[int, dict[str, Any]]] = {
            e["index"]: (pos, {k: v for k, v in e.items() if k != "index"})
            for pos, e in enumerate(data.get("mbc_overrides", []))
        }
        mbcs = []
        for index in range(1, data["n_mbc"] + 1):
            if index not in per_mbc:
                mbcs.append(shared)
                continue
            pos, changes = per_mbc[index]
            try:
                mbcs.append(dataclasses.replace(shared, **changes))
            except ParameterError as exc:
                involved = [f for f in exc.fields if f in changes] or [exc.fields[0]]
                key = (f"mbc_overrides[{pos}].{involved[0]}" if involved[0] in changes
                       else f"mbc.{involved[0]}")
                raise self.error(key, f"(MBC {index}) {exc.detail}") from exc
        pig = self.make(PigParams, "pig", **data["pig"])
        dolly = self.make(DollyParams, "dolly", **data["dolly"])
        smoothing = self.make(SmoothingParams, "smoothing", **data["smoothing"])
        try:
            return ModelParams(name=data["name"], n_mbc=data["n_mbc"], tail=data["tail"],
                               terrain=terrain, mbcs=tuple(mbcs), pig=pig, dolly=dolly,
                               smoothing=smoothing, source=self.source)
        except ParameterError as exc:
            overridden = [k for k in exc.fields if k in self.origin]
            raise self.error((overridden or list(exc.fields))[0], exc.detail) from exc

    def make(self, cls: type, table: str, **values: Any) -> Any:
        try:
            return cls(**values)
        except ParameterError as exc:
            # report the involved field that was overridden, if any, else the primary one
            names = ["friction_angle_deg" if f == "friction_angle" else f for f in exc.fields]
            overridden = [f for f in names if f"{table}.{f}" in self.origin]
            key = f"{table}.{(overridden or names)[0]}"
            raise self.error(key, exc.detail) from exc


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
    loader.check_structure(raw)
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
