"""The registration gates against the twin's truth, shot by shot (issue 24, item 6): a study, not a test.

For every shot of a simulated part's processed runs whose SIFT fit was accepted, the pose warp's
residual field is recomputed exactly as processing did (:func:`imgpipe.dataset.twin.correct`, with the
manifest's matrix) and its gate figures (``support``, ``roughness_px``, ``extrapolation_px``,
``p99_px``) are listed beside the shot's true p95 from ``manifest.csv``. Then, for each candidate
limit of the observability gate (``ResidualOptions.max_extrapolation_px``), the confusion table: of
the shots at a true p95 <= 1 px how many pass, of those above 1.5 px how many are refused.

Run on a workspace with runs, e.g. after ``imgpipe demo --runs 20`` in a fresh clone:

    python -m benchmarks.gate_study WORKSPACE --part 1 [--out rows.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

from imgpipe.core import residual
from imgpipe.dataset import twin
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.dataset.summary import GATE_CLASSES
from imgpipe.dataset.truth_labels import TruthLabels
from imgpipe.workspace import Workspace

LIMITS = (0.2, 0.25, 0.3, 0.35, 0.4, 0.5)


def gate_rows(ws: Workspace, pid: int) -> list[dict]:
    """One row per measured shot of part ``pid``'s processed runs: its run, region, status, true p95 (px)
    and the pose warp's gate figures (None without an accepted SIFT fit)."""
    shots = TruthLabels(ws)
    rows = []
    for d in sorted(p for p in ws.dataset_dir(pid, "_").parent.iterdir() if (p / "manifest.csv").is_file()):
        for rec in read_dataset_manifest(d):
            row = {"run": d.name, "file": rec.file, "region": rec.region, "status": rec.status.value,
                   "true_p95": rec.true_err_p95_px, "reason": rec.reason}
            if rec.matrix is not None and rec.true_err_p95_px is not None:
                ctx, dec, tw = shots.warp_inputs(pid, d.name, rec)
                f, _ = twin.correct(dec.image, ctx.reduction, np.asarray(rec.matrix, float), tw)
                row.update(support=f.support, roughness_px=f.roughness_px, extrapolation_px=f.extrapolation_px,
                           p99_px=f.p99_px, field=f)
            rows.append(row)
    return rows


def confusion(rows: list[dict], options: residual.ResidualOptions) -> dict[str, tuple[int, int]]:
    """(passed, refused) by the residual gates at ``options``, per true-p95 class, over the rows with figures.
    A shot QA refused counts as refused here only if the gates refuse it too (QA judges the output, not the fit)."""
    out = {name: [0, 0] for name, _ in GATE_CLASSES}
    for r in rows:
        if "field" not in r:
            continue
        cls = next(n for n, top in GATE_CLASSES if r["true_p95"] <= top)
        out[cls][residual.residual_problem(r["field"], options) is not None] += 1
    return {k: tuple(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workspace", type=Path)
    ap.add_argument("--part", type=int, default=1)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    rows = gate_rows(Workspace(a.workspace), a.part)
    measured = [r for r in rows if "field" in r]
    print(f"{len(rows)} shots, {len(measured)} with an accepted SIFT fit and a true error")
    base = residual.ResidualOptions()
    for lim in LIMITS:
        c = confusion(rows, dataclasses.replace(base, max_extrapolation_px=lim))
        print(f"max_extrapolation_px {lim:<5}: " + ", ".join(f"{k} {p} passed / {n} refused" for k, (p, n) in c.items()))
    if a.out is not None:
        a.out.write_text(json.dumps([{k: v for k, v in r.items() if k != "field"} for r in rows], indent=0))


if __name__ == "__main__":
    main()
