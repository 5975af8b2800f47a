"""The light-blind plan (``plan_for_cell(..., light_aware=False)``): the reference for what the cell's light costs.

It must leave out exactly what the light changes: the gripper cell's grip rolls chosen to dodge
glare, the coverage counted on glare-free surface only (in the gripper cell at each view's best roll), and
the re-plans of views the light leaves too thin to register. Checked on the shipped
vane, where the light-aware plan does both, against the glare each kept view would show (the planner's
samples mirrored against the cell's panel).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("trimesh")

from simcell import arm_cell_toml, gripper_cell_toml  # noqa: E402

from imgpipe import sim  # noqa: E402
from imgpipe.config import cell_geometry, load_cell  # noqa: E402
from imgpipe.geometry.light import camera_in_base, glare_cos, mirrors, view_light  # noqa: E402
from imgpipe.plan.cell import plan_for_cell, thin_in_light  # noqa: E402
from imgpipe.plan.cover import CoverParams, THIN_EDGE_BARS  # noqa: E402
from imgpipe.plan.coverage import Scene, coverage_matrix  # noqa: E402
from imgpipe.plan.gripper import glare_samples, grip_poses, gripper_table  # noqa: E402
from imgpipe.plan.reach import camera_frames  # noqa: E402

SIZE = (624, 416)

ARM_CELL = arm_cell_toml(SIZE)


def _geometry(tmp_path, text):
    (tmp_path / "cell.toml").write_text(text)
    return cell_geometry(load_cell(tmp_path / "cell.toml"))


def test_light_blind_grip_rolls_ignore_the_glare_the_light_aware_ones_dodge(tmp_path):
    geo = _geometry(tmp_path, gripper_cell_toml(SIZE))
    vane = sim.make_vane(sim.VaneParams())
    aware = plan_for_cell(vane, geo, seed=0, area_per_sample_mm2=100.0)
    blind = plan_for_cell(vane, geo, seed=0, area_per_sample_mm2=100.0, light_aware=False)
    print(f"\nverified coverage: light-aware {aware.result.verified:.4f}, light-blind {blind.result.verified:.4f}; "
          f"cycle {aware.cycle_s():.1f} s / {blind.cycle_s():.1f} s")
    assert aware.result.verified > 0.99 and blind.result.verified > 0.99
    # Light-blind: the first reachable roll of each view, exactly what grip_poses gives without a light.
    ref, _ = grip_poses(blind.result, camera_pose_mm=geo.camera_pose, grip_offset_mm=geo.grip_offset)
    assert [(r.view, r.roll_rad) for r in blind.regions] == [(p.view, p.roll_rad) for p in ref]
    assert not any("re-planned" in n and "light" in n for n in blind.result.notes)
    seen = view_light(geo.light, camera_in_base("part_in_gripper", (), camera_pose_mm=geo.camera_pose),
                      aware.result.camera.focus_mm)
    # The glare each plan's regions show at their rolls, counted the same way for both: on the light-blind
    # plan's samples, through a coverage model without the light.
    samples, cam = blind.result.samples, blind.result.camera
    scene = Scene(blind.result.mesh, table=gripper_table(geo.grip_offset))

    def glare(plan):
        v = [r.view for r in plan.regions]
        P, D = plan.result.views.positions[v], plan.result.views.directions[v]
        cov = coverage_matrix(samples, P, D, cam, scene).tocsr()
        out = []
        for j, r in enumerate(plan.regions):
            idx = cov[j].indices
            T = camera_frames(P[j : j + 1], D[j : j + 1], np.array([r.roll_rad]))[0]
            g = mirrors(samples.points[idx], samples.normals[idx], T[:3, 3] * 1000.0, T[:3, :3] @ np.asarray(seen[0]),
                        glare_cos(seen[1]))
            out.append(int(g.sum()))
        return out

    ga, gb = glare(aware), glare(blind)
    print(f"glare samples: light-aware {sum(ga)}, light-blind {sum(gb)}")
    assert sum(gb) > 20, "the light-blind plan shows almost no glare: nothing to compare"
    assert sum(ga) < 0.25 * sum(gb)
    # The light-aware plan's own coverage counts no sample its region mirrors the panel on at its roll.
    res = aware.result
    assert sum(int(glare_samples(res, r.view, r.roll_rad, seen[0], seen[1]).sum()) for r in aware.regions) <= 2


def test_light_blind_plan_keeps_the_view_the_light_aware_plan_replans(tmp_path):
    geo = _geometry(tmp_path, ARM_CELL)
    vane = sim.make_vane(sim.VaneParams())
    aware = plan_for_cell(vane, geo, seed=0, area_per_sample_mm2=100.0)
    blind = plan_for_cell(vane, geo, seed=0, area_per_sample_mm2=100.0, light_aware=False)
    print(f"\nverified coverage: light-aware {aware.result.verified:.4f}, light-blind {blind.result.verified:.4f}; "
          f"views {aware.result.n_views} / {blind.result.n_views}; cycle {aware.cycle_s():.1f} s / {blind.cycle_s():.1f} s")
    assert aware.result.verified > 0.99 and blind.result.verified > 0.99
    bars = CoverParams(min_support_share=THIN_EDGE_BARS[0], min_support_minor_mm=THIN_EDGE_BARS[1])
    thin = thin_in_light(blind, bars)
    assert thin, "the light leaves no view of the light-blind plan too thin: nothing to compare"
    # The light-aware plan chose its views for glare-free surface (and re-planned any the light still left
    # thin): none of its views is thin in the light.
    assert not thin_in_light(aware, bars)
    assert not any("re-planned" in n and "light" in n for n in blind.result.notes)
    # The thin views stay in the light-blind plan; the light-aware plan has none of them.
    P = aware.result.views.positions[[r.view for r in aware.regions]]
    for i in thin:
        p = blind.result.views.positions[blind.regions[i].view]
        assert np.linalg.norm(P - p, axis=1).min() > 1.0, (i, p)
    # The arm's cycle estimate is the planner's own route (the visiting order's cycle).
    assert blind.cycle_s() == pytest.approx(blind.result.order.tsp_cycle_s, abs=0.01)
