"""Pydantic's validation errors as the project's one-line problems: dotted keys and a detail.

:func:`problem_of` turns the first error of a ``ValidationError`` (an unknown key first, a
misspelt key being both unknown and missing) into a :class:`Problem`: the dotted keys
involved and a detail such as ``"must be > 0 [kg] (plausible range (0, 1e+06]), got -1"``,
with the unit and the plausible range of the field found by walking the declaration along
the error's location (union tags dropped). Cross-field rules raise :class:`RuleError`, which
names the fields involved.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

import annotated_types
import pydantic
from pydantic import ValidationError
from pydantic.fields import FieldInfo

__all__ = ["Problem", "RuleError", "fields_of", "inner_type", "problem_of", "unit_of"]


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


def inner_type(tp: Any) -> Any:
    """The declaration inside ``X | None``, ``list[X]``, ``tuple[X, ...]``, ``Annotated``."""
    tp = _unwrap(tp)
    if typing.get_origin(tp) in (list, tuple):
        return inner_type(typing.get_args(tp)[0])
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
        info = fields_of(inner_type(tp)).get(part)
        if info is None:
            return (*clean, *loc[pos + 1:]), None
        tp = info.annotation
    return tuple(clean), info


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
        shown = repr(value) if isinstance(value, float) else _value(value)
        return f"must be {_KINDS[kind]}{unit}, got {type(value).__name__} {shown}"
    if kind in _BOUNDS:
        name, sign = _BOUNDS[kind]
        return f"must be {sign} {ctx[name]:g}{unit}{_range(info)}, got {_value(value)}"
    if kind == "finite_number":
        return f"must be finite{unit}, got {_value(value)}"
    if kind in ("literal_error", "enum"):
        return f"must be one of {ctx.get('expected')}, got {_value(value)}"
    if kind == "too_short":
        return f"must have at least {ctx.get('min_length')} item(s), got {ctx.get('actual_length')}"
    if kind == "too_long":
        return f"must have at most {ctx.get('max_length')} items, got {ctx.get('actual_length')}"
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
