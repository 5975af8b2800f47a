"""The calibration run: the same replay on the calibration part, writing ``calibration/part_<N>/``.

Shots go into a staging folder ``calibration/part_<N>/.incoming-<time>/``
first (with its own journal, so an interrupted calibration resumes there).
Only when every planned region has an image is the set installed, less the images that show
no part (black or featureless: :func:`imgpipe.core.qa.no_part_reason`), which are refused and
kept with the run's record; existing
calibration images that would be replaced move to a dated backup folder
``calibration/part_<N>/backup-<time>/`` (never silently overwritten), the new
ones move in, part.toml's ``calibration`` names are updated, and the
staging journal is kept as ``calibration/part_<N>/runs/<time>/``.

The sim camera renders the nominal (calibration) view for these shots: the
calibration image defines the region's frame, the production shots' pose
errors are measured against it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from imgpipe.camera import check_scene, make_camera
from imgpipe.capture import waypoints
from imgpipe.capture.engine import CaptureEngine, CaptureResult, Plan, RunOptions, Step, by_setup, default_run_name
from imgpipe.capture.events import Event
from imgpipe.capture.journal import Journal, region_states, select_shots, write_pose_record
from imgpipe.capture.shots import ShotService
from imgpipe.config import Cell, ConfigError, check_planned_for, edit_toml, load_workspace_cell, load_workspace_part
from imgpipe.core.qa import no_part_reason
from imgpipe.imageio import ImageError, read_image
from imgpipe.workspace import Workspace, attempt_stem, check_run_name, pose_record_path

__all__ = ["CalibrationResult", "plan_calibration", "run_calibration", "missing_calibration", "install"]

_STAGING = ".incoming-"


@dataclass
class CalibrationResult:
    part: int
    run: Optional[CaptureResult] = None
    #: Regions whose calibration image was (re)written.
    installed: list[int] = field(default_factory=list)
    backup_dir: Optional[Path] = None
    #: Files moved into the backup folder.
    backed_up: list[str] = field(default_factory=list)
    #: Nothing to do (every calibration image exists, ``only_missing``).
    skipped: bool = False
    #: Regions whose image was refused, not installed: region -> (the image, kept with the run's record; why).
    refused: dict[int, tuple[Path, str]] = field(default_factory=dict)

    @property
    def fault(self) -> Optional[dict]:
        return self.run.fault if self.run is not None else None

    @property
    def missing(self) -> list[int]:
        return self.run.missing if self.run is not None else []


def missing_calibration(ws: Workspace, part_id: int) -> list[int]:
    """Regions whose calibration image file does not exist."""
    part = load_workspace_part(ws, part_id)
    return [r.id for r in part.regions if not part.calibration_target(r.id).is_file()]


def _staging_dirs(ws: Workspace, part_id: int) -> list[Path]:
    d = ws.part_dir(part_id)
    return sorted(p for p in d.glob(f"{_STAGING}*") if p.is_dir()) if d.is_dir() else []


def plan_calibration(
    ws: Workspace,
    part_id: int,
    *,
    cell: Optional[Cell] = None,
    only_missing: bool = False,
    regions: Optional[Sequence[int]] = None,
    run: Optional[str] = None,
) -> Optional[Plan]:
    """Plan a calibration run; None when there is nothing to do.

    An unfinished calibration (a staging folder) is resumed: its regions already
    shot are not shot again. ``run``: the new run's name (default the time, UTC); the twin draws a
    visit from it, so a fixed name and the same seeds give the same calibration images.
    """
    cell = cell or load_workspace_cell(ws)
    part = load_workspace_part(ws, part_id)
    waypoints.check(part)
    check_planned_for(part, cell)
    check_scene(cell, part)  # a twin without the part's mesh fails here, before a staging folder exists
    wanted = [r.id for r in part.regions]
    if regions is not None:
        unknown = sorted(set(regions) - set(wanted))
        if unknown:
            raise ConfigError(f"{part.source}: region {unknown[0]} is not defined")
        wanted = [i for i in wanted if i in set(regions)]
    if only_missing:
        wanted = [i for i in wanted if not part.calibration_target(i).is_file()]
    staging = _staging_dirs(ws, part_id)
    if staging:
        run_dir = staging[-1]
        state = region_states(Journal(run_dir).read())
        resume = True
    else:
        if not wanted:
            return None
        run_dir = ws.part_dir(part_id) / f"{_STAGING}{default_run_name() if run is None else check_run_name(run)}"
        state, resume = {}, False
    steps, done = [], []
    for i in wanted:
        st = state.get(i)
        if st and st.kept:
            done.append(i)
            continue
        r = part.region(i)
        attempt = (st.attempts if st else 0) + 1
        stem = attempt_stem(part.calibration_target(i).stem, attempt)
        steps.append(Step(i, tuple(r.waypoint), r.tcp_pose, stem, attempt, r.setup))
    steps = by_setup(steps)
    if resume:
        # Whatever was shot into the staging folder before also gets installed.
        done = sorted(set(done) | {i for i, s in state.items() if s.kept})
    return Plan(part=part, run=run_dir.name.removeprefix(_STAGING), run_dir=run_dir, steps=steps,
                motion=cell.motion, kind="calibrate", done=done, resume=resume)


def run_calibration(
    ws: Workspace,
    part_id: int,
    *,
    robot: Any,
    camera: Any = None,
    daemon: Any = None,
    cell: Optional[Cell] = None,
    only_missing: bool = False,
    regions: Optional[Sequence[int]] = None,
    progress: Optional[Callable[[Event], None]] = None,
    confirm: Optional[Callable[[Plan], bool]] = None,
    yes: bool = False,
    plan: Optional[Plan] = None,
    turn: Optional[Callable[..., bool]] = None,
    run: Optional[str] = None,
) -> Optional[CalibrationResult]:
    """Shoot the calibration images of part ``part_id`` and install them.

    Returns None when ``only_missing`` and every calibration image exists.
    On a fault the staging folder stays; the next call resumes it. ``turn``: asked between fixture
    set-ups (:class:`imgpipe.capture.engine.RunOptions`). ``run``: as :func:`plan_calibration`.
    """
    cell = cell or load_workspace_cell(ws)
    plan = plan or plan_calibration(ws, part_id, cell=cell, only_missing=only_missing, regions=regions, run=run)
    if plan is None:
        return None
    own_camera = None
    if camera is None and plan.steps and cell.camera == "sim":
        # The daemon writes into capture/; a sim camera can simply be opened here as well.
        camera = own_camera = make_camera(cell, workspace=ws)
        camera.open()
    if camera is None and plan.steps:
        raise ConfigError(
            "calibration shoots with the camera in this process, but the capture daemon holds it; "
            "stop the daemon ('imgpipe camera daemon stop'), calibrate, then start it again"
        )
    res = CalibrationResult(part_id)
    try:
        if plan.steps:
            engine = CaptureEngine(plan, robot=robot, shooter=ShotService(camera),
                                   options=RunOptions(yes=yes, confirm=confirm, turn=turn, render_view=False))
            if progress is not None:
                engine.subscribe(progress)
            res.run = engine.run()
            if res.run.fault:
                return res
    finally:
        if own_camera is not None:
            own_camera.close()
    refused = _no_part(plan)
    install(ws, plan, res, refuse=refused)
    return res


def _no_part(plan: Plan) -> dict[int, str]:
    """The staged shots that show no part (:func:`imgpipe.core.qa.no_part_reason`): region -> why.
    A black or featureless calibration image would make every later shot of the region fail."""
    out = {}
    for region, sel in select_shots(Journal(plan.run_dir).read()).items():
        try:
            img = read_image(plan.run_dir / sel.shot.file, reduction=8, allow_gray=True).image
        except ImageError as e:
            out[region] = f"unreadable ({e})"
            continue
        why = no_part_reason(img)
        if why:
            out[region] = why
    return out


def _sidecars(image: Path, exclude: Sequence[str] = ()) -> list[Path]:
    """Files beside an image that belong to it: same stem, then a dot (the sim's IMG.truth.json)."""
    if not image.parent.is_dir():
        return []
    return [p for p in image.parent.glob(f"{image.stem}.*") if p.name != image.name and p.name not in exclude and p.is_file()]


def install(ws: Workspace, plan: Plan, res: CalibrationResult, *, refuse: Optional[dict[int, str]] = None) -> None:
    """Move the staged calibration images into place (backing up what they replace) and record them in part.toml.

    ``refuse``: regions not to install, with why; their images stay with the run's record
    (``calibration/part_<N>/runs/<run>/``) and are listed in ``res.refused``.
    """
    part = plan.part
    part_dir = ws.part_dir(part.id)
    refuse = refuse or {}
    chosen = {r: sel for r, sel in select_shots(Journal(plan.run_dir).read()).items() if r not in refuse}
    stamp = plan.run
    backup = part_dir / f"backup-{stamp}"
    new_names: dict[int, str] = {}
    for region, sel in sorted(chosen.items()):
        old = part.calibration_target(region)
        files = [f["file"] for f in sel.shot.files or [{"file": sel.shot.file}]]
        targets = [part_dir / (old.stem + Path(f).suffix) for f in files]
        had_image = old.exists()
        for t in {old, *targets} | {s for t in {old, *targets} for s in _sidecars(t)}:
            if t == pose_record_path(old) and not had_image and t.exists():
                t.unlink()  # the record of an image that is gone records nothing
            elif t.exists():
                backup.mkdir(exist_ok=True)
                os.replace(t, backup / t.name)
                res.backed_up.append(t.name)
        for f, t in zip(files, targets):
            for side in _sidecars(plan.run_dir / f, exclude=files):
                os.replace(side, t.with_name(t.stem + side.name[len(Path(f).stem):]))
            os.replace(plan.run_dir / f, t)
        new_names[region] = targets[0].name
        res.installed.append(region)
    if backup.is_dir():
        res.backup_dir = backup
    with edit_toml(part.source) as doc:
        for t in doc["region"]:
            rid = int(t["id"])
            if rid in new_names and str(t.get("calibration")) != new_names[rid]:
                t["calibration"] = new_names[rid]
    runs = ws.calibration_runs_dir(part.id)
    keep = runs / stamp
    runs.mkdir(exist_ok=True)
    n = 1
    while keep.exists():  # two calibrations within one second
        n += 1
        keep = runs / f"{stamp}-{n}"
    os.replace(plan.run_dir, keep)
    for region, sel in sorted(chosen.items()):
        if region in new_names:
            write_pose_record(part_dir / new_names[region], sel.shot, keep.name)
    kept = select_shots(Journal(keep).read()) if refuse else {}
    for region, why in sorted(refuse.items()):
        res.refused[region] = (keep / kept[region].shot.file, why)
