"""imgpipe.inspect: speed (scoring one 500x500 output, training 20 parts x 16 regions) and detection quality on the twin.

Run::

    pytest benchmarks/bench_inspect.py --benchmark-only -p no:cacheprovider

Speed runs on ONE OpenCV / BLAS thread on synthetic 500x500 outputs (20 seeded parts, seed 0).
The issue's targets: scoring <= 20 ms, training 20 parts x 16 regions <= 10 s, both on one core.

Quality (``test_quality_on_the_twin``) needs a workspace with processed simulated runs of the CAD
demo cell (part 2), made by ``scripts/inspect_twin_runs.py``: ``IMGPIPE_BENCH_INSPECT_WS`` names it,
``IMGPIPE_BENCH_INSPECT_GOOD`` / ``IMGPIPE_BENCH_INSPECT_TEST`` the good and defect runs (comma
separated; default g01..g20 and d01..d20). Its figures (image AUROC, pixel AUROC, AUPRO at 30 %
FPR, detection rate, false alarms per image) go to ``benchmark.extra_info``. Skipped without the
workspace. Nothing here asserts a time or a figure.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from imgpipe.inspect import score_output, train_model

cv2.setNumThreads(1)
PARTS, REGIONS, SIZE = 20, 16, 500


def _outputs(region: int, n: int = PARTS) -> list[np.ndarray]:
    """n good parts' 500x500 BGR outputs of one synthetic region (seeded): texture, sub-px shifts, noise."""
    rng = np.random.default_rng(region)
    base = cv2.GaussianBlur(rng.normal(120, 40, (SIZE, SIZE)).astype(np.float32), (0, 0), 2.0)
    out = []
    for _ in range(n):
        dx, dy = rng.uniform(-0.3, 0.3, 2)
        img = cv2.warpAffine(base, np.float32([[1, 0, dx], [0, 1, dy]]), (SIZE, SIZE), borderMode=cv2.BORDER_REFLECT)
        img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
        out.append(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    return out


@pytest.fixture(scope="module")
def region_outputs():
    return [_outputs(k) for k in range(REGIONS)]


@pytest.mark.parametrize("channels", ["grey", "colour"])
def test_score_one_output(benchmark, region_outputs, channels):
    model = train_model(region_outputs[0], channels=channels)
    img = region_outputs[0][0].copy()
    img[200:210, 300:305] //= 2
    s = benchmark(score_output, model, img)
    benchmark.extra_info.update({"channels": channels, "size_px": SIZE, "target_s": 0.020, "verdict": s.verdict})


def test_train_20_parts_x_16_regions(benchmark, region_outputs):
    def train_all():
        return [train_model(imgs) for imgs in region_outputs]

    models = benchmark.pedantic(train_all, rounds=1, iterations=1)
    benchmark.extra_info.update({"parts": PARTS, "regions": REGIONS, "target_s": 10.0,
                                 "thresholds_z": [round(m.threshold_z, 2) for m in models]})


def _runs(var: str, default: str) -> list[str]:
    return [r for r in os.environ.get(var, default).split(",") if r]


def test_quality_on_the_twin(benchmark):
    root = os.environ.get("IMGPIPE_BENCH_INSPECT_WS")
    if not root:
        pytest.skip("set IMGPIPE_BENCH_INSPECT_WS to a workspace made by scripts/inspect_twin_runs.py")
    from imgpipe.inspect.run import TrainOptions, evaluate_items, resolve_runs, train_part, truth_items
    from imgpipe.workspace import Workspace

    ws = Workspace(Path(root))
    good = resolve_runs(ws, _existing(ws, _runs("IMGPIPE_BENCH_INSPECT_GOOD", ",".join(f"g{i:02d}" for i in range(1, 21)))), 2)
    test = resolve_runs(ws, _existing(ws, _runs("IMGPIPE_BENCH_INSPECT_TEST", ",".join(f"d{i:02d}" for i in range(1, 21)))), 2)
    items = truth_items(ws, test)  # the truth once; each option set below is scored against it
    grid = [TrainOptions()] + [TrainOptions(**o) for o in GRID]
    rows = []
    for opts in grid:
        t = time.perf_counter()
        trained = train_part(ws, 2, good, options=opts, save=False)
        train_s = time.perf_counter() - t
        res = evaluate_items(items, trained.models.get)
        rows.append({"options": {k: v for k, v in opts.__dict__.items() if v != getattr(TrainOptions(), k)} or "default",
                     "regions": len(trained.trained), "train_s": round(train_s, 2), **res.to_json()})
        print(rows[-1], flush=True)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    benchmark.extra_info.update({"good_parts": len(good), "test_parts": len(test), "outputs": len(items), "grid": rows})


#: The options measured beside the defaults (train_part's TrainOptions).
GRID = [{"highpass_px": 0.0}, {"highpass_px": 2.0}, {"highpass_px": 8.0}, {"highpass_px": 0.0, "tolerance_px": 2},
        {"tolerance_px": 0}, {"tolerance_px": 2}, {"margin": 0.9}, {"margin": 1.25}, {"false_alarm_p": 0.05},
        {"smooth_px": 1}, {"smooth_px": 5}, {"noise_floor": 1.0}, {"noise_floor": 4.0}, {"normalise_gain": False},
        {"channels": "colour"}]


def _existing(ws, runs: list[str]) -> list[str]:
    """The runs of part 2 that are processed (a benchmark workspace still being made has fewer)."""
    return [r for r in runs if (ws.dataset_dir(2, r) / "manifest.csv").is_file()]


def aspect_footprint(ws, runs, *, part: int = 2) -> dict:
    """What the output's aspect does to the defects the detector sees, by the truth: for every ok
    output of simulated ``runs``, each visible defect's area (output px) and its elongation (the
    ratio of its bounding box's sides) under ``stretch`` and under ``pad``, with the same warp.

    Returns per aspect: defects, median and 10th-percentile area (output px), the share under
    25 px, the median scored px per output; and the median ratio of a defect's area under stretch
    to its area under pad (same defect, same output)."""
    import dataclasses

    from imgpipe.core.masks import rasterize
    from imgpipe.core.output import output_geometry
    from imgpipe.dataset import twin
    from imgpipe.dataset.regions import load_region
    from imgpipe.dataset.truth_labels import TruthLabels, defect_labels
    from imgpipe.dataset.records import Status, read_dataset_manifest
    from imgpipe.imageio import read_image

    tl = TruthLabels(ws)
    p = tl.part(part)
    out = {"stretch": [], "pad": []}
    support = {"stretch": [], "pad": []}
    for run in runs:
        for rec in read_dataset_manifest(ws.dataset_dir(part, run)):
            if rec.status != Status.OK:
                continue
            truth = tl.truth(part, run, rec)
            if truth is None or not truth.get("defects"):
                continue
            ctx = load_region(p, rec.region, cache_dir=ws.feature_cache)
            reg = p.region(rec.region)
            mimg = read_image(reg.mask.path, allow_gray=True).image if reg.mask.kind == "image" else None
            mask = rasterize(reg.mask, ctx.size, image=mimg)
            shot = ws.capture_dir(part) / run / rec.file
            dec = read_image(shot, reduction=ctx.reduction)
            tw = twin.twin_region(p, rec.region, ctx, tl.pose(part, rec.region))
            for aspect in ("stretch", "pad"):
                geo = output_geometry(mask, size=ctx.geometry.size, aspect=aspect)
                c = dataclasses.replace(ctx, geometry=geo)
                lab, per_id = defect_labels(tl.sim, tl.surface(part), truth, dec.image, ctx.reduction, rec.matrix, c, tw)
                support[aspect].append(int((geo.weights >= 0.5).sum()))
                for i, n in per_id.items():
                    out[aspect].append((run, rec.region, i, n))
    res = {}
    for aspect, rows in out.items():
        a = np.array([r[3] for r in rows], float)
        res[aspect] = {"defects": len(rows), "median_area_px": float(np.median(a)) if len(a) else None,
                       "p10_area_px": float(np.percentile(a, 10)) if len(a) else None,
                       "under_25_px": float((a < 25).mean()) if len(a) else None,
                       "median_support_px": float(np.median(support[aspect])) if support[aspect] else None}
    both = {(r[0], r[1], r[2]): r for r in out["stretch"]}
    ratios = [both[r[:3]][3] / r[3] for r in out["pad"] if r[:3] in both]
    res["area_ratio_stretch_to_pad_median"] = float(np.median(ratios)) if ratios else None
    return res


def test_aspect_defect_footprint():
    """stretch vs pad, by the truth (geometry only: valid on any twin). Needs IMGPIPE_BENCH_INSPECT_WS."""
    root = os.environ.get("IMGPIPE_BENCH_INSPECT_WS")
    if not root:
        pytest.skip("set IMGPIPE_BENCH_INSPECT_WS to a workspace made by scripts/inspect_twin_runs.py")
    from imgpipe.workspace import Workspace

    res = aspect_footprint(Workspace(Path(root)), _runs("IMGPIPE_BENCH_INSPECT_TEST", ",".join(f"d{i:02d}" for i in range(1, 21))))
    print(res)
