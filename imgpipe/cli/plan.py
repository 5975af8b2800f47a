"""CLI commands: plan (see imgpipe.cli)."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import List, Optional

import typer
import typer.core
from rich.markup import escape

from imgpipe.cli._common import EXIT_OK, announce, EXIT_PROBLEM, PART_RANGE, WorkspaceOpt, console, fail, json_mode, print_json, workspace
from imgpipe.config import ConfigError, cell_geometry, load_workspace_cell, read_part_plan_keys, read_part_setups
from imgpipe.imageio import OutputError, atomic_write_bytes
from imgpipe.plan.choices import TIME_LIMIT_S, Method, Units

_CAMERA_KEYS = {
    "focal": "focal_mm",
    "f": "focal_mm",
    "fnumber": "f_number",
    "n": "f_number",
    "focus": "focus_mm",
    "standoff": "focus_mm",
    "coc": "coc_mm",
    "usable": "usable_fraction",
    "sensor": "sensor_mm",
    "image": "image_px",
}


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.replace(" ", "").split(","))
    except ValueError:
        raise fail(f"{what}: {text!r} is not {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise fail(f"{what}: {text!r} needs exactly {n} comma-separated finite numbers")
    return vals


def _camera(spec: Optional[str], image_px: tuple[int, int]):
    """The camera model: the cell's image size, with --camera's keys over the defaults."""
    from imgpipe.plan import CameraModel  # late, as in plan_cmd

    kw: dict = {"image_px": tuple(image_px)}
    if not spec:
        return CameraModel(**kw)
    for item in spec.split(","):
        if "=" not in item:
            raise fail(f"--camera: {item!r} is not key=value (keys: {', '.join(sorted(set(_CAMERA_KEYS)))})")
        k, v = (x.strip() for x in item.split("=", 1))
        key = _CAMERA_KEYS.get(k.lower())
        if key is None:
            raise fail(f"--camera: unknown key {k!r}; expected one of {', '.join(sorted(_CAMERA_KEYS))}")
        try:
            if key in ("sensor_mm", "image_px"):
                a, b = v.lower().split("x")
                kw[key] = (float(a), float(b)) if key == "sensor_mm" else (int(a), int(b))
            else:
                kw[key] = float(v)
        except ValueError:
            raise fail(f"--camera: {k}={v!r} is not a number (sensor/image as WxH)") from None
    try:
        return CameraModel(**kw)
    except ValueError as e:
        raise fail(f"--camera: {e}") from None


#: Exit 1 below this coverage on the fresh dense samples.
VERIFIED_MIN = 0.99


def plan_cmd(
    mesh: Path = typer.Argument(..., help="Part mesh: STL, PLY or OBJ (mm unless --units)."),
    camera: Optional[str] = typer.Option(
        None, "--camera", help="Camera: key=value,... focal=70,fnumber=22,focus=300,coc=0.032,usable=0.95,sensor=36x24,image=6240x4160."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the plan as one JSON object on stdout (the summary stays on stderr)."),
    json_out: Optional[Path] = typer.Option(None, "--json-out", help="Write the plan as JSON to this file (deterministic for a seed)."),
    part: Optional[int] = typer.Option(None, "--part", **PART_RANGE, help="Write the reachable views as region tables, with their masks, into calibration/part_N/part.toml, for the cell's mount."),
    force: bool = typer.Option(False, "--force", help="With --part: replace existing region tables."),
    method: Method = typer.Option(Method.cover, "--method", help="cover (lattices + exact set cover) or thesis (the K-means baseline)."),
    seed: int = typer.Option(0, "--seed", help="Seed for sampling, candidates and K-means."),
    units: Units = typer.Option(Units.mm, "--units", help="Mesh file units."),
    sample_area: float = typer.Option(100.0, "--sample-area", min=1.0, help="Surface area per coverage sample, mm^2."),
    target: float = typer.Option(0.995, "--target-coverage", min=0.0, max=1.0, help="cover: stop adding views at this coverage."),
    max_views: Optional[int] = typer.Option(None, "--max-views", min=1, help="cover: a view budget; maximise coverage with at most N views."),
    time_limit: float = typer.Option(
        TIME_LIMIT_S, "--time-limit", min=0.0, help="A bound on the whole plan, s (sampling, candidates, selection, verification, reach, ordering): when it is hit, the best verified plan so far is returned and the plan says which stage was cut short; it may then vary between runs. 0: no bound, and greedy selection only (no exact solve)."
    ),
    table: Optional[str] = typer.Option(
        None, "--table", help="Table plane in the mesh frame: px,py,pz,nx,ny,nz (mm; normal points to the free side)."
    ),
    fixture: Optional[List[str]] = typer.Option(None, "--fixture", help="Fixture box in the mesh frame: x0,y0,z0,x1,y1,z1 (mm). Repeatable."),
    clearance: float = typer.Option(50.0, "--clearance", min=0.0, help="Camera clearance above the table plane, mm."),
    part_pose: Optional[str] = typer.Option(
        None, "--part-pose", help="Part pose in the robot base frame: x,y,z (mm), rx,ry,rz (rotation vector, rad). Default: [part.pose] in part.toml, else [part_pose] in cell.toml."
    ),
    tool: Optional[str] = typer.Option(None, "--tool", help="tool0 -> camera optical centre: x,y,z (m), rx,ry,rz (rad). Default: cell.toml [motion] tcp_offset (a camera-on-arm cell must set it)."),
    table_z: float = typer.Option(0.0, "--robot-table-z", help="Table height in the robot base frame, m."),
    no_reach: bool = typer.Option(False, "--no-reach", help="Skip the UR5e reachability check even with a part pose."),
    thin_edge: bool = typer.Option(True, "--thin-edge/--no-thin-edge", help="Refuse views whose footprint holds too little surface to register (a thin edge or tip; imgpipe.plan.cover.THIN_EDGE_BARS). --no-thin-edge keeps them: often fewer views, and a small part keeps surface the check drops, but such views may be quarantined after capture."),
    setups: Optional[int] = typer.Option(
        None, "--setups", min=1, max=8, help="Plan over up to K fixture set-ups (the part turned over and fixed again): chosen from part.toml [[part.setup]], else the part's pose and its stable resting poses, each adding the most of the surface still uncovered. Not in a part_in_gripper cell."
    ),
    figure: Optional[Path] = typer.Option(None, "--figure", help="Draw the mesh, patches and views to this PNG."),
    select: Optional[Path] = typer.Option(
        None, "--select", help="Inspect only these faces: JSON, a list of face indices or {\"faces\": [...]} (the workbench's saved selection). Default: part.toml [part] select."
    ),
    exclude: Optional[Path] = typer.Option(
        None, "--exclude", help="Leave these faces out (same JSON forms). Default: part.toml [part] exclude."
    ),
    rehearse: bool = typer.Option(
        False, "--rehearse", help="With --part: rehearse the capture on the twin, ban the views predicted to fail and plan again, until every region is predicted ok or --rounds; the predictions go into the JSON and rehearsal.json beside part.toml."
    ),
    runs: int = typer.Option(2, "--runs", min=1, max=50, help="With --rehearse: rehearsal captures per round."),
    rounds: int = typer.Option(4, "--rounds", min=1, max=20, help="With --rehearse: at most this many plan + rehearsal rounds."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Plan inspection views from a part's CAD mesh.

    With --part N, for the cell's mount: camera-on-arm views checked for UR5e reach, or, in a
    part_in_gripper cell, the grip poses that show each view to the fixed camera; each region
    gets the mask of what its view can inspect (the part in focus inside the footprint).
    Prints views, the area lower bound, coverage (by the checked model: depth
    of field, circular footprint, incidence <= 45 deg, ray-cast occlusion)
    and, with a part pose, UR5e reachability and the visiting order. Exit 0
    ok, 1 when the verified coverage (fresh samples 4x denser, at least 20,000) is below 99% or views are unreachable, 2 bad input.
    """
    # Late: the planner loads trimesh and scipy (most of a plan's start-up); other commands do without.
    # imgpipe.plan.cell first: through imgpipe.plan.planner it names the 'plan' extra when trimesh is missing.
    from imgpipe.plan.cell import plan_for_cell
    from imgpipe.plan import CoverParams, MeshError

    tbl, boxes = _table_and_fixtures(table, fixture)
    w = workspace(ws)
    toml_path = w.part_toml(part) if part is not None else None
    pose_cli = _floats(part_pose, 6, "--part-pose") if part_pose else None
    tool_cli = _floats(tool, 6, "--tool") if tool else None
    try:
        cell = load_workspace_cell(w) if w.cell_toml.is_file() else None
        geo = cell_geometry(cell, part_toml=toml_path, part_pose=None if pose_cli is None else (pose_cli[:3], pose_cli[3:]),
                            tool=tool_cli)
        if toml_path is not None and toml_path.is_file():
            keys = read_part_plan_keys(toml_path)
            # part.toml names its selection files relative to its own folder.
            select = select or (toml_path.parent / keys["select"] if keys["select"] else None)
            exclude = exclude or (toml_path.parent / keys["exclude"] if keys["exclude"] else None)
    except ConfigError as e:
        raise fail(str(e)) from None
    cam = _camera(camera, geo.image_px)
    if part is not None:
        _check_part(toml_path, geo, no_reach=no_reach, force=force)
    if rehearse and (part is None or method.value != "cover" or setups is not None):
        raise fail("--rehearse: needs --part N (it rehearses the written regions) and --method cover, without --setups")
    kw = dict(check_reach=not no_reach, table_z_m=table_z, method=method.value, camera=cam, seed=seed, units=units.value,
              area_per_sample_mm2=sample_area, fixtures=tuple(boxes), clearance_mm=clearance, select=select, exclude=exclude,
              params=CoverParams(target_coverage=target, max_views=max_views, selection="ilp" if time_limit > 0 else "greedy"),
              time_limit_s=time_limit if time_limit > 0 else None, thin_edge=thin_edge)
    if setups is not None:
        _plan_setups_cmd(mesh, geo, setups, toml_path=toml_path, part=part, force=force, as_json=as_json, json_out=json_out,
                         figure=figure, kw={**kw, "table": tbl})
    keep_pose = part is not None and (geo.gripper or geo.part_pose_from == str(toml_path))
    rp = None
    try:
        if rehearse:
            from imgpipe.plan.replan import replan

            announce("camera", "sim", "the twin renders the part's mesh (rehearsal: the cell's own devices are not used)",
                     simulated=True)
            rp = replan(w, part, mesh, geo, runs=runs, max_rounds=rounds, force=force, pose=None if keep_pose else geo.part_pose,
                        mesh_file=mesh, on_round=_print_round, **kw, **({"table": tbl} if tbl is not None else {}))
            cp = rp.plan
        else:
            cp = plan_for_cell(mesh, geo, **kw, **({"table": tbl} if tbl is not None else {}))
    except OutputError as e:  # the rehearsal's scratch or a region's files could not be written: the input was fine
        raise fail(str(e), EXIT_PROBLEM) from None
    except (ConfigError, MeshError, ValueError) as e:
        raise fail(str(e)) from None
    except MemoryError:
        raise fail(f"{mesh}: out of memory while planning; raise --sample-area or decimate the mesh") from None
    res = cp.result
    problem = _print_plan(cp, geo)
    try:
        problem |= _write_outputs(cp, rp, mesh=mesh, json_out=json_out, figure=figure, part=part, toml_path=toml_path,
                                  force=force, pose=None if keep_pose else geo.part_pose)
    except (ConfigError, OutputError) as e:
        raise fail(str(e)) from None
    if as_json:  # last: a failed write above prints the error object instead
        print_json(_plan_json(res, rp))
    raise typer.Exit(EXIT_PROBLEM if problem else EXIT_OK)


