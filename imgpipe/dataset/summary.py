"""A processed run's figures: status counts, first-shot yield, registration's error against the truth, the detector's figures.

:func:`run_summary` of one run's dataset records (``manifest.csv``), :func:`inspection_summary`
of its ok outputs scored by the part's stored detector models against the twin's truth
(:func:`add_inspection` adds it to run summaries), :func:`distribution` over several runs (median
and worst), :func:`true_error_summary` of the ``true_err_*`` columns (the twin's truth, mesh
scene), :func:`ground_truth_errors` against the flat scene's known homography. What ``imgpipe
demo`` prints, for any simulated run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from imgpipe import synth
from imgpipe.capture.journal import Journal, select_shots
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.errors import ConfigError
from imgpipe.imageio import image_size
from imgpipe.inspect.run import EvalResult, Models, evaluate_runs
from imgpipe.workspace import RunRef, Workspace, parse_shot_name

__all__ = ["run_summary", "status_counts", "distribution", "true_error_summary", "ground_truth_errors", "inspection_summary",
           "add_inspection", "gate_confusion", "INSPECTION_FIGURES", "GATE_CLASSES"]

#: The true-error classes of the registration gates' target (issue 24): a shot with a true p95 of at
#: most 1 px should pass, one above 1.5 px be refused (full-resolution px; between: either).
GATE_CLASSES = (("p95<=1", 1.0), ("1<p95<=1.5", 1.5), ("p95>1.5", float("inf")))

#: The detector's figures of a run (:func:`inspection_summary`) and which way is worse: "min" (a
#: lower value is worse) or "max".
INSPECTION_FIGURES = {"image_auroc": "min", "pixel_auroc": "min", "aupro_30": "min", "detection_rate": "min",
                      "false_alarms_per_image": "max"}


def run_summary(records: Sequence[Any]) -> dict[str, Any]:
    """One capture run's figures from its dataset records: status counts, the first-shot yield (the
    share of regions whose first shot came out ok), and registration's true error (px, full res)."""
    regions = sorted({r.region for r in records})
    first_ok = {r.region for r in records if r.status.value == "ok" and (parse_shot_name(Path(r.file).name) or (0, 1))[1] == 1}
    te = {r.region: (r.true_err_mean_px, r.true_err_p95_px) for r in records
          if r.true_err_mean_px is not None and r.status.value != "skipped"}
    counts: dict[str, int] = {}
    for r in records:
        counts[r.status.value] = counts.get(r.status.value, 0) + 1
    return {"counts": counts, "regions": len(regions),
            "first_shot_yield": round(len(first_ok) / len(regions), 4) if regions else None,
            "true_error_px": true_error_summary(te), "gates": gate_confusion(records)}


def status_counts(records: Sequence[Any]) -> tuple[dict[str, int], dict[int, tuple[float, float]]]:
    """(shots per status, region -> (mean, p95) true registration error px, full res) of a run's dataset
    records: the last run's figures both demos keep."""
    counts: dict[str, int] = {}
    for r in records:
        counts[r.status.value] = counts.get(r.status.value, 0) + 1
    return counts, {r.region: (r.true_err_mean_px, r.true_err_p95_px) for r in records if r.true_err_mean_px is not None}


def gate_confusion(records: Sequence[Any]) -> dict[str, dict[str, int]]:
    """The registration gates' confusion table over shots (first shots and re-shoots alike) whose true
    error was measured: per :data:`GATE_CLASSES` class of the true p95, how many ``passed`` (ok or
    flagged: written) and how many were ``refused`` (quarantined). A shot SIFT could not fit has no
    true error and is not counted."""
    out = {name: {"passed": 0, "refused": 0} for name, _ in GATE_CLASSES}
    for r in records:
        if r.true_err_p95_px is None or r.status.value not in ("ok", "flagged", "quarantined"):
            continue
        name = next(n for n, top in GATE_CLASSES if r.true_err_p95_px <= top)
        out[name]["refused" if r.status.value == "quarantined" else "passed"] += 1
    return out


