"""The last rehearsal's forecast of a part, kept beside its part.toml as ``rehearsal.json``.

``imgpipe rehearse`` and ``imgpipe plan --rehearse`` write it (:func:`write_forecast`); the workbench
reads it (:func:`read_forecast`) to show each region's predicted status and reason. It carries a hash
of the part's inputs as rehearsed (:func:`inputs_sha256`: part.toml and its masks folder), so a
forecast older than the part's last change is shown as such. File I/O only: no devices, no twin.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import Workspace

__all__ = ["SIDECAR", "inputs_sha256", "write_forecast", "read_forecast"]

#: The file's name, beside part.toml.
SIDECAR = "rehearsal.json"


def inputs_sha256(ws: Workspace, part_id: int) -> str:
    """A hash of what a rehearsal of part ``part_id`` depends on in the workspace: its part.toml and
    the files of its masks folder (names and bytes). Another value later: the part changed since."""
    h = hashlib.sha256()
    files = [ws.part_toml(part_id)]
    if ws.masks_dir(part_id).is_dir():
        files += sorted(f for f in ws.masks_dir(part_id).rglob("*") if f.is_file())
    for f in files:
        h.update(f.name.encode("utf-8") + b"\0")
        h.update(f.read_bytes() if f.is_file() else b"")
    return h.hexdigest()


def write_forecast(ws: Workspace, part_id: int, doc: dict[str, Any]) -> Path:
    """Write :data:`SIDECAR` beside part ``part_id``'s part.toml, atomically: ``doc`` (with ``"regions"``, a
    list of :meth:`imgpipe.capture.rehearsal.RegionForecast.to_dict`, and ``"inputs_sha256"``) as sorted JSON. Returns its path."""
    path = ws.part_dir(part_id) / SIDECAR
    atomic_write_bytes(path, (json.dumps({"part": part_id, **doc}, sort_keys=True, indent=1) + "\n").encode("utf-8"))
    return path


def read_forecast(ws: Workspace, part_id: int) -> tuple[dict[int, dict[str, Any]], bool, str]:
    """The last rehearsal's forecast of part ``part_id``: (region id -> {status, reason, statuses,
    true_p95_px}, stale, problem). ``stale``: the part's inputs changed since (:func:`inputs_sha256`, or
    a forecast without the hash); ``problem``: one line when :data:`SIDECAR` is there but unreadable
    (then no regions). No file: ({}, False, "")."""
    path = ws.part_dir(part_id) / SIDECAR
    if not path.is_file():
        return {}, False, ""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        regions = doc["regions"]
        out: dict[int, dict[str, Any]] = {}
        for r in regions:
            k, st = r["region"], r["status"]
            if not isinstance(k, int) or isinstance(k, bool) or not isinstance(st, str):
                raise TypeError("region must be an integer and status a string")
            p95 = [v if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0 else None
                   for v in r.get("true_p95_px", [])]
            out[k] = {"status": st, "reason": str(r.get("reason", "")), "statuses": [str(v) for v in r.get("statuses", [])],
                      "true_p95_px": p95}
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as e:
        return {}, False, f"{path}: not a rehearsal forecast ({type(e).__name__}: {e}); run `imgpipe rehearse --part {part_id}` again"
    return out, doc.get("inputs_sha256") != inputs_sha256(ws, part_id), ""
