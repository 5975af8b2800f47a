"""The shot record and its one codec: ``manifest.csv`` (the dataset manifest) and ``--json``.

A processed run, ``<dataset>/part_<N>/<run>/``, holds the 500x500 outputs and
``manifest.csv``: one :class:`ShotRecord` per input shot. This module is the
only place that writes or reads that file; the batch, the capture runner's
live processing, the report, the regression, the export and the demo all go
through it. (Not to be confused with the capture run's shot list,
``capture/part_<N>/<run>/manifest.json``, which :mod:`imgpipe.capture.journal`
derives from the journal.)

- :func:`write_dataset_manifest` / :func:`read_dataset_manifest`: records to
  and from ``manifest.csv``, byte for byte the format of earlier versions
  (column order :data:`COLUMNS`, number formats below), so existing manifests
  and the regression goldens stay valid.
- :class:`ManifestWriter`: the one writer of a run's ``manifest.csv`` while
  it is being made (live processing, then the batch), atomically after every
  result.
- :meth:`ShotRecord.to_json`: the same record for ``--json``: numbers are
  numbers, the matrix is nested arrays, missing values are ``null``. It holds
  exactly the values ``manifest.csv`` holds (same rounding).

Number formats in ``manifest.csv``: inlier_ratio and rmse_px 4 decimals,
shift 3, rotation 4, scale 6, QA metrics 6 significant digits, seconds 3;
the matrix is a JSON array of 3 rows; an empty cell is a missing value.

The second half of the module answers where a processed run's files are
(:class:`RunInfo`, :func:`output_path`, :func:`input_path`, :func:`sibling_runs`).
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

import numpy as np

from imgpipe.core.qa import METRICS
from imgpipe.errors import ConfigError
from imgpipe.status import Status
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import DATASET_MANIFEST_NAME, JOURNAL_NAME, Workspace, output_name, parse_part_folder

__all__ = [
    "Status",
    "Registration",
    "ShotRecord",
    "COLUMNS",
    "QA_COLUMNS",
    "write_dataset_manifest",
    "ManifestWriter",
    "read_dataset_manifest",
    "record_order",
    "RunInfo",
    "run_info",
    "output_path",
    "input_path",
    "sibling_runs",
]

QA_COLUMNS: tuple[str, ...] = tuple(METRICS)
#: manifest.csv's columns, in file order.
COLUMNS: tuple[str, ...] = (
    "file",
    "sha256",
    "region",
    "status",
    "reason",
    "model",
    "matches",
    "inliers",
    "inlier_ratio",
    "rmse_px",
    "matrix",
    "output",
    "shift_x_px",
    "shift_y_px",
    "rotation_deg",
    "scale",
    *QA_COLUMNS,
    "params",
    "seconds",
    # simulated runs only: the warp's true error against the twin's truth (imgpipe.dataset.twin), full-res px
    "true_err_mean_px",
    "true_err_p95_px",
)


Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class Registration:
    """A shot's fit to its calibration image (full-resolution px, deg).

    ``matrix`` maps shot px to calibration px; it is set only for an accepted
    fit. ``shift``/``rotation``/``scale`` describe any fit that produced a
    matrix (also a rejected one, so the report can show how far off it was).
    ``rmse_px`` is None when there were no inliers to measure.
    """

    model: str
    matches: int
    inliers: int
    inlier_ratio: float
    rmse_px: Optional[float] = None
    matrix: Optional[Matrix3] = None
    shift_x_px: Optional[float] = None
    shift_y_px: Optional[float] = None
    rotation_deg: Optional[float] = None
    scale: Optional[float] = None


@dataclass(frozen=True)
class ShotRecord:
    """One input shot of a run and what processing made of it: one row of ``manifest.csv``.

    ``file`` is the shot's file name in the capture run folder, ``output`` the
    output's name in the dataset run folder ("" when none was written).
    ``qa`` maps :data:`imgpipe.core.qa.METRICS` names to values (NaN where a
    metric is undefined, e.g. the sharpness ratio without a reference); it is
    empty when the shot was not measured. ``params`` fingerprints everything
    the output depends on; ``seconds`` is the processing time, s.
    """

    file: str
    region: Optional[int]
    status: Status
    reason: str = ""
    sha256: str = ""
    registration: Optional[Registration] = None
    qa: Mapping[str, float] = field(default_factory=dict)
    output: str = ""
    params: str = ""
    seconds: Optional[float] = None
    #: Simulated shots: mean and p95 of the warp's true error inside the mask, full-resolution px.
    true_err_mean_px: Optional[float] = None
    true_err_p95_px: Optional[float] = None
    #: One line each: what went wrong that the row's cells do not say (an unreadable truth sidecar left the
    #: true error empty). Not a manifest.csv column: the batch reports them once per run.
    warnings: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.status, Status):
            object.__setattr__(self, "status", Status(self.status))

    # -- typed access
    @property
    def matrix(self) -> Optional[np.ndarray]:
        """The 3x3 shot -> calibration matrix (full-res px) of an accepted fit, or None."""
        m = self.registration.matrix if self.registration is not None else None
        return None if m is None else np.asarray(m, dtype=np.float64)

    def number(self, column: str) -> float:
        """A numeric column's value as float (NaN when missing); see :data:`COLUMNS`."""
        fmt, parse = _CODEC[column]
        v = parse(fmt(self))
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan

    def replace(self, **changes: Any) -> "ShotRecord":
        return replace(self, **changes)

    # -- the codec
    def to_row(self) -> dict[str, str]:
        """The record as ``manifest.csv`` cells (every column, strings)."""
        return {c: fmt(self) for c, (fmt, _) in _CODEC.items()}

    @classmethod
    def from_row(cls, row: Mapping[str, Optional[str]], *, where: str = "") -> "ShotRecord":
        """Parse ``manifest.csv`` cells (missing columns count as empty).

        Raises
        ------
        ConfigError : a cell that is not what its column holds; ``where``
            (e.g. "manifest.csv: line 3") starts the message.
        """
        vals: dict[str, Any] = {}
        for c, (_, parse) in _CODEC.items():
            cell = (row.get(c) or "").strip() if c not in ("reason", "file") else (row.get(c) or "")
            try:
                vals[c] = parse(cell)
            except (ValueError, TypeError) as e:
                raise ConfigError(
                    f"{where + ': ' if where else ''}column {c!r}: {e}; got {cell[:60]!r}; re-process the run (imgpipe process --force)"
                ) from None
        reg = None
        if vals["model"] or vals["matches"] is not None:
            reg = Registration(
                model=vals["model"], matches=vals["matches"] or 0, inliers=vals["inliers"] or 0,
                inlier_ratio=vals["inlier_ratio"] if vals["inlier_ratio"] is not None else math.nan,
                rmse_px=vals["rmse_px"], matrix=vals["matrix"], shift_x_px=vals["shift_x_px"],
                shift_y_px=vals["shift_y_px"], rotation_deg=vals["rotation_deg"], scale=vals["scale"],
            )
        return cls(
            file=vals["file"], region=vals["region"], status=vals["status"], reason=vals["reason"], sha256=vals["sha256"],
            registration=reg, qa={m: vals[m] for m in QA_COLUMNS if vals[m] is not None}, output=vals["output"],
            params=vals["params"], seconds=vals["seconds"],
            true_err_mean_px=vals["true_err_mean_px"], true_err_p95_px=vals["true_err_p95_px"],
        )

    def to_json(self) -> dict[str, Any]:
        """The record for ``--json``: the columns of :data:`COLUMNS`, numbers as numbers,
        ``matrix`` as 3 arrays of 3, missing (and NaN) values as None. The values
        are those ``manifest.csv`` holds (the same rounding)."""
        out = {}
        for c, (fmt, parse) in _CODEC.items():
            v = parse(fmt(self)) if c not in ("file", "reason") else fmt(self)
            if isinstance(v, Status):
                v = v.value
            elif isinstance(v, float) and not math.isfinite(v):
                v = None
            elif isinstance(v, tuple):
                v = [list(r) for r in v]
            out[c] = v
        return out


