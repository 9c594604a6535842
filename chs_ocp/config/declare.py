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

Errors. A pydantic ``ValidationError`` is turned into a :class:`Problem` (the dotted keys
involved and a one-line detail such as ``"must be > 0 [kg] (plausible range (0, 1e+06]),
got -1"``) by :func:`problem_of`; file loaders raise it as their
:class:`chs_ocp.config.errors.InputFileError` naming the file, code that builds a declared
dataclass directly gets a :class:`ParameterError` (see :func:`declared`). Cross-field rules
are ``model_validator``\\ s raising :class:`RuleError`, which names the fields involved.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Iterator
from typing import Any

import annotated_types
import pydantic
import pydantic.dataclasses
from pydantic import ConfigDict, Field, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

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
    "field_at",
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


class RuleError(ValueError):
    """A cross-field rule of a declaration is broken (raised inside a ``model_validator``).

    Parameters
    ----------
    fields : str or tuple of str
        The fields involved, relative to the declaration (dotted for nested ones, e.g.
        ``"pig.length"``); the first is the one reported unless a loader knows that another
        one was overridden.
    detail : str
        What is wrong, with the values and units.
    """

    def __init__(self, fields: str | tuple[str, ...], detail: str) -> None:
        self.fields = (fields,) if isinstance(fields, str) else tuple(fields)
        self.detail = detail
        super().__init__(detail)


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


def integer(description: str, *, ge: int, le: int, default: Any = REQUIRED) -> Any:
    """An integer field (a count or a grid size) with its limits ``[ge, le]``."""
    return Field(default, strict=True, ge=ge, le=le, description=description,
                 json_schema_extra={"unit": "-"})


def option(description: str, *, default: Any = REQUIRED) -> Any:
    """A boolean or string field (strict: ``1`` is not ``true``)."""
    return Field(default, strict=True, description=description)


def choice(description: str, *, default: Any = REQUIRED) -> Any:
    """A field whose type is a ``StrEnum`` or a ``Literal`` (given by its value in files)."""
    return Field(default, description=description)


def table(description: str, *, default: Any = REQUIRED, default_factory: Any = None) -> Any:
    """A field holding a nested table (a declared dataclass or model, or a list of them)."""
    if default_factory is not None:
        return Field(default_factory=default_factory, description=description)
    return Field(default, description=description)


def declared(cls: type) -> type:
    """Make ``cls`` a frozen pydantic dataclass whose direct construction raises
    :class:`ParameterError` (a ``ValueError`` naming ``cls.field``) instead of pydantic's
    multi-line ``ValidationError``. Validation inside a bigger declaration (a file) is not
    affected: it keeps the full location for the file's error."""
    cls = pydantic.dataclasses.dataclass(frozen=True, config=TABLE_CONFIG)(cls)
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


def fields_of(tp: Any) -> dict[str, FieldInfo]:
    """The pydantic fields of a declared dataclass or model (``{}`` for other types)."""
    fields = getattr(tp, "__pydantic_fields__", None)
    return dict(fields) if isinstance(fields, dict) else {}


def _unwrap(tp: Any) -> Any:
    """``X`` of ``Annotated[X, ...]`` and of ``X | None``."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType) and type(None) in typing.get_args(tp):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            tp = args[0] if len(args) == 1 else typing.Union[tuple(args)]  # noqa: UP007
        else:
            return tp


def _inner(tp: Any) -> Any:
    """The declaration inside ``X | None``, ``list[X]``, ``tuple[X, ...]``, ``Annotated``."""
    tp = _unwrap(tp)
    if typing.get_origin(tp) in (list, tuple):
        return _inner(typing.get_args(tp)[0])
    return tp


def _member(tp: Any, tag: str) -> Any:
    """The member of the union ``tp`` that a validation-error location names by ``tag`` (a
    ``Tag``, the value of a ``Literal`` discriminator or a class name); None if none does."""
    tp = _unwrap(tp)
    if typing.get_origin(tp) not in (typing.Union, types.UnionType):
        return None
    for member in typing.get_args(tp):
        tags = [m.tag for m in getattr(member, "__metadata__", ()) if isinstance(m, pydantic.Tag)]
        cls = _unwrap(member)
        kind = fields_of(cls).get("kind")
        values = typing.get_args(kind.annotation) if kind is not None else ()
        if tag in tags or tag in values or tag == getattr(cls, "__name__", None):
            return cls
    return None


def _walk(root: Any, loc: tuple[str | int, ...]) -> tuple[tuple[str | int, ...],
                                                          FieldInfo | None]:
    """The location without union tags, and the field it points at (None if not a field)."""
    tp, info, clean = root, None, []
    for pos, part in enumerate(loc):
        if isinstance(part, int):
            clean.append(part)
            continue
        member = _member(tp, part) if typing.get_origin(_unwrap(tp)) not in (list, tuple) \
            else _member(typing.get_args(_unwrap(tp))[0], part)
        if member is not None:
            tp = member
            continue
        clean.append(part)
        info = fields_of(_inner(tp)).get(part)
        if info is None:
            return (*clean, *loc[pos + 1:]), None
        tp = info.annotation
    return tuple(clean), info


def field_at(root: Any, loc: tuple[str | int, ...]) -> FieldInfo | None:
    """The field a validation error location points at (``None`` if it is not a field)."""
    return _walk(root, loc)[1]


def added_keys(root: Any, prefix: str = "") -> dict[str, float]:
    """Dotted keys of ``root`` (and its nested tables) added after the published schema, with
    their documented defaults."""
    found: dict[str, float] = {}
    for name, info in fields_of(root).items():
        key = f"{prefix}{name}"
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        if "added" in extra:
            found[key] = extra["added"]  # type: ignore[assignment]
        found.update(added_keys(_inner(info.annotation), f"{key}."))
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


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Problem:
    """One invalid value: the dotted keys involved (the reported one first) and what is wrong.

    Attributes
    ----------
    keys : tuple of str
        Dotted keys, e.g. ``("mbc_overrides[0].tread", "mbc_overrides[0].track_width")``;
        ``("",)`` for the whole input.
    detail : str
        One line, with units and the plausible range where there is one.
    """

    keys: tuple[str, ...]
    detail: str


def _dotted(prefix: str, loc: tuple[str | int, ...]) -> str:
    key = prefix
    for part in loc:
        key = f"{key}[{part}]" if isinstance(part, int) else (f"{key}.{part}" if key else part)
    return key


def _range(info: FieldInfo | None) -> str:
    """``" (plausible range (0, 1e+06])"`` from a field's bounds, ``""`` without bounds."""
    if info is None:
        return ""
    low = high = None
    for m in info.metadata:
        if isinstance(m, annotated_types.Gt):
            low = f"({m.gt:g}"
        elif isinstance(m, annotated_types.Ge):
            low = f"[{m.ge:g}"
        elif isinstance(m, annotated_types.Lt):
            high = f"{m.lt:g})"
        elif isinstance(m, annotated_types.Le):
            high = f"{m.le:g}]"
    if low is None and high is None:
        return ""
    return f" (plausible range {low or '(-inf'}, {high or 'inf)'})"


def _unit(info: FieldInfo | None) -> str:
    extra = info.json_schema_extra if info is not None else None
    return f" [{extra['unit']}]" if isinstance(extra, dict) and "unit" in extra else ""


def unit_of(cls: Any, name: str) -> str:
    """``" [unit]"`` of the field ``name`` of a declaration (``""`` if it has none)."""
    return _unit(fields_of(cls).get(name))


def _value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, dict | list) and len(repr(value)) > 60:
        return type(value).__name__
    return repr(value)


