"""The figures as distributions over runs (issue 30 item 4): registration's true error, the
first-shot yield and the detector's figures, each run a new physical part on a new visit, as
median and worst (:func:`imgpipe.dataset.summary.distribution`). Nothing here asserts a figure.

Needs a workspace made by ``scripts/inspect_twin_runs.py`` (the CAD cell, part 2; good runs g..
with no defects, defect runs d.. with 24): ``IMGPIPE_BENCH_INSPECT_WS`` names it. Registration and
yield are over every run (good and defect: each is a new part). The detector is trained on all
good runs but the last ``IMGPIPE_BENCH_DIST_HOLD`` (default 2; models not saved, the default
options); its figures are per defect run, and the held-out good runs give the false alarms on new
good parts. The same z-maps are also thresholded by the other rules of
``bench_threshold_rule.RULES`` (per-run medians and worsts for each).

Run::

    .venv/bin/python scripts/inspect_twin_runs.py WS --good 10 --test 20 --size 624x416
    IMGPIPE_BENCH_INSPECT_WS=WS pytest benchmarks/bench_twin_distribution.py -s -p no:cacheprovider --timeout 0

The figures go to ``benchmark.extra_info`` and stdout as JSON.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench_threshold_rule import RULES


def test_distribution_over_runs(benchmark):
    root = os.environ.get("IMGPIPE_BENCH_INSPECT_WS")
    if not root:
        pytest.skip("set IMGPIPE_BENCH_INSPECT_WS to a workspace made by scripts/inspect_twin_runs.py")
    from imgpipe.dataset.records import read_dataset_manifest
    from imgpipe.dataset.summary import distribution, inspection_summary, run_summary
    from imgpipe.inspect import score_output
    from imgpipe.inspect.run import evaluate_maps, resolve_runs, train_part, truth_items
    from imgpipe.workspace import Workspace

    ws = Workspace(Path(root))
    base = ws.dataset_dir(2, "x").parent
    names = sorted(p.name for p in base.iterdir() if (p / "manifest.csv").is_file())
    good = [n for n in names if n.startswith("g")]
    bad = [n for n in names if n.startswith("d")]
    hold = int(os.environ.get("IMGPIPE_BENCH_DIST_HOLD", "2"))
    train, new_good = good[: len(good) - hold], good[len(good) - hold:]
    runs = {n: {"run": n, **run_summary(read_dataset_manifest(base / n))} for n in names}
    models = train_part(ws, 2, resolve_runs(ws, train, 2), save=False).models
    held = {k: np.asarray(m.held_out_scores) for k, m in models.items()}
    thresholds = {name: {k: max(3.0, rule(h)) for k, h in held.items()} for name, rule in RULES.items()}
    per_rule: dict[str, list] = {name: [] for name in RULES}
    good_fa: dict[str, list] = {name: [] for name in RULES}
    for n in new_good + bad:
        rows = []
        for it in truth_items(ws, resolve_runs(ws, [n], 2)):
            m = models.get(it.record.region)
            if m is not None:
                rows.append((it, m, score_output(m, it.image).map * np.float32(m.threshold_z)))
        for name, thr in thresholds.items():
            res = evaluate_maps([z / thr[it.record.region] for it, _, z in rows], [it.labels for it, _, _ in rows],
                                [m.support for _, m, _ in rows], [it.kinds for it, _, _ in rows], [n] * len(rows))
            s = inspection_summary(res)
            if n in bad:
                per_rule[name].append({"run": n, "first_shot_yield": None, "true_error_px": {"mean": None, "p95_worst": None},
                                       "inspection": s})
                if name == "gumbel_0.01":  # the default rule: the one the demo reports
                    runs[n]["inspection"] = s
            else:
                good_fa[name].append(s["false_alarms_per_image"])
        print(n, json.dumps(runs[n]), flush=True)
    out = {"train_runs": train, "new_good_runs": new_good, "defect_runs": bad,
           "all_runs": distribution(list(runs.values())),
           "rules": {name: {"mean_threshold_z": round(float(np.mean(list(thresholds[name].values()))), 2),
                            "new_good_false_alarms_per_image": good_fa[name],
                            **distribution(per_rule[name]).get("inspection", {})} for name in RULES}}
    print(json.dumps(out, indent=1), flush=True)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    benchmark.extra_info.update({**out, "runs": list(runs.values())})


@pytest.mark.parametrize("part", [1, 2])
def test_the_demos_over_runs_at_full_size(benchmark, tmp_path, part):
    """``imgpipe demo [--part 2] --runs N --json`` as a user runs it, at full size (6240x4160), in a new copy of
    the shipped demo workspace: the distribution over N runs, each a new part on a new visit (``IMGPIPE_DEMO_RUNS``,
    default 20; about 11 min for part 1 and 18 min for part 2 on the 2-core dev machine)."""
    import shutil
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    ws = tmp_path / "repo"
    shutil.copytree(root, ws, ignore=shutil.ignore_patterns(".git", ".venv", "dataset", "*.egg-info", "__pycache__"))
    n = int(os.environ.get("IMGPIPE_DEMO_RUNS", "20"))
    argv = [sys.executable, "-m", "imgpipe", "demo", "--runs", str(n), "--json", "-y"] + (["--part", "2"] if part == 2 else [])

    def run():
        r = subprocess.run(argv, cwd=ws, capture_output=True, text=True)
        assert r.returncode in (0, 1), r.stderr[-2000:]
        return json.loads(r.stdout.strip().splitlines()[-1])

    doc = benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info["distribution"] = doc["distribution"]
    print(json.dumps(doc["distribution"], indent=1))
