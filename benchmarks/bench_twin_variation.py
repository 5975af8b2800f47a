"""Where registration breaks as the parts of one design differ (issue 30, item 5). Nothing here asserts.

Sweeps ``[sim_camera] individual_share`` (the share of the surface grain's variance that is
each part's own, :mod:`imgpipe.camera.sim`) from 0 (identical parts) to 1 (no shared grain) on
part 1's demo (the manual cell rendering the vane, mesh scene) at a small size. Per share: one
calibration (the calibration part, its own grain), then ``GOOD`` good capture runs (``defects = 0``)
and ``TEST`` runs with ``DEFECTS`` defects (each run a new part on a new visit: its own landing
errors, noise, light, reflectance and grain), each processed live with the pose warp and no
re-shoot. Reported per share (``extra_info[share]``), over all the runs' shots:

- ``registration_success``: shots whose SIFT fit had at least ``min_inliers`` inliers;
- ``passed``: shots registration and its gates accepted (ok or flagged);
- ``first_shot_yield``: shots ok on the first shot (no re-shoot here);
- ``true_p95_median_px`` / ``true_p95_worst_px``: the true registration error's p95 (px of the
  image as shot) over the shots that passed;
- ``inliers_median``, and the reasons shots were refused, counted;
- ``detector``: ``imgpipe inspect``'s detector trained on the good runs (the regions with ok outputs
  in at least 5 of them) and evaluated on the test runs against the truth: ``image_auroc``,
  ``pixel_auroc``, ``aupro_30``, ``detection_rate``, ``false_alarms_per_image`` (``{"error": ...}``,
  the one-line reason, where too few good parts had an ok output to train any region).

Run: ``pytest benchmarks/bench_twin_variation.py -s`` (about 5 min on 2 cores);
``IMGPIPE_SWEEP_GOOD`` / ``IMGPIPE_SWEEP_TEST`` set the good and defect runs per share (default 5
and 4), ``IMGPIPE_SWEEP_SIZE`` the image width (default 624; the height is 2/3 of it),
``IMGPIPE_SWEEP_SHARES`` the shares (default "0 0.05 0.1 0.2 0.3 0.5 1"),
``IMGPIPE_SWEEP_REPEATABILITY`` a factor on the cell's ``[sim_robot]`` repeatability, translation and
rotation alike (default 1; issue 26's robustness figure is at 3).
"""

from __future__ import annotations

import collections
import os
import re
import statistics

import pytest

from imgpipe import demo
from imgpipe.capture import calibrate
from imgpipe.capture import engine as capture
from imgpipe.capture.devices import devices
from imgpipe.config import edit_toml, load_workspace_cell, load_workspace_part
from imgpipe.dataset import live as live_processing

sim = pytest.importorskip("imgpipe.sim")
pytest.importorskip("moderngl")

SHARES = tuple(float(x) for x in os.environ.get("IMGPIPE_SWEEP_SHARES", "0 0.05 0.1 0.2 0.3 0.5 1").split())
GOOD = int(os.environ.get("IMGPIPE_SWEEP_GOOD", "5"))
TEST = int(os.environ.get("IMGPIPE_SWEEP_TEST", "4"))
DEFECTS = 8
WIDTH = int(os.environ.get("IMGPIPE_SWEEP_SIZE", "624"))
REPEATABILITY = float(os.environ.get("IMGPIPE_SWEEP_REPEATABILITY", "1"))
SIZE = (WIDTH, WIDTH * 2 // 3)
REGIONS = [1, 2, 3, 4, 5, 6]


def _reason(text: str) -> str:
    """A refusal's kind, without its numbers and paths."""
    why = text.split("rejected: ")[-1]
    return re.sub(r"[\d.]+", "#", why.split(";")[0].split(" (")[0])[:60]


def run_names() -> list[tuple[str, int]]:
    """(run name, seeded defects) of each run: ``GOOD`` good ``g00..``, then ``TEST`` with defects ``d00..``."""
    return [(f"g{k:02d}", 0) for k in range(GOOD)] + [(f"d{k:02d}", DEFECTS) for k in range(TEST)]


def make_runs(root, share: float):
    """Part 1's demo workspace at ``root`` with ``GOOD`` good runs ``g00..`` (``defects = 0``) and ``TEST``
    runs ``d00..`` with ``DEFECTS`` defects at ``individual_share`` ``share`` and ``REPEATABILITY`` times the
    cell's repeatability, each captured and processed
    live (no re-shoot); returns (workspace, the runs' shot records)."""
    ws = demo.write_workspace(root, scene="mesh", size=SIZE, regions=REGIONS,
                              vane=sim.VaneParams(n_chord=64, n_span=32), area_per_sample_mm2=200.0)
    with edit_toml(ws.cell_toml) as doc:
        doc["sim_camera"]["individual_share"] = share
        for key in ("repeatability_mm", "repeatability_deg"):
            doc["sim_robot"][key] = [REPEATABILITY * float(v) for v in doc["sim_robot"][key]]
    rows = []
    runs = run_names()
    for defects in (0, DEFECTS):  # the camera reads its defects when it opens
        with edit_toml(ws.cell_toml) as doc:
            doc["sim_camera"]["defects"] = defects
        cell = load_workspace_cell(ws)
        with devices(cell, ws, use_daemon=False) as dev:
            cal = calibrate.run_calibration(ws, 1, robot=dev.robot, camera=dev.camera, daemon=None, cell=cell,
                                            only_missing=True, yes=True)
            assert cal is None or not cal.fault, cal.fault
            for name in (n for n, d in runs if d == defects):
                plan = capture.plan_capture(ws, 1, cell=cell, run=name)
                engine = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter(),
                                               options=capture.RunOptions(yes=True))
                live = live_processing.attach(engine, workspace=ws, reshoot=0, report=False)
                engine.run()
                rows += live.processed.records
    return ws, rows


