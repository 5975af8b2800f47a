"""CLI commands: capture, calibrate, waypoints (record, import, show, validate), masks preview, demo.

Exit codes: 0 ok; 1 the run found a problem (a fault stopped it, regions are
missing or quarantined, nobody confirmed a real robot's motion); 2 bad input.
"""

from __future__ import annotations

from contextlib import contextmanager

import sys
from pathlib import Path
from typing import Any, Callable, Iterator, List, Optional, Sequence

import typer
from rich.markup import escape
from rich.table import Table

from imgpipe.camera.base import CameraError
from imgpipe.capture.waypoints import format_ranges, regions_text  # noqa: F401  (format_ranges: main's rehearse command uses it here)
from imgpipe.cli._common import (
    EXIT_BAD_INPUT,
    EXIT_PROBLEM,
    PART_RANGE,
    WorkspaceOpt,
    announce,
    bad_input_exits,
    console,
    fail,
    print_json,
    workspace,
)
from imgpipe.config import load_workspace_part, load_workspace_cell
from imgpipe.dataset.records import ShotRecord

PartOpt = typer.Option(..., "--part", "-p", **PART_RANGE, help="Part number N (calibration/part_<N>/part.toml).", show_default=False)
YesOpt = typer.Option(False, "--yes", "-y", help="Do not ask before a real robot moves (you confirm the cell is clear).")
JsonOpt = typer.Option(False, "--json", help="Print the result as one JSON object on stdout.")


# --------------------------------------------------------------------------- rendering helpers


def _announce(cell: Any, dev: Any) -> None:
    from imgpipe.capture.devices import announcement  # loaded already: the devices are open

    for a in announcement(cell, dev):
        announce(a["kind"], a["backend"], a["detail"], simulated=a["simulated"])


def _plan_table(plan: Any) -> Table:
    m = plan.motion
    t = Table(title=f"{plan.kind} plan: part {plan.part.id}, run {plan.run}  "
                    f"(speed {m.speed_rad_s} rad/s, accel {m.accel_rad_s2} rad/s^2, settle {m.settle_s} s, "
                    f"arrival tolerance {m.joint_tol_rad} rad)")
    for c in ("region", "file", "q1..q6 (deg)", "TCP x, y, z (mm)"):
        t.add_column(c)
    for row in plan.rows():
        t.add_row(str(row["region"]), row["file"], " ".join(f"{v:7.2f}" for v in row["joints_deg"]),
                  "-" if row["tcp_mm"] is None else " ".join(f"{v:7.1f}" for v in row["tcp_mm"]))
    return t


def _confirm(plan: Any) -> bool:
    """Show the plan and ask; a non-interactive stdin never confirms."""
    console.print(_plan_table(plan))
    console.print(f"[bold]{len(plan.steps)} moves of a REAL robot.[/] Make sure the cell is clear.")
    if not sys.stdin.isatty():
        console.print("[bold red]not confirmed:[/] stdin is not a terminal; pass --yes to move without asking")
        return False
    return typer.confirm("Move the robot?", default=False, err=True)


def _turn(plan: Any, setup: int, previous: Any, pose: Any) -> bool:
    """Between fixture set-ups: ask the operator to turn and fix the part; a non-interactive stdin never confirms."""
    console.print(f"[bold]set-up {setup}[/] (after {previous}): turn the part and fix it at {list(pose.position_mm)} mm, "
                  f"rotation {list(pose.rotvec_rad)} rad ([[part.setup]] {setup} of part {plan.part.id})", soft_wrap=True)
    if not sys.stdin.isatty():
        console.print("[bold red]not confirmed:[/] stdin is not a terminal; pass --yes to go on without asking")
        return False
    return typer.confirm("Is the part turned and fixed?", default=False, err=True)


