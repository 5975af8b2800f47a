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

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Optional

import numpy as np

from imgpipe.config import CellGeometry, ConfigError, load_part
from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import CameraLight, Panel, camera_in_base, glare_cos, view_light
from imgpipe.plan.planner import PlanResult, load_for_plan, plan_mesh
from imgpipe.plan.banned import BannedViews
from imgpipe.plan.cover import THIN_EDGE_BARS, CoverParams
from imgpipe.plan.coverage import coverage_fraction, footprint_support
from imgpipe.plan.gripper import HOME_Q, ROLLS_RAD, grip_poses, gripper_table
from imgpipe.plan.order import route_stats
from imgpipe.plan.reach import ReachConfig, camera_frames, part_pose_matrix
from imgpipe.plan.regions import PlannedRegion, arm_regions, write_part_regions
from imgpipe.plan.setups import SetupsPlan, candidate_setups, plan_setups

__all__ = ["CellPlan", "plan_for_cell", "thin_in_light", "REPLANS", "plan_setups_for_cell", "write_cell_plan", "reach_config", "SHOT_S"]

#: At most this many re-plans replace views the cell's light leaves too thin to register (:func:`thin_in_light`)
#: and, in the gripper cell, views no grip pose reaches. The L-bracket of the part-from-CAD tutorial needs 6
#: for its grips (13 views replaced; 3 left 2 of 16 views unreachable); each re-plan is one plan of the part.
REPLANS = 8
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
    #: A plan over several fixture set-ups (:func:`plan_setups_for_cell`): ``result`` is then the first
    #: set-up's, each region names its set-up, ``coverage`` is the union's.
    setups: Optional[SetupsPlan] = None
    #: The ``[[part.setup]]`` poses to write (set-ups taken from stable poses), in their numbering.
    setup_poses: tuple = ()

    def cycle_s(self) -> float:
        """The regions' cycle estimate, s: moveJ home -> each region's waypoint in order -> home at the cell's
        ``[motion]`` speed and acceleration, plus ``settle_s`` + :data:`SHOT_S` at each view
        (:func:`imgpipe.plan.order.route_stats`, as the planner's own route); 0 without regions."""
        if not self.regions:
            return 0.0
        m = self.geometry.motion
        home = HOME_Q if self.geometry.gripper else ReachConfig().q_home
        q = np.array([r.q for r in self.regions], float)
        route = route_stats(q, np.asarray(home, float), m.speed_rad_s, m.accel_rad_s2, m.settle_s + SHOT_S)
        return float(route["cycle_s"])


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
                  thin_edge: bool = True, light_aware: bool = True, **plan_kw: Any) -> CellPlan:
    """Plan ``mesh`` (a path or a trimesh, mm unless ``units``) for the cell ``geometry`` describes.

    ``plan_kw`` go to :func:`imgpipe.plan.plan_mesh` (camera, seed, area per sample, table,
    fixtures, selection, params, progress...). The camera's image size is the cell's
    (``geometry.image_px``) unless ``camera`` says otherwise. ``check_reach=False`` plans
    camera-on-arm views without the robot (no regions can then be written).

    ``thin_edge``: refuse thin-edge views (too little surface in the footprint to register), at
    :data:`~imgpipe.plan.cover.THIN_EDGE_BARS` unless ``params`` sets its own bars. A region whose view
    the cell's light leaves too little glare-free surface to register (:func:`thin_in_light`) has its
    view banned and the part is planned again, at most :data:`REPLANS` times; the plan's notes
    say how many views that replaced. In the gripper cell a view no grip pose reaches (the arm's limits,
    the table, the camera's line of sight: :func:`~imgpipe.plan.gripper.grip_poses`) is banned and
    re-planned the same way, so that what it covered is covered by views the arm can show.

    With the light (the default), the coverage model counts only glare-free surface
    (:class:`~imgpipe.plan.coverage.Scene` ``light``): in a camera-on-arm cell the panel in the part frame
    (:func:`part_light`), in the gripper cell the panel as the fixed camera sees it, each view judged at its
    best grip roll. ``light_aware=False`` plans as if the cell had no light model: no light in the coverage,
    no glare re-plans (no view banned for :func:`thin_in_light`) and, in the gripper cell, each view's grip roll is the first reachable one
    instead of the one mirroring the panel on the fewest samples (:func:`~imgpipe.plan.gripper.grip_poses`
    without ``light``). Everything else is the same, including ``banned_views`` given by the caller; the
    region masks written later (:func:`write_cell_plan`) still leave out the predicted glare. The light-blind
    plan is the reference for what the light costs in views and cycle time.
    """
    _thin_edge_bars(plan_kw, thin_edge)
    banned = plan_kw.pop("banned_views", None) or BannedViews()
    cover = plan_kw.get("method", "cover") == "cover"
    replaced, moved = 0, 0
    for k in range(REPLANS + 1):
        cp = _plan_once(mesh, geometry, check_reach=check_reach, table_z_m=table_z_m, banned_views=banned,
                        light_aware=light_aware, **plan_kw)
        thin = thin_in_light(cp, plan_kw.get("params") or CoverParams()) if light_aware and cover else []
        # The grip poses are found after the views are chosen: a view no grip shows the fixed camera is planned again.
        held = set(r.view for r in cp.regions)
        away = [v for v in range(cp.result.n_views) if v not in held] if geometry.gripper and cp.reach_checked and cover else []
        if not (thin or away) or k == REPLANS:
            break
        res = cp.result
        vi = np.array([cp.regions[i].view for i in thin] + away, dtype=np.int64)
        banned = banned.add(res.views.positions[vi], res.views.directions[vi], res.camera.focus_mm,
                            ["predicted glare leaves too little surface to register"] * len(thin)
                            + ["no grip pose shows it to the fixed camera"] * len(away))
        replaced, moved = replaced + len(thin), moved + len(away)
    if replaced:
        cp.result.notes.append(f"{replaced} view(s) re-planned: the cell's light would leave too little glare-free "
                               f"surface in them to register" + (f" ({len(thin)} left)" if thin else ""))
    if moved:
        cp.result.notes.append(f"{moved} view(s) re-planned: no grip pose within the arm's reach showed them to the "
                               f"fixed camera" + (f" ({len(away)} left)" if away else ""))
    return cp


