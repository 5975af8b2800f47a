"""The detector's threshold rule on the twin (issue 26): how each candidate rule's threshold moves with
the number of training parts, and what it gives on new good parts and on parts with defects.
Nothing here asserts a figure.

Needs a workspace made by ``scripts/inspect_twin_runs.py`` (``IMGPIPE_BENCH_INSPECT_WS``; good runs
g.., defect runs d..). The first ``IMGPIPE_BENCH_THR_TRAIN`` good runs (default: all but 2) train
the models (not saved); the other good runs are new good parts (their false alarms per image);
the defect runs give detection and false alarms. Every rule is applied to the same z-maps
(a model's score map is linear in 1 / threshold), per region, from the cross-fitted held-out scores:

- ``max``: the largest held-out score (the rule until 24 Dec 2026; grows with the parts);
- ``gumbel_p``: the (1 - p) quantile of a Gumbel fitted to the held-out scores by L-moments
  (an image score is the largest of many pixels' scores: an extreme value);
- ``medmad_k``: median + k x 1.4826 MAD of the held-out scores.

Growth: each rule on random subsets of m held-out scores of every region (m = 5 .. n), the mean
threshold over regions and draws, relative to its value at m = n.

Run: ``IMGPIPE_BENCH_INSPECT_WS=WS pytest benchmarks/bench_threshold_rule.py -s -p no:cacheprovider``
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from imgpipe.inspect._model import gumbel_quantile

RULES = {"max": lambda h: float(np.max(h))}
for _p in (0.05, 0.01, 0.002):
    RULES[f"gumbel_{_p:g}"] = (lambda p: lambda h: gumbel_quantile(h, p))(_p)
for _k in (3.0, 5.0):
    RULES[f"medmad_{_k:g}"] = (lambda k: lambda h: float(np.median(h) + k * 1.4826 * np.median(np.abs(h - np.median(h)))))(_k)


def _runs(ws, prefix: str) -> list[str]:
    d = ws.dataset_dir(2, "x").parent
    return sorted(p.name for p in d.iterdir() if p.name.startswith(prefix) and (p / "manifest.csv").is_file())


def test_threshold_rules_on_the_twin():
    root = os.environ.get("IMGPIPE_BENCH_INSPECT_WS")
    if not root:
        pytest.skip("set IMGPIPE_BENCH_INSPECT_WS to a workspace made by scripts/inspect_twin_runs.py")
    from imgpipe.inspect import score_output
    from imgpipe.inspect.run import evaluate_maps, resolve_runs, train_part, truth_items
    from imgpipe.workspace import Workspace

    ws = Workspace(Path(root))
    good, bad = _runs(ws, "g"), _runs(ws, "d")
    n_train = int(os.environ.get("IMGPIPE_BENCH_THR_TRAIN", str(len(good) - 2)))
    train, new_good = good[:n_train], good[n_train:]
    trained = train_part(ws, 2, resolve_runs(ws, train, 2), save=False)
    models = trained.models
    held = {k: np.asarray(m.held_out_scores) for k, m in models.items()}

    rng = np.random.default_rng(0)
    growth = {}
    for name, rule in RULES.items():
        full = np.mean([max(3.0, rule(h)) for h in held.values()])
        growth[name] = {m: round(float(np.mean([max(3.0, rule(rng.choice(h, m, replace=False))) for h in held.values()
                                                for _ in range(20)]) / full), 3) for m in range(5, n_train + 1)}

    def zmaps(runs):
        items = truth_items(ws, resolve_runs(ws, runs, 2)) if runs else []
        rows = []
        for it in items:
            m = models.get(it.record.region)
            if m is not None:
                rows.append((it, m, score_output(m, it.image).map * np.float32(m.threshold_z)))
        return rows

    scored = {"good": zmaps(new_good), "defect": zmaps(bad)}
    out = {"train_runs": train, "new_good_runs": new_good, "defect_runs": bad, "regions": len(models), "rules": {}}
    for name, rule in RULES.items():
        thr = {k: max(3.0, rule(h)) for k, h in held.items()}
        row = {"mean_threshold_z": round(float(np.mean(list(thr.values()))), 2), "growth": growth[name]}
        for what, rows in scored.items():
            if not rows:
                continue
            res = evaluate_maps([z / thr[it.record.region] for it, _, z in rows], [it.labels for it, _, _ in rows],
                                [m.support for _, m, _ in rows], [it.kinds for it, _, _ in rows],
                                [it.run for it, _, _ in rows])
            j = res.to_json()
            row[what] = {k: j[k] for k in ("images", "image_auroc", "detection_rate", "false_alarms_per_image",
                                          "good_called_defect", "defects_visible")}
        out["rules"][name] = row
        print(name, json.dumps(row), flush=True)
