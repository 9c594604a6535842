"""Declarations of configuration values, and the project's errors made from pydantic's.

Every table of every input file (model files, terrain presets, scenario files, option tables)
is declared once, as a pydantic dataclass or model whose fields are made by the helpers here:

- :func:`quantity`: a real number with its unit, a one-line description, a **plausible
  range** (hard bounds: a value outside is an error that quotes the range) and an optional
  **usual range** (a value outside is possible but unusual: :func:`unusual_values` lists it,
  the loaders warn with :class:`PlausibilityWarning`);
- :func:`integer`: a count or grid size with its limits (the limits keep a run within memory
  and time);
- :func:`option`: a boolean or a string; :func:`choice`: a ``StrEnum`` or a ``Literal``;
- :func:`table`: a nested table (or an array of tables).

Numbers, integers and booleans are **strict** (``"1.0"`` is not a number, ``true`` is not
``1``, ``2.0`` is not an integer); non-finite values are rejected unless a field allows
``inf``. The JSON Schema of a declaration (``pydantic.TypeAdapter(cls).json_schema()``)
carries the units (``"unit"``), the usual ranges (``"usual"``) and the keys added after the
published schema (``"added"``, see :func:`added_keys`).

Errors (:mod:`chs_ocp.config.problems`, whose names this module also offers, so that a
declaration needs one import). A pydantic ``ValidationError`` is turned into a
:class:`Problem` (the dotted keys
involved and a one-line detail such as ``"must be > 0 [kg] (plausible range (0, 1e+06]),
got -1"``) by :func:`problem_of`; file loaders raise it as their
:class:`chs_ocp.config.errors.InputFileError` naming the file, code that builds a declared
dataclass directly gets a :class:`ParameterError` (see :func:`declared`). Cross-field rules
are ``model_validator``\\ s raising :class:`RuleError`, which names the fields involved.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from typing import Any

import pydantic.dataclasses
from pydantic import ConfigDict, Field, ValidationError
from pydantic_core import PydanticUndefined

from chs_ocp.config.problems import Problem, RuleError, fields_of, inner_type, problem_of, unit_of

__all__ = [
    "REQUIRED",
    "TABLE_CONFIG",
    "ParameterError",
    "PlausibilityWarning",
    "Problem",
    "RuleError",
    "added_keys",
    "choice",
    "declared",
    "fields_of",
    "integer",
    "option",
    "problem_of",
    "quantity",
    "table",
    "unit_of",
    "unusual_values",
]

REQUIRED: Any = PydanticUndefined
"""Default of a field that has none (the key is required)."""

TABLE_CONFIG = ConfigDict(extra="forbid", allow_inf_nan=False)
"""pydantic configuration of every declared table: unknown keys and non-finite numbers are
errors."""


class ParameterError(ValueError):
    """Invalid value of a declared dataclass built in code (not from a file).

    The message names the class, the field and its unit, e.g.
    ``"TerrainParams.mu_y: must be >= 0 [-] (plausible range [0, 2]), got -0.1"``.

    Attributes
    ----------
    fields : tuple of str
        Field(s) involved, the first being the one reported (cross-field rules list more).
    detail : str
        What is wrong, with the unit.
    """

    def __init__(self, owner: str, fields: str | tuple[str, ...], detail: str) -> None:
        self.fields = (fields,) if isinstance(fields, str) else tuple(fields)
        self.detail = detail
        super().__init__(f"{owner}.{self.fields[0]}: {detail}")


class PlausibilityWarning(UserWarning):
    """A value is possible but outside its usual range (named with its file and key)."""


# --------------------------------------------------------------------------------------------
# field helpers
# --------------------------------------------------------------------------------------------


def quantity(unit: str, description: str, *, default: Any = REQUIRED,
             gt: float | None = None, ge: float | None = None, lt: float | None = None,
             le: float | None = None, usual: tuple[float, float] | None = None,
             added: float | None = None, allow_inf: bool = False) -> Any:
    """A real-number field: unit, description, plausible range and usual range.

    Parameters
    ----------
    unit : str
        SI unit (``"-"`` for dimensionless), e.g. ``"kg m^2"``.
    description : str
        One line, shown in the README tables and in editors.
    default : float or None, optional
        Default value; :data:`REQUIRED` (the default) makes the key required.
    gt, ge, lt, le : float, optional
        The plausible range (errors outside it).
    usual : (float, float), optional
        The usual range (a warning outside it).
    added : float, optional
        The field was added after the published schema; ``added`` is its documented default
        (a file without the key loads with it and a notice).
    allow_inf : bool, optional
        Accept ``inf`` (e.g. a straight-line radius).
    """
    extra: dict[str, Any] = {"unit": unit}
    if usual is not None:
        extra["usual"] = list(usual)
    if added is not None:
        extra["added"] = added
        default = added
    return Field(default, strict=True, gt=gt, ge=ge, lt=lt, le=le, description=description,
                 allow_inf_nan=allow_inf or None, json_schema_extra=extra)


def integer(description: str, *, ge: int, le: int, default: Any = REQUIRED,
            usual: tuple[int, int] | None = None) -> Any:
    """An integer field (a count or a grid size).

    Parameters
    ----------
    description : str
        One line.
    ge, le : int
        Its limits (errors outside: they keep a run within memory and time).
    default : int or None, optional
        Default value; :data:`REQUIRED` makes the key required.
    usual : (int, int), optional
        The usual range (a warning outside it).
    """
    extra: dict[str, Any] = {"unit": "-"}
    if usual is not None:
        extra["usual"] = list(usual)
    return Field(default, strict=True, ge=ge, le=le, description=description,
                 json_schema_extra=extra)


def option(description: str, *, default: Any = REQUIRED) -> Any:
    """A boolean or string field (strict: ``1`` is not ``true``).

    Parameters
    ----------
    description : str
        One line.
    default : bool or str, optional
        Default value; :data:`REQUIRED` makes the key required.
    """
    return Field(default, strict=True, description=description)


def choice(description: str, *, default: Any = REQUIRED) -> Any:
    """A field whose type is a ``StrEnum`` or a ``Literal`` (given by its value in files).

    Parameters
    ----------
    description : str
        One line.
    default : str, optional
        Default value; :data:`REQUIRED` makes the key required.
    """
    return Field(default, description=description)


def table(description: str, *, default: Any = REQUIRED, default_factory: Any = None) -> Any:
    """A field holding a nested table (a declared dataclass or model, or a list of them).

    Parameters
    ----------
    description : str
        One line.
    default : object, optional
        Default value (e.g. None for an optional table).
    default_factory : callable, optional
        Makes the default (e.g. the declaration itself: a table whose keys all default).
    """
    if default_factory is not None:
        return Field(default_factory=default_factory, description=description)
    return Field(default, description=description)


def declared(cls: type) -> type:
    """Make ``cls`` a frozen, keyword-only pydantic dataclass whose direct construction raises
    :class:`ParameterError` (a ``ValueError`` naming ``cls.field``) instead of pydantic's
    multi-line ``ValidationError``. Validation inside a bigger declaration (a file) is not
    affected: it keeps the full location for the file's error."""
    cls = pydantic.dataclasses.dataclass(frozen=True, kw_only=True, config=TABLE_CONFIG)(cls)
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        try:
            init(self, *args, **kwargs)
        except ValidationError as exc:
            problem = problem_of(exc, cls)
            raise ParameterError(cls.__name__, problem.keys, problem.detail) from None

    cls.__init__ = __init__  # type: ignore[method-assign]
    return cls