def _thin_edge_bars(plan_kw: dict, thin_edge: bool) -> None:
    """A cell's plan refuses thin-edge views at THIN_EDGE_BARS unless its ``params`` set their own bars."""
    params = plan_kw.get("params") or CoverParams()
    if thin_edge and params.min_support_share <= 0 and params.min_support_minor_mm <= 0:
        plan_kw["params"] = replace(params, min_support_share=THIN_EDGE_BARS[0], min_support_minor_mm=THIN_EDGE_BARS[1])


def thin_in_light(plan: CellPlan, params: CoverParams = CoverParams()) -> list[int]:
    """The regions (indices into ``plan.regions``) whose view, once the surface predicted to mirror the
    cell's light is left out (as the region mask leaves it out), holds too little to register: below
    ``params.min_support_share`` or ``min_support_minor_mm`` (:func:`imgpipe.plan.coverage.footprint_support`).
    Empty when the plan has no regions or no light model applies."""
    res, geo = plan.result, plan.geometry
    if not plan.regions or geo.light is None or (params.min_support_share <= 0 and params.min_support_minor_mm <= 0):
        return []
    m = len(plan.regions)
    L, cos = np.zeros((m, 3)), np.full(m, 2.0)  # cos 2: no glare
    if geo.gripper:
        seen = view_light(geo.light, camera_in_base("part_in_gripper", (), camera_pose_mm=geo.camera_pose), res.camera.focus_mm)
    elif geo.part_pose is not None:
        R_bp = part_pose_matrix(*geo.part_pose)[:3, :3]
    else:
        return []
    for k, r in enumerate(plan.regions):
        if geo.gripper:
            T = camera_frames(res.views.positions[r.view : r.view + 1], res.views.directions[r.view : r.view + 1],
                              np.array([r.roll_rad]))[0]
            if seen is not None:
                L[k], cos[k] = T[:3, :3] @ np.asarray(seen[0], float), float(glare_cos(seen[1]))
        else:
            T_bc = camera_in_base("camera_on_arm", r.tcp_pose)
            s = view_light(geo.light, T_bc, res.camera.focus_mm)
            if s is not None:
                L[k], cos[k] = R_bp.T @ (T_bc[:3, :3] @ np.asarray(s[0], float)), float(glare_cos(s[1]))
    views = np.array([r.view for r in plan.regions], dtype=np.int64)
    share, minor = footprint_support(res.samples, res.views.positions[views], res.views.directions[views], res.camera,
                                     light_dirs=L, light_cos=cos)
    area = float(res.inspectable.sum()) * res.samples.area_per_sample_mm2  # a part too small for the bars: as the planner's
    bar = min(params.min_support_share, 0.5 * area / 4.0 / res.camera.usable_area_mm2)
    bar_mm = min(params.min_support_minor_mm, 0.25 * math.sqrt(area / 4.0))
    return [int(i) for i in np.flatnonzero((share < bar) | (minor < bar_mm))]


