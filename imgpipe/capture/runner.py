"""The capture run: a plan of steps, run by one runner.

A plan is the part's regions in order, each a :class:`Step` (move to the
waypoint, settle, check arrival, shoot, record). :class:`Runner` executes a
plan and owns everything around the steps: the run folder, the journal, the
``latest`` pointer, fault handling, resume, progress events, the optional
background processing of each shot (``--process``) and the closed-loop
reshoot of quarantined regions.

Reshoot policy: quarantined regions are re-approached *after* the main pass
(in region order, up to ``reshoot`` rounds), so the arm never waits for a
registration verdict in the middle of the trajectory.

Frames and units: joint angles rad, TCP poses ``[x, y, z, rx, ry, rz]`` m and
axis-angle rad in the robot base frame, times s.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

import numpy as np

from imgpipe.camera.base import CameraError, ShotView
from imgpipe.config import Cell, ConfigError, MotionOptions, Part
from imgpipe.robot.base import RobotFault
from imgpipe.workspace import RunRef, Workspace, check_run_name, set_latest, shot_stem, output_name, DATASET_MANIFEST_NAME
from imgpipe.config import load_workspace_part, load_workspace_cell

__all__ = [
    "Step",
    "Plan",
    "StepResult",
    "RunResult",
    "NotConfirmed",
    "Runner",
    "default_run_name",
    "plan_capture",
    "journal_state",
    "nominal_tcp_for",
    "Devices",
    "devices",
    "daemon_client",
    "ShotProcessor",
]

Progress = Callable[[dict], None]


class NotConfirmed(RuntimeError):
    """A real robot would move, but nobody confirmed it."""


# --------------------------------------------------------------------------- names


def default_run_name(now: Optional[datetime] = None) -> str:
    """A run name that sorts by time: UTC ``YYYYMMDDTHHMMSSZ``."""
    now = now or datetime.now(timezone.utc)
    return now.astimezone(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


# --------------------------------------------------------------------------- plan


@dataclass(frozen=True)
class Step:
    """One region of the trajectory: move to ``waypoint`` (rad), settle, check, shoot ``stem``, record."""

    region: int
    waypoint: tuple[float, ...]
    tcp_pose: Optional[tuple[float, ...]]
    stem: str
    attempt: int = 1


@dataclass
class Plan:
    """What a run will do, before anything moves."""

    part: Part
    run: str
    run_dir: Path
    steps: list[Step]
    motion: MotionOptions
    #: "capture" writes a capture run; "calibrate" writes calibration images.
    kind: str = "capture"
    #: Regions already shot in this run (resume): not in ``steps``.
    done: list[int] = field(default_factory=list)
    resume: bool = False
    #: Every region this run covers (default: the steps' and the done ones).
    scope: Optional[list[int]] = None

    def __post_init__(self) -> None:
        if self.scope is None:
            self.scope = sorted(set(self.done) | {s.region for s in self.steps})

    @property
    def regions(self) -> list[int]:
        return [s.region for s in self.steps]

    def rows(self) -> list[dict]:
        """One row per step, for a table: region, file stem, joint angles (deg), TCP position (mm)."""
        out = []
        for s in self.steps:
            out.append(
                {
                    "region": s.region,
                    "file": s.stem,
                    "joints_deg": [round(float(np.degrees(q)), 2) for q in s.waypoint],
                    "tcp_mm": None if s.tcp_pose is None else [round(1000 * float(v), 1) for v in s.tcp_pose[:3]],
                }
            )
        return out

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "part": self.part.id,
            "run": self.run,
            "run_dir": str(self.run_dir),
            "resume": self.resume,
            "done": self.done,
            "motion": self.motion.model_dump(),
            "steps": self.rows(),
        }


def journal_state(records: Sequence[dict]) -> dict[int, dict]:
    """Per region: ``attempts`` (shots taken) and ``kept`` (the file the manifest uses, None when
    every shot of the region was rejected). Same rule as :func:`imgpipe.capture.journal.select_shots`."""
    from imgpipe.capture.journal import select_shots

    state: dict[int, dict] = {}
    for r in records:
        if r.get("event") == "shot" and isinstance(r.get("region"), int):
            s = state.setdefault(r["region"], {"attempts": 0, "kept": None})
            s["attempts"] = max(s["attempts"] + 1, int(r.get("attempt") or 0))
    for region, rec in select_shots(list(records)).items():
        state[region]["kept"] = None if rec["rejected"] else rec["file"]
    return state


def plan_capture(
    ws: Workspace,
    part_id: int,
    *,
    cell: Optional[Cell] = None,
    run: Optional[str] = None,
    resume: Optional[str] = None,
    regions: Optional[Sequence[int]] = None,
) -> Plan:
    """Plan a capture run of part ``part_id``.

    Parameters
    ----------
    run : run name; default :func:`default_run_name`. An existing run is an error
        (use ``resume``).
    resume : an existing run (or ``latest``): plan only the regions without a kept shot.
    regions : restrict to these region ids (default all, in part.toml order).

    Raises
    ------
    ConfigError : bad run name, missing/invalid waypoints, run exists / does not exist.
    """
    from imgpipe.capture import waypoints

    cell = cell or load_workspace_cell(ws)
    part = load_workspace_part(ws, part_id)
    waypoints.check(part)
    if run and resume:
        raise ConfigError("give either --run NAME (a new run) or --resume RUN (an existing one), not both")
    done: list[int] = []
    if resume:
        ref = ws.run(part_id, resume)
        name, run_dir = ref.name, ref.capture_dir
        if not ref.journal_path.is_file():
            raise ConfigError(f"{run_dir}: no {ref.journal_path.name}, nothing to resume; start a new run without --resume")
        state = journal_state(_journal(run_dir).records())
    else:
        ref = ws.run(part_id, check_run_name(run) if run else default_run_name())
        name, run_dir = ref.name, ref.capture_dir
        if ref.journal_path.exists():
            raise ConfigError(f"{run_dir}: run {name!r} already exists; use --resume {name} or choose another --run")
        state = {}
    wanted = set(regions) if regions is not None else None
    if wanted is not None:
        unknown = sorted(wanted - {r.id for r in part.regions})
        if unknown:
            raise ConfigError(f"{part.source}: region {unknown[0]} is not defined (regions: {[r.id for r in part.regions]})")
    steps = []
    for r in part.regions:
        if wanted is not None and r.id not in wanted:
            continue
        st = state.get(r.id)
        if st and st["kept"]:
            done.append(r.id)
            continue
        attempt = (st["attempts"] if st else 0) + 1
        steps.append(Step(r.id, tuple(r.waypoint), r.tcp_pose, shot_stem(r.id, attempt), attempt))
    scope = [r.id for r in part.regions if wanted is None or r.id in wanted]
    return Plan(part=part, run=name, run_dir=run_dir, steps=steps, motion=cell.motion, done=done,
                resume=bool(resume), scope=scope)


# --------------------------------------------------------------------------- results


@dataclass
class StepResult:
    region: int
    attempt: int
    file: Optional[str] = None
    sha256: Optional[str] = None
    joints: Optional[list[float]] = None
    tcp_pose: Optional[list[float]] = None
    nominal_tcp: Optional[list[float]] = None
    #: s: move, settle, check (arrival), shoot (exposure + download), record (journal etc.).
    timing: dict[str, float] = field(default_factory=dict)
    #: process_shot's manifest row, when processed.
    row: Optional[dict] = None

    @property
    def overhead_s(self) -> float:
        """Time the runner itself spent on this step: everything but motion, settle wait and exposure."""
        t = self.timing
        return t.get("total", 0.0) - t.get("move", 0.0) - t.get("settle", 0.0) - t.get("shoot", 0.0)


@dataclass
class RunResult:
    plan: Plan
    steps: list[StepResult] = field(default_factory=list)
    #: {"kind", "message", "region"} when the run stopped on a fault.
    fault: Optional[dict] = None
    #: Regions without a kept shot at the end (resume shoots these).
    missing: list[int] = field(default_factory=list)
    #: Regions whose final shot is still quarantined after every reshoot.
    quarantined: list[int] = field(default_factory=list)
    manifest: Optional[dict] = None
    #: process_run's result when --process ran, else None.
    processed: Any = None
    #: time.monotonic() of the last shot and of the end of processing.
    last_shot_t: Optional[float] = None
    processed_t: Optional[float] = None
    #: The dataset's HTML report (written after processing) and how long it took, s.
    report: Any = None
    report_s: Optional[float] = None

    @property
    def ok(self) -> bool:
        return self.fault is None and not self.missing and not self.quarantined

    @property
    def run_dir(self) -> Path:
        return self.plan.run_dir

    def to_dict(self) -> dict:
        return {
            "kind": self.plan.kind,
            "part": self.plan.part.id,
            "run": self.plan.run,
            "run_dir": str(self.plan.run_dir),
            "ok": self.ok,
            "fault": self.fault,
            "missing": self.missing,
            "quarantined": self.quarantined,
            "shots": [
                {
                    "region": s.region,
                    "attempt": s.attempt,
                    "file": s.file,
                    "status": (s.row or {}).get("status"),
                    "overhead_ms": round(1000 * s.overhead_s, 2),
                }
                for s in self.steps
            ],
        }


# --------------------------------------------------------------------------- adapters to other modules


def _journal(run_dir: Path):
    from imgpipe.capture.journal import Journal

    return Journal(run_dir)


def nominal_tcp_for(robot: Any, waypoint: Sequence[float], tool: Optional[Sequence[float]] = None) -> list[float]:
    """The TCP pose the robot was commanded to: the sim's own record, else FK of the waypoint
    (with the ``[motion] tcp_offset`` tool, when set)."""
    nominal = getattr(robot, "nominal_tcp", None)
    if callable(nominal):
        return [float(v) for v in nominal()]
    from imgpipe.robot import kinematics

    return [float(v) for v in kinematics.matrix_to_pose(kinematics.fk(waypoint, tool=tool))]


class _InProcessShooter:
    """Shoot with a camera object owned by this process."""

    via = "in-process"

    def __init__(self, camera: Any):
        self.camera = camera

    def shoot(self, plan: Plan, step: Step, view: ShotView) -> dict:
        from imgpipe.camera import capture_with_retries

        shot = capture_with_retries(self.camera, plan.run_dir, step.stem, view=view)
        p = shot.primary
        return {
            "file": Path(p.path).name,
            "sha256": p.sha256,
            "files": [{"file": Path(f.path).name, "sha256": f.sha256, "size": f.size} for f in shot.files],
            "settings": dict(shot.settings),
            "exif": dict(shot.exif),
            "retries": shot.retries,
            "journaled": False,
        }


class _DaemonShooter:
    """Shoot through a running capture daemon (it owns the camera and journals the shot)."""

    via = "daemon"

    def __init__(self, client: Any):
        self.client = client

    def shoot(self, plan: Plan, step: Step, view: ShotView) -> dict:
        rel, sha = self.client.capture(
            plan.part.id, step.region, plan.run, nominal=view.nominal_tcp, actual=view.actual_tcp
        )
        name = Path(rel).name
        if not (plan.run_dir / name).is_file():
            raise ConfigError(f"the capture daemon wrote {rel}, which is not in {plan.run_dir}: it serves another workspace")
        return {"file": name, "sha256": sha, "journaled": True}


def _context(part: Part, region: int, cache_dir: Optional[str]) -> Any:
    from imgpipe.dataset.process import cached_region

    return cached_region(part, region, cache_dir=Path(cache_dir) if cache_dir else None)


def _process_one(path: str, part: Part, region: int, cache_dir: Optional[str], out_path: Optional[str],
                 prefetch: Optional[int] = None) -> dict:
    # Runs in the worker process; keeps each region's prepared calibration features between shots,
    # and prepares the next region's while the robot moves there.
    from imgpipe.dataset.process import process_shot

    row = process_shot(Path(path), part, region, out_path=Path(out_path) if out_path else None,
                       cache_dir=Path(cache_dir) if cache_dir else None, context=_context(part, region, cache_dir))
    if prefetch is not None:
        _context(part, prefetch, cache_dir)
    return row


def _warm(part: Optional[Part] = None, regions: Sequence[int] = (), cache_dir: Optional[str] = None) -> int:
    # Import cv2 and friends, and prepare the first regions' features, while the robot makes its first move.
    import imgpipe.dataset.process  # noqa: F401

    for r in regions:
        _context(part, r, cache_dir)
    return os.getpid()


class ShotProcessor:
    """Process each shot as it arrives, in one background worker process.

    One worker: the machine's other core renders/downloads shots; registration of
    one shot takes less than a shot period, so a queue never builds up.
    """

    def __init__(
        self,
        part: Part,
        *,
        out_dir: Optional[Path] = None,
        cache_dir: Optional[Path] = None,
        workers: int = 1,
        fn: Callable = _process_one,
        prepare: Sequence[int] = (),
    ):
        if "forkserver" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(["imgpipe.dataset.process", "imgpipe.core.register"])
        else:
            ctx = multiprocessing.get_context("spawn")
        self.pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        self.part = part
        self.out_dir = out_dir
        self.cache_dir = str(cache_dir) if cache_dir else None
        self.fn = fn
        self._warm = self.pool.submit(_warm, part, list(prepare), self.cache_dir)

    def submit(self, path: Path, region: int, prefetch: Optional[int] = None) -> cf.Future:
        """Process one shot of ``region``; then prepare region ``prefetch`` (the next one)."""
        out = str(self.out_dir / output_name(region)) if self.out_dir is not None else None
        return self.pool.submit(self.fn, str(path), self.part, region, self.cache_dir, out, prefetch)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=False)


# --------------------------------------------------------------------------- devices


@dataclass
class Devices:
    """The cell's devices for one run: a connected robot, and an open camera or a daemon client."""

    robot: Any
    camera: Any = None
    daemon: Any = None

    @property
    def via(self) -> str:
        return "daemon" if self.daemon is not None else "in-process"


