"""Lay the ok shots of processed runs out the way a classifier team expects.

Two layouts under ``OUT``, each with an ``index.csv``; nothing here is ever
inside a folder a loader scans as a class unless it belongs to that class.

``folder`` (torchvision ``ImageFolder``)::

    OUT/images/<class>/part_<N>_<run>_region_<kk>.png     ImageFolder(root="OUT/images")
    OUT/train/<class>/..., OUT/test/<class>/...          instead, with a split by run
    OUT/unlabelled/...                                   shots without a label (outside every root)

``anomalib`` (the ``anomalib.data.Folder`` datamodule)::

    OUT/normal/...               shots labelled with the normal label ("good")
    OUT/normal_test/...          with a split by run: the test runs' normal shots
    OUT/abnormal/<label>/...     every other label, one folder per defect type
    OUT/mask/<label>/...         defect masks (labels CSV ``mask`` column), same file names
    OUT/train_abnormal/<label>/  with a split by run: defects of training runs (not in the datamodule)
    OUT/unlabelled/...           shots without a label (not in the datamodule)
    OUT/folder_datamodule.yaml   ``class_path: anomalib.data.Folder`` + ``init_args``, paths relative to OUT

With ``classes="region"`` the class is the region (``region_<kk>``), not the
label: ``folder`` gets one class per region (every ok shot is exported), and
``anomalib`` one datamodule per region (``OUT/region_<kk>/normal/...`` and
``OUT/folder_datamodule_region_<kk>.yaml``), since anomalib learns one
"normal" per model.

A split by run (``test_runs`` or ``test_fraction``) puts every shot of a run on
one side: no run is in both train and test.

``index.csv`` has one row per image: image (path relative to OUT), part, run,
region, sha256 (of the source shot), label (empty when unlabelled), split
(train, test, or empty without a split) and mask (relative to OUT, or empty).

Without a labels CSV, the shots of simulated runs are labelled from the twin's truth beside them
(:class:`imgpipe.dataset.mvtec.TruthLabels`): ``good`` (the normal label) when no defect lands in
the output, else the defect's kind (``scratch``, ``pit``, ``dent``), or ``combined`` for several
kinds; the anomalib layout gets each defect output's mask from the truth too. Real runs stay
unlabelled.

Labels come from an optional CSV with a ``label`` column and either a
``sha256`` column (of the source shot) or ``part`` and ``region`` columns and
an optional ``run`` column (empty = every run), and an optional ``mask``
column (a defect mask PNG of the 500x500 output, relative to the CSV). A
sha256 match wins over a (part, run, region) match, which wins over a (part,
region) match.

Only shots with status ``ok`` are exported; the processed runs are never changed.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence

import cv2

from imgpipe.config import ConfigError
from imgpipe.dataset.records import Status, output_path, read_dataset_manifest
from imgpipe.dataset.truth_labels import TruthLabels, truth_label
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size
from imgpipe.workspace import DATASET_MANIFEST_NAME, Workspace, part_folder, region_stem

__all__ = [
    "INDEX",
    "INDEX_COLUMNS",
    "UNLABELLED",
    "ExportFormat",
    "ClassBy",
    "ExportResult",
    "Labels",
    "LabelEntry",
    "load_labels",
    "split_runs",
    "export_dataset",
]

INDEX = "index.csv"
INDEX_COLUMNS = ("image", "part", "run", "region", "sha256", "label", "split", "mask")
UNLABELLED = "unlabelled"
_DATAMODULE = "folder_datamodule"
_LABEL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_RESERVED = {UNLABELLED, "normal", "normal_test", "abnormal", "train_abnormal", "mask", "images", "train", "test"}


class ExportFormat(str, Enum):
    """The export layouts."""

    FOLDER = "folder"
    ANOMALIB = "anomalib"
    MVTEC = "mvtec"  # imgpipe.dataset.mvtec: MVTec AD, split by run, defect masks from the twin's truth


class ClassBy(str, Enum):
    """What a class is: the shot's label, or its region."""

    LABEL = "label"
    REGION = "region"


@dataclass(frozen=True)
class LabelEntry:
    label: str
    #: A defect mask of the output (px of the 500x500 output), or None.
    mask: Optional[Path] = None
    #: The mask as PNG bytes (labels from the twin's truth), instead of a file.
    mask_png: Optional[bytes] = None


