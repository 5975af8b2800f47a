"""``imgpipe export --format mvtec``: the MVTec AD layout, defect masks from the digital twin's truth.

One MVTec category per region (anomalib learns one "normal" per model, and a region's outputs
are one view of the part: ``anomalib.data.MVTecAD(root=OUT, category="part_2_region_03")``)::

    OUT/<category>/train/good/NNN.png                 ok outputs of good parts (the train runs)
    OUT/<category>/test/good/NNN.png                  ok outputs without a defect, from the test runs
    OUT/<category>/test/<kind>/NNN.png                ok outputs with a defect (scratch, pit, dent)
    OUT/<category>/test/combined/NNN.png              ... with defects of several kinds (MVTec AD's name)
    OUT/<category>/ground_truth/<kind>/NNN_mask.png   its mask (255 = defect), output px
    OUT/index.csv                                     image, category, split, part, run, region, sha256, label, mask

``<category>`` is ``part_<N>_region_<kk>``. The split is by run, so no run (one physical part)
leaks across. Simulated good parts (a run whose every shot's truth has no defect: ``[sim_camera]
defects = 0``) are the train runs, and every run with defects is a test run. Without both kinds of
run, the newest ``round(test_fraction * runs)`` processed runs of each part (at least one) are test,
the older ones train; an output of a train run that shows a defect is then neither good nor allowed
into test: it is left out and counted (``skipped["defect_in_train_run"]``).

Each defect's mask is the twin's defect label mask of the shot (re-rendered from the truth
beside it, :func:`imgpipe.sim.render_geometry`) taken through the same composed warp as the
shot's output (:func:`imgpipe.core.output.render_output`, or the pose warp
:func:`imgpipe.core.residual.render_output_residual` where processing used it). Only simulated
runs (a truth beside every shot) can be exported this way.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Callable, Iterable, Optional

import cv2
import numpy as np

from imgpipe.config import ConfigError
from imgpipe.dataset.export import ExportResult, _clear_previous, _runs
from imgpipe.dataset.records import Status, output_path, read_dataset_manifest, record_order
from imgpipe.dataset.truth_labels import (COMBINED, TruthLabels, defect_labels, defect_mask, is_good_run,
                                          truth_label)
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import Workspace, part_folder, region_stem

__all__ = ["MVTEC_INDEX_COLUMNS", "COMBINED", "category_name", "truth_label", "export_mvtec", "defect_mask", "defect_labels",
           "TruthLabels", "is_good_run"]

MVTEC_INDEX_COLUMNS = ("image", "category", "split", "part", "run", "region", "sha256", "label", "mask")
def category_name(part: int, region: int) -> str:
    """``part_<N>_region_<kk>``: the MVTec category of one region of one part."""
    return f"{part_folder(part)}_{region_stem(region)}"


def _clear_masks(out: Path) -> None:
    """Remove the masks an earlier MVTec export listed (its images go with ``_clear_previous``)."""
    index = out / "index.csv"
    if not index.is_file():
        return
    root = out.resolve()
    with open(index, newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            rel = r.get("mask") or ""
            p = (out / rel).resolve()
            if rel and root in p.parents and p.is_file():
                p.unlink()


Progress = Optional[Callable[[int, int, str], None]]


def export_mvtec(
    workspace: Workspace,
    out: Path | str,
    *,
    parts: Optional[Iterable[int]] = None,
    runs: Optional[Iterable[str]] = None,
    test_fraction: float = 0.5,
    progress: Progress = None,
) -> ExportResult:
    """Write the ok outputs of the workspace's processed simulated runs in the MVTec AD layout, one category per region.

    Parameters
    ----------
    workspace : the workspace (its ``dataset/``, ``capture/``, ``calibration/``).
    out : export folder: new, empty, or an earlier export (its images are replaced).
    parts, runs : only these part ids / run names.
    test_fraction : without both good-part and defect runs: share of each part's runs (newest first)
        that are test, in (0, 1).
    progress : called with (done, total, what) per ok output.

    Raises
    ------
    ConfigError : fewer than two processed runs of a part (no split by run possible), a shot
        without its truth, no processed runs, or a non-empty folder that is not an export.
    """
    if not 0 < test_fraction < 1:
        raise ConfigError(f"--test-fraction {test_fraction}: expected a share in (0, 1)")
    labels = TruthLabels(workspace)
    out = Path(out)
    found = _runs(workspace.dataset, parts, runs)
    by_part: dict[int, list[tuple[str, Path]]] = {}
    records: dict[tuple[int, str], list] = {}
    for pid, run, rdir in found:
        by_part.setdefault(pid, []).append((run, rdir))
        records[(pid, run)] = sorted(read_dataset_manifest(rdir), key=record_order)
    split: dict[tuple[int, str], str] = {}
    for pid, rr in by_part.items():
        if len(rr) < 2:
            raise ConfigError(f"{workspace.dataset}: part {pid} has {len(rr)} processed run; the MVTec split is by run "
                              "and needs at least 2 (capture another run, or pass --run for several)")
        rr.sort()
        good = {run: is_good_run(labels, pid, run, records[(pid, run)]) for run, _ in rr}
        if any(g is None for g in good.values()):
            bad = next(run for run, g in good.items() if g is None)
            raise ConfigError(f"{workspace.capture_dir(pid) / bad}: a shot without its truth (export --format mvtec needs simulated runs)")
        if any(good.values()) and not all(good.values()):
            for run, _ in rr:
                split[(pid, run)] = "train" if good[run] else "test"
            continue
        n_test = min(len(rr) - 1, max(1, round(test_fraction * len(rr))))
        for i, (run, _) in enumerate(rr):
            split[(pid, run)] = "test" if i >= len(rr) - n_test else "train"
    _clear_masks(out)
    _clear_previous(out)
    rows: list[dict[str, str]] = []
    counts: dict[str, int] = {}
    skipped: dict[str, int] = {}
    errors: list[str] = []
    numbers: dict[str, int] = {}
    todo = [(pid, run, rdir, rec) for pid, run, rdir in sorted(found) for rec in records[(pid, run)]]
    total = sum(1 for *_, rec in todo if rec.status == Status.OK)
    done = 0
    for pid, run, rdir, rec in todo:
        if rec.status != Status.OK:
            skipped[rec.status.value] = skipped.get(rec.status.value, 0) + 1
            continue
        if progress:
            progress(done, total, f"{part_folder(pid)}/{run}/{rec.file}")
        done += 1
        k = rec.region
        src, H = output_path(rec, rdir), rec.matrix
        truth = labels.truth(pid, run, rec)
        if src is None or H is None or truth is None:
            errors.append(f"{rdir}: region {k}: output, shot, truth or matrix missing; re-process the run")
            continue
        mask, per_kind = labels.mask(pid, run, rec, truth)
        sp = split[(pid, run)]
        if mask is not None and sp == "train":
            skipped["defect_in_train_run"] = skipped.get("defect_in_train_run", 0) + 1
            continue
        label = truth_label(per_kind)
        cat = category_name(pid, k)
        folder = f"{cat}/{sp}/{label}"
        nnn = numbers.get(folder, 0)
        numbers[folder] = nnn + 1
        rel = f"{folder}/{nnn:03d}.png"
        atomic_write_bytes(out / rel, src.read_bytes(), fsync=False)
        mrel = ""
        if mask is not None:
            mrel = f"{cat}/ground_truth/{label}/{nnn:03d}_mask.png"
            ok, buf = cv2.imencode(".png", mask)
            atomic_write_bytes(out / mrel, buf.tobytes(), fsync=False)
        rows.append({"image": rel, "category": cat, "split": sp, "part": str(pid), "run": run, "region": str(k),
                     "sha256": rec.sha256.lower(), "label": label, "mask": mrel})
        counts[f"{sp}/{label}"] = counts.get(f"{sp}/{label}", 0) + 1
    if progress:
        progress(total, total, "index.csv")
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=MVTEC_INDEX_COLUMNS, lineterminator="\n")
    wr.writeheader()
    wr.writerows(rows)
    atomic_write_bytes(out / "index.csv", buf.getvalue().encode("utf-8"))
    warnings = [f"{c}: no train/good image (anomalib trains on them): capture good parts of this region"
                for c in sorted({r["category"] for r in rows} - {r["category"] for r in rows if r["split"] == "train"})]
    split_out = {key: side for key, side in split.items()}
    return ExportResult(out=out, format="mvtec", rows=rows, counts=counts, skipped=skipped, errors=errors,
                        warnings=warnings, split=split_out)