def _write_outputs(cp, rp, *, mesh: Path, json_out: Optional[Path], figure: Optional[Path], part: Optional[int],
                   toml_path: Optional[Path], force: bool, pose) -> bool:
    """Write what ``imgpipe plan`` was asked for (the JSON file, the figure, the part's regions and masks) and print
    each; True when a region's mask or the rehearsal found a problem."""
    from imgpipe.plan.cell import write_cell_plan
    from imgpipe.plan.figure import draw_plan

    problem = False
    if json_out is not None:
        atomic_write_bytes(json_out, (json.dumps(_plan_json(cp.result, rp), sort_keys=True, indent=1) + "\n").encode("utf-8"))
        console.print(f"wrote {escape(str(json_out))}")
    if figure is not None:
        draw_plan(cp.result, figure)
        console.print(f"wrote {figure}")
    if part is not None:
        # The pose the TCP poses were computed with goes into part.toml unless it came from there.
        info = rp.info if rp is not None else write_cell_plan(cp, toml_path, part, force=force, pose=pose, mesh_file=mesh)
        if info.get("created"):
            console.print(f"created {escape(info['path'])} with {escape('[part]')} mesh = {info['mesh']!r} (copied beside it)")
        console.print(f"wrote {info['regions']} region(s) to {info['path']} ({info['skipped_unreachable']} unreachable view(s) left out)")
        problem |= _print_masks(info["masks"], part)
        if "usable_coverage" in info:
            console.print(f"[bold]usable coverage {100 * info['usable_coverage']:.2f}%[/] of the inspectable surface "
                          "(seen inside a region's mask: on the part, in focus, clear of predicted glare)")
        if rp is not None:
            problem |= _print_preview(rp)
    return problem


