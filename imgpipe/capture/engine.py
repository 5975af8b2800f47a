"""The capture engine: a plan of steps, run by one engine that emits events.

A plan is the part's regions in order, each a :class:`Step` (move to the
waypoint, settle, check arrival, shoot, record). :class:`CaptureEngine` runs
a plan and owns everything around the steps: the run folder, the journal,
the ``latest`` pointer, confirmation before a real robot moves, faults,
resume, SIGTERM, and the events (:mod:`imgpipe.capture.events`) it sends to
its subscribers. Shots go through a :class:`~imgpipe.capture.shots.Shooter`:
this process's shot service or the capture daemon.

What else happens during a run subscribes to the events: the live processing
of each shot (:mod:`imgpipe.dataset.live`), the re-shoot of quarantined
regions (:class:`Reshoot`), the report and the progress display. A subscriber
may report a processing verdict (:meth:`CaptureEngine.verdict`) and, when a
pass ends, queue more steps (:meth:`CaptureEngine.enqueue`).

Reshoot policy: quarantined regions are re-approached *after* the main pass
(in region order, up to ``rounds`` passes), so the arm never waits for a
registration verdict in the middle of the trajectory.

Frames and units: joint angles rad, TCP poses ``[x, y, z, rx, ry, rz]`` m and
axis-angle rad in the robot base frame, times s.
"""

from __future__ import annotations

import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from imgpipe.camera import check_scene
from imgpipe.camera.base import CameraError
from imgpipe.capture import waypoints
from imgpipe.capture.client import DaemonError
from imgpipe.capture.events import (
    Event,
    Faulted,
    Moving,
    PassEnded,
    PassEnding,
    RunEnded,
    RunStarted,
    SettingsApplied,
    ShotSaved,
    Verdict,
    Warned,
)
from imgpipe.capture.journal import (
    ArmPose,
    FaultRecord,
    Journal,
    JournalRecord,
    PoseRecord,
    RejectRecord,
    RunEndRecord,
    RunStartRecord,
    SetupRecord,
    region_states,
    write_manifest,
)
from imgpipe.capture.shots import Shooter, ShotRequest
from imgpipe.config import Cell, ConfigError, MotionOptions, Part, check_planned_for, load_workspace_cell, load_workspace_part
from imgpipe.errors import ImgpipeError
from imgpipe.robot.base import Robot, RobotFault, VisitAware
from imgpipe.workspace import Workspace, check_run_name, set_latest, shot_stem
from imgpipe.status import Status

__all__ = [
    "Step",
    "Plan",
    "RunOptions",
    "StepResult",
    "CaptureResult",
    "NotConfirmed",
    "CaptureEngine",
    "Reshoot",
    "default_run_name",
    "plan_capture",
]

Subscriber = Callable[[Event], None]


