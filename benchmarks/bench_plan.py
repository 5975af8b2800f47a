"""Planning speed (issue 6), as ratios to the thesis's published segmentation times.

Target: at most 1/100 of the thesis's time at the same point count (the
thesis's machine; 4,000 pts 12.0 s, 15,800 105.4 s, 38,600 286.9 s,
63,000 523.5 s). The reference measured in the same run is our own
reimplementation of the thesis method (``--method thesis``) at 4,000 points.
The sphere has the thesis's 3,000,000 mm^2; the point count is set by the
area per sample. ``plan`` = candidates + selection, the exact (ILP) solve and the
dense check included (what the thesis timed as segmentation); ``total`` adds
Poisson-disk sampling, the scene set-up and the independent verification.
Both are medians over 5 rounds after a warm-up.
Nothing here asserts a timing.
"""

import statistics
import time

import pytest

from benchmarks.conftest import report
from imgpipe.plan import plan_mesh, shapes

THESIS_S = {4000: 12.0, 15800: 105.4, 38600: 286.9, 63000: 523.5}


@pytest.fixture(scope="module")
def sphere():
    return shapes.sphere()


@pytest.fixture(scope="module")
def thesis_reimpl_4000(sphere):
    t = time.perf_counter()
    res = plan_mesh(sphere, method="thesis", area_per_sample_mm2=sphere.area / 4000, order=False)
    return time.perf_counter() - t, res


@pytest.mark.parametrize("points", sorted(THESIS_S))
def test_cover_speed_vs_thesis(benchmark, sphere, points, thesis_reimpl_4000):
    out, plans = {}, []

    def run():
        out["res"] = plan_mesh(sphere, area_per_sample_mm2=sphere.area / points, order=False)
        plans.append(out["res"].timings["plan_s"])

    benchmark.pedantic(run, rounds=5, warmup_rounds=1)
    res = out["res"]
    total = benchmark.stats.stats.median
    plan = statistics.median(plans[1:])  # the warm-up round is not counted
    ratio = report(benchmark, f"cover_total_{points}", total, THESIS_S[points], "thesis_published")
    benchmark.extra_info.update(
        {
            "points": len(res.samples),
            "views": res.n_views,
            "views_over_bound": res.n_views / res.lower_bound,
            "coverage": res.coverage,
            "verified_coverage": res.verified,
            "selection": res.views.selection,
            "plan_only_s": plan,
            "plan_only_ratio": plan / THESIS_S[points],
            "target_ratio": 0.01,
        }
    )
    print(f"  plan only {plan:.2f} s = 1/{THESIS_S[points] / plan:.0f} of the thesis; total = 1/{1 / ratio:.0f}; "
          f"{res.n_views} views ({res.n_views / res.lower_bound:.3f}x bound), coverage {100 * res.coverage:.2f}%, "
          f"verified {100 * res.verified:.2f}%; {res.views.selection}")
    if points == 4000:
        t_reimpl, tres = thesis_reimpl_4000
        benchmark.extra_info.update({"thesis_reimpl_s": t_reimpl, "ratio_to_thesis_reimpl": total / t_reimpl,
                                     "thesis_reimpl_views": tres.n_views, "thesis_reimpl_coverage": tres.coverage})
        print(f"  thesis reimplementation here: {t_reimpl:.2f} s ({tres.n_views} views, {100 * tres.coverage:.2f}%): "
              f"cover = {total / t_reimpl:.3f}x of it")


@pytest.mark.parametrize("points", sorted(THESIS_S))
def test_cover_speed_at_the_thesis_density(benchmark, points):
    """The thesis resamples at about one point per 100 mm^2, so its point counts
    stand for parts of that many times 100 mm^2. Here the sphere is sized so that
    the same density gives the same point count (4,000 points: 400,000 mm^2)."""
    mesh = shapes.sphere(area_mm2=points * 100.0)
    out, plans = {}, []

    def run():
        out["res"] = plan_mesh(mesh, area_per_sample_mm2=100.0, order=False)
        plans.append(out["res"].timings["plan_s"])

    benchmark.pedantic(run, rounds=5, warmup_rounds=1)
    res = out["res"]
    ratio = report(benchmark, f"cover_total_{points}_at_100mm2", benchmark.stats.stats.median, THESIS_S[points], "thesis_published")
    plan = statistics.median(plans[1:])
    benchmark.extra_info.update({"points": len(res.samples), "views": res.n_views, "coverage": res.coverage,
                                 "verified_coverage": res.verified, "selection": res.views.selection,
                                 "plan_only_s": plan, "plan_only_ratio": plan / THESIS_S[points], "target_ratio": 0.01})
    print(f"  {len(res.samples)} points, {res.n_views} views ({res.n_views / res.lower_bound:.3f}x bound), "
          f"coverage {100 * res.coverage:.2f}%, verified {100 * res.verified:.2f}%: total 1/{1 / ratio:.0f}, plan only 1/{THESIS_S[points] / plan:.0f} of the thesis")
