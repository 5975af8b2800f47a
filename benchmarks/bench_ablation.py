"""What registration buys the defect detector (issue 26, item 5). Nothing here asserts.

The same detector (``imgpipe inspect``'s defaults, trained on good parts, evaluated against the
twin's truth) on outputs of the same shots made three ways:

- ``imgpipe``: the outputs as processing wrote them (SIFT against the cached calibration
  features, the robust fit, the gates, the pose warp where the part has a mesh);
- ``plain``: the seed's recipe, :func:`imgpipe.core.register.plain_recipe` (SIFT, FLANN, ratio 0.7,
  one RANSAC homography) on both images at 1/10 of the Canon's width (624 px), the homography
  scaled back to full resolution, one warp;
- ``none``: no registration, the mask's box cropped at the taught pose (the identity).

Each output's truth is its shot's defect labels taken through that output's own warp
(:func:`imgpipe.dataset.truth_labels.defect_labels`), so each recipe is scored against where the
defects land in its own outputs. The shots are those processing found ok (the same for the three);
a shot the plain recipe cannot fit is counted in ``failed_fits`` and left out of its figures.

The workspace: part 1's demo made by ``bench_twin_variation``'s runs (``g00..`` good, ``d00..``
defective), at ``IMGPIPE_SWEEP_SIZE`` with ``IMGPIPE_SWEEP_GOOD`` / ``IMGPIPE_SWEEP_TEST`` runs and
``individual_share`` 0.1; ``IMGPIPE_ABLATION_WS`` names a workspace made before, to reuse it.

Run: ``pytest benchmarks/bench_ablation.py -s --benchmark-only --timeout 0``. On 2 cores, with a
workspace of 20 + 20 runs made before: about 2.5 min at 624×416, 10 min at full size (measured
before each shot stopped being decoded twice).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmarks import bench_twin_variation as variation

sim = pytest.importorskip("imgpipe.sim")
pytest.importorskip("moderngl")

RECIPES = ("imgpipe", "plain", "none")
#: The seed's working width: 1/10 of the Canon's 6240 px.
PLAIN_WIDTH = 624


def _at_width(path, full_width: int) -> tuple[np.ndarray, float]:
    """The image at ``path`` about :data:`PLAIN_WIDTH` px wide (decoded reduced, then INTER_AREA), and
    its scale: its px per full-resolution px."""
    from imgpipe.imageio import read_image

    r = max(k for k in (1, 2, 4, 8) if full_width // k >= PLAIN_WIDTH or k == 1)
    img = read_image(path, reduction=r).image
    if img.shape[1] > PLAIN_WIDTH:
        img = cv2.resize(img, (PLAIN_WIDTH, round(img.shape[0] * PLAIN_WIDTH / img.shape[1])), interpolation=cv2.INTER_AREA)
    return img, img.shape[1] / full_width


def plain_matrix(shot_path, calibration_path, shot_width: int, calibration_width: int) -> np.ndarray | None:
    """The seed's homography (:func:`imgpipe.core.register.plain_recipe` at :data:`PLAIN_WIDTH`),
    full-resolution shot px -> calibration px, or None (no fit)."""
    from imgpipe.core.homography import pixel_scale
    from imgpipe.core.register import plain_recipe

    a, sa = _at_width(shot_path, shot_width)
    b, sb = _at_width(calibration_path, calibration_width)
    H, _, _ = plain_recipe(a, b)
    if H is None:
        return None
    M = np.linalg.inv(pixel_scale(sb, sb)) @ H @ pixel_scale(sa, sa)
    return M / M[2, 2]


def recipe_items(ws, runs: list[str], recipe: str, *, part: int = 1) -> tuple[list[tuple], int]:
    """Per ok shot of ``runs``: (run, region, output image, labels or None, kinds, weights) under
    ``recipe``, and the number of shots the recipe could not fit."""
    from imgpipe.core.output import render_output
    from imgpipe.dataset.truth_labels import TruthLabels, defect_labels
    from imgpipe.dataset.records import input_path, run_info
    from imgpipe.inspect.run import _ok_outputs, _read_output, resolve_runs

    tl = TruthLabels(ws)
    p = tl.part(part)
    out, failed = [], 0
    for ref in resolve_runs(ws, runs, part):
        for rec, path in _ok_outputs(ref):
            truth = tl.truth(part, ref.name, rec)
            kinds = {int(d["id"]): str(d["kind"]) for d in truth.get("defects", [])}
            ctx, dec, tw = tl.warp_inputs(part, ref.name, rec)
            if recipe == "imgpipe":  # the output as written, its truth through processing's own warp
                H, img = rec.matrix, _read_output(path)
            else:
                if recipe == "plain":
                    shot = input_path(rec, run_info(ws.dataset_dir(part, ref.name), part=part, workspace=ws.root))
                    H = plain_matrix(shot, p.region(rec.region).calibration, int(truth["size"][0]), int(ctx.size[0]))
                    if H is None:
                        failed += 1
                        continue
                else:
                    H = np.eye(3)
                img, tw = render_output(dec.image, H, ctx.geometry, reduction=ctx.reduction), None
            lab = defect_labels(tl.sim, tl.surface(part), truth, dec.image, ctx.reduction, H, ctx, tw)[0] \
                if truth.get("defects") else None
            out.append((ref.name, rec.region, img, lab, kinds, ctx.geometry.weights))
    return out, failed


def evaluate_recipe(ws, good: list[str], test: list[str], recipe: str) -> dict:
    """Train the default models on ``good``'s outputs under ``recipe`` and evaluate them on ``test``'s."""
    from imgpipe.inspect import score_output, train_model
    from imgpipe.inspect.run import evaluate_maps

    train, failed_train = recipe_items(ws, good, recipe)
    items, failed_test = recipe_items(ws, test, recipe)
    by_region: dict[int, list] = {}
    for _, k, img, _, _, w in train:
        by_region.setdefault(k, []).append((img, w))
    models = {k: train_model([i for i, _ in v], weights=v[0][1]) for k, v in by_region.items() if len(v) >= 5}
    scored = [it for it in items if it[1] in models]
    res = evaluate_maps([score_output(models[k], img).map for _, k, img, _, _, _ in scored],
                        [lab for _, _, _, lab, _, _ in scored], [models[k].support for _, k, _, _, _, _ in scored],
                        [kd for _, _, _, _, kd, _ in scored], [run for run, _, _, _, _, _ in scored]).to_json()
    keep = ("image_auroc", "pixel_auroc", "aupro_30", "defects_found", "defects_visible", "detection_rate",
            "false_alarms_per_image", "images")
    return {"regions": len(models), "failed_fits": failed_train + failed_test, **{k: res[k] for k in keep}}


def test_what_registration_buys(benchmark, tmp_path):
    from imgpipe.workspace import Workspace

    given = os.environ.get("IMGPIPE_ABLATION_WS")
    if given:
        ws = Workspace(Path(given))
    else:
        ws, _ = variation.make_runs(tmp_path / "ablation", 0.1)
    good = [n for n, defects in variation.run_names() if not defects]
    test = [n for n, defects in variation.run_names() if defects]
    out: dict[str, dict] = {}
    benchmark.pedantic(lambda: out.update({r: evaluate_recipe(ws, good, test, r) for r in RECIPES}),
                       rounds=1, iterations=1)
    benchmark.extra_info.update({"good_runs": len(good), "test_runs": len(test), **out})
    print(f"\nablation, {len(good)} good + {len(test)} defect runs")
    for r, m in out.items():
        print(f"{r:>8}: {m}")