# --------------------------------------------------------------------------------------------
# walking declarations
# --------------------------------------------------------------------------------------------


def added_keys(root: Any, prefix: str = "") -> dict[str, float]:
    """Dotted keys of ``root`` (and its nested tables) added after the published schema, with
    their documented defaults."""
    found: dict[str, float] = {}
    for name, info in fields_of(root).items():
        key = f"{prefix}{name}"
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        if "added" in extra:
            found[key] = extra["added"]  # type: ignore[assignment]
        found.update(added_keys(inner_type(info.annotation), f"{key}."))
    return found


def unusual_values(obj: Any, prefix: str = "") -> Iterator[tuple[str, str]]:
    """``(dotted key, detail)`` for every value of a declared object outside its usual range
    (nested declarations, lists and tuples of them included)."""
    for name, info in fields_of(type(obj)).items():
        value = getattr(obj, name)
        key = f"{prefix}{name}"
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        usual = extra.get("usual")
        if usual is not None and isinstance(value, int | float) and not (
                usual[0] <= value <= usual[1]):
            yield key, (f"{value:g} [{extra['unit']}] is unusual (usually in "
                        f"[{usual[0]:g}, {usual[1]:g}]); check the value")
        items = value if isinstance(value, list | tuple) else [value]
        for i, item in enumerate(items):
            if fields_of(type(item)):
                sub = f"{key}[{i}]." if isinstance(value, list | tuple) else f"{key}."
                yield from unusual_values(item, sub)