#: A larger share of the surface on the gripper's side is more likely a mesh origin in the wrong place.
GRIPPER_SIDE_WARN = 1.0 / 3.0


def part_light(geometry: CellGeometry) -> Optional[Panel]:
    """The cell's panel in the part (mesh) frame, where a camera-on-arm cell holds it fixed relative to the
    part (its ``part_pose``); None in the gripper cell (the part turns under the light), for a light on
    the tool, or without a part pose."""
    if geometry.gripper or geometry.part_pose is None or geometry.light is None:
        return None
    T = part_pose_matrix(*geometry.part_pose)
    T[:3, 3] *= 1000.0
    return Panel.of(geometry.light, np.linalg.inv(T))


def _plan_once(mesh: Any, geometry: CellGeometry, *, check_reach: bool = True, table_z_m: float = 0.0,
               light_aware: bool = True, **plan_kw: Any) -> CellPlan:
    """One plan of :func:`plan_for_cell` (its arguments), without the glare re-plans."""
    plan_kw.setdefault("camera", CameraModel(image_px=geometry.image_px))
    if geometry.gripper:
        if geometry.camera_pose is None or geometry.grip_offset is None:
            raise ConfigError("mount = 'part_in_gripper' needs [camera_pose] and [grip_offset] in cell.toml")
        kw = dict(plan_kw)
        kw.setdefault("table", gripper_table(geometry.grip_offset))
        seen = view_light(geometry.light, camera_in_base("part_in_gripper", (), camera_pose_mm=geometry.camera_pose),
                          plan_kw["camera"].focus_mm) if light_aware else None
        if seen is not None:  # the tent is fixed to the camera here: each view counted at its best grip roll
            kw.setdefault("light", CameraLight(seen[0], seen[1], ROLLS_RAD))
        res = plan_mesh(mesh, order=False, **kw)
        held = float((kw["table"].signed_distance(res.samples.points) <= 0.5).mean())  # Scene.contact_mm
        if held > GRIPPER_SIDE_WARN:
            res.notes.append(f"warning: {held:.0%} of the part's surface lies on the gripper's side (below the part "
                             "frame's x-y plane, along the TCP's +z) and is not planned; a gripper seldom holds that "
                             "much: put the mesh's origin where the gripper holds the part, or correct [grip_offset]")
        regions, cov = [], 0.0
        if check_reach:
            poses, cov = grip_poses(res, camera_pose_mm=geometry.camera_pose, grip_offset_mm=geometry.grip_offset,
                                    light=seen)
            regions = [PlannedRegion(p.view, p.roll_rad, p.q, p.tcp_pose, int(res.views.patch[p.view])) for p in poses]
        return CellPlan(res, geometry, regions, cov, res.n_views - len(regions), reach_checked=check_reach)
    reach = reach_config(geometry, table_z_m=table_z_m) if check_reach else None
    if light_aware:
        plan_kw.setdefault("light", part_light(geometry))
    res = plan_mesh(mesh, reach=reach, **plan_kw)
    if reach is None:
        return CellPlan(res, geometry, [], res.coverage, 0, reach_checked=False)
    regions = arm_regions(res)
    ok = np.array([r.view for r in regions], dtype=np.int64)
    cov = coverage_fraction(res.cov[ok], res.inspectable) if len(ok) else 0.0
    return CellPlan(res, geometry, regions, cov, res.n_views - len(regions))