def _plan_setups_cmd(mesh: Path, geo, k: int, *, toml_path, part, force, as_json, json_out, figure, kw) -> None:
    """``imgpipe plan --setups K``: plan over fixture set-ups, print each and the union, write what was asked; exits."""
    from imgpipe.plan.cell import plan_setups_for_cell, write_cell_plan  # late, as in plan_cmd
    from imgpipe.plan import MeshError
    from imgpipe.plan.figure import draw_plan
    from imgpipe.plan.verify import verified_se

    try:
        given = read_part_setups(toml_path) if toml_path is not None and toml_path.is_file() else ()
        cp = plan_setups_for_cell(mesh, geo, k, given=[(g.position_mm, g.rotvec_rad) for g in given], **kw)
    except ConfigError as e:
        raise fail(str(e)) from None
    except (MeshError, ValueError) as e:
        raise fail(str(e)) from None
    except MemoryError:
        raise fail(f"{mesh}: out of memory while planning; raise --sample-area or decimate the mesh") from None
    sp = cp.setups
    for n in sp.notes:
        console.print(f"[yellow]note:[/] {escape(n)}")
    problem = False
    for i, s in enumerate(sp.setups, start=1):
        r = s.result
        console.print(f"[bold]set-up {i}[/] ({escape(s.setup.source)}, rotvec {list(s.setup.to_dict()['rotvec_rad'])} rad): "
                      f"{r.n_views} views, makes {100 * s.new_share:.1f}% of the surface left inspectable, covers "
                      f"{100 * s.surface_share:.2f}% of the whole surface; verified {100 * r.verified:.2f}% of what it plans")
        if r.reach is not None:
            bad = r.unreachable()
            console.print(f"  reach: {r.n_views - len(bad)} of {r.n_views} views reachable")
            problem |= bool(bad)
    console.print(f"[bold]union of {len(sp.setups)} set-up(s)[/] (of {sp.candidates} candidates): {sp.n_views} views, verified "
                  f"{100 * sp.verified:.2f}% ± {100 * verified_se(sp.verified, sp.verified_samples):.2f} of the whole surface "
                  f"on {sp.verified_samples} fresh samples (the faces on the fixture included)")
    problem |= sp.verified < VERIFIED_MIN
    doc = sp.to_dict()
    try:
        if json_out is not None:
            atomic_write_bytes(json_out, (json.dumps(doc, sort_keys=True, indent=1) + "\n").encode("utf-8"))
            console.print(f"wrote {escape(str(json_out))}")
        if figure is not None:
            draw_plan(cp.result, figure)
            console.print(f"wrote {figure} (set-up 1)")
        if part is not None:
            keep_pose = geo.part_pose_from == str(toml_path)
            info = write_cell_plan(cp, toml_path, part, force=force, pose=None if keep_pose else geo.part_pose, mesh_file=mesh)
            console.print(f"wrote {info['regions']} region(s) over {len(sp.setups)} set-up(s) to {info['path']} "
                          f"({info['skipped_unreachable']} unreachable view(s) left out)")
            problem |= _print_masks(info["masks"], part)
    except (ConfigError, OutputError) as e:
        raise fail(str(e)) from None
    if as_json:
        print_json(doc)
    raise typer.Exit(EXIT_PROBLEM if problem else EXIT_OK)


