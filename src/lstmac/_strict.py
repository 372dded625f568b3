"""The base of every pydantic model of lstmac: unknown keys are errors, and no value is coerced
into a type it does not have.

pydantic's lax mode turns ``true`` into ``1.0`` and ``"10"`` into ``10.0``: a config line
``[sensors] delay = true`` would silently become a delay of 1 s.  :class:`StrictModel`
refuses a boolean wherever the field's type has no ``bool`` in it, a string wherever it
has no ``str`` (or string ``Literal``) in it, and a number where it admits only ``bool``
(``base_gradient = 0`` is not false), at any depth of a list; integers stay valid for float
fields.  The Python constructors of the components validate their arguments
through these models too, so the config file and the API refuse the same inputs.
"""

from __future__ import annotations

import types
import typing
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    ValidationError,
    ValidationInfo,
    field_validator,
)

__all__ = ["StrictModel", "scalar_kinds", "format_errors", "error_message"]


def _given(e: Any) -> str:
    """``, got VALUE`` for an error about a scalar value (the value the message is about)."""
    value = e.get("input")
    if e["type"] in ("extra_forbidden", "missing") or not isinstance(value, (str, int, float, bool)):
        return ""
    if repr(value) in e["msg"]:  # the message names it already
        return ""
    return f", got {value!r}"


def error_message(e: Any) -> str:
    """One pydantic error's message, without its place: pydantic's words (less its "Value error, ")
    and the value given."""
    if e["type"] == "extra_forbidden":
        return "unknown key"
    return str(e["msg"]).removeprefix("Value error, ") + _given(e)


def format_errors(exc: ValidationError) -> str:
    """A pydantic error as one line: ``field: message, got VALUE; other.field: message``."""
    return "; ".join(f"{'.'.join(map(str, e['loc'])) or '(table)'}: {error_message(e)}" for e in exc.errors())


def scalar_kinds(annotation: Any) -> frozenset[type]:
    """The scalar types (bool, int, float, str) that an annotation admits anywhere inside it;
    ``object`` for an annotation that admits anything (``Any``, a nested model validates itself)."""
    if annotation is Any or annotation is object:
        return frozenset({object})
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return frozenset({object})
    if annotation in (bool, int, float, str):
        return frozenset({annotation})
    origin = typing.get_origin(annotation)
    if origin is Literal:
        return frozenset(type(v) for v in typing.get_args(annotation))
    if origin is typing.Annotated:
        return scalar_kinds(typing.get_args(annotation)[0])
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) or args:
        out: set[type] = set()
        for arg in args:
            if arg is not type(None) and arg is not Ellipsis:
                out |= scalar_kinds(arg)
        return frozenset(out)
    return frozenset()


def _offending(value: Any, kinds: frozenset[type]) -> str | None:
    """The first leaf of ``value`` (a scalar, or nested lists and tuples) whose type the field never
    admits: a bool without bool, a string without str."""
    if isinstance(value, (list, tuple)):
        for item in value:
            bad = _offending(item, kinds)
            if bad is not None:
                return bad
        return None
    if isinstance(value, bool):
        return None if bool in kinds else "a boolean"
    if isinstance(value, str):
        return None if str in kinds else "a string"
    if isinstance(value, (int, float)) and bool in kinds and not kinds & {int, float}:
        return "a number"  # a switch is true or false: 0 and 1 are not coerced
    return None


class StrictModel(BaseModel):
    """Unknown keys are errors, inf and NaN are refused, and booleans and strings are never
    coerced into numbers (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_assignment=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_coercion(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        if field is None:
            return value
        kinds = scalar_kinds(field.annotation)
        if object in kinds:
            return value
        bad = _offending(value, kinds)
        if bad is not None:
            want = " or ".join(sorted(k.__name__ for k in kinds)) or "a table"
            raise ValueError(f"must be {_article(want)}, not {bad} ({value!r})")
        return value


def _article(names: str) -> str:
    return {
        "float": "a number",
        "int": "an integer",
        "float or int": "a number",
        "str": "a string",
        "bool": "true or false",
    }.get(names, names)