@dataclass
class Labels:
    """Label lookup built from a labels CSV."""

    by_sha: dict[str, LabelEntry] = field(default_factory=dict)
    by_run: dict[tuple[int, str, int], LabelEntry] = field(default_factory=dict)
    by_region: dict[tuple[int, int], LabelEntry] = field(default_factory=dict)

    def get(self, part: int, run: str, region: int, sha256: str) -> Optional[LabelEntry]:
        return (
            self.by_sha.get(sha256.lower())
            or self.by_run.get((part, run, region))
            or self.by_region.get((part, region))
        )

    def names(self) -> set[str]:
        return {e.label for d in (self.by_sha, self.by_run, self.by_region) for e in d.values()}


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
        raise ConfigError(f"{path}: expected a header with 'label' and either 'sha256' or 'part' and 'region' (and optional 'run', 'mask')")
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
        mask = None
        if row.get("mask"):
            mask = Path(row["mask"])
            mask = mask if mask.is_absolute() else path.parent / mask
            if not mask.is_file():
                raise ConfigError(f"{path}: line {lineno}: mask {row['mask']!r} not found (relative to the CSV's folder)")
        entry = LabelEntry(label, mask)
        sha = row.get("sha256", "").lower()
        if sha:
            out.by_sha[sha] = entry
            continue
        try:
            part = int(row.get("part", ""))
            region = int(row.get("region", ""))
        except ValueError:
            raise ConfigError(f"{path}: line {lineno}: expected integer part and region, or a sha256") from None
        run = row.get("run", "")
        if run and run != "*":
            out.by_run[(part, run, region)] = entry
        else:
            out.by_region[(part, region)] = entry
    return out


@dataclass
class ExportResult:
    out: Path
    format: str
    rows: list[dict[str, str]]
    #: Class -> number of images (UNLABELLED included).
    counts: dict[str, int]
    #: Shots not exported because they are flagged or quarantined, per status.
    skipped: dict[str, int]
    #: One line per ok shot that could not be exported (missing output file).
    errors: list[str]
    #: One line per thing the layout lacks (no normal shots for anomalib, masks for some defects only...).
    warnings: list[str] = field(default_factory=list)
    #: (part, run) -> "train" or "test", when split by run.
    split: dict[tuple[int, str], str] = field(default_factory=dict)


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
        raise ConfigError(f"{dataset}: no processed runs (part_<N>/<run>/{DATASET_MANIFEST_NAME}){what}")
    return found


def split_runs(runs: Sequence[tuple[int, str]], *, test_runs: Optional[Iterable[str]] = None,
               test_fraction: Optional[float] = None) -> dict[tuple[int, str], str]:
    """Assign each (part, run) to "train" or "test"; every shot of a run goes with it.

    ``test_runs`` names the test runs; else ``test_fraction`` (0 < f < 1) of the
    runs, rounded up, go to test: the last in name order (capture runs are named
    by UTC time, so these are the newest: the test set is what comes after
    training, as in production). At least one run stays in training.

    Raises
    ------
    ConfigError : a named test run that is not exported, a fraction out of range,
        or fewer than two runs to split.
    """
    keys = sorted(set(runs), key=lambda pr: (pr[1], pr[0]))
    if test_runs is not None:
        want = set(test_runs)
        unknown = sorted(want - {r for _, r in keys})
        if unknown:
            raise ConfigError(f"--test-run {unknown[0]!r}: not among the exported runs ({', '.join(sorted({r for _, r in keys}))})")
        out = {k: ("test" if k[1] in want else "train") for k in keys}
    else:
        if test_fraction is None or not (0.0 < test_fraction < 1.0) or not math.isfinite(test_fraction):
            raise ConfigError(f"--test-fraction {test_fraction}: expected a number between 0 and 1 (exclusive)")
        if len(keys) < 2:
            raise ConfigError(f"a split by run needs at least two processed runs; found {len(keys)}")
        n_test = min(len(keys) - 1, max(1, math.ceil(test_fraction * len(keys))))
        out = {k: ("test" if i >= len(keys) - n_test else "train") for i, k in enumerate(keys)}
    if "train" not in out.values():
        raise ConfigError("every exported run is a test run; leave at least one for training")
    return out


def _clear_previous(out: Path) -> None:
    """Remove the files a previous export listed in its index, so stale ones do not linger."""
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
        old = [p for r in csv.DictReader(f) for p in (r.get("image", ""), r.get("mask", "")) if p]
    root = out.resolve()
    dirs = set()
    for rel in old:
        p = (out / rel).resolve()
        if root in p.parents and p.is_file():
            p.unlink()
            dirs.add(p.parent)
    for y in out.glob(f"{_DATAMODULE}*.yaml"):
        y.unlink()
    for d in sorted(dirs, key=lambda d: len(d.parts), reverse=True):
        while d != root and d.is_dir() and not any(d.iterdir()):
            d.rmdir()
            d = d.parent