def _plan_json(res, rp) -> dict:
    """The plan's JSON document; with a rehearsal, its ``preview`` (rounds, banned views, each region's predicted
    status and reason, usable coverage)."""
    d = res.to_dict()
    if rp is not None:
        d["preview"] = rp.to_dict()
    return d


def _print_round(rd) -> None:
    """One re-plan round, as it ends."""
    bad = rd.failed
    console.print(f"rehearsal round {rd.round}: {len(rd.views)} region(s), {len(rd.views) - len(bad)} predicted ok"
                  + (f", {len(bad)} not ({', '.join(f'region {k}: {rd.forecast[k].status}' if k in rd.forecast else f'region {k}: missing' for k in bad)})"
                     if bad else "") + f"; {rd.banned} view(s) banned before it; usable coverage {100 * rd.usable_ok:.2f}%",
                  soft_wrap=True)


def _print_preview(rp) -> bool:
    """Each region's predicted status and reason, and what the re-plan cost; True when some region is predicted not ok."""
    for r in rp.regions():
        if r["status"] != "ok":
            console.print(f"  [red]{escape(r['status'])}[/] region {r['region']} (view {r['view']}): {escape(r['reason'])}",
                          soft_wrap=True)
    first, last = rp.rounds[0], rp.rounds[-1]
    console.print(f"[bold]preview on the twin:[/] {len(last.views) - len(last.failed)} of {len(last.views)} region(s) predicted ok "
                  f"after {len(rp.rounds)} round(s) ({len(rp.banned)} view(s) banned); usable coverage of ok regions "
                  f"{100 * first.usable_ok:.2f}% -> {100 * last.usable_ok:.2f}%", soft_wrap=True)
    return not rp.ok


