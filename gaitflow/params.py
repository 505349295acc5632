"""Declared, typed stage parameters.

A stage lists its parameters as :class:`Param` objects (type, default, unit, bounds, choices,
doc).  Values from a pipeline file or ``--set`` are coerced and checked here, so that a stage's
``__init__`` never sees an ill-typed or out-of-range value.
"""
from __future__ import annotations

__all__ = ["Param", "coerce_param", "TYPES"]

import math
from dataclasses import dataclass
from typing import Any, Sequence


@dataclass(frozen=True)
class Param:
    """One stage parameter.

    ``type`` is one of ``float``, ``int``, ``bool``, ``str``, ``list`` (a list of floats or
    strings), ``dict`` or ``any``; ``bounds`` is an inclusive ``(low, high)`` pair (``None`` for
    open); ``unit`` is the SI unit of the value (``""`` if dimensionless).
    """

    type: str
    default: Any
    doc: str = ""
    unit: str = ""
    bounds: tuple[float | None, float | None] | None = None
    choices: Sequence[Any] | None = None
    nullable: bool = False

    def __post_init__(self) -> None:
        if self.type not in TYPES:  # Param("flaot", ...) fails where the plugin declares it
            from .errors import GaitflowError, did_you_mean

            raise GaitflowError(f"unknown parameter type {self.type!r} in Param({self.type!r}, "
                                f"{self.default!r}, ...)", field="type",
                                fix=(did_you_mean(self.type, TYPES, "") +
                                     f" the types are {', '.join(TYPES)}").strip())

    def describe(self) -> str:
        parts = [self.type]
        if self.unit:
            parts.append(f"[{self.unit}]")
        parts.append(f"default {self.default!r}")
        if self.bounds:
            lo, hi = self.bounds
            parts.append(f"in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]")
        if self.choices:
            parts.append("one of " + ", ".join(map(repr, self.choices)))
        return " ".join(parts)


#: The parameter types a :class:`Param` may declare.
TYPES = ("float", "int", "bool", "str", "list", "dict", "any")

_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}


def coerce_param(name: str, p: Param, value: Any) -> Any:
    """Return ``value`` converted to ``p.type`` or raise ``ValueError`` with a sentence that says
    what is wrong and what is expected."""
    if value is None:
        if p.nullable or p.default is None:
            return None
        raise ValueError(f"parameter {name!r} must not be empty; expected {p.describe()}")
    t = p.type
    try:
        if t == "float":
            if isinstance(value, bool):
                raise TypeError
            if isinstance(value, str):
                value = float(value)
            v: Any = float(value)
            if math.isnan(v):
                raise ValueError(f"parameter {name!r} is NaN; expected {p.describe()}")
        elif t == "int":
            if isinstance(value, bool):
                raise TypeError
            if isinstance(value, float) and not value.is_integer():
                raise TypeError
            v = int(value)
        elif t == "bool":
            if isinstance(value, bool):
                v = value
            elif isinstance(value, str) and value.lower() in _TRUE | _FALSE:
                v = value.lower() in _TRUE
            elif isinstance(value, int) and value in (0, 1):
                v = bool(value)
            else:
                raise TypeError
        elif t == "str":
            if not isinstance(value, (str, int, float)) or isinstance(value, bool):
                raise TypeError
            v = str(value)
        elif t == "list":
            if isinstance(value, str):
                value = [s.strip() for s in value.split(",") if s.strip()]
            if not isinstance(value, (list, tuple)):
                raise TypeError
            v = list(value)
        elif t == "dict":
            if not isinstance(value, dict):
                raise TypeError
            v = dict(value)
        else:
            v = value
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and "NaN" in str(exc):
            raise
        raise ValueError(f"parameter {name!r} = {value!r} is not a valid {t}; "
                         f"expected {p.describe()}") from None
    if p.bounds and t in ("float", "int"):
        lo, hi = p.bounds
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ValueError(f"parameter {name!r} = {v!r} is out of range; expected "
                             f"{p.describe()}")
    if p.choices and v not in p.choices:
        raise ValueError(f"parameter {name!r} = {v!r} is not allowed; expected one of "
                         + ", ".join(map(repr, p.choices)))
    return v