_KINDS = {
    "float_type": "a number", "int_type": "an integer", "int_from_float": "an integer",
    "bool_type": "true or false", "string_type": "a string", "dict_type": "a table",
    "model_type": "a table", "dataclass_type": "a table", "model_attributes_type": "a table",
    "dataclass_args_type": "a table", "list_type": "an array", "tuple_type": "an array",
}
_TAGS = ("union_tag_invalid", "union_tag_not_found")
_UNKNOWN = ("extra_forbidden", "unexpected_keyword_argument")
_BOUNDS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="),
           "less_than": ("lt", "<"), "less_than_equal": ("le", "<=")}


def _detail(error: Any, info: FieldInfo | None) -> str:
    kind, value, ctx = error["type"], error.get("input"), error.get("ctx") or {}
    unit = _unit(info)
    if kind in ("missing", "missing_keyword_argument", "missing_argument"):
        return f"missing required key{unit}"
    if kind in _UNKNOWN:
        return "unknown key"
    if kind in _KINDS:
        return f"must be {_KINDS[kind]}{unit}, got {type(value).__name__} {_value(value)}"
    if kind in _BOUNDS:
        name, sign = _BOUNDS[kind]
        return f"must be {sign} {ctx[name]:g}{unit}{_range(info)}, got {_value(value)}"
    if kind == "finite_number":
        return f"must be finite{unit}, got {_value(value)}"
    if kind in ("literal_error", "enum"):
        return f"must be one of {ctx.get('expected')}, got {_value(value)}"
    if kind in ("too_short", "too_long"):
        return (f"must have {ctx.get('min_length', 0)}..{ctx.get('max_length', 'any')} "
                f"items, got {ctx.get('actual_length')}")
    return str(error["msg"]).removeprefix("Value error, ")


def problem_of(exc: ValidationError, root: Any, prefix: str = "") -> Problem:
    """The first error of ``exc`` (an unknown key if there is one) as a :class:`Problem`.

    Parameters
    ----------
    exc : pydantic.ValidationError
        From validating input against ``root``.
    root : type
        The declaration that was validated (to find units and ranges by location).
    prefix : str, optional
        Dotted key of ``root`` inside its file (e.g. ``"mine"``).
    """
    errors = exc.errors(include_url=False)
    # an unknown key first: a misspelt key is both unknown and a missing one
    error = next((e for e in errors if e["type"] in _UNKNOWN), errors[0])
    loc, info = _walk(root, tuple(error["loc"]))
    ctx = error.get("ctx") or {}
    if error["type"] in _TAGS:  # a discriminator key ('kind') that is missing or unknown
        name = str(ctx.get("discriminator", "")).strip("'")
        key = _dotted(prefix, (*loc, name)) if name.isidentifier() else _dotted(prefix, loc)
        detail = ("missing required key" if error["type"] == "union_tag_not_found" else
                  f"must be one of {ctx.get('expected_tags')}, got {ctx.get('tag')!r}")
        return Problem((key,), detail)
    if error["type"] == "missing" and loc and isinstance(loc[-1], int):  # a short array
        return Problem((_dotted(prefix, loc[:-1]),),
                       f"has too few items{_unit(info)}, got {_value(error.get('input'))}")
    cause = ctx.get("error")
    if isinstance(cause, RuleError):
        base = _dotted(prefix, loc)
        keys = tuple(f"{base}.{f}" if base else f for f in cause.fields)
        return Problem(keys, cause.detail)
    return Problem((_dotted(prefix, loc),), _detail(error, info))
