"""Lay the ok shots of processed runs out the way a classifier team expects.

Two layouts under ``OUT``:

``folder`` (torchvision ``ImageFolder``)::

    OUT/<label>/part_<N>_<run>_region_<kk>.png
    OUT/unlabelled/...            shots without a label
    OUT/index.csv

``anomalib`` (the ``anomalib.data.Folder`` datamodule)::

    OUT/normal/...                shots labelled with the normal label ("good")
    OUT/abnormal/<label>/...      every other label, one folder per defect type
    OUT/unlabelled/...            shots without a label (not referenced by the datamodule)
    OUT/folder_datamodule.yaml    ``class_path: anomalib.data.Folder`` + ``init_args``
    OUT/index.csv

``index.csv`` has one row per image: image (path relative to OUT), part, run,
region, sha256 (of the source shot), label (empty when unlabelled).

Labels come from an optional CSV with a ``label`` column and either a
``sha256`` column (of the source shot) or ``part`` and ``region`` columns and
an optional ``run`` column (empty = every run). A sha256 match wins over a
(part, run, region) match, which wins over a (part, region) match.

Only shots with status ``ok`` are exported; the processed runs are never changed.
"""

from __future__ import annotations

import csv
import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Literal, Optional

from imgpipe.config import ConfigError
from imgpipe.workspace import Workspace, part_folder, region_stem
from imgpipe.imageio import atomic_write_bytes
from imgpipe.dataset.report.manifest import MANIFEST, output_path, read_manifest, region_of

__all__ = ["INDEX", "INDEX_COLUMNS", "UNLABELLED", "ExportResult", "Labels", "load_labels", "export_dataset"]

INDEX = "index.csv"
INDEX_COLUMNS = ("image", "part", "run", "region", "sha256", "label")
UNLABELLED = "unlabelled"
Format = Literal["folder", "anomalib"]
_LABEL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_RESERVED = {UNLABELLED, "normal", "abnormal", "mask"}


@dataclass
class Labels:
    """Label lookup built from a labels CSV."""

    by_sha: dict[str, str] = field(default_factory=dict)
    by_run: dict[tuple[int, str, int], str] = field(default_factory=dict)
    by_region: dict[tuple[int, int], str] = field(default_factory=dict)

    def get(self, part: int, run: str, region: int, sha256: str) -> Optional[str]:
        return (
            self.by_sha.get(sha256.lower())
            or self.by_run.get((part, run, region))
            or self.by_region.get((part, region))
        )

    def names(self) -> set[str]:
        return set(self.by_sha.values()) | set(self.by_run.values()) | set(self.by_region.values())


def load_labels(path: Path | str) -> Labels:
    """Read a labels CSV (see the module docstring).

    Raises
    ------
    ConfigError : one line naming the file, the line and what is wrong.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"{path}: labels CSV not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the labels CSV ({e})") from None
    reader = csv.DictReader(io.StringIO(text))
    cols = {c.strip().lower() for c in reader.fieldnames or []}
    if "label" not in cols or not ("sha256" in cols or {"part", "region"} <= cols):
        raise ConfigError(f"{path}: expected a header with 'label' and either 'sha256' or 'part' and 'region' (and optional 'run')")
    out = Labels()
    for lineno, raw in enumerate(reader, start=2):
        row = {(k or "").strip().lower(): (v or "").strip() for k, v in raw.items()}
        label = row.get("label", "")
        if not label:
            continue
        if not _LABEL_RE.match(label) or label.lower() in _RESERVED:
            raise ConfigError(
                f"{path}: line {lineno}: label {label!r} is not a usable folder name "
                f"(letters, digits, '_', '-', '.'; not {', '.join(sorted(_RESERVED))})"
            )
        sha = row.get("sha256", "").lower()
        if sha:
            out.by_sha[sha] = label
            continue
        try:
            part = int(row.get("part", ""))
            region = int(row.get("region", ""))
        except ValueError:
            raise ConfigError(f"{path}: line {lineno}: expected integer part and region, or a sha256") from None
        run = row.get("run", "")
        if run and run != "*":
            out.by_run[(part, run, region)] = label
        else:
            out.by_region[(part, region)] = label
    return out


@dataclass
class ExportResult:
    out: Path
    format: str
    rows: list[dict[str, str]]
    #: Label -> number of images (UNLABELLED included).
    counts: dict[str, int]
    #: Shots not exported because they are flagged or quarantined, per status.
    skipped: dict[str, int]
    #: One line per ok shot that could not be exported (missing output file).
    errors: list[str]


def _runs(dataset: Path, parts: Optional[Iterable[int]], runs: Optional[Iterable[str]]) -> list[tuple[int, str, Path]]:
    if not dataset.is_dir():
        raise ConfigError(f"{dataset}: no dataset folder; process a run first (imgpipe process)")
    want_parts = set(parts) if parts else None
    want_runs = set(runs) if runs else None
    found = [
        (pid, run, rdir) for pid, run, rdir in Workspace(dataset.parent).dataset_runs(dataset)
        if (want_parts is None or pid in want_parts) and (want_runs is None or run in want_runs)
    ]
    if not found:
        what = " matching the --part/--run filter" if (want_parts or want_runs) else ""
        raise ConfigError(f"{dataset}: no processed runs (part_<N>/<run>/manifest.csv){what}")
    return found


def _clear_previous(out: Path) -> None:
    """Remove the images a previous export listed in its index, so stale ones do not linger."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder; choose another export folder")
    index = out / INDEX
    if not index.is_file():
        if any(out.iterdir()):
            raise ConfigError(f"{out}: folder is not empty and holds no {INDEX} from an earlier export; choose an empty folder")
        return
    with open(index, newline="", encoding="utf-8") as f:
        old = [r.get("image", "") for r in csv.DictReader(f)]
    root = out.resolve()
    dirs = set()
    for rel in old:
        p = (out / rel).resolve()
        if rel and root in p.parents and p.is_file():
            p.unlink()
            dirs.add(p.parent)
    (out / "folder_datamodule.yaml").unlink(missing_ok=True)
    for d in sorted(dirs, key=lambda d: len(d.parts), reverse=True):
        while d != root and d.is_dir() and not any(d.iterdir()):
            d.rmdir()
            d = d.parent