class NotConfirmed(ImgpipeError, RuntimeError):
    """A real robot would move, but nobody confirmed it."""

    code = "not_confirmed"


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
    #: The fixture set-up the part must be in (its [[part.setup]] number; None: the part's one pose).
    setup: Optional[int] = None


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

    @property
    def specimen(self) -> str:
        """The physical part this run sees (the sim camera seeds its individual surface by it):
        each capture run is a new part, named by the run; every calibration run sees the one
        calibration part, so recalibrating does not change the reference."""
        return "calibration" if self.kind == "calibrate" else self.run

    def step_for(self, region: int, attempt: int) -> Step:
        """The step that shoots ``region`` again, as attempt ``attempt``."""
        r = self.part.region(region)
        return Step(region, tuple(r.waypoint), r.tcp_pose, shot_stem(region, attempt), attempt, r.setup)

    def rows(self) -> list[dict]:
        """One row per step, for a table: region, file stem, joint angles (deg), TCP position (mm)."""
        out = []
        for s in self.steps:
            out.append(
                {
                    **({"setup": s.setup} if s.setup is not None else {}),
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
        (use ``resume``); ``latest`` is reserved.
    resume : an existing run (or ``latest``): plan only the regions without a kept shot.
    regions : restrict to these region ids (default all, in part.toml order).

    Raises
    ------
    ConfigError : bad run name, missing/invalid waypoints, run exists / does not exist, a camera
        that cannot shoot the part at all (the twin without the part's mesh: :func:`imgpipe.camera.check_scene`).
    """
    cell = cell or load_workspace_cell(ws)
    part = load_workspace_part(ws, part_id)
    waypoints.check(part)
    check_planned_for(part, cell)
    check_scene(cell, part)  # a twin without the part's mesh fails here, before a run folder exists
    if run and resume:
        raise ConfigError("give either --run NAME (a new run) or --resume RUN (an existing one), not both")
    done: list[int] = []
    if resume:
        ref = ws.run(part_id, resume)
        if not ref.journal_path.is_file():
            raise ConfigError(f"{ref.capture_dir}: no {ref.journal_path.name}, nothing to resume; "
                              "start a new run without --resume")
        state = region_states(Journal(ref.capture_dir).read())
    else:
        ref = ws.run(part_id, check_run_name(run) if run is not None else default_run_name())
        if ref.journal_path.exists():
            raise ConfigError(f"{ref.capture_dir}: run {ref.name!r} already exists; use --resume {ref.name} "
                              "or choose another --run")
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
        if st and st.kept:
            done.append(r.id)
            continue
        attempt = (st.attempts if st else 0) + 1
        steps.append(Step(r.id, tuple(r.waypoint), r.tcp_pose, shot_stem(r.id, attempt), attempt, r.setup))
    steps = by_setup(steps)
    scope = [r.id for r in part.regions if wanted is None or r.id in wanted]
    return Plan(part=part, run=ref.name, run_dir=ref.capture_dir, steps=steps, motion=cell.motion, done=done,
                resume=bool(resume), scope=scope)


def by_setup(steps: list[Step]) -> list[Step]:
    """The steps set-up by set-up (the part is turned once per set-up), in their order within each;
    steps without a set-up first."""
    return sorted(steps, key=lambda s: s.setup or 0)


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class RunOptions:
    """How the engine runs a plan (the plan says what it runs).

    yes : the user already confirmed that a real robot may move (``--yes``), and answers every
        set-up change (the twin's operator).
    confirm : asked with the plan before a real robot moves; must return True.
    turn : asked as ``turn(plan, setup, previous, pose)`` when the next step is in another fixture set-up
        (``pose``: its :class:`~imgpipe.config.PartPose`): the operator turns the part, fixes it and
        answers True; anything else stops the run there (resumable). Asked whatever the robot, unless ``yes``.
    render_view : pass the robot's poses to the camera (the sim renders from them);
        False renders the nominal (calibration) view.
    stop_grace_s : after SIGTERM, how long the step in flight may still take, s; a settle
        wait is cut at that deadline (the step then stops unshot, resumable).
    sleep : the settle wait (tests inject one).
    """

    yes: bool = False
    confirm: Optional[Callable[["Plan"], bool]] = None
    turn: Optional[Callable[["Plan", int, Optional[int], Any], bool]] = None
    render_view: bool = True
    stop_grace_s: float = 10.0
    sleep: Callable[[float], None] = time.sleep


@dataclass
class StepResult:
    region: int
    attempt: int
    file: Optional[str] = None
    sha256: Optional[str] = None
    pose: Optional[ArmPose] = None
    #: s: move, settle, check (arrival), shoot (exposure + download), record (journal etc.).
    timing: dict[str, float] = field(default_factory=dict)
    #: Processing's verdict (ok, flagged, quarantined, failed, error), when a subscriber reported one.
    status: Optional[Status] = None
    reason: Optional[str] = None

    @property
    def overhead_s(self) -> float:
        """Time the engine itself spent on this step: everything but motion, settle wait and exposure."""
        t = self.timing
        return t.get("total", 0.0) - t.get("move", 0.0) - t.get("settle", 0.0) - t.get("shoot", 0.0)


@dataclass
class CaptureResult:
    """What a capture (or calibration) run did."""

    plan: Plan
    steps: list[StepResult] = field(default_factory=list)
    #: {"kind", "message", "region"} when the run stopped on a fault.
    fault: Optional[dict] = None
    #: Regions without a kept shot at the end (resume shoots these).
    missing: list[int] = field(default_factory=list)
    #: Regions whose final shot is still quarantined after every reshoot.
    quarantined: list[int] = field(default_factory=list)
    manifest: Optional[dict] = None
    #: time.monotonic() of the last shot.
    last_shot_t: Optional[float] = None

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
                    "status": s.status,
                    "overhead_ms": round(1000 * s.overhead_s, 2),
                }
                for s in self.steps
            ],
        }


# --------------------------------------------------------------------------- the engine


class CaptureEngine:
    """Run a :class:`Plan`: the one engine that moves, shoots and records.

    Parameters
    ----------
    plan : from :func:`plan_capture` (or the calibration planner).
    robot : a connected :class:`~imgpipe.robot.base.Robot`.
    shooter : a :class:`~imgpipe.capture.shots.ShotService` (camera in this process) or a
        :class:`~imgpipe.capture.client.DaemonShooter`.
    options : :class:`RunOptions`.
    """

    def __init__(self, plan: Plan, *, robot: Robot, shooter: Shooter, options: RunOptions = RunOptions()):
        self.plan = plan
        self.robot = robot
        self.shooter = shooter
        self.options = options
        self.journal: Optional[Journal] = None
        self._subscribers: list[Subscriber] = []
        self._queue: deque[Step] = deque()
        self._running = False
        self._current: Optional[Step] = None
        self._steps: list[StepResult] = []
        self._terminated = threading.Event()
        self._stop_deadline: Optional[float] = None
        self._stop_reason = "SIGTERM"
        self._stop_grace = options.stop_grace_s
        #: The set-up the part is fixed in now (None: not known yet, or the part's one pose).
        self._setup: Optional[int] = None

    # -- subscribers
    def subscribe(self, callback: Subscriber) -> Callable[[], None]:
        """Send every event to ``callback`` (in subscription order); returns the unsubscribe function."""
        self._subscribers.append(callback)
        return lambda: self._subscribers.remove(callback)

    def emit(self, event: Event) -> None:
        for cb in list(self._subscribers):
            cb(event)

    def warn(self, message: str) -> None:
        self.emit(Warned(message))

    def enqueue(self, step: Step) -> None:
        """Queue one more step (a subscriber, when a pass ends: the engine runs another pass)."""
        self._queue.append(step)

    def request_stop(self, reason: str = "stop requested", *, grace_s: Optional[float] = None) -> None:
        """Pause the run: stop after the step in flight (within ``grace_s``, default ``stop_grace_s``),
        journaled as an interrupt; ``--resume`` (:func:`plan_capture` with ``resume``) goes on from there.
        ``grace_s=0`` stops now: the settle wait is cut, and so is the arm's move on a backend that polls
        its moves. A second request can only bring the deadline forward. Thread-safe."""
        grace = self.options.stop_grace_s if grace_s is None else max(0.0, float(grace_s))
        deadline = time.monotonic() + grace
        if self._stop_deadline is None or deadline < self._stop_deadline:
            self._stop_reason, self._stop_grace = reason, grace
            self._stop_deadline = deadline
        self._terminated.set()

    def verdict(self, region: int, attempt: int, file: str, status: Status | str, reason: Optional[str] = None) -> None:
        """Processing's verdict on a shot: emitted as :class:`Verdict`; a quarantined shot is rejected in the journal."""
        status = Status(status)
        for sr in reversed(self._steps):
            if sr.region == region and sr.attempt == attempt:
                sr.status, sr.reason = status, reason
                break
        self.emit(Verdict(region, attempt, file, status, reason))
        if status == Status.QUARANTINED and self.journal is not None:
            self._record(RejectRecord(region=region, file=file, attempt=attempt,
                                      reason=reason or "quarantined by registration"))

    # -- helpers
    def _record(self, rec: JournalRecord) -> None:
        assert self.journal is not None
        self.journal.append(_stamped(rec, self.plan))

    def _check_safe(self) -> None:
        opts = self.options
        if self.robot.is_real and not opts.yes:
            if opts.confirm is None or not opts.confirm(self.plan):
                raise NotConfirmed(
                    f"robot {self.robot.backend} is real and nobody confirmed the motion: nothing moved "
                    "(answer y at the prompt, or pass --yes)"
                )
        # A real backend refuses motion until armed: only now, after the confirmation.
        self.robot.arm()
        if hasattr(self.robot, "stop_requested"):
            # A backend that polls its moves stops the arm at the SIGTERM deadline instead of after the move.
            self.robot.stop_requested = self._stop_due

    def _stop_due(self) -> Optional[str]:
        """The reason to stop the arm now (the stop deadline has passed), else None."""
        if self._stop_deadline is not None and time.monotonic() >= self._stop_deadline:
            return f"{self._stop_reason}: {self._grace_text()}"
        return None

    def _grace_text(self) -> str:
        if self._stop_grace <= 0:
            return "stopped at once, the step in flight unfinished"
        return f"the step in flight did not finish within {self._stop_grace:g} s"

    def _disarm(self) -> None:
        """End of a run: the next run's confirmation is the only way to move again."""
        disarm = getattr(self.robot, "disarm", None)
        if disarm is not None:
            disarm()
        if hasattr(self.robot, "stop_requested"):
            self.robot.stop_requested = None

    def _catch_sigterm(self) -> Callable[[], None]:
        """Until the returned function is called, SIGTERM lets the step in flight finish (within
        ``stop_grace_s``), then stops the run as an interrupt (journaled, resumable). Main thread only."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        prev = signal.getsignal(signal.SIGTERM)

        def on_term(*_: Any) -> None:
            self.request_stop("SIGTERM")

        signal.signal(signal.SIGTERM, on_term)
        return lambda: signal.signal(signal.SIGTERM, prev)

    def _settle(self, seconds: float) -> None:
        """Wait ``seconds`` for the arm to settle; cut at the SIGTERM deadline (the step then stops)."""
        if self._stop_deadline is None and not self._terminated.is_set() and seconds <= 0.25:
            self.options.sleep(seconds)
            return
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if self._stop_deadline is not None and now >= self._stop_deadline:
                raise KeyboardInterrupt(f"{self._stop_reason}: {self._grace_text()} (settling); stopped before the shot")
            left = end - now
            if left <= 0:
                return
            self.options.sleep(min(left, 0.05))

    def _enter_setup(self, step: Step) -> None:
        """Before ``step``: when it is in another fixture set-up than the part is in, move the arm home
        (``waypoints.HOME_Q``), ask the operator to turn and fix the part (``yes`` answers), and journal the change. At a run's start the part is
        taken to be in the first step's set-up (the run's confirmation covers it), unless a resumed
        run's journal says which one it is in."""
        if step.setup is None or step.setup == self._setup:
            return
        part, prev = self.plan.part, self._setup
        pose = part.setup[step.setup - 1]
        if prev is None:
            how = "run start"
        else:
            # Out of the operator's way while the part is turned: the arm waits at home, not at its last waypoint.
            m = self.plan.motion
            self.robot.move_joints(waypoints.HOME_Q, speed=m.speed_rad_s, accel=m.accel_rad_s2, blend=0.0)
            if self.options.yes:
                how = "--yes"
            elif self.options.turn is not None and self.options.turn(self.plan, step.setup, prev, pose):
                how = "operator"
            else:
                raise RobotFault("setup_not_confirmed",
                                 f"region {step.region} is in set-up {step.setup} and the part is in set-up {prev}: "
                                 f"nobody confirmed the part was turned and fixed; turn it to set-up {step.setup} "
                                 f"([[part.setup]] {step.setup} in {part.source}), then resume (or pass --yes)")
        self._setup = step.setup
        self._record(SetupRecord(region=step.region, setup=step.setup, previous=prev, position_mm=list(pose.position_mm),
                                 rotvec_rad=list(pose.rotvec_rad), confirmed_by=how))

    # -- one step
    def _do_step(self, step: Step) -> StepResult:
        plan, m = self.plan, self.plan.motion
        res = StepResult(step.region, step.attempt)
        t0 = time.perf_counter()
        st = self.robot.state()
        if not st.ok:
            kind = "emergency_stop" if st.emergency_stop else "protective_stop" if st.protective_stop else "not_ready"
            raise RobotFault(kind, st.message or f"robot reports {kind} before moving to region {step.region}")
        self.emit(Moving(step.region, step.attempt))
        if isinstance(self.robot, VisitAware):
            # The sim robot seeds this visit's landing error by it: same run, same error; a re-shoot is a new visit.
            self.robot.begin_visit(plan.part.id, plan.run, step.region, step.attempt)
        t1 = time.perf_counter()
        self.robot.move_joints(step.waypoint, speed=m.speed_rad_s, accel=m.accel_rad_s2, blend=0.0)
        t2 = time.perf_counter()
        if m.settle_s > 0:
            self._settle(m.settle_s)
        t3 = time.perf_counter()
        q = np.asarray(self.robot.joints(), dtype=float)
        err = float(np.max(np.abs(q - np.asarray(step.waypoint, dtype=float))))
        if not np.isfinite(err) or err > m.joint_tol_rad:
            raise RobotFault(
                "not_arrived",
                f"region {step.region}: arm is {err:.4f} rad from its waypoint (tolerance {m.joint_tol_rad} rad); "
                "check for an obstacle or a stop, then resume",
            )
        res.pose = pose = ArmPose([float(v) for v in q], [float(v) for v in self.robot.tcp_pose()],
                                  [float(v) for v in self.robot.nominal_tcp()], err)
        t4 = time.perf_counter()
        before = {"move": t2 - t1, "settle": t3 - t2, "check": t4 - t3}
        out = self.shooter.shoot(ShotRequest(
            plan.part, plan.run, plan.run_dir, step.region, step.attempt, stem=step.stem, pose=pose,
            render_view=self.options.render_view, timing=before,
            specimen=plan.specimen,
        ))
        res.file, res.sha256 = out.file, out.sha256
        res.timing = {**before, "shoot": out.shoot_s}
        if not out.has_pose:
            # The daemon journaled the shot; the pose at the moment of the shot is ours to add.
            self._record(PoseRecord(region=step.region, file=res.file, attempt=step.attempt, pose=pose))
        if out.problems:
            raise CameraError("settings", f"{res.file}: EXIF exposure is not the part's: {'; '.join(out.problems)}; "
                                          "check the camera's mode dial (M) and settings, then resume")
        # Journaling inside the shooter counts as the engine's own time, not exposure.
        res.timing["record"] = time.perf_counter() - t4 - out.shoot_s
        res.timing["total"] = time.perf_counter() - t0
        return res

    # -- the run
    def run(self) -> CaptureResult:
        """Run the plan to its end or to a fault; returns what happened (a bug is re-raised after
        the shots taken so far are recorded). Raises :class:`NotConfirmed` before anything moves."""
        plan = self.plan
        result = CaptureResult(plan, steps=self._steps)
        self._check_safe()
        plan.run_dir.mkdir(parents=True, exist_ok=True)
        self.journal = Journal(plan.run_dir)
        if plan.kind == "capture":
            set_latest(plan.run_dir.parent, plan.run)
        if plan.resume:
            # A resumed run: the part is in the set-up its journal last recorded.
            last = [r for r in self.journal.read() if isinstance(r, SetupRecord)]
            self._setup = last[-1].setup if last else None
        self._record(RunStartRecord(kind=plan.kind, resume=plan.resume, regions=plan.regions,
                                    robot=self.robot.backend, via=self.shooter.via, motion=plan.motion.model_dump()))
        self.emit(RunStarted(plan.run, plan.part.id, plan.kind, len(plan.steps), tuple(plan.done), self.shooter.via,
                             plan.run_dir, tuple(plan.regions)))
        unexpected: Optional[BaseException] = None
        restore = self._catch_sigterm()
        try:
            settings = self.shooter.prepare(plan.part)
            if settings is not None:
                self.emit(SettingsApplied(dict(settings)))
            self._queue.extend(plan.steps)
            rounds = 0
            while self._queue:
                if rounds or plan.resume:
                    # A reshoot pass or a resumed run: the set-up the part is in first, then the others in order.
                    self._queue = deque(sorted(self._queue, key=lambda st: (st.setup != self._setup, st.setup or 0)))
                while self._queue:
                    if self._terminated.is_set():
                        raise KeyboardInterrupt(f"{self._stop_reason}: stopped after the step in flight")
                    step = self._current = self._queue.popleft()
                    self._enter_setup(step)
                    sr = self._do_step(step)
                    self._steps.append(sr)
                    result.last_shot_t = time.monotonic()
                    self.emit(ShotSaved(sr.region, sr.attempt, sr.file or "", plan.run_dir / (sr.file or ""),
                                        round(1000 * sr.overhead_s, 2),
                                        self._queue[0].region if self._queue else None))
                self._current = None
                self.emit(PassEnding(rounds))
                self.emit(PassEnded(rounds))
                rounds += 1
        except (RobotFault, CameraError, DaemonError, OSError, KeyboardInterrupt) as e:
            result.fault = self._fault(e)
        except Exception as e:
            # Anything else is a bug, re-raised after the shots taken so far are recorded.
            result.fault = self._fault(e)
            unexpected = e
        finally:
            restore()
            self._disarm()
        self._finish(result, crashed=unexpected is not None)
        if unexpected is not None:
            raise unexpected
        return result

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
        self._record(FaultRecord(region=region, kind=kind, message=msg))
        self.emit(Faulted(region, kind, msg))
        return {"kind": kind, "message": msg, "region": region}

    def _finish(self, result: CaptureResult, *, crashed: bool) -> None:
        plan = self.plan
        assert self.journal is not None
        state = region_states(self.journal.read())
        missing = [i for i in (plan.scope or []) if not (i in state and state[i].kept)]
        result.quarantined = sorted(s.region for s in _last_attempts(result.steps) if s.status == Status.QUARANTINED)
        # A quarantined region with no reshoot left keeps its last shot: the manifest points at it.
        result.missing = [i for i in missing if i not in result.quarantined]
        if plan.kind == "capture":
            result.manifest = write_manifest(plan.run_dir, part=plan.part.id, run=plan.run, journal=self.journal)
        self._record(RunEndRecord(status="fault" if result.fault else "ok", missing=result.missing,
                                  quarantined=result.quarantined, shots=len(result.steps)))
        self.emit(RunEnded(tuple(result.missing), tuple(result.quarantined), result.fault, crashed, result.manifest))


def _stamped(rec: JournalRecord, plan: Plan) -> JournalRecord:
    """The record with the plan's run and part filled in."""
    return replace(rec, run=plan.run if rec.run is None else rec.run, part=plan.part.id if rec.part is None else rec.part)


def _last_attempts(steps: Sequence[StepResult]) -> list[StepResult]:
    last: dict[int, StepResult] = {}
    for s in steps:
        if s.region not in last or s.attempt >= last[s.region].attempt:
            last[s.region] = s
    return list(last.values())
