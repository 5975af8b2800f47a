"""Capturing from the workbench: one capture run at a time, in a worker thread, on the CLI's engine.

A job does what ``imgpipe capture --part N [--process] [--resume RUN]`` does, with the same library
calls: :func:`~imgpipe.capture.engine.plan_capture`, the devices cell.toml selects
(:func:`~imgpipe.capture.devices.devices`: its robot and camera, or the capture daemon when one
runs), :class:`~imgpipe.capture.engine.CaptureEngine` and live processing
(:func:`imgpipe.capture.live.capture_live`, re-shooting a quarantined region once). What it opened is
announced as the CLI announces it (:func:`~imgpipe.capture.devices.announcement`).

Before a real robot moves, the engine asks (its ``confirm`` option), as the CLI does: here the
question, with the plan's table, goes to the page, and the run waits for the person's answer
(:meth:`CaptureJob.answer`). No answer within :data:`CONFIRM_TIMEOUT_S` is a no; a no moves nothing.
Pause stops after the step in flight, stop stops now (the arm's move too, on a backend that polls
its moves); either way the run keeps every shot and a resume goes on from there.
"""

from __future__ import annotations

import secrets
import threading
import time
import traceback
from typing import Any, Optional

from imgpipe.camera.base import CameraError
from imgpipe.capture import engine as capture_engine
from imgpipe.capture.client import DaemonError
from imgpipe.capture.devices import announcement
from imgpipe.capture.live import capture_live
from imgpipe.capture.events import Event
from imgpipe.config import Cell, ConfigError, load_workspace_cell
from imgpipe.robot.base import RobotFault
from imgpipe.ui.parts import NotFound, UIError
from imgpipe.workspace import Workspace

__all__ = ["CONFIRM_TIMEOUT_S", "CaptureOptions", "CaptureJob", "Captures", "cell_devices"]

#: How long a real robot's run waits for the page's answer, s; then it is not confirmed.
CONFIRM_TIMEOUT_S = 300.0

#: States of a job that has not ended.
ACTIVE = ("opening", "confirm", "running", "pausing", "stopping")


def cell_devices(ws: Workspace) -> dict[str, Any]:
    """What a capture would use, read from cell.toml before anything opens: ``{robot, camera}`` each
    ``{backend, simulated}``, or ``{error}`` when cell.toml does not load."""
    try:
        cell = load_workspace_cell(ws)
    except ConfigError as e:
        return {"error": " ".join(str(e).split())}
    return {"robot": {"backend": cell.robot, "simulated": cell.robot == "sim"},
            "camera": {"backend": cell.camera, "simulated": cell.camera == "sim"}}


class CaptureOptions:
    """What the page may ask for: ``process`` each shot as it lands (default on), ``resume`` a run
    (its name or "latest") instead of starting one, or a new ``run`` name."""

    KEYS = {"process", "resume", "run"}

    def __init__(self, process: bool = True, resume: Optional[str] = None, run: Optional[str] = None):
        self.process, self.resume, self.run = process, resume, run

    @classmethod
    def parse(cls, d: Any) -> "CaptureOptions":
        d = {} if d is None else d
        if not isinstance(d, dict) or set(d) - cls.KEYS:
            raise UIError('capture options: expected {"process": true, "resume": "<run>" or null, "run": "<name>" or null}')
        process = d.get("process", True)
        if not isinstance(process, bool):
            raise UIError(f"process {process!r}: expected true or false")
        for k in ("resume", "run"):
            v = d.get(k)
            if v is not None and (not isinstance(v, str) or not v or len(v) > 100):
                raise UIError(f"{k} {str(v)[:40]!r}: expected a run name (1..100 characters) or null")
        return cls(process, d.get("resume"), d.get("run"))


