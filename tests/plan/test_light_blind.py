"""The light-blind plan (``plan_for_cell(..., light_aware=False)``): the reference for what the cell's light costs.

It must leave out exactly what the light changes: the gripper cell's grip rolls chosen to dodge
glare, and in the camera-on-arm cell the coverage counted on glare-free surface only and the re-plans of
views the light leaves too thin to register. Checked on the shipped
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
from imgpipe.geometry.light import camera_in_base, view_light  # noqa: E402
from imgpipe.plan.cell import plan_for_cell, thin_in_light  # noqa: E402
from imgpipe.plan.cover import CoverParams, THIN_EDGE_BARS  # noqa: E402
from imgpipe.plan.gripper import glare_samples, grip_poses  # noqa: E402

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
    # The same views (no glare re-plan here), so only the rolls can differ.
    assert np.array_equal(aware.result.views.positions, blind.result.views.positions)
    assert aware.result.verified > 0.99 and blind.result.verified > 0.99
    # Light-blind: the first reachable roll of each view, exactly what grip_poses gives without a light.
    ref, _ = grip_poses(blind.result, camera_pose_mm=geo.camera_pose, grip_offset_mm=geo.grip_offset)
    assert [(r.view, r.roll_rad) for r in blind.regions] == [(p.view, p.roll_rad) for p in ref]
    seen = view_light(geo.light, camera_in_base("part_in_gripper", (), camera_pose_mm=geo.camera_pose),
                      aware.result.camera.focus_mm)
    res = aware.result

    def glare(plan):
        return {r.view: int(glare_samples(res, r.view, r.roll_rad, seen[0], seen[1]).sum()) for r in plan.regions}

    ga, gb = glare(aware), glare(blind)
    assert set(ga) == set(gb)
    roll_a, roll_b = ({r.view: r.roll_rad for r in p.regions} for p in (aware, blind))
    rolled = [v for v in ga if roll_a[v] != roll_b[v]]
    assert rolled, "the light-aware plan re-rolled no view: nothing to compare"
    # Each re-rolled view mirrors the panel on fewer samples in the light-aware plan; no view on more.
    assert all(ga[v] < gb[v] for v in rolled) and all(ga[v] <= gb[v] for v in ga)
    assert not any("re-planned" in n and "light" in n for n in blind.result.notes)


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