def daemon_client(cell: Cell, ws: Optional[Workspace] = None) -> Any:
    """A client for the capture daemon serving this workspace when one is running, else None."""
    try:
        from imgpipe.capture import daemon as d
    except ImportError:
        return None
    ws = ws or Workspace.find(cell.source.parent if cell.source else None)
    addr = d.running(ws, token=cell.daemon.token)
    if addr is None:
        return None
    return d.DaemonClient(addr[0], addr[1], token=cell.daemon.token)


@contextlib.contextmanager
def devices(cell: Cell, ws: Optional[Workspace] = None, *, use_daemon: Optional[bool] = None,
            on_open: Optional[Callable[[Devices], None]] = None) -> Iterator[Devices]:
    """Open the robot and the camera that ``cell.toml`` names; close them however the block ends.

    Shots go through the capture daemon when one is running (``use_daemon`` None),
    else through a camera opened here. ``use_daemon`` True requires the daemon.
    """
    from imgpipe.camera import make_camera
    from imgpipe.robot import make_robot

    client = daemon_client(cell, ws) if use_daemon is not False else None
    if use_daemon and client is None:
        raise ConfigError(
            f"no capture daemon answers on {cell.daemon.host}:{cell.daemon.port}; start it with 'imgpipe camera daemon'"
        )
    robot = make_robot(cell, connect=False)
    camera = None
    try:
        robot.connect()
        if client is None:
            camera = make_camera(cell, workspace=ws)
            camera.open()
        dev = Devices(robot, camera, client)
        if on_open is not None:
            on_open(dev)
        yield dev
    finally:
        try:
            if camera is not None:
                camera.close()
        finally:
            try:
                robot.close()
            finally:
                if client is not None:
                    client.close()