# --------------------------------------------------------------------------- cell formats


def _parse_str(cell: str) -> str:
    return cell


def _parse_int(cell: str) -> Optional[int]:
    if cell == "":
        return None
    try:
        return int(cell)
    except ValueError:
        pass
    try:
        f = float(cell)  # "3.0" from a spreadsheet round trip
    except ValueError:
        f = math.nan
    if not f.is_integer():
        raise ValueError("expected an integer")
    return int(f)


def _parse_count(cell: str) -> Optional[int]:
    v = _parse_int(cell)
    if v is not None and v < 0:
        raise ValueError("expected a count >= 0")
    return v


def _parse_float(cell: str, *, nan_ok: bool = False) -> Optional[float]:
    if cell == "":
        return None
    try:
        v = float(cell)
    except ValueError:
        raise ValueError("expected a number") from None
    if math.isnan(v) and nan_ok:
        return v
    if not math.isfinite(v):
        raise ValueError("expected a finite number")
    return v


def _parse_region(cell: str) -> Optional[int]:
    v = _parse_int(cell)
    if v is not None and v < 1:
        raise ValueError("expected a region number >= 1")
    return v


def _parse_status(cell: str) -> Status:
    try:
        return Status(cell)
    except ValueError:
        raise ValueError("expected one of " + ", ".join(s.value for s in Status)) from None


