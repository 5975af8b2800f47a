"""What the capture engine tells its subscribers: one small frozen type per event.

The engine (:mod:`imgpipe.capture.engine`) emits these, in order, to every
callback given to ``CaptureEngine.subscribe``. Live processing, re-shoot,
the report and the command line's progress display are such subscribers;
none of them is a branch inside the engine. ``name`` is a short word for
logs and ``--json``; :func:`as_dict` gives an event as plain data.

Units: joint angles rad, times s (``overhead_ms``: ms).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Optional, Union

from imgpipe.status import Status

__all__ = [
    "RunStarted",
    "SettingsApplied",
    "Moving",
    "ShotSaved",
    "Verdict",
    "PassEnding",
    "PassEnded",
    "Reshooting",
    "Warned",
    "Faulted",
    "RunEnded",
    "Event",
    "as_dict",
]


@dataclass(frozen=True)
class RunStarted:
    name: ClassVar[str] = "start"
    run: str
    part: int
    kind: str
    #: Steps planned (the first pass).
    steps: int
    #: Regions already shot (resume).
    done: tuple[int, ...]
    via: str
    run_dir: Path
    #: The planned steps' regions, in order.
    regions: tuple[int, ...] = ()


@dataclass(frozen=True)
class SettingsApplied:
    name: ClassVar[str] = "settings"
    settings: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Moving:
    """The arm is about to move to the waypoint of ``region``."""

    name: ClassVar[str] = "move"
    region: int
    attempt: int


@dataclass(frozen=True)
class ShotSaved:
    """A shot is on disk, hashed and journaled."""

    name: ClassVar[str] = "shot"
    region: int
    attempt: int
    file: str
    path: Path
    #: Time the engine itself spent on the step, ms (all but motion, settle and exposure).
    overhead_ms: float
    #: The region the arm goes to next (None: none queued).
    next_region: Optional[int] = None


@dataclass(frozen=True)
class Verdict:
    """Processing's status of a shot (:class:`~imgpipe.status.Status`) and why."""

    name: ClassVar[str] = "verdict"
    region: int
    attempt: int
    file: str
    status: Status
    reason: Optional[str] = None


@dataclass(frozen=True)
class PassEnding:
    """Every queued step is shot: finish the work on this pass's shots (live processing waits
    for its verdicts here). :class:`PassEnded` follows."""

    name: ClassVar[str] = "pass_ending"
    round: int


@dataclass(frozen=True)
class PassEnded:
    """Every queued step is done. Subscribers may queue more (``CaptureEngine.enqueue``):
    the engine then runs another pass. ``round`` counts passes from 0."""

    name: ClassVar[str] = "pass_end"
    round: int


@dataclass(frozen=True)
class Reshooting:
    name: ClassVar[str] = "reshoot"
    region: int
    attempt: int
    round: int


@dataclass(frozen=True)
class Warned:
    name: ClassVar[str] = "warning"
    message: str


@dataclass(frozen=True)
class Faulted:
    """The run stopped: ``kind`` is a robot fault kind, ``camera_<code>``, ``interrupted``, or an error type."""

    name: ClassVar[str] = "fault"
    region: Optional[int]
    kind: str
    message: str


@dataclass(frozen=True)
class RunEnded:
    """The journal's run_end is written and manifest.json derived.

    ``crashed``: the run ended on a bug (re-raised after this event); subscribers skip their follow-up work.
    """

    name: ClassVar[str] = "end"
    missing: tuple[int, ...]
    quarantined: tuple[int, ...]
    fault: Optional[dict[str, Any]]
    crashed: bool = False
    #: The run's manifest.json as written (None for a calibration run).
    manifest: Optional[dict[str, Any]] = None


Event = Union[RunStarted, SettingsApplied, Moving, ShotSaved, Verdict, PassEnding, PassEnded, Reshooting, Warned, Faulted, RunEnded]


def as_dict(event: Event) -> dict[str, Any]:
    """``{"event": name, **fields}`` with paths as strings."""
    d = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(event).items()}
    return {"event": event.name, **d}