def _datamodule_yaml(fname: str, name: str, root: str, dirs: dict[str, list[str]]) -> str:
    # JSON strings are valid YAML scalars, so no YAML library is needed.
    q = json.dumps
    lines = [
        "# anomalib Folder datamodule for this export; paths are relative to this file's folder.",
        f"# Use (from this folder): anomalib train --data {fname} --model Patchcore",
        "class_path: anomalib.data.Folder",
        "init_args:",
        f"  name: {q(name)}",
        f"  root: {q(root)}",
        f"  normal_dir: {q(dirs['normal'][0])}",
    ]
    for key in ("abnormal_dir", "normal_test_dir", "mask_dir"):
        vals = dirs.get(key) or []
        if len(vals) == 1:
            lines.append(f"  {key}: {q(vals[0])}")
        elif vals:
            lines.append(f"  {key}:")
            lines += [f"    - {q(d)}" for d in vals]
    if not dirs.get("abnormal_dir"):
        # anomalib's default split needs abnormal images (a test set of normal images alone fails in setup())
        lines += ["  # no abnormal_dir: nothing labelled as a defect yet, so every normal image trains and nothing tests",
                  '  test_split_mode: "none"', '  val_split_mode: "none"']
    return "\n".join(lines) + "\n"


def export_dataset(
    dataset: Path | str,
    out: Path | str,
    *,
    format: ExportFormat | str = ExportFormat.FOLDER,
    labels: Optional[Labels] = None,
    parts: Optional[Iterable[int]] = None,
    runs: Optional[Iterable[str]] = None,
    normal_label: str = "good",
    classes: ClassBy | str = ClassBy.LABEL,
    test_runs: Optional[Iterable[str]] = None,
    test_fraction: Optional[float] = None,
    progress: Optional[Callable[[int, int, str], None]] = None,
) -> ExportResult:
    """Copy the ok outputs of every processed run under ``dataset`` into a classifier layout.

    Parameters
    ----------
    dataset : the workspace's ``dataset/`` folder (``part_<N>/<run>/manifest.csv``).
    out : export folder: new, empty, or an earlier export (its images are replaced).
    format : :class:`ExportFormat` (``folder``: ImageFolder, ``anomalib``: Folder datamodule).
    labels : see :func:`load_labels`; None: simulated runs are labelled from the twin's truth, other
        shots are unlabelled.
    parts, runs : only these part ids / run names (default: all).
    normal_label : the label that means defect-free (anomalib layout only).
    classes : :class:`ClassBy`: a class per label (default) or per region.
    test_runs, test_fraction : split by run (see :func:`split_runs`); default no split.
    progress : called with (done, total, what) per shot.

    Raises
    ------
    ConfigError : no processed runs, a bad split, or ``out`` is a non-empty
        folder that is not an earlier export.
    """
    try:
        fmt, by = ExportFormat(format), ClassBy(classes)
    except ValueError as e:
        raise ConfigError(f"export: {e}; expected format folder|anomalib and classes label|region") from None
    dataset, out = Path(dataset), Path(out)
    found = _runs(dataset, parts, runs)
    split = split_runs([(p, r) for p, r, _ in found], test_runs=test_runs, test_fraction=test_fraction) \
        if (test_runs is not None or test_fraction is not None) else {}
    _clear_previous(out)
    from_truth = _truth_labels(dataset) if labels is None else None
    labels = labels or Labels()
    res = ExportResult(out=out, format=fmt.value, rows=[], counts={}, skipped={}, errors=[], split=split)
    masks_missing: dict[str, int] = {}
    manifests = {(pid, run): read_dataset_manifest(rdir) for pid, run, rdir in found}
    total, done = sum(len(v) for v in manifests.values()), 0
    for pid, run, rdir in found:
        side = split.get((pid, run), "")
        for rec in manifests[(pid, run)]:
            if progress:
                progress(done, total, f"{part_folder(pid)}/{run}/{rec.file}")
            done += 1
            if rec.status != Status.OK:
                key = rec.status.value
                res.skipped[key] = res.skipped.get(key, 0) + 1
                continue
            k = rec.region or 0
            src = output_path(rec, rdir)
            if src is None:
                res.errors.append(f"{rdir / DATASET_MANIFEST_NAME}: region {k}: output file missing; re-process the run")
                continue
            sha = rec.sha256.strip().lower()
            entry = labels.get(pid, run, k, sha)
            if entry is None and from_truth is not None:
                entry = _truth_entry(from_truth, pid, run, rec, normal_label)
            label = entry.label if entry else None
            name = f"{part_folder(pid)}_{run}_{region_stem(k)}{src.suffix.lower()}"
            mask_rel = ""
            if fmt == ExportFormat.FOLDER:
                cls = region_stem(k) if by == ClassBy.REGION else label
                sub = f"{side or 'images'}/{cls}" if cls else UNLABELLED
            else:
                base = f"{region_stem(k)}/" if by == ClassBy.REGION else ""
                cls = label
                if label is None:
                    sub = UNLABELLED
                elif label == normal_label:
                    sub = base + ("normal_test" if side == "test" else "normal")
                else:
                    sub = base + (f"train_abnormal/{label}" if side == "train" else f"abnormal/{label}")
                    if side != "train":
                        if entry.mask is not None or entry.mask_png is not None:
                            mask_rel = f"{base}mask/{label}/{name.rsplit('.', 1)[0]}.png"
                        else:
                            masks_missing[base + label] = masks_missing.get(base + label, 0) + 1
            rel = f"{sub}/{name}"
            atomic_write_bytes(out / rel, src.read_bytes(), fsync=False)
            if mask_rel and entry.mask_png is not None:
                atomic_write_bytes(out / mask_rel, entry.mask_png, fsync=False)
            elif mask_rel:
                try:
                    if image_size(entry.mask) != image_size(src):
                        raise ImageError(f"{entry.mask}: mask size {image_size(entry.mask)} differs from the output's {image_size(src)}")
                except ImageError as e:
                    res.errors.append(f"{e}; draw the mask on the 500x500 output")
                    mask_rel = ""
                    masks_missing[base + label] = masks_missing.get(base + label, 0) + 1
                else:
                    atomic_write_bytes(out / mask_rel, entry.mask.read_bytes(), fsync=False)
            res.rows.append({"image": rel, "part": str(pid), "run": run, "region": str(k), "sha256": sha,
                             "label": label or "", "split": side, "mask": mask_rel})
            ckey = cls or UNLABELLED
            res.counts[ckey] = res.counts.get(ckey, 0) + 1
    if progress:
        progress(total, total, INDEX)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=INDEX_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(res.rows)
    atomic_write_bytes(out / INDEX, buf.getvalue().encode("utf-8"))
    if fmt == ExportFormat.ANOMALIB:
        _write_datamodules(res, found, by, normal_label, masks_missing)
    return res