def _parse_matrix(cell: str) -> Optional[Matrix3]:
    if cell == "":
        return None
    try:
        m = np.asarray(json.loads(cell), dtype=np.float64)
    except (json.JSONDecodeError, TypeError, ValueError):
        raise ValueError("expected a JSON 3x3 array") from None
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError("expected a JSON 3x3 array of finite numbers")
    return tuple(tuple(float(v) for v in r) for r in m)  # type: ignore[return-value]


def _num(v: Optional[float], spec: str) -> str:
    return "" if v is None else format(v, spec)


def _reg(attr: str, spec: Optional[str] = None) -> Callable[[ShotRecord], str]:
    def fmt(r: ShotRecord) -> str:
        if r.registration is None:
            return ""
        v = getattr(r.registration, attr)
        if v is None:
            return ""
        if spec is None:
            return str(v)
        # A degenerate fit (a wrong match, e.g. across parts that share too little texture) can give a
        # NaN or infinite scale or shift: written as missing, which reads back, not as "nan", which does not.
        return "" if (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)

    return fmt


def _fmt_matrix(r: ShotRecord) -> str:
    m = r.registration.matrix if r.registration is not None else None
    return "" if m is None else json.dumps([[float(v) for v in row] for row in m])


def _qa(metric: str) -> Callable[[ShotRecord], str]:
    def fmt(r: ShotRecord) -> str:
        v = r.qa.get(metric)
        if v is None:
            return ""
        return f"{v:.6g}" if isinstance(v, float) else str(v)

    return fmt


def _nan_float(cell: str) -> Optional[float]:
    return _parse_float(cell, nan_ok=True)


#: column -> (format a record's cell, parse a cell); the one definition of the manifest.csv format.
_CODEC: dict[str, tuple[Callable[[ShotRecord], str], Callable[[str], Any]]] = {
    "file": (lambda r: r.file, _parse_str),
    "sha256": (lambda r: r.sha256, _parse_str),
    "region": (lambda r: "" if r.region is None else str(r.region), _parse_region),
    "status": (lambda r: r.status.value, _parse_status),
    "reason": (lambda r: r.reason, _parse_str),
    "model": (_reg("model"), _parse_str),
    "matches": (_reg("matches"), _parse_count),
    "inliers": (_reg("inliers"), _parse_count),
    "inlier_ratio": (_reg("inlier_ratio", ".4f"), _nan_float),
    "rmse_px": (_reg("rmse_px", ".4f"), _parse_float),
    "matrix": (_fmt_matrix, _parse_matrix),
    "output": (lambda r: r.output, _parse_str),
    "shift_x_px": (_reg("shift_x_px", ".3f"), _parse_float),
    "shift_y_px": (_reg("shift_y_px", ".3f"), _parse_float),
    "rotation_deg": (_reg("rotation_deg", ".4f"), _parse_float),
    "scale": (_reg("scale", ".6f"), _parse_float),
    **{m: (_qa(m), _nan_float) for m in QA_COLUMNS},
    "params": (lambda r: r.params, _parse_str),
    "seconds": (lambda r: _num(r.seconds, ".3f"), _parse_float),
    "true_err_mean_px": (lambda r: _num(r.true_err_mean_px, ".3f"), _parse_float),
    "true_err_p95_px": (lambda r: _num(r.true_err_p95_px, ".3f"), _parse_float),
}
assert tuple(_CODEC) == COLUMNS


# --------------------------------------------------------------------------- the file


def record_order(r: ShotRecord) -> tuple:
    """Manifest order: by region, then file; records without a region last."""
    return (r.region if r.region is not None else 10**6, r.file)


def _manifest_bytes(records: Iterable[ShotRecord]) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in sorted(records, key=record_order):
        w.writerow(r.to_row())
    return buf.getvalue().encode("utf-8")


def write_dataset_manifest(path: Path | str, records: Iterable[ShotRecord]) -> None:
    """Atomically write ``manifest.csv`` (sorted by region, then file)."""
    atomic_write_bytes(Path(path), _manifest_bytes(records))