def _progress(ev: Any) -> None:
    """Render one capture engine event (:mod:`imgpipe.capture.events`) as a line."""
    e = ev.name
    if e == "start":
        done = f" ({len(ev.done)} regions already done)" if ev.done else ""
        what = "calibration" if ev.kind == "calibrate" else "capture run"
        console.print(f"{what} {ev.run}: {ev.steps} shots via {ev.via}{done}")
    elif e == "shot":
        att = f" (attempt {ev.attempt})" if ev.attempt > 1 else ""
        console.print(f"  region {ev.region:>2}{att}: {ev.file}  [dim]runner overhead {ev.overhead_ms:.1f} ms[/]")
    elif e == "verdict":
        style = {"ok": "green", "flagged": "yellow"}.get(ev.status, "red")
        why = f": {escape(str(ev.reason))}" if ev.reason and ev.status != "ok" else ""
        console.print(f"  region {ev.region:>2}: [{style}]{ev.status}[/]{why}", soft_wrap=True)
    elif e == "reshoot":
        console.print(f"  [yellow]reshoot[/] region {ev.region} (attempt {ev.attempt})")
    elif e == "fault":
        console.print(f"[bold red]fault[/] at region {ev.region}: {ev.kind}: {escape(ev.message)}", soft_wrap=True)
    elif e == "warning":
        console.print(f"[yellow]warning:[/] {escape(ev.message)}", soft_wrap=True)