def _table_and_fixtures(table: Optional[str], fixture: Optional[List[str]]):
    """--table and --fixture as the planner's Plane (or None) and Boxes."""
    from imgpipe.plan import Box, Plane  # late, as in plan_cmd

    tbl = None
    if table:
        v = _floats(table, 6, "--table")
        if math.hypot(*v[3:]) == 0:
            raise fail("--table: the normal nx,ny,nz must not be zero")
        tbl = Plane(v[:3], v[3:])
    boxes = []
    for fx in fixture or []:
        v = _floats(fx, 6, "--fixture")
        boxes.append(Box(tuple(map(min, v[:3], v[3:])), tuple(map(max, v[:3], v[3:]))))
    return tbl, boxes


def _check_part(toml_path: Path, geo, *, no_reach: bool, force: bool) -> None:
    """Refuse --part when its waypoints cannot be computed or would replace regions without --force."""
    if no_reach:
        raise fail(f"{toml_path}: --part writes waypoints, which need the reach check; leave out --no-reach")
    if not geo.gripper and geo.part_pose is None:
        raise fail(
            f"{toml_path}: --part needs the part pose in the robot frame (for TCP poses): pass --part-pose x,y,z,rx,ry,rz "
            "or set [part.pose] in part.toml or [part_pose] in cell.toml"
        )
    if toml_path.is_file() and not force:
        try:
            n_reg = len(tomllib.loads(toml_path.read_text(encoding="utf-8")).get("region", []))
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise fail(f"{toml_path}: cannot read ({e})") from None
        if n_reg:
            raise fail(f"{toml_path}: already has {n_reg} [[region]] table(s); pass --force to replace them")