class CaptureJob:
    """One capture run started from the page: its state, what it announced, its progress and its end."""

    def __init__(self, ws: Workspace, cell: Cell, plan: capture_engine.Plan, options: CaptureOptions):
        self.id = f"capture-{secrets.token_hex(8)}"
        self.ws, self.cell, self.plan, self.options = ws, cell, plan, options
        self.state = "opening"
        self.message = ""
        self.devices: list[dict] = []
        self.shots = 0
        self.region: Optional[int] = None
        self.result: Optional[dict] = None
        self.started = time.monotonic()
        self.engine: Optional[capture_engine.CaptureEngine] = None
        self._stop: Optional[tuple[str, str]] = None  # (the state it ends as, the reason)
        self._answer: Optional[bool] = None
        self._answered = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._work, daemon=True, name=self.id)

    # -- what the page sees
    def status(self) -> dict[str, Any]:
        p = self.plan
        out = {
            "job": self.id, "part": p.part.id, "run": p.run, "resume": p.resume, "process": self.options.process,
            "state": self.state, "active": self.state in ACTIVE, "message": self.message, "devices": self.devices,
            "planned": len(p.steps), "done_before": list(p.done), "shots": self.shots, "region": self.region,
            "elapsed_s": round(time.monotonic() - self.started, 2), "result": self.result, "confirm": None,
        }
        if self.state == "confirm":
            # The CLI's confirmation: the plan's table, then the question.
            out["confirm"] = {"rows": p.rows(), "moves": len(p.steps), "robot": self.devices[0]["backend"] if self.devices else "",
                              "text": f"{len(p.steps)} moves of a REAL robot. Make sure the cell is clear.",
                              "question": "Move the robot?", "timeout_s": CONFIRM_TIMEOUT_S}
        return out

    # -- what the page does
    def answer(self, move: bool) -> None:
        """The person's answer to "Move the robot?" (only while the run asks)."""
        with self._lock:
            if self.state != "confirm":
                raise UIError(f"capture {self.id}: is {self.state}, not waiting for a confirmation", status=409)
            self._answer = bool(move)
            if move:
                self.state = "opening"  # the engine arms the robot and starts; a no ends the job in the worker
            self._answered.set()

    def pause(self) -> None:
        """Stop after the step in flight; the run can be resumed."""
        self._request("pause", "paused", "paused from the workbench", None)

    def stop(self) -> None:
        """Stop now, the step in flight unfinished (the arm's move is cut on a backend that polls it)."""
        self._request("stop", "stopped", "stopped from the workbench", 0.0)

    def _request(self, verb: str, ends_as: str, reason: str, grace: Optional[float]) -> None:
        with self._lock:
            if self.state not in ACTIVE:
                raise UIError(f"capture {self.id}: has ended ({self.state}); nothing to {verb}", status=409)
            if self._stop is not None and self._stop[0] == "stopped":
                return  # a stop is not turned back into a pause
            self._stop = (ends_as, reason)
            self.state = "stopping" if ends_as == "stopped" else "pausing"
            self._answered.set()  # a run still asking takes this as a no
            engine = self.engine
        if engine is not None:
            engine.request_stop(reason, grace_s=grace)

    # -- the worker
    def _confirm(self, plan: capture_engine.Plan) -> bool:
        with self._lock:
            if self._stop is not None:
                return False
            self.state = "confirm"
        self._answered.wait(CONFIRM_TIMEOUT_S)
        with self._lock:
            yes = bool(self._answer) and self._stop is None
            if self._stop is None:
                self.state = "opening" if yes else "refused"
            if not yes and self._answer is None and self._stop is None:
                self.message = f"no answer within {CONFIRM_TIMEOUT_S:g} s: not confirmed"
        return yes

    def _event(self, ev: Event) -> None:
        if ev.name == "start":
            with self._lock:
                if self.state in ("opening", "confirm"):
                    self.state = "running"
        elif ev.name == "move":
            self.region = ev.region
        elif ev.name == "shot":
            self.shots += 1

    def _ready(self, engine: capture_engine.CaptureEngine) -> bool:
        with self._lock:
            self.engine = engine
            if self._stop is not None:  # paused or stopped while the devices opened: nothing moved
                self.state, self.message = self._stop[0], "before anything moved"
                return False
        return True

    def _work(self) -> None:
        try:
            done = capture_live(self.ws, self.plan, cell=self.cell,
                                on_open=lambda d: self.devices.extend(announcement(self.cell, d)),
                                options=capture_engine.RunOptions(confirm=self._confirm), subscribers=(self._event,),
                                process=self.options.process, reshoot=1, ready=self._ready)
            if done.result is not None:  # None: stopped before anything moved
                self.result = done.result.to_dict()
                self._ended(done.result)
        except capture_engine.NotConfirmed:
            with self._lock:
                self.state = "refused"
                self.message = self.message or "not confirmed: nothing moved"
        except (ConfigError, RobotFault, CameraError, DaemonError, OSError, ValueError) as e:
            self.state, self.message = "failed", f"{type(e).__name__ if isinstance(e, OSError) else _kind(e)}: {' '.join(str(e).split())}"
        except Exception as e:  # a bug still ends the job with a reason
            self.state, self.message = "failed", f"internal error: {type(e).__name__}: {e}"
            traceback.print_exc()

    def _ended(self, res: capture_engine.CaptureResult) -> None:
        f = res.fault
        with self._lock:
            if f is not None and f.get("kind") == "interrupted" and self._stop is not None:
                self.state = self._stop[0]
                self.message = f"{_shots(self.shots)} taken; resume to shoot the rest"
            elif f is not None:
                self.state, self.message = "fault", f"{f.get('kind')}: {f.get('message')}"
            elif res.ok:
                self.state, self.message = "done", f"every region shot, {_shots(self.shots)}"
            else:
                self.state = "problem"
                parts = ([f"missing regions {res.missing}"] if res.missing else []) + (
                    [f"quarantined after every reshoot: regions {res.quarantined}"] if res.quarantined else [])
                self.message = "; ".join(parts)


