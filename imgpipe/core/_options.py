"""Range checks for the core's frozen option dataclasses.

Bounds are declared once, on the field, as ``Annotated[float, Gt(0)]``
(``annotated_types``: constraint objects that no validation library owns).
:func:`check_bounds` enforces them when a dataclass is built directly (a
notebook, a test); :mod:`imgpipe.config` hands the same dataclasses to
pydantic, which reads the same bounds from the annotations and reports a
violation by its TOML key.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

import annotated_types as at

__all__ = ["check_bounds", "field_bounds"]

_SYMBOLS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
_cache: dict[type, dict[str, tuple[Any, ...]]] = {}


def field_bounds(cls: type) -> dict[str, tuple[Any, ...]]:
    """Field name -> its ``annotated_types`` constraints (Gt, Ge, Lt, Le, ...), for a dataclass type."""
    out = _cache.get(cls)
    if out is None:
        hints = typing.get_type_hints(cls, include_extras=True)
        out = {}
        for f in dataclasses.fields(cls):
            tp = hints.get(f.name)
            out[f.name] = tuple(getattr(tp, "__metadata__", ()))
        _cache[cls] = out
    return out


def _bound_words(constraints: tuple[Any, ...]) -> list[tuple[str, str, Any]]:
    return [(attr, sym, getattr(c, attr)) for c in constraints if isinstance(c, at.BaseMetadata)
            for attr, sym in _SYMBOLS if getattr(c, attr, None) is not None]


def _within(value: float, attr: str, bound: Any) -> bool:
    # NaN fails every comparison, so it is refused too
    return {"gt": value > bound, "ge": value >= bound, "lt": value < bound, "le": value <= bound}[attr]


def check_bounds(obj: Any) -> None:
    """Raise ValueError naming the first field of dataclass ``obj`` outside its declared bounds."""
    for name, constraints in field_bounds(type(obj)).items():
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        bounds = _bound_words(constraints)
        if not all(_within(value, attr, b) for attr, _, b in bounds):
            wanted = " and ".join(f"{sym} {b}" for _, sym, b in bounds)
            raise ValueError(f"{type(obj).__name__}.{name} must be {wanted}; got {value!r}")