def _print_plan(cp, geo) -> bool:
    """Print the plan ``cp`` (notes, views and bounds, coverage, reach, order, moves); True when it has a problem
    (verified coverage below the minimum, unreachable views or blocked moves)."""
    from imgpipe.plan.verify import verified_se  # late, as in plan_cmd

    res = cp.result
    for n in res.notes:
        console.print(f"[yellow]note:[/] {escape(n)}")
    if geo.gripper:
        console.print(f"mount part_in_gripper: the arm holds the part under the fixed camera at {list(geo.camera_pose[0])} mm "
                      f"(grip {list(geo.grip_offset[0])} mm)")
    elif res.reach is not None:
        console.print(f"part pose from {escape(geo.part_pose_from)}: {list(geo.part_pose[0])} mm, {list(geo.part_pose[1])} rad; "
                      f"tool {list(geo.tool)}")
    ratio = res.n_views / res.lower_bound if res.lower_bound else float("nan")
    lpb = res.views.lp_bound
    lp_txt = f", LP bound {lpb:.1f} ({res.n_views / lpb:.2f}x)" if lpb == lpb and lpb > 0 else ""
    console.print(
        f"[bold]{res.method}[/]: {res.n_views} views ({escape(res.views.selection or res.method)}), area bound {res.lower_bound:.1f} "
        f"({ratio:.2f}x){lp_txt}; coverage {100 * res.coverage:.2f}% of {int(res.inspectable.sum())} samples, "
        f"verified {100 * res.verified:.2f}% ± {100 * verified_se(res.verified, res.verified_samples):.2f} on {res.verified_samples} fresh samples; "
        f"plan {res.timings.get('sample_s', 0) + res.timings.get('plan_s', 0):.2f} s"
    )
    unseen = res.unseen_faces
    if len(unseen) or res.unseen_within_mm2:
        within = f" and about {res.unseen_within_mm2:.0f} mm^2 within other faces" if res.unseen_within_mm2 else ""
        console.print(
            f"not inspectable from this pose: {len(unseen)} face(s), {float(res.mesh.area_faces[unseen].sum()):.0f} mm^2{within} "
            "(no allowed view sees them; left out of the coverage, listed in --json)"
        )
    problem = res.verified < VERIFIED_MIN
    if geo.gripper and cp.reach_checked:
        console.print(f"grip poses: {len(cp.regions)} of {res.n_views} views reachable under the fixed camera, covering "
                      f"{100 * cp.coverage:.2f}% of the inspectable surface")
        problem |= cp.unreachable > 0
    if res.reach is not None:
        bad = res.unreachable()
        fixed = sum(r.fixed_by_roll for r in res.reach)
        console.print(f"reach: {res.n_views - len(bad)} of {res.n_views} views reachable ({fixed} after a roll about the optical axis)")
        for u in bad[:20]:
            console.print(f"  [red]unreachable[/] view {u['view']} at {escape(str(u['position']))} mm: {escape(str(u['reason']))}")
        if len(bad) > 20:
            console.print(f"  ... and {len(bad) - 20} more (see --json)")
        problem |= bool(bad)
    if res.order is not None:
        o = res.order
        unit = "rad" if o.metric == "joint" else "mm"
        console.print(
            f"order ({o.metric}, using {o.used}): TSP path {o.tsp_path:.1f} {unit}, cycle ~{o.tsp_cycle_s:.0f} s; "
            f"z-sort path {o.zsort_path:.1f} {unit}, cycle ~{o.zsort_cycle_s:.0f} s"
            + (f"; unordered ~{o.unordered_cycle_s:.0f} s" if math.isfinite(o.unordered_cycle_s) else "")
        )
        if o.route is not None and "gtsp" in o.route:
            g, b = o.route["gtsp"], o.route["before"]
            console.print(
                f"route home -> views -> home, IK branch and roll chosen with the order: {g['moves']} moves, "
                f"{g['wrist_flips']} wrist flips, cycle ~{g['cycle_s']:.0f} s (fixed branches: {b['wrist_flips']} flips, "
                f"~{b['cycle_s']:.0f} s; in the plan's own order ~{o.route['unordered']['cycle_s']:.0f} s)"
            )
    if res.moves is not None:
        via = [m for m in res.moves if m.via_home]
        blocked = [m for m in res.moves if m.blocked]
        console.print(
            f"moves: {len(res.moves)} joint moves (home -> views -> home) collision-checked; "
            f"{len(via)} rerouted through the home pose, {len(blocked)} blocked"
        )
        for m in blocked[:20]:
            a = "home" if m.a < 0 else f"view {m.a}"
            b = "home" if m.b < 0 else f"view {m.b}"
            console.print(f"  [red]blocked[/] move {a} -> {b}: {escape(str(m.reason))}")
        problem |= bool(blocked)
    return problem


def _print_masks(report, part: int) -> bool:
    """Say what the region masks are; True when a region's view shows no part (a set-up problem)."""
    if report is None:
        return False
    if report.note:
        console.print(f"[yellow]note:[/] {escape(report.note)}")
    else:
        console.print(f"masks: {len(report.images)} region(s) masked to the part in focus, {len(report.circles)} "
                      "filled by the part (the footprint circle)")
    for rid, share in sorted(report.empty.items()):
        console.print(f"  [red]no part[/] region {rid}: its view shows {100 * share:.1f}% of the part in focus; check the "
                      f"cell's poses ({escape('[camera_pose], [grip_offset], [part_pose]')}, tcp_offset) before calibrating part {part}",
                      soft_wrap=True)
    return bool(report.empty)


class _PlanCommand(typer.core.TyperCommand):
    """``imgpipe plan``, reading the old ``--json FILE.json`` (before --json printed to stdout) as ``--json-out``,
    with a deprecation warning."""

    def parse_args(self, ctx, args):
        args = list(args)
        for i, a in enumerate(args):
            if a == "--":
                break
            old = a[len("--json="):] if a.startswith("--json=") else (
                args[i + 1] if a == "--json" and i + 1 < len(args) and not args[i + 1].startswith("-") else None)
            if old is not None and old.lower().endswith(".json"):  # a mesh is never .json
                console.print(f"[yellow]warning:[/] --json {escape(old)} is deprecated: --json prints the plan on stdout; "
                              f"write it to a file with --json-out {escape(old)}", soft_wrap=True)
                args[i:i + (1 if a.startswith("--json=") else 2)] = ["--json-out", old]
                json_mode.wanted = "--json" in args
                break
        return super().parse_args(ctx, args)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("plan", cls=_PlanCommand)(plan_cmd)
