"""The evidence table for docs/concepts/planning-evidence.md: coverage and view counts on the test meshes.

Run from the project root: ``python -m benchmarks.plan_evidence [--quick] [--figures DIR] [--seed S] [--no-thesis]``
(full size takes a few minutes, mostly the thesis baseline's K-means and the LP bounds
of the two large meshes). Prints a Markdown table. "coverage" is on the planning samples;
"verified" is the plan's own independent check: fresh uniform samples 4x denser (at least 20,000), another
seed. ``lp_bound`` is the LP relaxation of the covering problem on cover's candidate pool
(planning and edge-band samples pooled by area, at the target; solved here also where the plan
skips it); ``lp_bound_checked`` is the LP of what the plan is held to: that problem and the dense
check samples at target + margin, a constraint of their own. "thesis @ n" runs the thesis's K-means with k
fixed to cover's view count, to compare coverage at the same number of views.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from imgpipe.plan import CoverParams, plan_mesh
from imgpipe.plan.coverage import Scene, coverage_fraction, coverage_matrix
from imgpipe.plan.figure import draw_plan
from imgpipe.plan.thesis import plan_thesis
from tests import shapes

BUDGET_MESHES = ("disc6", "disc2", "vane", "lbracket")

LABELS = {
    "sphere": "sphere r 488.6 mm (3.0e6 mm^2)",
    "cube": "cube 707.1 mm (3.0e6 mm^2)",
    "disc6": "disc 300 x 6 mm",
    "disc2": "disc 300 x 2 mm",
    "vane": "twisted vane 400 x 120 x 4 mm, 90 deg",
    "lbracket": "L-bracket 300 x 200 x 200 x 10 mm",
    "disc2_large": "disc 616 x 2 mm (6.0e5 mm^2)",
    "disc2_1m": "disc 900 x 2 mm (1.28e6 mm^2)",
    "disc2_2m": "disc 1128 x 2 mm (2.0e6 mm^2)",
    "plate2_500": "plate 500 x 500 x 2 mm (5.0e5 mm^2)",
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="meshes at 1/4 area (half lengths) for a fast look")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figures", default=None, help="write <mesh>_<method>.png here")
    ap.add_argument("--only", nargs="*", default=None, help="mesh names (default all)")
    ap.add_argument("--no-thesis", action="store_true", help="cover only (no thesis columns, no budget table)")
    a = ap.parse_args(argv)
    names = a.only or list(shapes.NAMES)
    budget: list[str] = []
    hdr = (
        "| mesh | samples | area bound | lp_bound | lp_bound_checked | cover views (x area, x lp, x checked) | coverage | verified | selection | cover s "
        + ("| thesis views (x bound) | thesis coverage | thesis verified | thesis s | thesis @ n cover views |" if not a.no_thesis else "")
    )
    print(hdr)
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---:|" + ("---:|---:|---:|---:|---:|" if not a.no_thesis else ""))
    for name in names:
        mesh = shapes.by_name(name, 0.5 if a.quick else 1.0)
        t = time.perf_counter()
        c = plan_mesh(mesh, seed=a.seed, order=False, params=CoverParams(lp_bound=True, time_limit_s=900.0))
        tc = time.perf_counter() - t
        lp, lpc = c.views.lp_bound, c.views.lp_bound_checked
        row = (
            f"| {LABELS.get(name, name)} | {len(c.samples)} | {c.lower_bound:.1f} | {lp:.1f} | {lpc:.1f} "
            f"| {c.n_views} ({c.n_views / c.lower_bound:.2f}x, {c.n_views / lp:.2f}x, {c.n_views / lpc:.2f}x) | {100 * c.coverage:.2f}% "
            f"| {100 * c.verified:.2f}% | {c.views.selection} | {tc:.1f} "
        )
        if not a.no_thesis:
            t = time.perf_counter()
            th = plan_mesh(mesh, method="thesis", seed=a.seed, order=False)
            tt = time.perf_counter() - t
            sc = Scene(c.mesh)
            v, _ = plan_thesis(c.samples, c.camera, sc, seed=a.seed, k=c.n_views)
            at_n = coverage_fraction(coverage_matrix(c.samples, v.positions, v.directions, c.camera, sc), c.inspectable)
            row += (
                f"| {th.n_views} ({th.n_views / th.lower_bound:.2f}x) | {100 * th.coverage:.2f}% | {100 * th.verified:.2f}% | {tt:.1f} "
                f"| {100 * at_n:.2f}% (cover {100 * c.coverage:.2f}%) |"
            )
            if name in BUDGET_MESHES:
                parts = []
                for b in (0.4, 0.6, 0.8, 1.0):
                    k = max(1, int(round(b * c.n_views)))
                    bc = plan_mesh(mesh, seed=a.seed, order=False, params=CoverParams(max_views=k))
                    v, _ = plan_thesis(c.samples, c.camera, sc, seed=a.seed, k=k)
                    tcov = coverage_fraction(coverage_matrix(c.samples, v.positions, v.directions, c.camera, sc), c.inspectable)
                    parts.append(f"{k}: {100 * bc.coverage:.1f} / {100 * tcov:.1f}")
                budget.append(f"| {LABELS.get(name, name)} | " + " | ".join(parts) + " |")
        print(row, flush=True)
        if a.figures:
            Path(a.figures).mkdir(parents=True, exist_ok=True)
            c.source = name
            draw_plan(c, Path(a.figures) / f"{name}_cover.png")
    if budget:
        print()
        print("Coverage (%) at the same view budget, cover (`--max-views n`) / thesis (K-means with k = n),")
        print("at 40, 60, 80 and 100% of cover's view count:")
        print()
        print("| mesh | 40% | 60% | 80% | 100% |")
        print("|---|---:|---:|---:|---:|")
        for b in budget:
            print(b)
    return 0


if __name__ == "__main__":
    sys.exit(main())
