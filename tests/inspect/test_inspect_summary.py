"""Issue 30 item 4: the detector's figures per run and over runs (median and worst), beside
registration's true error and the first-shot yield, in the demo summary."""

from __future__ import annotations

import math

import numpy as np

from imgpipe.dataset.summary import INSPECTION_FIGURES, add_inspection, distribution, inspection_summary
from imgpipe.inspect.run import EvalResult, evaluate_maps
from imgpipe.workspace import Workspace


def _run(name, yield_, mean, p95, insp=None):
    r = {"run": name, "first_shot_yield": yield_, "true_error_px": {"mean": mean, "p95_worst": p95}}
    if insp is not None:
        r["inspection"] = insp
    return r


def test_the_distribution_gives_median_and_worst_of_every_figure_the_right_way_round():
    insp = [{"image_auroc": a, "pixel_auroc": p, "aupro_30": u, "detection_rate": d, "false_alarms_per_image": f}
            for a, p, u, d, f in ((0.9, 0.95, 0.8, 0.7, 0.1), (1.0, 0.99, 0.9, 0.9, 0.0), (None, 0.97, 0.85, 0.8, 0.3))]
    runs = [_run("a", 1.0, 0.2, 0.5, insp[0]), _run("b", 0.9, 0.3, 0.9, insp[1]), _run("c", 0.8, 0.25, 0.7, insp[2]),
            _run("d", 0.95, 0.1, 0.4, {"error": "no ok outputs"}), _run("e", 1.0, 0.1, 0.3)]
    d = distribution(runs)
    assert d["runs"] == 5
    assert d["first_shot_yield"] == {"median": 0.95, "worst": 0.8}
    assert d["true_error_p95_worst_px"] == {"median": 0.5, "worst": 0.9}
    i = d["inspection"]
    assert i["runs"] == 3  # the run whose evaluation failed and the one without models are left out
    assert i["image_auroc"] == {"median": 0.95, "worst": 0.9}  # an undefined AUROC (one class) is left out
    assert i["pixel_auroc"] == {"median": 0.97, "worst": 0.95}
    assert i["aupro_30"] == {"median": 0.85, "worst": 0.8}
    assert i["detection_rate"] == {"median": 0.8, "worst": 0.7}
    assert i["false_alarms_per_image"] == {"median": 0.1, "worst": 0.3}  # worst = most
    assert "inspection" not in distribution(runs[3:])


def test_a_runs_inspection_summary_has_the_figures_of_its_evaluation():
    # Two outputs: one with a defect the map finds, one good output with a false alarm.
    t = np.zeros((20, 20), np.int32)
    t[5:8, 5:8] = 1
    m1 = np.zeros((20, 20), np.float32)
    m1[5:8, 5:8] = 3.0
    m2 = np.zeros((20, 20), np.float32)
    m2[15, 15] = 2.0
    sup = np.ones((20, 20), bool)
    res = evaluate_maps([m1, m2], [t, None], [sup, sup], [{1: "pit"}, {}], ["r", "r"])
    s = inspection_summary(res)
    assert set(INSPECTION_FIGURES) <= set(s)
    assert s["detection_rate"] == 1.0 and s["defects_found"] == s["defects_visible"] == 1
    assert s["false_alarms_per_image"] == 0.5 and s["images"] == 2 and s["defective_images"] == 1
    assert s["image_auroc"] == 1.0
    # One class only: no image AUROC, said as None (JSON null), not NaN.
    one = inspection_summary(evaluate_maps([m1], [t], [sup], [{1: "pit"}], ["r"]))
    assert one["image_auroc"] is None and math.isfinite(one["pixel_auroc"])
    assert inspection_summary(EvalResult())["detection_rate"] is None


def test_add_inspection_needs_stored_models_and_records_a_run_it_cannot_evaluate(tmp_path):
    ws = Workspace(tmp_path)
    runs = [{"run": "r1"}]
    add_inspection(ws, 1, runs)
    assert runs == [{"run": "r1"}]  # no models: nothing to say
    ws.models_dir(1).mkdir(parents=True)
    add_inspection(ws, 1, runs)
    err = runs[0]["inspection"]["error"]
    assert "r1" in err and "manifest.csv" in err and "\n" not in err