def _shots(n: int) -> str:
    return f"{n} shot{'' if n == 1 else 's'}"


def _kind(e: Exception) -> str:
    if isinstance(e, RobotFault):
        return f"robot ({e.kind})"
    if isinstance(e, CameraError):
        return f"camera ({e.code})"
    if isinstance(e, DaemonError):
        return "capture daemon"
    return "bad input"


class Captures:
    """The captures of one server: at most one runs at a time (the cell has one robot)."""

    def __init__(self, ws: Workspace):
        self.ws = ws
        self.current: Optional[CaptureJob] = None
        self._lock = threading.Lock()

    def start(self, part_id: int, options: CaptureOptions) -> CaptureJob:
        """Plan the run now (bad input raises before anything opens), then run it in the background.

        Raises UIError 409 while another capture of this server has not ended.
        """
        with self._lock:
            if self.current is not None and self.current.state in ACTIVE:
                c = self.current
                raise UIError(f"capture {c.id} of part {c.plan.part.id} (run {c.plan.run}) is {c.state}; pause or "
                              "stop it first", status=409)
            cell = load_workspace_cell(self.ws)
            if not self.ws.part_toml(part_id).is_file():
                raise NotFound(f"part {part_id}: no such part")
            plan = capture_engine.plan_capture(self.ws, part_id, cell=cell, run=options.run, resume=options.resume)
            if not plan.steps:
                raise UIError(f"run {plan.run}: every region already has a kept shot; nothing to do", status=409)
            job = self.current = CaptureJob(self.ws, cell, plan, options)
        job.thread.start()
        return job

    def get(self, job_id: str) -> CaptureJob:
        job = self.current
        if job is None or job.id != job_id:
            raise NotFound(f"capture {job_id[:40]!r}: not this workbench's capture (reload the page)")
        return job

    def shutdown(self, timeout_s: float = 60.0) -> None:
        """The server is going: pause a running capture (after the step in flight, as SIGTERM does at the
        CLI) and wait up to ``timeout_s`` for its worker to journal the end and close the devices."""
        job = self.current
        if job is None or not job.thread.is_alive():
            return
        try:
            job.pause()
        except UIError:
            pass  # ended meanwhile
        job.thread.join(timeout_s)