def distribution(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Median and worst over the runs of :func:`run_summary`'s figures: the first-shot yield (worst =
    lowest), the mean true error and the worst p95 (worst = highest), px; the gates' confusion
    table (:func:`gate_confusion`) summed over the runs; and, where the runs carry it
    (:func:`imgpipe.dataset.usable_coverage.add_usable_coverage`), the measured usable coverage (worst = lowest)."""
    def stat(vals: list, worst) -> Optional[dict[str, float]]:
        vals = [v for v in vals if v is not None]
        return {"median": round(float(np.median(vals)), 4), "worst": round(float(worst(vals)), 4)} if vals else None

    out = {"runs": len(runs),
           "first_shot_yield": stat([r["first_shot_yield"] for r in runs], min),
           "true_error_mean_px": stat([r["true_error_px"]["mean"] for r in runs], max),
           "true_error_p95_worst_px": stat([r["true_error_px"]["p95_worst"] for r in runs], max),
           "gates": {name: {k: sum(r.get("gates", {}).get(name, {}).get(k, 0) for r in runs) for k in ("passed", "refused")}
                     for name, _ in GATE_CLASSES}}
    usable = stat([r.get("usable_coverage") for r in runs], min)
    if usable:
        out["usable_coverage"] = usable
    scored = [r["inspection"] for r in runs if r.get("inspection") and "error" not in r["inspection"]]
    if scored:
        out["inspection"] = {"runs": len(scored), **{k: stat([r.get(k) for r in scored], min if w == "min" else max)
                                                     for k, w in INSPECTION_FIGURES.items()}}
    return out


def inspection_summary(result: EvalResult) -> dict[str, Any]:
    """One run's detector figures (:data:`INSPECTION_FIGURES`, None where undefined: an image AUROC
    needs good and defective outputs) and its counts: outputs scored, defective, defects visible and found."""
    j = result.to_json()
    return {**{k: j[k] for k in INSPECTION_FIGURES}, "images": j["images"], "defective_images": j["defective_images"],
            "defects_visible": j["defects_visible"], "defects_found": j["defects_found"]}


def add_inspection(ws: Workspace, part: int, runs: Sequence[dict[str, Any]]) -> None:
    """Add ``"inspection"`` (:func:`inspection_summary`) to each run summary (``{"run": name, ...}``) of a
    simulated ``part`` whose detector models are stored (``imgpipe inspect train``): its ok outputs
    scored and measured against the twin's truth. Nothing without models or truth; a run that cannot
    be evaluated gets ``{"error": "<one line>"}``."""
    if not ws.models_dir(part).is_dir():
        return
    models = Models(ws, part)
    for r in runs:
        try:
            r["inspection"] = inspection_summary(evaluate_runs(ws, [RunRef(ws, part, r["run"])], models=models))
        except ConfigError as e:
            r["inspection"] = {"error": str(e)}


def true_error_summary(true_error_px: dict[int, tuple[float, float]]) -> dict[str, Any]:
    """Mean (of the per-region means), median and worst p95 of a run's true errors, px, and the
    region count (None values when there are none): what both demos print."""
    errs = list(true_error_px.values())
    return {
        "mean": round(float(np.mean([e[0] for e in errs])), 3) if errs else None,
        "p95_median": round(float(np.median([e[1] for e in errs])), 3) if errs else None,
        "p95_worst": round(float(max(e[1] for e in errs)), 3) if errs else None,
        "regions": len(errs),
    }


def ground_truth_errors(ws: Workspace, part: int, run: str) -> dict[int, float]:
    """Per region: mean corner error, px, between registration's matrix and the sim's true H.

    The true H is in the chosen shot's journal record (``exif["sim_H"]``, the flat scene); the
    recovered one is ``manifest.csv``'s ``matrix``. Regions without both are left out.
    """
    run_dir = ws.capture_dir(part) / run
    chosen = select_shots(Journal(run_dir).records())
    records = {r.file: r for r in read_dataset_manifest(ws.dataset_dir(part, run), missing_ok=True)}
    out = {}
    for region, sel in chosen.items():
        rec = records.get(sel.shot.file)
        H_true = (sel.shot.exif or {}).get("sim_H")
        if rec is None or rec.matrix is None or not H_true:
            continue
        size = image_size(run_dir / sel.shot.file)
        out[region] = synth.corner_error(rec.matrix, np.array(json.loads(H_true)), size)
    return out