def plan_setups_for_cell(mesh: Any, geometry: CellGeometry, k: int, *, given=(), check_reach: bool = True,
                         table_z_m: float = 0.0, thin_edge: bool = True, **plan_kw: Any) -> CellPlan:
    """Plan ``mesh`` over up to ``k`` fixture set-ups (:mod:`imgpipe.plan.setups`) for a camera-on-arm cell
    (or no cell): ``given`` are the ``[[part.setup]]`` poses ((position_mm, rotvec_rad), base frame), else
    the part's own pose and its stable resting poses are the candidates. Each set-up is planned with a
    table through the part's lowest point and, with reach, that set-up's part pose. Regions carry their
    set-up's number (1-based, in ``[[part.setup]]``). ``thin_edge``: as :func:`plan_for_cell`.

    Raises
    ------
    ConfigError : a part_in_gripper cell (there a set-up would be another grip, which the planner does not
        choose: plan each grip as its own part), or ``table`` / ``fixtures`` given (each set-up has its own).
    """
    if geometry.gripper:
        raise ConfigError("--setups: a part_in_gripper cell holds the part in one grip, and a set-up there would be "
                          "another grip, which the planner does not choose; plan each grip as its own part")
    if plan_kw.get("table") is not None or plan_kw.get("fixtures"):
        raise ConfigError("--setups: each set-up rests the part on its own table plane; leave out --table and --fixture")
    plan_kw.pop("table", None)
    plan_kw.pop("fixtures", None)
    _thin_edge_bars(plan_kw, thin_edge)
    plan_kw.setdefault("camera", CameraModel(image_px=geometry.image_px))
    m, _source, notes, surface = load_for_plan(mesh, units=plan_kw.pop("units", "mm"), select=plan_kw.pop("select", None),
                                               exclude=plan_kw.pop("exclude", None))
    cands, fixed = candidate_setups(m, given=given, pose=geometry.part_pose)
    if check_reach and geometry.part_pose is not None and any(c.position_mm is None for c in cands):
        raise ConfigError("--setups: every [[part.setup]] needs position_mm in a camera-on-arm cell (where the part sits)")
    reach_on = check_reach and geometry.part_pose is not None

    def one(s, table, faces):
        sel = faces if faces is not None else surface
        if faces is not None and surface is not None:
            sel = faces & surface
        here = replace(geometry, part_pose=s.pose())
        reach = reach_config(here, table_z_m=table_z_m) if reach_on else None
        return plan_mesh(m, table=table, reach=reach, select=None if sel is None else np.flatnonzero(sel),
                         light=part_light(here), **plan_kw)

    sp = plan_setups(m, cands, k, one, fixed_first=fixed, surface=surface, seed=plan_kw.get("seed", 0),
                     max_incidence_deg=plan_kw.get("max_incidence_deg", 45.0), clearance_mm=plan_kw.get("clearance_mm", 50.0))
    sp.notes[:0] = notes
    first = sp.setups[0].result
    if not reach_on:
        return CellPlan(first, geometry, [], sp.verified, 0, reach_checked=False, setups=sp)
    # Given set-ups keep their numbers in part.toml; chosen stable poses are written as [[part.setup]] 1..k.
    numbers = [int(s.setup.source.split()[1]) if s.setup.source.startswith("given") else k_ for k_, s in enumerate(sp.setups, 1)]
    regions, skipped = [], 0
    hit = np.zeros(len(first.samples), bool)
    for no, s in zip(numbers, sp.setups):
        rs = arm_regions(s.result)
        regions += [replace(r, setup=no) for r in rs]
        skipped += s.result.n_views - len(rs)
        ok = np.array([r.view for r in rs], dtype=np.int64)
        if len(ok):
            off = s.table.signed_distance(s.result.samples.points) > 0.5  # Scene.contact_mm: not resting on the table
            c = s.result.cov[ok].tocoo()
            h = np.zeros(len(hit), bool)
            h[np.unique(c.col)] = True
            hit |= h & off
    want = np.ones(len(hit), bool) if surface is None else surface[first.samples.faces]
    cov = float((hit & want).sum() / max(1, want.sum()))
    poses = () if not fixed else tuple(s.setup.pose() for s in sp.setups)
    return CellPlan(first, geometry, regions, cov, skipped, setups=sp, setup_poses=poses)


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
                              skipped=plan.unreachable, setups=plan.setup_poses)
    report = None
    if masks and plan.regions:
        # Late: the masks are rendered by the twin (OpenCV, OpenGL), which a plan without --part never needs.
        from imgpipe.plan.masks import MaskReport, write_region_masks

        part = load_part(part_toml)
        if part.mesh is None:
            report = MaskReport(note=f"{part_toml}: [part] names no mesh, so the region masks are the footprint circles; "
                                     "set mesh = \"<file>.stl\" and plan again to mask out what cannot be inspected")
        elif plan.setups is not None:
            report = _setup_masks(plan, part_toml, part, info, MaskReport, write_region_masks)
        else:
            report, info["usable_coverage"] = _masks_and_usable(plan, part, write_region_masks)
    info["masks"] = report
    return info