class _RunProgress:
    """A progress bar of a capture or calibration run (shots done of planned, elapsed, ETA), above
    the event lines. Subscribe it to the engine; use it as a context manager so the bar always ends."""

    def __init__(self, *, out: Any = None, get_time: Optional[Callable[[], float]] = None):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        kw = {"get_time": get_time} if get_time is not None else {}
        self.progress = Progress(
            TextColumn("{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
            TextColumn("elapsed"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=out or console, **kw,
        )
        self.task: Any = None

    def __enter__(self) -> "_RunProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.stop()

    def __call__(self, ev: Any) -> None:
        p = self.progress
        if ev.name == "start":
            what = "calibration" if ev.kind == "calibrate" else "capture"
            self.task = p.add_task(what, total=ev.steps)
            p.start()
        elif self.task is None:
            return
        elif ev.name == "shot":
            p.advance(self.task)
        elif ev.name == "reshoot":
            p.update(self.task, total=p.tasks[0].total + 1)
        elif ev.name == "end":
            p.stop()


def stop_text(fault: dict) -> str:
    """How a run ended early, for "capture <this>": "interrupted", or "stopped on a fault (camera_timeout)"
    (the kind is a code, not a word to follow "stopped by"; the fault's own line above says what happened)."""
    kind = fault.get("kind", "")
    return "interrupted" if kind == "interrupted" else f"stopped on a fault ({kind})"


def _report_run(res: Any, what: str, resume_cmd: str) -> int:
    if res.fault:
        console.print(f"[bold red]{what} {escape(stop_text(res.fault))}[/]; every shot taken is kept in {escape(str(res.run_dir))}",
                      soft_wrap=True)
    if res.missing:
        console.print(f"missing {regions_text(res.missing)}; after fixing the cause, run: [bold]{resume_cmd}[/]")
    if res.quarantined:
        console.print(f"[red]quarantined[/] after every reshoot: {regions_text(res.quarantined)}")
    return 0 if res.ok else EXIT_PROBLEM


def _summary_table(records: list[ShotRecord], title: str) -> Table:
    """The processed shots of a capture; their problems are printed as whole lines above it."""
    t = Table(title=title)
    for c in ("region", "status", "model", "inliers", "rmse px", "shift px", "rot deg"):
        t.add_column(c, overflow="fold")
    for r in records:
        style = {"ok": "green", "flagged": "yellow"}.get(r.status.value, "red")
        row = r.to_row()  # the manifest's own formatting of each number
        shift = f"{r.number('shift_x_px'):.1f}, {r.number('shift_y_px'):.1f}" if row["shift_x_px"] else ""
        t.add_row(str(r.region or ""), f"[{style}]{r.status.value}[/]", row["model"], row["inliers"], row["rmse_px"],
                  shift, row["rotation_deg"])
    return t


def _print_problems(records: list[ShotRecord], warnings: Sequence[str] = ()) -> None:
    for w in warnings:  # the run's, once each (an unreadable truth sidecar)
        console.print(f"[yellow]warning:[/] {escape(w)}", soft_wrap=True)
    for r in records:
        if r.reason and r.status.value not in ("ok", "skipped"):
            console.print(f"{r.status.value} region {r.region}: {escape(r.reason)}", soft_wrap=True)


# --------------------------------------------------------------------------- commands


@contextmanager
def _device_errors() -> Iterator[None]:
    """A refused confirmation or a device fault ends the command with exit 1 and one line."""
    from imgpipe.capture.engine import NotConfirmed
    from imgpipe.robot.base import RobotFault

    try:
        yield
    except NotConfirmed as e:
        raise fail(str(e), EXIT_PROBLEM) from None
    except RobotFault as e:
        raise fail(f"robot: {e}", EXIT_PROBLEM) from None
    except CameraError as e:
        raise fail(f"camera ({e.code}): {e}", EXIT_PROBLEM) from None


def capture_cmd(
    part: int = PartOpt,
    run: Optional[str] = typer.Option(None, "--run", help="Run name. Default: UTC time, e.g. 20261213T184501Z (sorts by time)."),
    resume: Optional[str] = typer.Option(None, "--resume", help="Shoot only the regions a previous run (or 'latest') is missing."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan; move nothing, shoot nothing."),
    yes: bool = YesOpt,
    process: bool = typer.Option(False, "--process", help="Process each shot as it arrives (background worker) into dataset/part_<N>/<run>/."),
    reshoot: Optional[int] = typer.Option(None, "--reshoot", min=0, show_default=False, help="With --process: re-take a region whose shot registration quarantined, up to K times (default 1; 0 = never). Needs --process: refused without it (exit 2)."),
    inspect: bool = typer.Option(False, "--inspect", help="With --process: score each ok output for defects as it comes, with the models of models/part_<N>/ (imgpipe inspect train): region_<kk>.anomaly.png and inspect.csv beside manifest.csv. Needs --process."),
    daemon: Optional[bool] = typer.Option(None, "--daemon/--no-daemon", help="Shoot through the capture daemon. Default: when one is running."),
    as_json: bool = JsonOpt,
    ws_path: Optional[Path] = WorkspaceOpt,
) -> None:
    """Replay part N's waypoints: move, settle, check arrival, shoot, record; one shot per region."""
    from imgpipe.capture import engine as capture_engine
    from imgpipe.capture.live import capture_live
    from imgpipe.inspect import live as live_inspect

    if reshoot is not None and not process:
        raise fail("--reshoot acts on the registration verdicts of --process: add --process, or drop --reshoot")
    if inspect and not process:
        raise fail("--inspect scores the outputs of --process: add --process, or drop --inspect")
    ws = workspace(ws_path)
    with bad_input_exits():
        cell = load_workspace_cell(ws)
        plan = capture_engine.plan_capture(ws, part, cell=cell, run=run, resume=resume)
        if inspect:
            live_inspect.check_models(ws, part, sorted({s.region for s in plan.steps}))
        if dry_run:
            console.print(_plan_table(plan))
            console.print(f"dry run: nothing moved. Robot backend {cell.robot!r}, camera {cell.camera!r}; "
                          f"{len(plan.steps)} shots into {plan.run_dir}")
            if as_json:
                print_json(plan.to_dict())
            return
        if not plan.steps:
            console.print(f"run {plan.run}: every region already has a kept shot; nothing to do")
            if as_json:
                print_json({**plan.to_dict(), "nothing_to_do": True})
            return
        with _device_errors(), _RunProgress() as bar:
            done = capture_live(ws, plan, cell=cell, use_daemon=daemon, on_open=lambda d: _announce(cell, d),
                                options=capture_engine.RunOptions(yes=yes, confirm=_confirm, turn=_turn),
                                subscribers=(_progress, bar), process=process, reshoot=1 if reshoot is None else reshoot,
                                inspect=inspect, notify=lambda text: console.print(f"  inspect {escape(text)}"))
    live, scoring, res = done.live, done.scoring, done.result
    if live is not None and live.processed is not None:
        _print_problems(live.processed.records, live.processed.warnings)
        console.print(_summary_table(live.processed.records, f"dataset {live.processed.out_dir}"))
    if scoring is not None and scoring.scores is not None:
        counts = scoring.scores.counts()
        console.print("inspect: " + ", ".join(f"{n} {v}" for v, n in sorted(counts.items()))
                      + f" -> {escape(str(scoring.scores.path))}", soft_wrap=True)
    console.print(f"capture run: {plan.run_dir}  (latest -> {plan.run})")
    code = _report_run(res, "capture", f"imgpipe capture --part {part} --resume {plan.run}")
    if as_json:
        out = res.to_dict()
        if scoring is not None:
            out["inspect"] = {"path": str(scoring.scores.path) if scoring.scores else None, "problem": scoring.problem,
                              "counts": scoring.scores.counts() if scoring.scores else {}}
        print_json(out)
    raise typer.Exit(code)


def calibrate_cmd(
    part: int = PartOpt,
    only_missing: bool = typer.Option(False, "--only-missing", help="Shoot only regions without a calibration image."),
    region: Optional[List[int]] = typer.Option(None, "--region", "-r", help="Only this region (repeatable)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan; move nothing."),
    yes: bool = YesOpt,
    as_json: bool = JsonOpt,
    ws_path: Optional[Path] = WorkspaceOpt,
) -> None:
    """Shoot the calibration images of part N into calibration/part_<N>/ (previous images go to backup-<time>/)."""
    from imgpipe.capture import calibrate as calibration
    from imgpipe.capture.devices import daemon_client, devices

    ws = workspace(ws_path)
    with bad_input_exits():
        cell = load_workspace_cell(ws)
        plan = calibration.plan_calibration(ws, part, cell=cell, only_missing=only_missing, regions=region)
        if plan is None:
            console.print(f"part {part}: every calibration image exists; nothing to do")
            if as_json:
                print_json({"part": part, "nothing_to_do": True, "installed": [], "backup_dir": None, "fault": None,
                            "missing": [], "refused": {}})
            return
        if dry_run:
            console.print(_plan_table(plan))
            console.print("dry run: nothing moved")
            if as_json:
                print_json(plan.to_dict())
            return
        if cell.camera != "sim" and daemon_client(cell, ws) is not None:
            raise fail("the capture daemon holds the camera, and calibration shoots in this process: "
                       "stop the daemon, run 'imgpipe calibrate' again, then restart the daemon", EXIT_PROBLEM)
        with _device_errors():
            with devices(cell, ws, use_daemon=False, on_open=lambda d: _announce(cell, d)) as dev, _RunProgress() as bar:
                def show(ev: Any) -> None:
                    _progress(ev)
                    bar(ev)

                res = calibration.run_calibration(ws, part, robot=dev.robot, camera=dev.camera, cell=cell, plan=plan,
                                          progress=show, confirm=_confirm, yes=yes, turn=_turn)
    code = 0
    if res.run is not None and res.fault:
        code = _report_run(res.run, "calibration", f"imgpipe calibrate --part {part}")
        console.print(f"the images shot so far wait in {plan.run_dir}; the existing calibration set is untouched")
    else:
        console.print(f"installed {len(res.installed)} calibration images in {ws.part_dir(part)}")
        if res.backup_dir:
            console.print(f"previous images ({len(res.backed_up)} files) kept in {res.backup_dir}")
        for rid, (path, why) in sorted(res.refused.items()):
            console.print(f"[red]refused[/] region {rid}: {escape(str(path))}: {escape(why)}; check the region's waypoint "
                          f"and the cell's poses, then run imgpipe calibrate --part {part} --only-missing", soft_wrap=True)
        if res.refused:
            code = EXIT_BAD_INPUT
    if as_json:
        print_json({"part": part, "nothing_to_do": False, "installed": res.installed, "backup_dir": str(res.backup_dir) if res.backup_dir else None,
                    "fault": res.fault, "missing": res.missing,
                    "refused": {str(k): {"file": str(p), "reason": w} for k, (p, w) in sorted(res.refused.items())}})
    raise typer.Exit(code)


wp_app = typer.Typer(help="Waypoints: one joint configuration (rad) and TCP pose per region, in part.toml.", no_args_is_help=True)
masks_app = typer.Typer(help="Region masks.", no_args_is_help=True)


@wp_app.command("record")
def wp_record(part: int = PartOpt, ws_path: Optional[Path] = WorkspaceOpt) -> None:
    """Freedrive the arm to each region: Enter stores the pose as the next region's waypoint, u undoes, q finishes."""
    from imgpipe.capture import waypoints as waypoints
    from imgpipe.robot import make_robot
    from imgpipe.robot.base import RobotFault

    ws = workspace(ws_path)
    with bad_input_exits():
        cell = load_workspace_cell(ws)
        p = load_workspace_part(ws, part)
        try:
            robot = make_robot(cell)
        except RobotFault as e:
            raise fail(f"robot: {e}", EXIT_PROBLEM) from None
        announce("robot", robot.backend, robot.describe(), simulated=not robot.is_real)
        try:
            got = waypoints.record(p, robot, read=lambda prompt: typer.prompt(prompt, default="", show_default=False, err=True),
                            say=lambda s: console.print(escape(s), soft_wrap=True))
        except RobotFault as e:
            raise fail(f"robot: {e}", EXIT_PROBLEM) from None
        finally:
            robot.close()
    console.print(f"{len(got)} waypoints written to {p.source}" if got else "nothing recorded; part.toml unchanged")


@wp_app.command("import")
def wp_import(
    script: Path = typer.Argument(..., help="URScript program exported from the pendant (.script)."),
    part: int = PartOpt,
    ws_path: Optional[Path] = WorkspaceOpt,
) -> None:
    """Read a pendant-exported URScript program's movej/movel targets as part N's waypoints (one per region, in order)."""
    from imgpipe.capture import waypoints as waypoints

    ws = workspace(ws_path)
    with bad_input_exits():
        p = load_workspace_part(ws, part)
        got = waypoints.import_urscript(script, p)
    console.print(f"{len(got)} waypoints from {script} written to {p.source}")


@wp_app.command("show")
def wp_show(part: int = PartOpt, as_json: bool = JsonOpt, ws_path: Optional[Path] = WorkspaceOpt) -> None:
    """Print part N's waypoints: joint angles (deg), TCP position (mm) and rotation vector (rad)."""
    from imgpipe.capture import waypoints as waypoints

    ws = workspace(ws_path)
    with bad_input_exits():
        p = load_workspace_part(ws, part)
        rows = waypoints.table_rows(p)
    if as_json:
        print_json(rows)
        return
    t = Table(title=f"waypoints of part {part} ({p.source})")
    for c in ("region", "q1..q6 (deg)", "TCP x, y, z (mm)", "rx, ry, rz (rad)", "status"):
        t.add_column(c)
    for r in rows:
        t.add_row(str(r["region"]), "-" if r["joints_deg"] is None else " ".join(f"{v:7.2f}" for v in r["joints_deg"]),
                  "-" if r["tcp_mm"] is None else " ".join(f"{v:7.1f}" for v in r["tcp_mm"]),
                  "-" if r["rotvec_rad"] is None else " ".join(f"{v:7.4f}" for v in r["rotvec_rad"]),
                  r["status"] if r["status"].startswith("ok") else f"[red]{escape(r['status'])}[/]")
    console.print(t)


@wp_app.command("validate")
def wp_validate(part: int = PartOpt, ws_path: Optional[Path] = WorkspaceOpt) -> None:
    """Check part N's waypoints: one per region, within the UR5e joint limits. Exit 2 when not."""
    from imgpipe.capture import waypoints as waypoints

    ws = workspace(ws_path)
    with bad_input_exits():
        p = load_workspace_part(ws, part)
    probs = waypoints.problems(p)
    for s in probs:
        console.print(f"[red]{escape(str(p.source))}:[/] {escape(s)}", soft_wrap=True)
    if probs:
        raise typer.Exit(2)
    console.print(f"{len(p.regions)} waypoints ok ({p.source})")


@masks_app.command("preview")
def masks_preview(
    part: int = PartOpt,
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder. Default: masks/part_<N>/preview/."),
    ws_path: Optional[Path] = WorkspaceOpt,
) -> None:
    """Write each calibration image with its mask outlined (green; bounding box yellow), to check masks by eye."""
    from imgpipe import preview

    ws = workspace(ws_path)
    with bad_input_exits():
        rows = preview.preview_masks(ws, part, out=out)
    bad = [r for r in rows if r.problem]
    for r in bad:
        console.print(f"[red]region {r.region}:[/] {escape(r.problem)}", soft_wrap=True)
    good = [r for r in rows if r.output]
    if good:
        console.print(f"{len(good)} previews in {good[0].output.parent}")
    raise typer.Exit(EXIT_PROBLEM if bad else 0)


#: The shipped demo workspace's part 1 (the repository's calibration/part_1/part.toml), whose regions demo --help counts.
DEMO_PART_TOML = Path(__file__).resolve().parents[2] / "calibration" / "part_1" / "part.toml"


def demo_regions_text(path: Path = DEMO_PART_TOML) -> str:
    """"15 regions planned from its mesh", counted in the demo's part.toml (the plan decides the number, so
    the help never repeats one); without that file (an installed package) no number."""
    import tomllib

    try:
        with open(path, "rb") as f:
            regions = tomllib.load(f).get("region", [])
    except (OSError, ValueError):
        return "regions planned from its mesh"
    n = len(regions) if isinstance(regions, list) else 0
    return f"{n} region{'' if n == 1 else 's'} planned from its mesh" if n else "regions planned from its mesh"


def demo_cmd(
    part: int = typer.Option(1, "--part", "-p", help=f"1: the manual cell on the digital twin (the vane in the gripper under a fixed camera, {demo_regions_text()}). 2: the CAD cell on the digital twin (camera on the arm, views planned from the vane's mesh; its own workspace in ./cad/)."),
    yes: bool = YesOpt,
    runs: int = typer.Option(1, "--runs", min=1, max=100, help="Capture this many runs, each a new part on a new visit, and report the median and worst of their figures."),
    as_json: bool = JsonOpt,
    ws_path: Optional[Path] = WorkspaceOpt,
) -> None:
    """The main job on the demo cell: calibrate where needed, capture part 1 with processing, summarise.

    Run it in the repository root (the shipped demo workspace), or point --workspace at an
    empty folder to have the demo workspace written there first.
    """
    from imgpipe import demo
    from imgpipe.dataset.summary import distribution, true_error_summary

    ws = workspace(ws_path)
    if part == 2:
        return _demo_cad(ws, yes, as_json, runs)
    if part != 1:
        raise fail(f"--part {part}: expected 1 (the manual cell) or 2 (the CAD cell)")
    with bad_input_exits(), _device_errors():
        res = demo.run_demo(ws, progress=_progress, confirm=_confirm, yes=yes, on_open=lambda cell, d: _announce(cell, d),
                            runs=runs)
    if res.created:
        console.print(f"wrote the demo workspace into {ws.root}")
    cal = res.calibration
    run = res.capture
    if res.processed is not None:
        _print_problems(res.processed.records, res.processed.warnings)
        console.print(_summary_table(res.processed.records, f"dataset {res.processed.out_dir}"))
    t = Table(title="imgpipe demo: where everything is", show_header=False)
    t.add_column("what")
    t.add_column("where", overflow="fold")
    t.add_row("workspace", str(ws.root))
    t.add_row("calibration images", f"{ws.part_dir(1)}  ({'shot ' + str(len(cal.installed)) + ' now' if cal else 'already there'})")
    if cal and cal.backup_dir:
        t.add_row("previous calibration", str(cal.backup_dir))
    if run is not None:
        t.add_row("capture run", f"{run.run_dir}  (capture/part_1/latest)")
        t.add_row("journal, manifest", "journal.jsonl, manifest.json in the capture run")
    if res.dataset_dir:
        t.add_row("dataset", f"{res.dataset_dir}  (manifest.csv, region_kk.png)")
        if (res.dataset_dir / "report.html").exists():
            t.add_row("report", str(res.dataset_dir / "report.html"))
    t.add_row("result", ", ".join(f"{n} {k}" for k, n in sorted(res.counts.items())) or "-")
    if res.gt_error_px:
        errs = list(res.gt_error_px.values())
        t.add_row("registration vs sim ground truth",
                  f"mean corner error {sum(errs) / len(errs):.2f} px, worst {max(errs):.2f} px over {len(errs)} regions")
    te = true_error_summary(res.true_error_px)
    if te["regions"]:
        t.add_row("true registration error", f"mean {te['mean']} px, p95 median {te['p95_median']} / worst "
                                             f"{te['p95_worst']} px over {te['regions']} regions (vs the twin's truth)")
    if res.scene == "mesh":
        t.add_row("usable coverage", escape(_usable_text(res.usable)))
    dist = distribution(res.runs) if len(res.runs) > 1 else None
    if dist is not None:
        _distribution_rows(t, dist)
    t.add_row("time", ", ".join(f"{k} {v:.1f} s" for k, v in res.seconds.items()))
    console.print(t)
    code = 0
    if cal is not None and cal.fault:
        code = _report_run(cal.run, "calibration", "imgpipe demo")
    if run is None or not run.ok:
        code = EXIT_PROBLEM
        if run is not None:
            _report_run(run, "capture", f"imgpipe capture --part 1 --resume {run.plan.run} --process")
    if as_json:
        print_json({
            "workspace": str(ws.root),
            "capture": run.to_dict() if run else None,
            "dataset": str(res.dataset_dir) if res.dataset_dir else None,
            "counts": res.counts,
            "gt_error_px": {str(k): round(v, 3) for k, v in res.gt_error_px.items()},
            "true_error_px": {str(k): [round(v[0], 3), round(v[1], 3)] for k, v in sorted(res.true_error_px.items())},
            "seconds": {k: round(v, 2) for k, v in res.seconds.items()},
            "usable_coverage": res.usable.to_dict() if res.scene == "mesh" else None,
            "runs": res.runs,
            "distribution": dist,
        })
    raise typer.Exit(code)


def _usable_text(u: Any) -> str:
    """The demo table's usable coverage (:class:`imgpipe.dataset.usable_coverage.UsableCoverage`): measured on the
    last run's truth and predicted by part.toml, of the selected surface; the reason when not measured."""
    if u.fraction is None:
        return f"- ({u.reason})"
    pred = "" if u.predicted is None else f", predicted {100 * u.predicted:.1f}%"
    return f"measured {100 * u.fraction:.1f}%{pred} of the selected surface ({u.samples} samples)"


def _distribution_rows(t: Table, dist: dict) -> None:
    """The median and worst over the runs, as rows of the demo's summary table."""
    y, m, w = dist["first_shot_yield"], dist["true_error_mean_px"], dist["true_error_p95_worst_px"]
    if y:
        t.add_row(f"over {dist['runs']} runs (new parts)", f"first-shot yield median {100 * y['median']:.0f}%, worst "
                                                          f"{100 * y['worst']:.0f}%")
    u = dist.get("usable_coverage")
    if u:
        t.add_row("usable coverage, runs", f"measured median {100 * u['median']:.1f}%, worst {100 * u['worst']:.1f}%")
    if m and w:
        t.add_row("true error over the runs", f"mean median {m['median']} / worst {m['worst']} px; worst p95 median "
                                             f"{w['median']} / worst {w['worst']} px")
    g = dist.get("gates")
    if g:
        t.add_row("gates: passed / refused",
                  "shots at " + "; ".join(f"true {name} px {c['passed']} / {c['refused']}" for name, c in g.items()))
    ins = dist.get("inspection")
    if ins:
        def fig(key: str, label: str, pct: bool = False) -> str:
            v = ins.get(key)
            if not v:
                return f"{label} -"
            f = (lambda x: f"{100 * x:.0f}%") if pct else (lambda x: f"{x:.3f}")
            return f"{label} {f(v['median'])} / {f(v['worst'])}"

        figs = (fig("image_auroc", "image AUROC"), fig("pixel_auroc", "pixel AUROC"), fig("aupro_30", "AUPRO"),
                fig("detection_rate", "found", pct=True), fig("false_alarms_per_image", "false alarms/image"))
        t.add_row(f"defect check, {ins['runs']} runs", "median / worst: " + "; ".join(figs))


def _demo_cad(ws: Any, yes: bool, as_json: bool, runs: int = 1) -> None:
    from imgpipe import demo  # the twin: needs the [sim] and [plan] extras
    from imgpipe.workspace import Workspace

    with bad_input_exits(), _device_errors():
        res = demo.run_cad_demo(Workspace(ws.root / demo.CAD_DIR), progress=_progress, confirm=_confirm, yes=yes,
                                on_open=lambda cell, d: _announce(cell, d), runs=runs)
    s = _cad_summary(res)
    if res.processed is not None:
        _print_problems(res.processed.records, res.processed.warnings)
        console.print(_summary_table(res.processed.records, f"dataset {res.processed.out_dir}"))
    t = Table(title="imgpipe demo --part 2: the CAD cell", show_header=False)
    t.add_column("what")
    t.add_column("value", overflow="fold")
    te = s["true_error_px"]
    cov = "-" if s["coverage"] is None else f"{s['coverage']:.1%} of the inspectable surface"
    for k, v in (("workspace", s["workspace"]), ("views", f"{s['views']} ({cov})"),
                 ("result", ", ".join(f"{n} {k}" for k, n in sorted(s["counts"].items())) or "-"),
                 ("true registration error", f"mean {te['mean']} px, p95 median {te['p95_median']} / worst {te['p95_worst']} px "
                                             f"over {te['regions']} regions" if te["regions"] else "-"),
                 ("defects in ok outputs", f"{s['defects_in_ok_outputs']} of {s['defects_seen']} seen"),
                 ("usable coverage", _usable_text(res.usable)),
                 ("dataset", s["dataset"] or "-"),
                 ("time", ", ".join(f"{k} {v:.1f} s" for k, v in s["seconds"].items()) + f"; CPU {s['cpu_seconds']:.1f} s (this process)")):
        t.add_row(k, escape(str(v)))
    if s["distribution"] is not None:
        _distribution_rows(t, s["distribution"])
    console.print(t)
    if as_json:
        print_json(s)
    run = res.capture
    raise typer.Exit(0 if run is not None and run.ok else EXIT_PROBLEM)


def _cad_summary(res: Any) -> dict[str, Any]:
    """The CAD demo's numbers as plain values (what ``imgpipe demo --part 2`` prints, and ``--json``)."""
    from imgpipe.dataset.summary import distribution, true_error_summary

    return {
        "workspace": str(res.workspace),
        "views": res.views,
        "coverage": None if res.coverage != res.coverage else round(res.coverage, 4),
        "counts": dict(res.counts),
        "dataset": str(res.dataset_dir) if res.dataset_dir else None,
        "true_error_px": true_error_summary(res.true_error_px),
        "defects_in_ok_outputs": res.defects_ok,
        "defects_seen": res.defects_seen,
        "usable_coverage": res.usable.to_dict(),
        "seconds": {k: round(v, 1) for k, v in res.seconds.items()},
        "cpu_seconds": round(res.cpu_seconds, 1),
        "runs": list(res.runs),
        "distribution": distribution(res.runs) if len(res.runs) > 1 else None,
    }


def rehearse_cmd(
    part: int = PartOpt,
    runs: int = typer.Option(2, "--runs", min=1, max=50, help="Rehearsal captures, each a new visit of a new part."),
    seed: int = typer.Option(0, "--seed", min=0, help="The twin's seed."),
    as_json: bool = JsonOpt,
    ws_path: Optional[Path] = WorkspaceOpt,
) -> None:
    """Rehearse part N's capture on the digital twin before the robot moves: calibrate and capture
    in a scratch workspace (.imgpipe-cache/rehearsal/part_N/) with the twin's robot and camera, and
    predict each region's status (kept in rehearsal.json beside part.toml, which the workbench shows).
    Exit 0 every region ok, 1 some region predicted to fail, 2 bad input."""
    from imgpipe.capture.rehearsal import rehearse

    ws = workspace(ws_path)
    with bad_input_exits():
        announce("camera", "sim", "the twin renders the part's mesh (rehearsal: the cell's own devices are not used)",
                 simulated=True)
        res = rehearse(ws, part, runs=runs, seed=seed)
    if as_json:
        print_json(res.to_dict())
    else:
        t = Table(title=f"rehearsal of part {part} on the twin ({len(res.runs)} run(s))")
        for col in ("region", "predicted", "per run", "true p95 px", "reason"):
            t.add_column(col)
        for k in sorted(res.regions):
            fc = res.regions[k]
            p95 = ", ".join("-" if v is None else f"{v:.2f}" for v in fc.true_p95_px)
            colour = "green" if fc.status == "ok" else "red"
            t.add_row(str(k), f"[{colour}]{fc.status}[/]", ", ".join(fc.statuses), p95, escape(fc.reason))
        console.print(t)
        if res.calibration_problem:
            console.print(f"[red]calibration:[/] {escape(res.calibration_problem)}", soft_wrap=True)
        bad = sorted(k for k, fc in res.regions.items() if fc.status != "ok")
        console.print(f"first-shot yield {100 * res.yield_first_shot:.0f}%; "
                      + (f"predicted to fail: region{'s' if len(bad) > 1 else ''} {format_ranges(bad)}" if bad
                         else "every region predicted ok"))
    raise typer.Exit(0 if res.ok else EXIT_PROBLEM)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("capture")(capture_cmd)
    app.command("rehearse")(rehearse_cmd)
    app.command("calibrate")(calibrate_cmd)
    app.command("demo")(demo_cmd)
    app.add_typer(wp_app, name="waypoints")
    app.add_typer(masks_app, name="masks")
