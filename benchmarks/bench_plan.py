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

``test_plan_command_cold_start``: ``imgpipe plan`` on a 100,000 mm^2 part as a
user runs it (a new process), against references timed alternately with it:
``python -c pass`` and a cold ``import trimesh, scipy.optimize`` (the planner's
libraries: a floor that no change inside imgpipe lowers). Target: <= 1 s here.
``IMGPIPE_BENCH_BASELINE=/other/checkout`` times that checkout's command alternately too.
"""

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.conftest import median_seconds, report
from imgpipe.plan import plan_mesh
from tests import shapes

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


#: One process: the imports a plan needs, then the plan, each timed (prints JSON).
_PHASES = """
import json, sys, time
t0 = time.perf_counter()
import imgpipe.cli
t1 = time.perf_counter()
import imgpipe.plan.planner
t2 = time.perf_counter()
r = imgpipe.plan.plan_mesh(sys.argv[1])
t3 = time.perf_counter()
print(json.dumps({"import_cli_s": t1 - t0, "import_plan_s": t2 - t1, "plan_mesh_s": t3 - t2, **r.timings}))
"""


def test_plan_command_cold_start(benchmark, tmp_path):
    """``imgpipe plan cube.stl --json-out out.json`` in a new process, a 100,000 mm^2 cube (side 129.1 mm)."""
    src = os.environ.get("IMGPIPE_BENCH_SRC") or str(Path(__file__).resolve().parent.parent)
    stl = tmp_path / "cube_100k_mm2.stl"
    shapes.cube(area_mm2=1e5).export(stl)

    def command(root):
        env = {**os.environ, "PYTHONPATH": root}

        def run():
            r = subprocess.run([sys.executable, "-m", "imgpipe", "plan", str(stl), "--json-out", str(tmp_path / "out.json"),
                                "-w", str(tmp_path)], capture_output=True, text=True, env=env, timeout=300,
                               cwd=tmp_path)  # not the repo: `python -m` puts the cwd before PYTHONPATH
            assert r.returncode == 0, r.stderr

        return run

    def python(code):
        return lambda: subprocess.run([sys.executable, "-c", code], check=True)

    cmds = {"command": command(src), "python_pass": python("pass"), "libraries": python("import trimesh, scipy.optimize")}
    base = os.environ.get("IMGPIPE_BENCH_BASELINE")
    if base:
        cmds["baseline"] = command(base)
    times: dict[str, list[float]] = {k: [] for k in cmds}
    for k, fn in cmds.items():  # warm the page cache and the .pyc files
        fn()
    for _ in range(5):
        for k, fn in cmds.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    best = {k: min(v) for k, v in times.items()}
    med = {k: statistics.median(v) for k, v in times.items()}
    benchmark.pedantic(cmds["python_pass"], rounds=1, iterations=1)
    phases = json.loads(subprocess.run([sys.executable, "-c", _PHASES, str(stl)], capture_output=True, text=True, check=True,
                                       env={**os.environ, "PYTHONPATH": src}).stdout)
    benchmark.extra_info.update({"min_s": best, "median_s": med, "phases_s": phases, "target_s": 1.0,
                                 "ratio_to_python_pass": best["command"] / best["python_pass"],
                                 "ratio_to_libraries": best["command"] / best["libraries"]})
    print(f"\nimgpipe plan (100,000 mm^2 cube), fastest of 5 / median: {best['command']:.2f} / {med['command']:.2f} s "
          f"(target 1 s) = {best['command'] / best['python_pass']:.0f}x python -c pass ({best['python_pass']:.3f} s), "
          f"{best['command'] / best['libraries']:.2f}x import trimesh, scipy.optimize ({best['libraries']:.2f} s)")
    if base:
        print(f"  baseline {base}: {best['baseline']:.2f} / {med['baseline']:.2f} s "
              f"({best['baseline'] / best['libraries']:.2f}x the libraries)")
    print("  phases (one process): " + ", ".join(f"{k} {v:.3f}" for k, v in phases.items()))


@pytest.mark.parametrize("share", [0.25, 0.5])
@pytest.mark.parametrize("name", ["disc6", "vane"])
def test_time_limit_holds(benchmark, name, share):
    """``--time-limit`` (issue 29 item 2): the 6 mm disc and the vane planned within a bound of ``share`` x
    their unbounded planning time (measured in the same run, the reference). Target: elapsed <= 1.10 x the
    bound, with a verified plan returned (and the stages cut short named)."""
    mesh = shapes.by_name(name)
    t = time.perf_counter()
    free = plan_mesh(mesh, order=False)
    t_free = time.perf_counter() - t
    limit = share * t_free
    out = {}

    def run():
        t0 = time.perf_counter()
        out["res"] = plan_mesh(mesh, order=False, time_limit_s=limit)
        out["s"] = time.perf_counter() - t0

    benchmark.pedantic(run, rounds=1, iterations=1)
    res = out["res"]
    cut = [c["stage"] for c in (res.time_limit or {}).get("cut_short", [])]
    ratio = report(benchmark, f"plan_{name}_bounded", out["s"], limit, "time_limit")
    benchmark.extra_info.update({"unbounded_s": t_free, "views": res.n_views, "views_unbounded": free.n_views,
                                 "verified": res.verified, "cut_short": cut, "target_ratio": 1.10})
    print(f"{name}: bound {limit:.2f} s ({share:g} x unbounded {t_free:.2f} s): {out['s']:.2f} s = {ratio:.2f} x the bound, "
          f"{res.n_views} views (unbounded {free.n_views}), verified {100 * res.verified:.2f}%, cut short: {cut}")


def test_region_masks_at_full_size(benchmark):
    """One region mask of the shipped demo vane at 6240x4160 as ``imgpipe plan --part`` writes it: the silhouette
    in the depth band, minus the predicted glare, encoded as the region's PNG; against the silhouette alone
    (the one render a mask cannot do without), in the same run. Five regions, median of 3 rounds each."""
    pytest.importorskip("moderngl")
    from imgpipe import sim
    from imgpipe.config import cell_geometry, load_workspace_cell, load_workspace_part
    from imgpipe.geometry.camera import CameraModel
    from imgpipe.geometry.mesh import load_mesh
    from imgpipe.imageio import encode_png
    from imgpipe.plan.masks import mask_depth_band, region_mask, view_render_light, view_transform
    from imgpipe.workspace import Workspace

    try:
        sim.renderer_info()
    except sim.RendererUnavailable as e:
        pytest.skip(str(e))
    ws = Workspace(Path(__file__).resolve().parent.parent)
    part = load_workspace_part(ws, 1)
    geo = cell_geometry(load_workspace_cell(ws))
    cam = CameraModel()  # the Canon's 6240 x 4160
    surface = sim.surface_mesh(load_mesh(part.mesh).mesh)
    views = [(view_transform(geo, r.tcp_pose), view_render_light(geo, r.tcp_pose, cam)) for r in part.regions[:5]]
    K = sim.intrinsics(cam, cam.image_px)

    def masks():
        for T, light in views:
            encode_png(region_mask(surface, T, cam, light=light).image, bilevel=True)

    def silhouettes():
        for T, _ in views:
            sim.silhouette(surface, K, T, cam.image_px, depth_mm=mask_depth_band(cam))

    t_mask = median_seconds(masks, repeat=3) / len(views)
    t_sil = median_seconds(silhouettes, repeat=3) / len(views)
    benchmark.pedantic(silhouettes, rounds=1, iterations=1)
    report(benchmark, "region mask (silhouette, glare, PNG)", t_mask, t_sil, "silhouette alone")
