"""What the cell's light costs the plan, and what the preview on the twin costs (issue 24, items 4 and 5).

``test_plan_time_with_light_vs_light_blind``: :func:`imgpipe.plan.cell.plan_for_cell` light-aware (the
glare re-plans, and in the manual cell grip rolls that dodge glare) against the light-blind plan
(``light_aware=False``, the reference), timed alternately in the same run: fastest of 7 rounds in the
manual cell, of 3 in the camera-on-arm cell (the least disturbed on a shared machine). Both mounts: the
manual cell (the part in the gripper under the fixed camera, the default panel) and the camera-on-arm
cell (the tutorials' layout with the CAD demo's panel above the part); the shipped vane and a vane with
a root block (``tests/shapes.rooted_vane``). Reported beside the time ratio: each plan's views, regions,
verified coverage, the ordered cycle estimate (:meth:`imgpipe.plan.cell.CellPlan.cycle_s`: the moveJ
route at the cell's speed plus settle and shot at each view), how many of its views the light leaves
too thin to register (:func:`thin_in_light`) and, in the manual cell, the planner's samples its views
mirror the panel on.

``test_preview_cost_per_view``: :func:`imgpipe.capture.rehearsal.rehearse` (``runs=1``: calibration and
one capture processed live on the twin) of the shipped vane in the manual cell, seconds per planned
view, as a ratio to one twin render of one planned view at the same size (``imgpipe.sim.render`` with
the cell's light, fastest of 3 before and 3 after) and to the plan's own time, at 624x416 and 1248x832.

Run: ``pytest benchmarks/bench_light.py -s``. Nothing here asserts a timing.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("trimesh")
pytest.importorskip("moderngl")

from imgpipe import sim  # noqa: E402
from imgpipe.capture.rehearsal import rehearse  # noqa: E402
from imgpipe.config import cell_geometry, load_cell, load_part, load_workspace_cell  # noqa: E402
from imgpipe.geometry.light import camera_in_base, view_light  # noqa: E402
from imgpipe.geometry.mesh import load_mesh  # noqa: E402
from imgpipe.plan.cell import plan_for_cell, thin_in_light, write_cell_plan  # noqa: E402
from imgpipe.plan.cover import THIN_EDGE_BARS, CoverParams  # noqa: E402
from imgpipe.plan.gripper import glare_samples  # noqa: E402
from imgpipe.plan.masks import view_render_light, view_transform  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402

from tests import shapes  # noqa: E402
from tests.simcell import arm_cell_toml, gripper_cell_toml  # noqa: E402

SIZE = (624, 416)
AREA_MM2 = 100.0  # the demos' area per sample
BARS = CoverParams(min_support_share=THIN_EDGE_BARS[0], min_support_minor_mm=THIN_EDGE_BARS[1])


CELLS = {"gripper": gripper_cell_toml, "arm": arm_cell_toml}


def _part(name: str):
    if name == "vane":
        return sim.make_vane(sim.VaneParams())
    m = shapes.rooted_vane()
    m.apply_translation((0.0, 0.0, -float(m.bounds[0][2])))  # the block's bottom (the fixture's face) on z = 0
    return m


def _geometry(root: Path, cell: str, size=SIZE):
    root.mkdir(parents=True, exist_ok=True)
    (root / "cell.toml").write_text(CELLS[cell](size))
    return cell_geometry(load_cell(root / "cell.toml"))


def _glare(cp) -> int:
    """The planner's samples the regions' views mirror the panel on (the manual cell, where the roll moves the glare)."""
    geo, res = cp.geometry, cp.result
    seen = view_light(geo.light, camera_in_base("part_in_gripper", (), camera_pose_mm=geo.camera_pose), res.camera.focus_mm)
    return sum(int(glare_samples(res, r.view, r.roll_rad, seen[0], seen[1]).sum()) for r in cp.regions) if seen else 0


def _figures(cp, seconds: float) -> dict:
    out = {"s": round(seconds, 3), "views": cp.result.n_views, "regions": len(cp.regions),
           "verified": round(float(cp.result.verified), 4), "cycle_s": round(cp.cycle_s(), 2),
           "thin_in_light": len(thin_in_light(cp, BARS)),
           "replanned": next((n.split(" view")[0] for n in cp.result.notes if "re-planned" in n), "0")}
    if cp.geometry.gripper:
        out["glare_samples"] = _glare(cp)
    return out


@pytest.mark.parametrize("part", ["vane", "rooted_vane"])
@pytest.mark.parametrize("cell", ["gripper", "arm"])
def test_plan_time_with_light_vs_light_blind(benchmark, tmp_path, cell, part):
    geo = _geometry(tmp_path, cell)
    mesh = _part(part)
    aware_s, blind_s, out = [], [], {}

    def blind():
        t = time.perf_counter()
        out["blind"] = plan_for_cell(mesh, geo, seed=0, area_per_sample_mm2=AREA_MM2, light_aware=False)
        blind_s.append(time.perf_counter() - t)

    def aware():
        t = time.perf_counter()
        out["aware"] = plan_for_cell(mesh, geo, seed=0, area_per_sample_mm2=AREA_MM2)
        aware_s.append(time.perf_counter() - t)

    blind()  # warm: imports, the GL-free caches, the mesh's own
    aware_s.clear(), blind_s.clear()
    # Alternate rounds; the manual cell's plans take about a second, so more of them there.
    benchmark.pedantic(aware, setup=blind, rounds=3 if cell == "arm" else 7, iterations=1, warmup_rounds=0)
    a, b = _figures(out["aware"], min(aware_s)), _figures(out["blind"], min(blind_s))
    ratio = a["s"] / b["s"]
    cyc = a["cycle_s"] / b["cycle_s"] if b["cycle_s"] else float("nan")
    benchmark.extra_info.update({"cell": cell, "part": part, "light_aware": a, "light_blind": b,
                                 "time_ratio": round(ratio, 3), "views_ratio": round(a["views"] / b["views"], 3),
                                 "cycle_ratio": round(cyc, 3)})
    glare = (f"; glare samples {a['glare_samples']} / {b['glare_samples']}" if "glare_samples" in a else "")
    print(f"\n{cell} cell, {part}: plan {a['s']:.2f} s light-aware / {b['s']:.2f} s light-blind = {ratio:.2f}x; "
          f"views {a['views']} / {b['views']}, regions {a['regions']} / {b['regions']}, cycle {a['cycle_s']:.1f} / "
          f"{b['cycle_s']:.1f} s = {cyc:.2f}x; re-planned {a['replanned']}; thin in the light {a['thin_in_light']} / "
          f"{b['thin_in_light']}{glare}; verified {100 * a['verified']:.2f} / {100 * b['verified']:.2f} %")


def _render_s(geo, cp, part_toml: Path, rounds: int = 3) -> float:
    """Fastest of ``rounds`` twin renders of the first region's view at the cell's size under its light."""
    part = load_part(part_toml)
    surface = sim.surface_mesh(load_mesh(part.mesh).mesh)
    r = part.regions[0]
    cam = cp.result.camera
    T = view_transform(geo, r.tcp_pose)
    K = sim.intrinsics(cam, geo.image_px)
    light = view_render_light(geo, r.tcp_pose, cam)
    opts = light if light is not None else sim.RenderOptions(camera=cam)
    ts = []
    for _ in range(rounds):
        t = time.perf_counter()
        sim.render(surface, K, T, geo.image_px, options=opts)
        ts.append(time.perf_counter() - t)
    return min(ts)


@pytest.mark.parametrize("size", [(624, 416), (1248, 832)], ids=["624x416", "1248x832"])
def test_preview_cost_per_view(benchmark, tmp_path, size):
    geo = _geometry(tmp_path, "gripper", size)
    ws = Workspace(tmp_path)
    stl = tmp_path / "vane.stl"
    _part("vane").export(stl)
    t = time.perf_counter()
    cp = plan_for_cell(stl, geo, seed=0, area_per_sample_mm2=AREA_MM2)
    plan_s = time.perf_counter() - t
    write_cell_plan(cp, ws.part_toml(1), 1, mesh_file=stl)
    geo = cell_geometry(load_workspace_cell(ws), part_toml=ws.part_toml(1))
    render_before = _render_s(geo, cp, ws.part_toml(1))  # also warms the GL context and shaders
    out = {}

    def run():
        t0 = time.perf_counter()
        out["reh"] = rehearse(ws, 1, runs=1, seed=0)
        out["s"] = time.perf_counter() - t0

    benchmark.pedantic(run, rounds=1, iterations=1, warmup_rounds=0)
    render_s = min(render_before, _render_s(geo, cp, ws.part_toml(1)))
    reh, n = out["reh"], len(cp.regions)
    per_view = out["s"] / n
    ok = sum(f.status == "ok" for f in reh.regions.values())
    shots = n * (1 + len(reh.runs))  # a calibration shot and one per run, each processed
    benchmark.extra_info.update({"size": list(size), "views": n, "rehearsal_s": round(out["s"], 2),
                                 "per_view_s": round(per_view, 3), "render_s": round(render_s, 4),
                                 "per_view_over_render": round(per_view / render_s, 1),
                                 "shots": shots, "per_shot_over_render": round(out["s"] / shots / render_s, 1),
                                 "plan_s": round(plan_s, 2),
                                 "rehearsal_over_plan": round(out["s"] / plan_s, 1),
                                 "predicted_ok": ok, "calibration_problem": reh.calibration_problem})
    print(f"\npreview at {size[0]}x{size[1]} (vane, manual cell, runs=1): {out['s']:.1f} s for {n} views = "
          f"{per_view:.2f} s per view = {per_view / render_s:.0f}x one twin render ({1e3 * render_s:.0f} ms; "
          f"{out['s'] / shots / render_s:.0f}x per shot of {shots}); "
          f"{out['s'] / plan_s:.0f}x the plan ({plan_s:.2f} s); {ok} of {n} predicted ok")