def _folder_for(fmt: Format, label: Optional[str], normal_label: str) -> str:
    if label is None:
        return UNLABELLED
    if fmt == "folder":
        return label
    return "normal" if label == normal_label else f"abnormal/{label}"


def _datamodule_yaml(out: Path, name: str, abnormal: list[str], with_normal: bool) -> str:
    # JSON strings are valid YAML scalars, so no YAML library is needed.
    q = json.dumps
    lines = [
        "# anomalib Folder datamodule for this export. Use: anomalib train --data folder_datamodule.yaml ...",
        "class_path: anomalib.data.Folder",
        "init_args:",
        f"  name: {q(name)}",
        f"  root: {q(str(out.resolve()))}",
        f"  normal_dir: {q('normal')}" + ("" if with_normal else "  # empty: no shot has the normal label yet"),
    ]
    if abnormal:
        lines.append("  abnormal_dir:")
        lines += [f"    - {q(d)}" for d in abnormal]
    else:
        lines.append("  # abnormal_dir: none labelled; anomalib then splits the normal images for testing")
    return "\n".join(lines) + "\n"


def export_dataset(
    dataset: Path | str,
    out: Path | str,
    *,
    format: Format = "folder",
    labels: Optional[Labels] = None,
    parts: Optional[Iterable[int]] = None,
    runs: Optional[Iterable[str]] = None,
    normal_label: str = "good",
) -> ExportResult:
    """Copy the ok outputs of every processed run under ``dataset`` into a classifier layout.

    Parameters
    ----------
    dataset : the workspace's ``dataset/`` folder (``part_<N>/<run>/manifest.csv``).
    out : export folder: new, empty, or an earlier export (its images are replaced).
    format : ``"folder"`` (ImageFolder) or ``"anomalib"`` (Folder datamodule).
    labels : see :func:`load_labels`; None: every shot goes to ``unlabelled/``.
    parts, runs : only these part ids / run names (default: all).
    normal_label : the label that means defect-free (anomalib layout only).

    Raises
    ------
    ConfigError : no processed runs, or ``out`` is a non-empty folder that is
        not an earlier export.
    """
    if format not in ("folder", "anomalib"):
        raise ConfigError(f"export format {format!r}: expected 'folder' or 'anomalib'")
    dataset, out = Path(dataset), Path(out)
    found = _runs(dataset, parts, runs)
    _clear_previous(out)
    labels = labels or Labels()
    rows: list[dict[str, str]] = []
    counts: dict[str, int] = {}
    skipped: dict[str, int] = {}
    errors: list[str] = []
    for pid, run, rdir in found:
        for row in read_manifest(rdir / MANIFEST):
            status = (row.get("status") or "").strip()
            if status != "ok":
                skipped[status or "unknown"] = skipped.get(status or "unknown", 0) + 1
                continue
            k = region_of(row)
            src = output_path(row, rdir)
            if src is None:
                errors.append(f"{rdir / MANIFEST}: region {k}: output file missing; re-process the run")
                continue
            sha = (row.get("sha256") or "").strip().lower()
            label = labels.get(pid, run, k, sha)
            sub = _folder_for(format, label, normal_label)
            rel = f"{sub}/{part_folder(pid)}_{run}_{region_stem(k)}{src.suffix.lower()}"
            atomic_write_bytes(out / rel, src.read_bytes(), fsync=False)
            rows.append({"image": rel, "part": str(pid), "run": run, "region": str(k), "sha256": sha, "label": label or ""})
            counts[label or UNLABELLED] = counts.get(label or UNLABELLED, 0) + 1
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=INDEX_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(out / INDEX, buf.getvalue().encode("utf-8"))
    if format == "anomalib":
        abnormal = sorted({r["image"].rsplit("/", 1)[0] for r in rows if r["image"].startswith("abnormal/")})
        with_normal = any(r["image"].startswith("normal/") for r in rows)
        pids = sorted({pid for pid, _, _ in found})
        name = "imgpipe_" + "_".join(part_folder(p) for p in pids)
        atomic_write_bytes(out / "folder_datamodule.yaml", _datamodule_yaml(out, name, abnormal, with_normal).encode("utf-8"))
    return ExportResult(out=out, format=format, rows=rows, counts=counts, skipped=skipped, errors=errors)
