"""The workbench's JSON request bodies: JSON only, nested at most :data:`MAX_JSON_DEPTH` deep, every problem a UIError."""

from __future__ import annotations

import json
from typing import Any

from imgpipe.ui.parts import UIError

__all__ = ["MAX_JSON_DEPTH", "json_depth", "read_json"]

#: Deepest nesting of arrays and objects in a JSON body (the deepest the API takes is 3, a polygon's points).
MAX_JSON_DEPTH = 32


def json_depth(value: Any) -> int:
    """How deeply lists and dicts nest in ``value`` (a scalar: 0), without recursion."""
    deepest, todo = 0, [(value, 1)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (list, dict)):
            deepest = max(deepest, d)
            todo.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


async def read_json(request: Any) -> Any:
    """The body of a Starlette ``request`` as JSON (an empty body: None); 415 when it is not
    ``application/json``, 400 when it does not parse or nests too deep."""
    body = await request.body()
    # JSON only: a cross-site form cannot send application/json without a CORS preflight, which we never grant.
    if body and request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
        raise UIError("request body: expected Content-Type: application/json", status=415)
    try:
        value = json.loads(body or b"null")
    except ValueError:
        raise UIError("request body: not valid JSON") from None
    except RecursionError:  # nested deeper than the parser can go
        value = None
        depth = MAX_JSON_DEPTH + 1
    else:
        depth = json_depth(value)
    if depth > MAX_JSON_DEPTH:
        raise UIError(f"request body: JSON nested more than {MAX_JSON_DEPTH} deep; send the documented shape")
    return value