class ManifestWriter:
    """The one writer of a processed run's ``manifest.csv`` while it is being made.

    Holds the run's rows (one :class:`ShotRecord` per file name) and rewrites
    the file atomically after every change: live processing puts each result
    as it lands, and the batch that completes the run goes on with the same
    writer (:func:`imgpipe.dataset.batch.process_run`'s ``manifest``), so a
    rewrite that would give the bytes it wrote last is skipped.

    Raises ``OSError`` (:class:`~imgpipe.imageio.OutputError`) when a write
    fails; the rows are kept, and the next change writes them all.
    """

    def __init__(self, path: Path | str, records: Iterable[ShotRecord] = ()) -> None:
        self.path = Path(path)
        #: The rows by file name.
        self.records: dict[str, ShotRecord] = {r.file: r for r in records}
        #: The rows as this writer last wrote them, durably (fsynced and renamed); empty until a write succeeds.
        self.durable: dict[str, ShotRecord] = {}
        self._written: Optional[bytes] = None

    @classmethod
    def resume(cls, path: Path | str) -> "ManifestWriter":
        """A writer holding the rows already in ``path`` (none when there is no file yet).

        Raises ConfigError when the file is there but not a manifest (as :func:`read_dataset_manifest`)."""
        return cls(path, read_dataset_manifest(path, missing_ok=True))

    def put(self, record: ShotRecord) -> None:
        """Add or replace one row, then write the file."""
        self.records[record.file] = record
        self.write()

    def replace(self, records: Iterable[ShotRecord]) -> None:
        """Make ``records`` the rows, then write the file."""
        self.records = {r.file: r for r in records}
        self.write()

    def write(self) -> None:
        """Write the file unless it holds these rows already, as this writer wrote them."""
        data = _manifest_bytes(self.records.values())
        if data == self._written:
            return
        rows = dict(self.records)
        atomic_write_bytes(self.path, data)
        self._written = data
        self.durable = rows


def read_dataset_manifest(path: Path | str, *, missing_ok: bool = False) -> list[ShotRecord]:
    """The records of a ``manifest.csv`` (or of the one in a folder), in file order.

    Parameters
    ----------
    missing_ok : no file gives an empty list instead of an error.

    Raises
    ------
    ConfigError : missing (unless ``missing_ok``), unreadable, without the
        ``region`` and ``status`` columns, or a cell that is not what its column
        holds (the message names the file, the line and the column).
    """
    path = Path(path)
    if path.is_dir():
        path = path / DATASET_MANIFEST_NAME
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if missing_ok:
            return []
        raise ConfigError(f"{path}: no {DATASET_MANIFEST_NAME}; process the run first (imgpipe process)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read {DATASET_MANIFEST_NAME} ({e})") from None
    try:
        reader = csv.DictReader(io.StringIO(text))
        cols = reader.fieldnames or []
        missing = [c for c in ("region", "status") if c not in cols]
        if missing:
            raise ConfigError(f"{path}: key '{missing[0]}': column missing; expected an imgpipe {DATASET_MANIFEST_NAME}")
        return [ShotRecord.from_row(row, where=f"{path}: line {reader.line_num}") for row in reader]
    except csv.Error as e:
        raise ConfigError(f"{path}: cannot read {DATASET_MANIFEST_NAME} ({e})") from None


# --------------------------------------------------------------------------- where a processed run's files are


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
    if workspace is None and part is not None:
        found = Workspace.of_run_folder(out_dir, need_calibration=False)
        workspace = found.root if found is not None and found.dataset == out_dir.parent.parent else None
    return RunInfo(out_dir, part, out_dir.name, Path(workspace) if workspace is not None else None)


def output_path(record: ShotRecord, out_dir: Path) -> Optional[Path]:
    """The processed output of a record, if it exists."""
    cands = []
    o = record.output.strip()
    if o:
        p = Path(o)
        cands += [p] if p.is_absolute() else [out_dir / p, out_dir.parent / p]
    if record.region:
        cands.append(out_dir / output_name(record.region))
    for c in cands:
        if c.is_file():
            return c
    return None


def input_path(record: ShotRecord, info: RunInfo) -> Optional[Path]:
    """The input shot of a record (absolute, relative to the workspace or to capture/part_<N>/<run>/), if it exists."""
    f = record.file.strip()
    if not f:
        return None
    p = Path(f)
    cands = [p] if p.is_absolute() else []
    if not p.is_absolute() and info.workspace is not None:
        ws = Workspace(info.workspace)
        cands.append(ws.root / p)
        if info.part is not None:
            run_dir = ws.capture_dir(info.part) / info.run
            cands += [run_dir / p, run_dir / p.name]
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
    parent = info.out_dir.parent
    runs = [d for d in parent.iterdir() if (d / DATASET_MANIFEST_NAME).is_file()] if parent.is_dir() else []
    if info.out_dir not in runs and (info.out_dir / DATASET_MANIFEST_NAME).is_file():
        runs.append(info.out_dir)

    def key(d: Path) -> tuple[float, str]:
        t = _capture_time(info, d)
        if t:
            try:
                return (_dt.datetime.fromisoformat(t.replace("Z", "+00:00")).timestamp(), d.name)
            except ValueError:
                pass
        return ((d / DATASET_MANIFEST_NAME).stat().st_mtime, d.name)

    return sorted(runs, key=key)

