"""inspect.csv's codec: the defect scores of a run's outputs, beside its manifest.csv.

One row per scored output (the columns are described in :mod:`imgpipe.inspect.run`):
``region, file, score, verdict, defects``. Written by :mod:`imgpipe.inspect` (after a run, or
live during a capture) and read by it, by the run report and by other tools. ``defects`` is a
JSON list of blobs (``area_px``, ``centre_px`` [x, y] output px, ``score`` threshold units,
``centre_mm`` part frame mm or null).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any, Iterable

__all__ = ["INSPECT_COLUMNS", "inspect_csv", "read_inspect_csv"]

INSPECT_COLUMNS = ("region", "file", "score", "verdict", "defects")


def inspect_csv(rows: Iterable[dict[str, Any]]) -> str:
    """inspect.csv's text (see the module docstring) from rows as :class:`RunScores` holds them."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=INSPECT_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({"region": r["region"], "file": r["file"], "score": "" if r["score"] is None else f"{r['score']:.4f}",
                    "verdict": r["verdict"], "defects": json.dumps(r["defects"], separators=(",", ":"))})
    return buf.getvalue()


def read_inspect_csv(path: Path | str) -> list[dict[str, Any]]:
    """The rows of an inspect.csv (numbers as numbers, ``defects`` parsed)."""
    with open(path, newline="", encoding="utf-8") as f:
        return [{"region": int(r["region"]), "file": r["file"], "score": float(r["score"]) if r["score"] else None,
                 "verdict": r["verdict"], "defects": json.loads(r["defects"] or "[]")} for r in csv.DictReader(f)]