# --------------------------------------------------------------------------- runner


class Runner:
    """Run a :class:`Plan`: the one engine that moves, shoots and records.

    Parameters
    ----------
    plan : from :func:`plan_capture` (or the calibration planner).
    robot : connected :class:`~imgpipe.robot.base.Robot`.
    camera : an opened camera (in-process shots), or None with ``daemon``.
    daemon : a ``DaemonClient``; shots then go through the capture daemon.
    process : start a background worker processing each shot (``process_shot``).
    reshoot : with ``process``, re-approach a region whose shot was quarantined,
        up to this many times (after the main pass).
    progress : called with one dict per event ("start", "move", "shot", "verdict",
        "reshoot", "fault", "end").
    confirm : called with the plan before a real robot moves; must return True.
    yes : the user already confirmed (``--yes``).
    render_view : pass the robot's poses to the camera (sim renders from them);
        False renders the nominal (calibration) view.
    processor : a started :class:`ShotProcessor` (or a stand-in) instead of the runner's own.
    report : with ``process``, write the dataset's HTML report after processing.
    """

    def __init__(
        self,
        plan: Plan,
        *,
        robot: Any,
        camera: Any = None,
        daemon: Any = None,
        workspace: Optional[Workspace] = None,
        process: bool = False,
        reshoot: int = 1,
        progress: Optional[Progress] = None,
        confirm: Optional[Callable[[Plan], bool]] = None,
        yes: bool = False,
        render_view: bool = True,
        processor: Optional[ShotProcessor] = None,
        report: bool = True,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if camera is None and daemon is None:
            raise ValueError("Runner needs a camera or a daemon client")
        if reshoot < 0:
            raise ValueError("reshoot must be >= 0")
        self.plan = plan
        self.robot = robot
        self.shooter = _DaemonShooter(daemon) if daemon is not None else _InProcessShooter(camera)
        self.ws = workspace
        self.process = process or processor is not None
        self.reshoot = reshoot if self.process else 0
        self.progress = progress or (lambda ev: None)
        self.confirm = confirm
        self.yes = yes
        self.render_view = render_view
        self._processor = processor
        self.report = report
        self._sleep = sleep
        self.journal = None
        self._current: Optional[Step] = None
        self._terminated = threading.Event()

    # -- small helpers
    def _emit(self, event: str, **kw: Any) -> None:
        self.progress({"event": event, "run": self.plan.run, "part": self.plan.part.id, **kw})

    def _record(self, event: str, **kw: Any) -> dict:
        from imgpipe.capture.journal import utc_now

        rec = {"event": event, "time": utc_now(), "run": self.plan.run, "part": self.plan.part.id, **kw}
        self.journal.append(rec)
        return rec

    def _check_safe(self) -> None:
        if getattr(self.robot, "is_real", True) and not self.yes:
            if self.confirm is None or not self.confirm(self.plan):
                raise NotConfirmed(
                    f"robot {self.robot.backend} is real and nobody confirmed the motion: nothing moved "
                    "(answer y at the prompt, or pass --yes)"
                )
        # A real backend refuses motion until armed: only now, after the confirmation.
        arm = getattr(self.robot, "arm", None)
        if callable(arm):
            arm()

    def _catch_sigterm(self) -> Callable[[], None]:
        """Until the returned function is called, SIGTERM lets the step in flight finish, then
        stops the run as an interrupt (journaled, resumable). Main thread only."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        prev = signal.getsignal(signal.SIGTERM)
        signal.signal(signal.SIGTERM, lambda *_: self._terminated.set())
        return lambda: signal.signal(signal.SIGTERM, prev)

    # -- one step
    def _do_step(self, step: Step) -> StepResult:
        m = self.plan.motion
        res = StepResult(step.region, step.attempt)
        t0 = time.perf_counter()
        st = self.robot.state()
        if not st.ok:
            kind = "emergency_stop" if st.emergency_stop else "protective_stop" if st.protective_stop else "not_ready"
            raise RobotFault(kind, st.message or f"robot reports {kind} before moving to region {step.region}")
        self._emit("move", region=step.region, attempt=step.attempt)
        t1 = time.perf_counter()
        self.robot.move_joints(step.waypoint, speed=m.speed_rad_s, accel=m.accel_rad_s2, blend=0.0)
        t2 = time.perf_counter()
        if m.settle_s > 0:
            self._sleep(m.settle_s)
        t3 = time.perf_counter()
        q = np.asarray(self.robot.joints(), dtype=float)
        err = float(np.max(np.abs(q - np.asarray(step.waypoint, dtype=float))))
        if not np.isfinite(err) or err > m.joint_tol_rad:
            raise RobotFault(
                "not_arrived",
                f"region {step.region}: arm is {err:.4f} rad from its waypoint (tolerance {m.joint_tol_rad} rad); "
                "check for an obstacle or a stop, then resume",
            )
        tcp = [float(v) for v in self.robot.tcp_pose()]
        nominal = nominal_tcp_for(self.robot, step.waypoint, self.plan.motion.tcp_offset)
        view = ShotView(self.plan.part.id, step.region, nominal if self.render_view else None, tcp if self.render_view else None)
        t4 = time.perf_counter()
        shot = self.shooter.shoot(self.plan, step, view)
        t5 = time.perf_counter()
        res.file, res.sha256 = shot["file"], shot["sha256"]
        res.joints = [float(v) for v in q]
        res.tcp_pose, res.nominal_tcp = tcp, nominal
        pose = {"joints": res.joints, "tcp_pose": tcp, "nominal_tcp": nominal, "arrival_err_rad": err}
        res.timing = {"move": t2 - t1, "settle": t3 - t2, "check": t4 - t3, "shoot": t5 - t4}
        if shot.get("journaled"):
            # The daemon wrote the shot record; the pose at the moment of the shot is ours to add.
            self._record("pose", region=step.region, file=res.file, attempt=step.attempt, **pose)
        else:
            extra = {k: shot[k] for k in ("files", "settings", "exif", "retries")}
            problems = self._exposure_problems(shot["exif"])
            self._record(
                "shot", region=step.region, file=res.file, sha256=res.sha256, attempt=step.attempt, **extra, **pose,
                exif_ok=not problems, timing={k: round(v, 4) for k, v in res.timing.items()},
            )
            if problems:
                # Kept on disk, but never used: a wrong exposure means the camera's settings did not hold.
                self._record("reject", region=step.region, file=res.file, attempt=step.attempt,
                             reason="exposure: " + "; ".join(problems))
                raise CameraError("settings", f"{res.file}: EXIF exposure is not the part's: {'; '.join(problems)}; "
                                              "check the camera's mode dial (M) and settings, then resume")
        res.timing["record"] = time.perf_counter() - t5
        res.timing["total"] = time.perf_counter() - t0
        return res

    # -- the run
    def run(self) -> RunResult:
        plan = self.plan
        result = RunResult(plan)
        self._check_safe()
        plan.run_dir.mkdir(parents=True, exist_ok=True)
        self.journal = _journal(plan.run_dir)
        if plan.kind == "capture":
            set_latest(plan.run_dir.parent, plan.run)
        self._record(
            "run_start", region=None, kind=plan.kind, resume=plan.resume, regions=plan.regions,
            robot=getattr(self.robot, "backend", "?"), via=self.shooter.via, motion=plan.motion.model_dump(),
        )
        self._emit("start", kind=plan.kind, steps=len(plan.steps), done=plan.done, via=self.shooter.via)
        processor = self._processor
        own_processor: Optional[ShotProcessor] = None
        if self.process and processor is None and plan.steps:
            ws = self.ws or RunRef.from_folder(plan.run_dir).workspace
            processor = own_processor = ShotProcessor(
                plan.part, out_dir=ws.dataset_dir(plan.part.id, plan.run), cache_dir=ws.cache / "features",
                prepare=plan.regions[:1],
            )
        pending: dict[cf.Future, StepResult] = {}
        unexpected: Optional[BaseException] = None
        restore = self._catch_sigterm()
        try:
            self._apply_settings()
            queue = list(plan.steps)
            rounds = 0
            bad: list[StepResult] = []
            while queue:
                for i, step in enumerate(queue):
                    if self._terminated.is_set():
                        raise KeyboardInterrupt("SIGTERM: stopped after the step in flight")
                    self._current = step
                    sr = self._do_step(step)
                    result.steps.append(sr)
                    result.last_shot_t = time.monotonic()
                    self._emit("shot", region=sr.region, attempt=sr.attempt, file=sr.file,
                               overhead_ms=round(1000 * sr.overhead_s, 2))
                    if processor is not None:
                        try:
                            nxt = queue[i + 1].region if i + 1 < len(queue) else None
                            pending[processor.submit(plan.run_dir / sr.file, sr.region, nxt)] = sr
                        except cf.BrokenExecutor as e:
                            # Processing is a convenience: the capture goes on, the end of the run processes.
                            self._emit("warning", message=f"background processing stopped ({e}); shots are processed at the end")
                            processor = None
                        bad += self._collect(pending, block=False)
                self._current = None
                queue = []
                bad += self._collect(pending)
                if processor is not None and rounds < self.reshoot:
                    rounds += 1
                    todo, bad = bad, []
                    for sr in sorted(todo, key=lambda s: s.region):
                        reg = plan.part.region(sr.region)
                        queue.append(Step(sr.region, tuple(reg.waypoint), reg.tcp_pose,
                                          shot_stem(sr.region, sr.attempt + 1), sr.attempt + 1))
                        self._emit("reshoot", region=sr.region, attempt=sr.attempt + 1, round=rounds)
        except (RobotFault, CameraError, OSError, KeyboardInterrupt) as e:
            result.fault = self._fault(e)
        except Exception as e:
            # A daemon error is a fault like any other; anything else is a bug, re-raised
            # after the shots taken so far are recorded.
            result.fault = self._fault(e)
            if type(e).__name__ != "DaemonError":
                unexpected = e
        finally:
            restore()
            try:
                if pending:
                    self._collect(pending)
            finally:
                if own_processor:
                    own_processor.close()
            if self.process:
                result.processed_t = time.monotonic()
        self._finish(result)
        if own_processor is not None and plan.kind == "capture" and unexpected is None:
            result.processed = self._finalize_dataset(result)
            result.processed_t = time.monotonic()
            if self.report:
                self._write_report(result)
        if unexpected is not None:
            raise unexpected
        return result

    def _exposure_problems(self, exif: dict) -> list[str]:
        try:
            from imgpipe.camera.exif import exposure_problems
        except ImportError:
            return []
        return exposure_problems(exif, self.plan.part.camera)

    def _apply_settings(self) -> None:
        cam = getattr(self.shooter, "camera", None)
        if cam is not None and hasattr(cam, "apply_settings"):
            got = cam.apply_settings(self.plan.part.camera)
            self._emit("settings", settings=got)

    def _finalize_dataset(self, result: RunResult):
        """Write the dataset's manifest.csv from the rows the worker produced, then let
        process_run check it (it reuses every finished row) and process anything left."""
        from imgpipe.dataset import process

        ws = self.ws or RunRef.from_folder(self.plan.run_dir).workspace
        out_dir = ws.dataset_dir(self.plan.part.id, self.plan.run)
        chosen = {s["file"] for s in (result.manifest or {}).get("shots", [])}
        rows = {r["file"]: r for r in process.read_manifest_csv(out_dir / DATASET_MANIFEST_NAME)}
        for s in result.steps:
            if s.row and s.file in chosen and s.row.get("status") in ("ok", "flagged", "quarantined"):
                rows[s.file] = s.row
        if rows:
            process.write_manifest_csv(out_dir / DATASET_MANIFEST_NAME, rows.values())
        return process.process_run(self.plan.run_dir, workspace=ws, workers=1, report=False)

    def _write_report(self, result: RunResult) -> None:
        # After the dataset is complete: the HTML report takes seconds and nothing waits on it.
        try:
            from imgpipe.dataset.report import write_report
        except ImportError:
            return
        t = time.perf_counter()
        try:
            result.report = write_report(result.processed.out_dir)
        except Exception as e:  # the dataset is complete; a report problem must not fail the run
            self._emit("warning", message=f"report not written: {type(e).__name__}: {e}")
        result.report_s = time.perf_counter() - t

    def _collect(self, pending: dict, *, block: bool = True) -> list[StepResult]:
        """Journal the verdicts of finished processing jobs (with ``block``: wait for all); return the quarantined steps."""
        bad: list[StepResult] = []
        for fut in [f for f in pending if block or f.done()]:
            sr = pending.pop(fut)
            try:
                row = fut.result()
            except Exception as e:  # processing bugs must not kill the capture run
                row = {"status": "error", "reason": f"{type(e).__name__}: {e}", "region": sr.region, "file": sr.file}
            sr.row = row
            status = row.get("status")
            self._emit("verdict", region=sr.region, attempt=sr.attempt, file=sr.file, status=status, reason=row.get("reason"))
            if status == "quarantined":
                self._record("reject", region=sr.region, file=sr.file, attempt=sr.attempt,
                             reason=row.get("reason") or "quarantined by registration")
                bad.append(sr)
        return bad

    def _fault(self, e: BaseException) -> dict:
        try:
            self.robot.stop()
        except Exception:
            pass
        if isinstance(e, RobotFault):
            kind = e.kind
        elif isinstance(e, CameraError):
            kind = f"camera_{e.code}"
        elif isinstance(e, KeyboardInterrupt):
            kind = "interrupted"
        else:
            kind = type(e).__name__
        msg = str(e) or kind
        region = self._current.region if self._current is not None else None
        self._record("fault", region=region, kind=kind, message=msg)
        self._emit("fault", region=region, kind=kind, message=msg)
        return {"kind": kind, "message": msg, "region": region}

    def _finish(self, result: RunResult) -> None:
        plan = self.plan
        state = journal_state(self.journal.records())
        ids = list(plan.scope)
        result.missing = [i for i in ids if not (state.get(i) or {}).get("kept")]
        result.quarantined = sorted(
            s.region for s in _last_attempts(result.steps) if (s.row or {}).get("status") == "quarantined"
        )
        # A quarantined region with no reshoot left keeps its last shot: the manifest points at it.
        result.missing = [i for i in result.missing if i not in result.quarantined]
        if plan.kind == "capture":
            from imgpipe.capture.journal import write_manifest

            result.manifest = write_manifest(plan.run_dir, part=plan.part.id, run=plan.run, journal=self.journal)
        self._record(
            "run_end", region=None, status="fault" if result.fault else "ok", missing=result.missing,
            quarantined=result.quarantined, shots=len(result.steps),
        )
        self._emit("end", missing=result.missing, quarantined=result.quarantined, fault=result.fault)


def _last_attempts(steps: Sequence[StepResult]) -> list[StepResult]:
    last: dict[int, StepResult] = {}
    for s in steps:
        if s.region not in last or s.attempt >= last[s.region].attempt:
            last[s.region] = s
    return list(last.values())
