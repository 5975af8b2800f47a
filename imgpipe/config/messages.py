"""Error rendering: a pydantic validation error as one line naming the TOML key the user wrote.

``calibration/part_1/part.toml: key 'region[2] (id 3).mask': expected ...; got ...``.
Model locations are mapped back to the file's own spelling ([[region]] tables
counted from 1 and named by their id, [part] keys with their ``part.``
prefix), and what is expected is said in words, from the field's type and
bounds or from :data:`~imgpipe.config.schema.EXPECT`. Works on pydantic
models and on the core's stdlib dataclasses alike.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError

from imgpipe.config.schema import EXPECT, INTERNAL_FIELDS, PART_KEYS
from imgpipe.errors import ConfigError

__all__ = ["toml_key", "show_value", "raise_validation", "reject_bools", "reject_non_finite", "MASK_EXPECTED"]

MASK_EXPECTED = "expected a file name or {rect|circle|polygon = ...}"
# pydantic's error types for a key the model lacks / a key missing (models and stdlib dataclasses differ)
_UNKNOWN = ("extra_forbidden", "unexpected_keyword_argument")
_MISSING = ("missing", "missing_argument")


def _is_table(tp: Any) -> bool:
    return isinstance(tp, type) and (issubclass(tp, BaseModel) or dataclasses.is_dataclass(tp))


def _fields(tp: Any) -> dict[str, tuple[Any, Any]]:
    """name -> (annotation, field info with ``.metadata``) of a pydantic model or a dataclass type."""
    if issubclass(tp, BaseModel):
        return {k: (f.annotation, f) for k, f in tp.model_fields.items()}
    hints = typing.get_type_hints(tp, include_extras=True)
    out = {}
    for f in dataclasses.fields(tp):
        ann = hints[f.name]
        out[f.name] = (ann, types.SimpleNamespace(metadata=tuple(getattr(ann, "__metadata__", ()))))
    return out


def show_value(v: Any, limit: int = 80) -> str:
    """A value as it looks in TOML (true, "text", [1, 2], {a = 1}), shortened to ``limit`` chars."""

    def r(x: Any) -> str:
        if isinstance(x, bool):
            return "true" if x else "false"
        if isinstance(x, str):
            return '"' + x.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
        if isinstance(x, (list, tuple)):
            return "[" + ", ".join(r(y) for y in x) + "]"
        if isinstance(x, dict):
            return "{" + ", ".join(f"{k} = {r(y)}" for k, y in x.items()) + "}"
        return str(x)

    s = r(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _is_tag(k: Any) -> bool:
    # pydantic puts validator / union tags into error locations; users never see them.
    return isinstance(k, str) and ("[" in k or k in ("function-after", "function-before", "function-plain", "tagged-union"))


def toml_key(loc: tuple[Any, ...], doc: dict[str, Any]) -> str:
    """Render a pydantic error location as the TOML key the user wrote.

    ``("regions", 1, "mask")`` -> ``region[2] (id 3).mask``: [[region]] tables are
    counted from 1 in file order and named by their id. Nested tables join with
    dots (``processing.limits.max_shift_px``); list items are ``key[i]``, counted
    from 1; Part fields read from [part] get their ``part.`` prefix.
    """
    out: list[str] = []
    loc = tuple(k for k in loc if not _is_tag(k))
    if loc and loc[0] in PART_KEYS and isinstance(doc.get("part"), dict):
        out.append("part")
    i = 0
    while i < len(loc):
        k = loc[i]
        if k == "regions":
            if i + 1 < len(loc) and isinstance(loc[i + 1], int):
                idx = loc[i + 1]
                regs = doc.get("region", [])
                ok = isinstance(regs, list) and 0 <= idx < len(regs) and isinstance(regs[idx], dict)
                out.append(f"region[{idx + 1}] (id {regs[idx].get('id', '?') if ok else '?'})")
                i += 2
                continue
            out.append("region")
        elif isinstance(k, int):
            out[-1:] = [f"{out[-1] if out else ''}[{k + 1}]"]
        elif not (k == "path" and out and out[-1].endswith("mask")):
            out.append(str(k))
        i += 1
    return ".".join(out) or "(top level)"


def _unwrap(tp: Any) -> Any:
    """Optional[X] -> X; Annotated[X, ...] -> X."""
    while True:
        if get_origin(tp) is Annotated:
            tp = get_args(tp)[0]
            continue
        if get_origin(tp) in (Union, types.UnionType):
            args = [a for a in get_args(tp) if a is not type(None)]
            if len(args) == 1:
                tp = args[0]
                continue
        return tp


def _walk(model: Any, loc: tuple[Any, ...]) -> list[tuple[Any, Any, Any, Optional[str]]]:
    """Follow ``loc`` through the model's types: per step (key, type, FieldInfo | None, owner class name).

    Unresolvable steps (an unknown key) get type None.
    """
    steps = []
    tp: Any = model
    for k in loc:
        tp = _unwrap(tp) if tp is not None else None
        origin = get_origin(tp)
        field, owner = None, None
        if _is_table(tp) and isinstance(k, str):
            owner = tp.__name__
            tp, field = _fields(tp).get(k, (None, None))
        elif isinstance(k, int) and origin in (tuple, list):
            args = get_args(tp)
            if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                tp = args[0]
            else:
                tp = args[k] if k < len(args) else None
        elif origin is dict:
            tp = get_args(tp)[1]
        else:
            tp = None
        steps.append((k, tp, field, owner))
    return steps


def _bounds(field: Any) -> str:
    words = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    parts = []
    for m in getattr(field, "metadata", ()):
        for attr, sym in words.items():
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{sym} {v}")
    return " and ".join(parts)


def _describe(tp: Any, field: Any = None, owner: Optional[str] = None, name: Any = None) -> str:
    """What a value of type ``tp`` looks like in TOML, in words."""
    if owner is not None and (owner, name) in EXPECT:
        return EXPECT[(owner, name)]
    tp = _unwrap(tp)
    origin = get_origin(tp)
    if origin is Literal:
        opts = [repr(a) for a in get_args(tp)]
        return opts[0] if len(opts) == 1 else ", ".join(opts[:-1]) + " or " + opts[-1]
    if tp is bool:
        return "true or false"
    if tp in (int, float):
        b = _bounds(field) if field is not None else ""
        return ("an integer" if tp is int else "a number") + (f" {b}" if b else "")
    if tp is str:
        return "a string in quotes"
    if isinstance(tp, type) and issubclass(tp, Path):
        return "a file name in quotes"
    if origin in (tuple, list):
        args = get_args(tp)
        each = _describe(args[0]) if args else "values"
        each = {"a number": "numbers", "an integer": "integers", "a string in quotes": "strings"}.get(each, "items")
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} {each}"
        return f"a list of {each}"
    if origin is dict or _is_table(tp):
        return "a table"
    return "a valid value"


def _doc_value(doc: dict[str, Any], loc: tuple[Any, ...]) -> tuple[bool, Any]:
    """The value the user wrote at a model location: (found, value)."""
    cur: Any = doc
    if loc and loc[0] in PART_KEYS and isinstance(doc.get("part"), dict):
        cur = doc["part"]
    for k in loc:
        k = "region" if k == "regions" else k
        if k == "path" and isinstance(cur, str):  # mask = "file.png"
            continue
        try:
            cur = cur[k]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, cur


def _message(model: Any, err: dict[str, Any], doc: dict[str, Any]) -> tuple[str, str]:
    """One error as (rendered key, what is expected; got what)."""
    loc = tuple(k for k in err["loc"] if not _is_tag(k))
    steps = _walk(model, loc)
    kind = err["type"]
    if kind in _UNKNOWN:
        parent = _walk(model, loc[:-1])[-1][1] if len(loc) > 1 else model
        parent = _unwrap(parent)
        known = [f for f in (_fields(parent) if _is_table(parent) else {}) if f not in INTERNAL_FIELDS]
        known = ["region" if f == "regions" else f for f in known]
        near = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
        hint = f"did you mean '{near[0]}'? " if near else ""
        return toml_key(loc, doc), f"unknown key; {hint}expected one of {', '.join(known)}"
    # Report list errors at the list's key (the whole value is more telling than one item).
    cut = len(loc)
    while cut > 1 and isinstance(loc[cut - 1], int) and loc[cut - 2] != "regions":
        cut -= 1
    key, tp, field, owner = steps[cut - 1] if cut else (None, model, None, None)
    found, value = _doc_value(doc, loc[:cut]) if cut else (False, None)
    got = f"; got {show_value(value)}" if found else ""
    if kind in _MISSING and cut == len(loc):
        return toml_key(loc[:cut], doc), f"missing; expected {_describe(tp, field, owner, key)}"
    if kind in ("value_error", "assertion_error"):
        return toml_key(loc[:cut], doc), f"{err['msg'].removeprefix('Value error, ').removeprefix('Assertion failed, ')}{got}"
    hint = ""
    if kind == "literal_error" and isinstance(value, str):
        opts = [str(a) for a in get_args(_unwrap(tp))]
        near = difflib.get_close_matches(value, opts, n=1, cutoff=0.6)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
    return toml_key(loc[:cut], doc), f"expected {_describe(tp, field, owner, key)}{got}{hint}"


def raise_validation(path: Path, e: ValidationError, doc: dict[str, Any], model: Any) -> typing.NoReturn:
    """Raise the ConfigError for ``e``, raised validating ``model`` against ``doc`` (the file's TOML)."""
    # Unknown keys first: a typo also shows up as a missing key, and the typo is the cause.
    errs = sorted(e.errors(), key=lambda x: x["type"] not in _UNKNOWN)
    key, what = _message(model, errs[0], doc)
    # The key a typo was meant to be is also "missing": that is the same mistake.
    meant = []
    for err in errs:
        if err["type"] in _UNKNOWN:
            _, w = _message(model, err, doc)
            if "did you mean '" in w:
                loc = tuple(k for k in err["loc"] if not _is_tag(k))
                meant.append(loc[:-1] + (w.split("did you mean '", 1)[1].split("'", 1)[0],))
    others = []
    for err in errs[1:]:
        if err["type"] in _MISSING and tuple(k for k in err["loc"] if not _is_tag(k)) in meant:
            continue
        k = _message(model, err, doc)[0]
        if k != key and k not in others:
            others.append(k)
    more = ""
    if others:
        shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
        more = f" (+{len(others)} more: {shown})"
    raise ConfigError(f"{path}: key '{key}': {what}{more}") from None


def reject_bools(path: Path, model: Any, data: Any, doc: dict[str, Any]) -> None:
    """pydantic's lax mode reads true/false as 1/0 for numbers; in a TOML file that is a mistake."""

    def visit(tp: Any, value: Any, loc: tuple[Any, ...]) -> None:
        tp = _unwrap(tp)
        origin = get_origin(tp)
        if isinstance(value, bool):
            if tp in (int, float):
                err = {"type": "float_type", "loc": loc, "msg": "", "input": value}
                key, what = _message(model, err, doc)
                raise ConfigError(f"{path}: key '{key}': {what}")
        elif _is_table(tp) and isinstance(value, dict):
            fields = _fields(tp)
            for k, v in value.items():
                if k in fields:
                    visit(fields[k][0], v, loc + (k,))
        elif origin in (tuple, list) and isinstance(value, (list, tuple)):
            args = get_args(tp)
            for i, v in enumerate(value):
                if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                    visit(args[0], v, loc + (i,))
                elif i < len(args):
                    visit(args[i], v, loc + (i,))
        elif origin is dict and isinstance(value, dict):
            for k, v in value.items():
                visit(get_args(tp)[1], v, loc + (k,))

    visit(model, data, ())


def reject_non_finite(path: Path, doc: dict[str, Any]) -> None:
    """Refuse ``nan`` and ``inf`` anywhere in a TOML document: no setting of a part or a cell is meant to be one.

    Raises ConfigError at the key the user wrote (a list at its own key, with the whole list shown).
    """

    def visit(value: Any, raw: tuple[Any, ...]) -> None:
        if isinstance(value, float) and not math.isfinite(value):
            # report at the list's key, like other list errors (the [[region]] array aside)
            cut = len(raw)
            while cut > 1 and isinstance(raw[cut - 1], int) and raw[cut - 2] != "region":
                cut -= 1
            at = raw[:cut]
            shown = doc
            for k in at:
                shown = shown[k]
            loc = at[1:] if at[:1] == ("part",) else (("regions",) + at[1:] if at[:1] == ("region",) else at)
            what = "a finite number" if cut == len(raw) else "finite numbers"
            raise ConfigError(f"{path}: key '{toml_key(loc, doc)}': expected {what}; got {show_value(shown)}")
        if isinstance(value, dict):
            for k, v in value.items():
                visit(v, raw + (k,))
        elif isinstance(value, list):
            for i, v in enumerate(value):
                visit(v, raw + (i,))

    visit(doc, ())

