"""The shot service: take a shot for a run, a region and an attempt; save it durably, hash it, journal it.

One service serves both the capture daemon (which owns the camera for a
session) and in-process shooting by the capture engine. Every camera fault
of every retry is journaled; the shot record carries the files and their
sha256, the settings read back, the EXIF exposure, the retries and the arm's
pose. A shot whose EXIF exposure is not the part's is kept on disk but
rejected in the journal (it is never used).

Poses: joints rad; TCP ``[x, y, z, rx, ry, rz]`` m and axis-angle rad, robot base frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Protocol, Sequence

from imgpipe.camera import Camera, CameraError, ShotView, capture_with_retries
from imgpipe.camera.exif import exposure_problems
from imgpipe.capture.journal import ArmPose, FaultRecord, Journal, RejectRecord, ShotTakenRecord, next_attempt
from imgpipe.config import Part
from imgpipe.workspace import shot_stem

__all__ = ["ShotRequest", "ShotOutcome", "Shooter", "ShotService"]


def _floats(v: Optional[Sequence[float]]) -> Optional[list[float]]:
    return None if v is None else [float(x) for x in v]


@dataclass(frozen=True)
class ShotRequest:
    """One shot to take.

    ``stem``: the file stem (default: the workspace's shot name of region and attempt).
    ``pose``: where the arm is (:class:`~imgpipe.capture.journal.ArmPose`), journaled with the shot.
    ``render_view``: pass the poses to the camera (the sim renders from them); False: nominal view.
    ``timing``: s per step phase before the shot (move, settle, check), journaled with it.
    """

    part: Part
    run: str
    run_dir: Path
    region: int
    attempt: int
    stem: Optional[str] = None
    pose: ArmPose = ArmPose()
    render_view: bool = True
    timing: Optional[dict[str, float]] = None
    client: Optional[str] = None
    #: The physical part in the cell (see :class:`~imgpipe.camera.base.ShotView`); None: the run's own.
    specimen: Optional[str] = None

    @property
    def file_stem(self) -> str:
        return self.stem or shot_stem(self.region, self.attempt)

    @property
    def view(self) -> ShotView:
        visit = dict(run=self.run, attempt=self.attempt, specimen=self.specimen)
        if not self.render_view:
            return ShotView(self.part.id, self.region, **visit)
        return ShotView(self.part.id, self.region, self.pose.nominal_tcp, self.pose.tcp_pose, **visit)


@dataclass(frozen=True)
class ShotOutcome:
    """A shot taken: its journal record, the EXIF exposure problems (non-empty: rejected),
    the camera's time for it (s), and whether the record holds the arm's pose."""

    record: ShotTakenRecord
    problems: tuple[str, ...] = ()
    shoot_s: float = 0.0
    has_pose: bool = True

    @property
    def file(self) -> str:
        return self.record.file or ""

    @property
    def sha256(self) -> str:
        return self.record.sha256 or ""


class Shooter(Protocol):
    """What the engine shoots with: this process's :class:`ShotService`, or the capture daemon's."""

    #: "in-process" or "daemon"; journaled in run_start.
    via: str

    def prepare(self, part: Part) -> Optional[dict[str, str]]:
        """Apply and verify the part's exposure; the settings read back, or None if another process does it."""
        ...

    def shoot(self, request: ShotRequest) -> ShotOutcome: ...


class ShotService:
    """Shoot with a camera this process owns.

    Parameters
    ----------
    camera : an opened camera.
    retries, backoff_s : caller-level retries of transient camera faults and the first pause, s
        (doubling); see :func:`imgpipe.camera.capture_with_retries`.
    source : written into every record ("daemon" for the capture daemon; None in-process).
    """

    via = "in-process"

    def __init__(self, camera: Camera, *, retries: int = 2, backoff_s: float = 1.0, source: Optional[str] = None,
                 sleep: Callable[[float], None] = time.sleep):
        self.camera = camera
        self.retries = retries
        self.backoff_s = backoff_s
        self.source = source
        self._sleep = sleep
        self._journals: dict[Path, Journal] = {}

    def journal(self, run_dir: Path) -> Journal:
        """The run's journal, kept per run so each shot reads only the journal's new lines."""
        run_dir = Path(run_dir)
        j = self._journals.get(run_dir)
        if j is None:
            if len(self._journals) >= 8:
                self._journals.pop(next(iter(self._journals)))
            j = self._journals[run_dir] = Journal(run_dir)
        return j

    def next_attempt(self, run_dir: Path, region: int) -> int:
        """The attempt number of the region's next shot: after every journaled shot of it, and after any
        file the journal does not know (a crash before journaling): a shot never overwrites one."""
        attempt = next_attempt(self.journal(run_dir).read(ShotTakenRecord), region)
        while any(Path(run_dir).glob(shot_stem(region, attempt) + ".*")):
            attempt += 1
        return attempt

    def prepare(self, part: Part) -> dict[str, str]:
        return self.camera.apply_settings(part.camera)

    def shoot(self, request: ShotRequest) -> ShotOutcome:
        """Take, save (fsynced), hash and journal one shot; journal every camera fault on the way.

        Raises CameraError when the retries are used up (each try is journaled as a fault).
        """
        rq = request
        journal = self.journal(rq.run_dir)
        base: dict[str, Any] = {"run": rq.run, "part": rq.part.id, "region": rq.region, "source": self.source}

        def on_fault(e: CameraError, n: int) -> None:
            journal.append(FaultRecord(**base, kind=f"camera_{e.code}", code=e.code, message=str(e), retry=n,
                                       attempt=rq.attempt))

        t = time.perf_counter()
        shot = capture_with_retries(self.camera, rq.run_dir, rq.file_stem, view=rq.view, retries=self.retries,
                                    backoff_s=self.backoff_s, on_fault=on_fault, sleep=self._sleep)
        shoot_s = time.perf_counter() - t
        problems = tuple(exposure_problems(shot.exif, rq.part.camera))
        prim = shot.primary
        timing = None
        if rq.timing is not None:
            timing = {k: round(v, 4) for k, v in {**rq.timing, "shoot": shoot_s}.items()}
        rec = ShotTakenRecord(
            **base,
            file=prim.path.name,
            sha256=prim.sha256,
            attempt=rq.attempt,
            files=[{"file": f.path.name, "sha256": f.sha256, "size": f.size} for f in shot.files],
            settings=dict(shot.settings),
            exif=dict(shot.exif),
            exif_ok=not problems,
            retries=shot.retries,
            pose=ArmPose(_floats(rq.pose.joints), _floats(rq.pose.tcp_pose), _floats(rq.pose.nominal_tcp),
                         rq.pose.arrival_err_rad),
            timing=timing,
            client=rq.client,
        )
        journal.append(rec)
        if problems:
            # Kept on disk, but never used: a wrong exposure means the camera's settings did not hold.
            journal.append(RejectRecord(**base, file=prim.path.name, attempt=rq.attempt,
                                        reason="exposure: " + "; ".join(problems)))
        return ShotOutcome(rec, problems, shoot_s)