def _masks_and_usable(plan: CellPlan, part, write_region_masks):
    """Write the region masks and measure the usable coverage: on the plan's fresh verification samples
    (4x denser than the planning samples, at least 20,000) where the plan has them, else on its planning
    samples. The report's ``inside`` stays on the planning samples (the re-plans' bookkeeping)."""
    res = plan.result
    cov = res.cov.tocsr()
    seen = {k: cov[r.view].indices for k, r in enumerate(plan.regions, start=1)}
    fresh = res.fresh if res.fresh is not None and res.fresh.samples is not None and res.fresh.counted else None
    fseen = {k: fresh.cov[r.view].indices for k, r in enumerate(plan.regions, start=1)} if fresh is not None else {}
    pts = {k: np.vstack([res.samples.points[i]] + ([fresh.samples.points[fseen[k]]] if fresh is not None else []))
           for k, i in seen.items()}
    report = write_region_masks(part, plan.geometry, res.camera, samples=pts)
    usable = np.zeros(len(res.samples.points), bool)
    fusable = np.zeros(len(fresh.samples) if fresh is not None else 0, bool)
    for k, idx in report.inside.items():
        n_plan = len(seen[k])
        usable[seen[k][idx[idx < n_plan]]] = True
        if fresh is not None:
            fusable[fseen[k][idx[idx >= n_plan] - n_plan]] = True
        report.inside[k] = idx[idx < n_plan]
    if fresh is not None:
        return report, float((fusable & fresh.counted_mask).sum() / fresh.counted)
    n = int(res.inspectable.sum())
    return report, float((usable & res.inspectable).sum() / n) if n else 0.0


def _setup_masks(plan: CellPlan, part_toml: Path, part, info: dict, MaskReport, write_region_masks):
    """The region masks of a plan over set-ups: each set-up's regions rendered at that set-up's part pose;
    ``info["usable_coverage"]``: the union's share of the planning samples seen inside a mask."""
    first = plan.setups.setups[0].result
    usable = np.zeros(len(first.samples.points), bool)
    report = MaskReport()
    for s in plan.setups.setups:
        no = _number(plan, s)
        rs = [(k, r) for k, r in enumerate(plan.regions, start=1) if r.setup == no]
        if not rs:
            continue
        res = s.result
        cov = res.cov.tocsr()
        seen = {k: cov[r.view].indices for k, r in rs}
        geo = replace(plan.geometry, part_pose=(part.setup[no - 1].position_mm, part.setup[no - 1].rotvec_rad))
        rep = write_region_masks(part, geo, res.camera, regions=[k for k, _ in rs],
                                 samples={k: res.samples.points[i] for k, i in seen.items()})
        for f in ("images", "circles", "glare", "inside", "empty"):
            a, b = getattr(report, f, None), getattr(rep, f, None)
            if isinstance(a, dict):
                a.update(b)
            elif isinstance(a, list):
                a.extend(b)
        report.note = report.note or rep.note
        for k, idx in rep.inside.items():
            usable[seen[k][idx]] = True
        part = load_part(part_toml)  # the masks just written
    info["usable_coverage"] = float(usable.mean()) if len(usable) else 0.0
    return report


def _number(plan: CellPlan, s) -> int:
    """A chosen set-up's number in [[part.setup]]."""
    return plan.setups.setups.index(s) + 1 if not s.setup.source.startswith("given") else int(s.setup.source.split()[1])