def _truth_labels(dataset: Path):
    """The twin's truth labeller for the runs under ``dataset`` (its workspace), or None without the twin's extras."""
    try:
        return TruthLabels(Workspace(dataset.parent))
    except ConfigError:  # the twin's extras are missing: real-cell exports need none
        return None


def _truth_entry(tl, pid: int, run: str, rec, normal_label: str) -> Optional[LabelEntry]:
    """A shot's label from its truth (None for a real shot)."""
    truth = tl.truth(pid, run, rec)
    if truth is None or rec.matrix is None:
        return None
    mask, per_kind = tl.mask(pid, run, rec, truth)
    label = truth_label(per_kind)
    if label == "good":
        return LabelEntry(normal_label)
    ok, buf = cv2.imencode(".png", mask)
    return LabelEntry(label, mask_png=buf.tobytes())


def _write_datamodules(res: ExportResult, found, by: ClassBy, normal_label: str, masks_missing: dict[str, int]) -> None:
    groups: dict[str, list[dict]] = {}
    for r in res.rows:
        if r["label"]:
            base = region_stem(int(r["region"])) if by == ClassBy.REGION else ""
            groups.setdefault(base, []).append(r)
    pids = sorted({pid for pid, _, _ in found})
    stem = "imgpipe_" + "_".join(part_folder(p) for p in pids)
    if not groups:
        res.warnings.append(f"no shot is labelled: {_DATAMODULE}.yaml not written (anomalib needs shots labelled "
                            f"{normal_label!r}); pass --labels")
    for base, rows in sorted(groups.items()):
        prefix = base + "/" if base else ""

        def folders(top: str) -> list[str]:
            return sorted({r["image"][len(prefix):].rsplit("/", 1)[0] for r in rows
                           if r["image"][len(prefix):].split("/", 1)[0] == top})

        dirs = {
            "normal": folders("normal"),
            "abnormal_dir": folders("abnormal"),
            "normal_test_dir": folders("normal_test"),
            "mask_dir": sorted({r["mask"][len(prefix):].rsplit("/", 1)[0] for r in rows if r["mask"]}),
        }
        what = f"{base or 'the export'}"
        fname = f"{_DATAMODULE}_{base}.yaml" if base else f"{_DATAMODULE}.yaml"
        if not dirs["normal"]:
            res.warnings.append(f"{what}: no shot labelled {normal_label!r} in the training runs: {fname} not written "
                                "(anomalib trains on normal images); label some with --normal-label's label")
            continue
        lacking = sorted(k for k in masks_missing if (k.split("/", 1)[0] == base if base else "/" not in k))
        if dirs["mask_dir"] and lacking:
            # anomalib pairs masks with abnormal images one to one: a partial set would pair them wrongly
            res.warnings.append(f"{what}: defect masks missing for some of {', '.join(lacking)}: mask_dir left out of {fname}")
            dirs["mask_dir"] = []
        name = f"{stem}_{base}" if base else stem
        text = _datamodule_yaml(fname, name, base or ".", dirs)
        atomic_write_bytes(res.out / fname, text.encode("utf-8"))
