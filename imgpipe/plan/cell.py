"""Plan a part for the cell it will be shot in, and write its regions and masks: ``imgpipe plan --part N``.

The one path from a CAD mesh to replayable regions, in either cell layout (``mount`` in cell.toml):

- ``camera_on_arm`` (the automated cell): the views are checked for UR5e reach with the camera at
  the TCP (``[motion] tcp_offset``) and the part at its pose; the reachable ones, in the
  joint-space visiting order, become regions.
- ``part_in_gripper`` (the manual cell): the gripper's side of the part is left out like a table
  (:func:`imgpipe.plan.gripper.gripper_table`) and each view becomes the grip pose that shows it to
  the fixed camera (:func:`imgpipe.plan.gripper.grip_poses`).

Then every written region gets the mask of what its view can inspect
(:func:`imgpipe.plan.masks.write_region_masks`), and part.toml records the mount and tool the
waypoints assume (``[part.planned_for]``), which capture checks against the cell. The CLI, the
workbench and both demos call these two functions; there is no other planning path.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from imgpipe.config import CellGeometry, ConfigError, load_part
from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import camera_in_base, view_light
from imgpipe.plan.planner import PlanResult, plan_mesh
from imgpipe.plan.reach import ReachConfig
from imgpipe.plan.coverage import coverage_fraction
from imgpipe.plan.gripper import grip_poses, gripper_table
from imgpipe.plan.regions import PlannedRegion, arm_regions, write_part_regions

__all__ = ["CellPlan", "plan_for_cell", "write_cell_plan", "reach_config", "SHOT_S"]

#: Time per view after the arm has settled, s: exposure and download (with the cell's settle_s, the route's dwell).
SHOT_S = 1.0


@dataclass
class CellPlan:
    """A plan for one cell: the planner's result, the geometry it was planned for, the regions to
    write (reachable views in visiting order; empty when the arm's pose could not be checked),
    the share of the inspectable surface those regions cover (planner's samples) and how many
    planned views have no waypoint."""

    result: PlanResult
    geometry: CellGeometry
    regions: list[PlannedRegion]
    coverage: float
    unreachable: int
    #: False when camera_on_arm reach was not checked (no part pose, or asked not to).
    reach_checked: bool = True


def reach_config(geometry: CellGeometry, *, table_z_m: float = 0.0) -> Optional[ReachConfig]:
    """The planner's reach check for a camera-on-arm geometry; None without a part pose.

    Raises
    ------
    ConfigError : a part pose but no tool offset (nothing may guess the camera's offset).
    """
    if geometry.part_pose is None:
        return None
    if geometry.tool is None:
        raise ConfigError("the reach check needs the camera's tool offset: set [motion] tcp_offset in cell.toml "
                          "(tool0 -> camera optical centre, m and rad, e.g. [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]) or pass --tool")
    m = geometry.motion
    return ReachConfig(part_position_mm=geometry.part_pose[0], part_rotvec_rad=geometry.part_pose[1],
                       tool=geometry.tool, table_z_m=table_z_m, speed_rad_s=m.speed_rad_s, accel_rad_s2=m.accel_rad_s2,
                       dwell_s=m.settle_s + SHOT_S)


def plan_for_cell(mesh: Any, geometry: CellGeometry, *, check_reach: bool = True, table_z_m: float = 0.0,
                  **plan_kw: Any) -> CellPlan:
    """Plan ``mesh`` (a path or a trimesh, mm unless ``units``) for the cell ``geometry`` describes.

    ``plan_kw`` go to :func:`imgpipe.plan.plan_mesh` (camera, seed, area per sample, table,
    fixtures, selection, params, progress...). The camera's image size is the cell's
    (``geometry.image_px``) unless ``camera`` says otherwise. ``check_reach=False`` plans
    camera-on-arm views without the robot (no regions can then be written).
    """
    plan_kw.setdefault("camera", CameraModel(image_px=geometry.image_px))
    if geometry.gripper:
        if geometry.camera_pose is None or geometry.grip_offset is None:
            raise ConfigError("mount = 'part_in_gripper' needs [camera_pose] and [grip_offset] in cell.toml")
        kw = dict(plan_kw)
        kw.setdefault("table", gripper_table(geometry.grip_offset))
        res = plan_mesh(mesh, order=False, **kw)
        regions, cov = [], 0.0
        if check_reach:
            seen = view_light(geometry.light, camera_in_base("part_in_gripper", (), camera_pose_mm=geometry.camera_pose),
                              res.camera.focus_mm)
            poses, cov = grip_poses(res, camera_pose_mm=geometry.camera_pose, grip_offset_mm=geometry.grip_offset,
                                    light=seen)
            regions = [PlannedRegion(p.view, p.roll_rad, p.q, p.tcp_pose, int(res.views.patch[p.view])) for p in poses]
        return CellPlan(res, geometry, regions, cov, res.n_views - len(regions), reach_checked=check_reach)
    reach = reach_config(geometry, table_z_m=table_z_m) if check_reach else None
    res = plan_mesh(mesh, reach=reach, **plan_kw)
    if reach is None:
        return CellPlan(res, geometry, [], res.coverage, 0, reach_checked=False)
    regions = arm_regions(res)
    ok = np.array([r.view for r in regions], dtype=np.int64)
    cov = coverage_fraction(res.cov[ok], res.inspectable) if len(ok) else 0.0
    return CellPlan(res, geometry, regions, cov, res.n_views - len(regions))


def write_cell_plan(plan: CellPlan, part_toml: Path, part_id: int, *, force: bool = False, mesh_file=None,
                    pose=None, masks: bool = True) -> dict[str, Any]:
    """Write ``plan``'s regions into ``part_toml`` (created with the mesh copied beside it when
    missing), record ``[part.planned_for]``, and give each region its mask.

    ``pose``: the part pose written as ``[part.pose]`` when the file has none (camera_on_arm: the
    pose the TCP poses were computed with, when it did not come from this file).

    Returns :func:`imgpipe.plan.regions.write_part_regions`'s summary plus ``masks``, the
    :class:`imgpipe.plan.masks.MaskReport` (None when ``masks`` is false or nothing was written),
    and ``usable_coverage``: the share of the inspectable surface (the planner's samples) that some
    region's view sees inside its mask: in focus, glare-free, on the part (the headline figure).

    Raises
    ------
    ConfigError : nothing to write (reach not checked), regions exist without ``force``, a bad file.
    """
    if not plan.reach_checked:
        raise ConfigError(f"{part_toml}: writing regions needs TCP poses: give the part pose "
                          "(--part-pose, [part.pose] in part.toml or [part_pose] in cell.toml) and keep the reach check")
    info = write_part_regions(plan.regions, part_toml, part_id, circle=plan.result.camera.mask_circle_px(), force=force,
                              pose=pose, mesh_file=mesh_file, planned_for=plan.geometry.planned_for(),
                              skipped=plan.unreachable)
    report = None
    if masks and plan.regions:
        # Late: the masks are rendered by the twin (OpenCV, OpenGL), which a plan without --part never needs.
        from imgpipe.plan.masks import MaskReport, write_region_masks

        part = load_part(part_toml)
        if part.mesh is None:
            report = MaskReport(note=f"{part_toml}: [part] names no mesh, so the region masks are the footprint circles; "
                                     "set mesh = \"<file>.stl\" and plan again to mask out what cannot be inspected")
        else:
            res = plan.result
            cov = res.cov.tocsr()
            seen = {k: cov[r.view].indices for k, r in enumerate(plan.regions, start=1)}
            report = write_region_masks(part, plan.geometry, res.camera,
                                        samples={k: res.samples.points[i] for k, i in seen.items()})
            usable = np.zeros(len(res.samples.points), bool)
            for k, idx in report.inside.items():
                usable[seen[k][idx]] = True
            n = int(res.inspectable.sum())
            info["usable_coverage"] = float((usable & res.inspectable).sum() / n) if n else 0.0
    info["masks"] = report
    return info