def _sweep_one(root, share: float) -> dict:
    ws, rows = make_runs(root, share)
    part = load_workspace_part(ws, 1)
    need = {r.id: part.limits_for(r.id).min_inliers for r in part.regions}
    runs = run_names()
    passed = [r for r in rows if r.status.value in ("ok", "flagged")]
    p95 = [r.true_err_p95_px for r in passed if r.true_err_p95_px is not None]
    n = len(rows)
    return {
        "shots": n,
        "registration_success": round(sum(r.registration is not None and r.registration.inliers >= need[r.region]
                                          for r in rows) / n, 3),
        "passed": round(len(passed) / n, 3),
        "first_shot_yield": round(sum(r.status.value == "ok" for r in rows) / n, 3),
        "true_p95_median_px": round(statistics.median(p95), 3) if p95 else None,
        "true_p95_worst_px": round(max(p95), 3) if p95 else None,
        "inliers_median": statistics.median(r.registration.inliers if r.registration else 0 for r in rows),
        "refused": dict(collections.Counter(_reason(r.reason) for r in rows if r.status.value not in ("ok", "flagged"))),
        "detector": _detector(ws, [n for n, d in runs if d == 0], [n for n, d in runs if d]),
    }


def _detector(ws, good: list[str], test: list[str]) -> dict:
    """``imgpipe inspect``'s figures: trained on ``good``, evaluated on ``test`` (``{"error": reason}`` when no
    region is trainable or no output scorable)."""
    from imgpipe.config import ConfigError
    from imgpipe.inspect.run import evaluate_items, resolve_runs, train_part, truth_items

    try:
        trained = train_part(ws, 1, resolve_runs(ws, good, 1), save=False)
        res = evaluate_items(truth_items(ws, resolve_runs(ws, test, 1)), trained.models.get).to_json()
    except ConfigError as e:  # too few good parts with an ok output, or no ok output to score
        return {"error": str(e)}
    keep = ("image_auroc", "pixel_auroc", "aupro_30", "detection_rate", "false_alarms_per_image", "images",
            "defective_images", "unscored")
    return {"regions": len(trained.trained), **{k: res[k] for k in keep}}


def test_individual_share_sweep(benchmark, tmp_path):
    out: dict[str, dict] = {}

    def sweep():
        for s in SHARES:
            out[f"{s:g}"] = _sweep_one(tmp_path / f"share_{s:g}", s)

    benchmark.pedantic(sweep, rounds=1, iterations=1)
    benchmark.extra_info.update({"size": list(SIZE), "good_runs": GOOD, "test_runs": TEST, "defects": DEFECTS,
                                 "regions": REGIONS, "repeatability_factor": REPEATABILITY, **out})
    print(f"\nindividual_share sweep, {SIZE[0]}x{SIZE[1]} px, {GOOD} good + {TEST} defect runs x {len(REGIONS)} regions per share, "
          f"{REPEATABILITY:g}x the cell's repeatability")
    print("share  registered  passed  first-shot ok  true p95 median / worst px  inliers  refused")
    for s, m in out.items():
        print(f"{s:>5}  {m['registration_success']:>10.2f}  {m['passed']:>6.2f}  {m['first_shot_yield']:>13.2f}  "
              f"{m['true_p95_median_px']!s:>12} / {m['true_p95_worst_px']!s:<12}  {m['inliers_median']:>7}  {m['refused']}")
        print(f"       detector: {m['detector']}")
