"""Reading a processed run's ``manifest.csv`` (shared by report, export, regress).

A processed run lives in ``<workspace>/dataset/part_<N>/<run>/`` (or any
``--out`` folder) and holds ``region_<kk>.png`` outputs and ``manifest.csv``
(columns: see the README, "Processing output").
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from imgpipe.config import ConfigError
from imgpipe.workspace import DATASET_MANIFEST_NAME, JOURNAL_NAME, Workspace, output_name, parse_part_folder

__all__ = ["MANIFEST", "RunInfo", "read_manifest", "run_info", "output_path", "input_path", "matrix", "num", "sibling_runs"]

MANIFEST = DATASET_MANIFEST_NAME


def read_manifest(path: Path | str) -> list[dict[str, str]]:
    """Rows of a ``manifest.csv`` (or of the ``manifest.csv`` in a folder), as strings.

    Raises
    ------
    ConfigError : missing, unreadable or without the ``region`` and ``status`` columns.
    """
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST
    if not path.is_file():
        raise ConfigError(f"{path}: no manifest.csv; process the run first (imgpipe process)")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            rows = [dict(r) for r in reader]
            cols = reader.fieldnames or []
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ConfigError(f"{path}: cannot read manifest.csv ({e})") from None
    missing = [c for c in ("region", "status") if c not in cols]
    if missing:
        raise ConfigError(f"{path}: key '{missing[0]}': column missing; expected an imgpipe manifest.csv")
    for r in rows:
        for k, v in list(r.items()):
            if v is None:
                r[k] = ""
    return rows


def num(row: dict, key: str) -> float:
    """A numeric manifest cell; NaN when empty or not a number."""
    v = row.get(key)
    if v is None or v == "":
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def region_of(row: dict) -> int:
    try:
        return int(float(row.get("region", "")))
    except ValueError:
        return 0


def matrix(row: dict) -> Optional[np.ndarray]:
    """The row's 3x3 shot -> calibration matrix (full-res px), or None."""
    v = row.get("matrix") or ""
    if not v.strip():
        return None
    try:
        m = np.asarray(json.loads(v), dtype=np.float64)
    except (ValueError, TypeError):
        return None
    return m if m.shape == (3, 3) and np.all(np.isfinite(m)) else None


@dataclass(frozen=True)
class RunInfo:
    """Where a processed run sits: its folder, part id and run name, and the workspace root (when known)."""

    out_dir: Path
    part: Optional[int]
    run: str
    workspace: Optional[Path]


def run_info(out_dir: Path | str, *, part: Optional[int] = None, workspace: Path | str | None = None) -> RunInfo:
    """Infer part and workspace from ``<workspace>/dataset/part_<N>/<run>/`` when not given."""
    out_dir = Path(out_dir).resolve()
    if part is None:
        part = parse_part_folder(out_dir.parent.name)
    if workspace is None and part is not None and out_dir.parent.parent.name == "dataset":
        found = Workspace.of_run_folder(out_dir, need_calibration=False)
        workspace = found.root if found else None
    return RunInfo(out_dir, part, out_dir.name, Path(workspace) if workspace is not None else None)


def output_path(row: dict, out_dir: Path) -> Optional[Path]:
    """The processed output of a row, if it exists."""
    cands = []
    o = (row.get("output") or "").strip()
    if o:
        p = Path(o)
        cands += [p] if p.is_absolute() else [out_dir / p, out_dir.parent / p]
    k = region_of(row)
    if k:
        cands.append(out_dir / output_name(k))
    for c in cands:
        if c.is_file():
            return c
    return None


def input_path(row: dict, info: RunInfo) -> Optional[Path]:
    """The input shot of a row (absolute, relative to the workspace or to capture/part_<N>/<run>/), if it exists."""
    f = (row.get("file") or "").strip()
    if not f:
        return None
    p = Path(f)
    cands = [p] if p.is_absolute() else []
    if not p.is_absolute() and info.workspace is not None:
        ws = info.workspace
        cands.append(ws / p)
        if info.part is not None:
            run_dir = Workspace(ws).capture_dir(info.part) / info.run
            cands.append(run_dir / p)
            cands.append(run_dir / p.name)
    for c in cands:
        if c.is_file():
            return c
    return None


def _capture_time(info: RunInfo, run: Path) -> Optional[str]:
    """ISO time of the capture run's first journal record, if the capture folder is at hand."""
    if info.workspace is None or info.part is None:
        return None
    journal = Workspace(info.workspace).capture_dir(info.part) / run.name / JOURNAL_NAME
    try:
        with open(journal, encoding="utf-8") as f:
            first = f.readline()
        t = json.loads(first).get("time")
    except (OSError, ValueError, AttributeError):
        return None
    return t if isinstance(t, str) else None


def sibling_runs(info: RunInfo) -> list[Path]:
    """Processed runs of the same part next to this one (this one included), oldest first.

    Ordered by capture time (the capture journal's first record) where known,
    else by when the run was processed (manifest.csv modification time).
    """
    import datetime as _dt

    parent = info.out_dir.parent
    runs = [d for d in parent.iterdir() if (d / MANIFEST).is_file()] if parent.is_dir() else []
    if info.out_dir not in runs and (info.out_dir / MANIFEST).is_file():
        runs.append(info.out_dir)

    def key(d: Path) -> tuple[float, str]:
        t = _capture_time(info, d)
        if t:
            try:
                return (_dt.datetime.fromisoformat(t.replace("Z", "+00:00")).timestamp(), d.name)
            except ValueError:
                pass
        return ((d / MANIFEST).stat().st_mtime, d.name)

    return sorted(runs, key=key)
