"""The capture journal: an append-only record of every shot, pose, reject and fault of a run.

``capture/part_<N>/<run>/journal.jsonl`` holds one JSON object per line. Two
processes append to it at once (the capture daemon and the capture runner),
so each append takes an exclusive ``flock``, writes one whole line with
``O_APPEND`` and fsyncs before returning: a record that was acknowledged
survives a crash or power loss. A crash mid-write can leave a torn last line;
readers skip it and the next append starts on a fresh line.

``manifest.json`` is never edited by hand or in place: :func:`write_manifest`
derives it from the journal.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
from dataclasses import dataclass, field, fields, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, ClassVar, Optional, Sequence, Union

from imgpipe.config import Part
from imgpipe.imageio import atomic_write_bytes, fsync_dir
from imgpipe.workspace import JOURNAL_NAME, RUN_MANIFEST_NAME, Workspace, pose_record_path

__all__ = [
    "ArmPose",
    "calibration_shot_pose",
    "write_pose_record",
    "POSE_RECORD_VERSION",
    "Journal",
    "JournalRecord",
    "RunStartRecord",
    "ShotTakenRecord",
    "PoseRecord",
    "RejectRecord",
    "FaultRecord",
    "RunEndRecord",
    "SetupRecord",
    "EVENTS",
    "encode",
    "decode",
    "utc_now",
    "write_manifest",
    "select_shots",
    "Selected",
    "RegionState",
    "region_states",
    "next_attempt",
]


# --------------------------------------------------------------------------- typed records (one codec)


@dataclass(frozen=True)
class ArmPose:
    """Where the arm was at a shot. A journal line keeps the four as flat keys of its own (:func:`encode`)."""

    #: The joint angles, rad (UR order base..wrist 3).
    joints: Optional[list[float]] = None
    #: The TCP the arm reached, [x, y, z, rx, ry, rz]: m and axis-angle rad, base frame.
    tcp_pose: Optional[list[float]] = None
    #: The TCP commanded (the waypoint's), in the units and frame of tcp_pose.
    nominal_tcp: Optional[list[float]] = None
    #: The largest joint's distance from its waypoint, rad.
    arrival_err_rad: Optional[float] = None


#: A journal line's keys of its :class:`ArmPose`, in their order on disk.
_POSE_KEYS = tuple(f.name for f in fields(ArmPose))


@dataclass(frozen=True, kw_only=True)
class JournalRecord:
    """One journal line, typed. ``EVENT`` is the line's ``event`` key; keys this
    version does not know are kept in ``extra`` so a record survives a round trip."""

    EVENT: ClassVar[str] = ""
    #: Fields written even when None (readers index them).
    KEEP_NONE: ClassVar[frozenset[str]] = frozenset({"region"})

    run: Optional[str] = None
    part: Optional[int] = None
    region: Optional[int] = None
    time: Optional[str] = None
    #: "daemon" for records the capture daemon wrote; None for the in-process engine's.
    source: Optional[str] = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class RunStartRecord(JournalRecord):
    """A run (engine) or a daemon session of a run began. Engine: kind, resume, regions,
    robot, via, motion; daemon: settings (read back), camera, backend."""

    EVENT: ClassVar[str] = "run_start"
    kind: Optional[str] = None
    resume: Optional[bool] = None
    regions: Optional[list[int]] = None
    robot: Optional[str] = None
    via: Optional[str] = None
    motion: Optional[dict[str, Any]] = None
    settings: Optional[dict[str, str]] = None
    camera: Optional[str] = None
    backend: Optional[str] = None


@dataclass(frozen=True, kw_only=True)
class ShotTakenRecord(JournalRecord):
    """A shot saved durably and hashed; ``pose`` the arm's then (:class:`ArmPose`; empty for a
    shot the capture daemon took: the runner journals it as a :class:`PoseRecord`);
    ``timing`` s per step phase."""

    EVENT: ClassVar[str] = "shot"
    KEEP_NONE: ClassVar[frozenset[str]] = frozenset({"region", "joints", "tcp_pose", "nominal_tcp"})
    file: Optional[str] = None
    sha256: Optional[str] = None
    attempt: Optional[int] = None
    files: Optional[list[dict[str, Any]]] = None
    settings: Optional[dict[str, str]] = None
    exif: Optional[dict[str, str]] = None
    exif_ok: Optional[bool] = None
    retries: Optional[int] = None
    pose: ArmPose = ArmPose()
    timing: Optional[dict[str, float]] = None
    client: Optional[str] = None


@dataclass(frozen=True, kw_only=True)
class PoseRecord(JournalRecord):
    """The arm's pose at a shot another writer (the daemon) journaled (:class:`ArmPose`)."""

    EVENT: ClassVar[str] = "pose"
    file: Optional[str] = None
    attempt: Optional[int] = None
    pose: ArmPose = ArmPose()


@dataclass(frozen=True, kw_only=True)
class RejectRecord(JournalRecord):
    """A shot kept on disk but never used (wrong exposure, quarantined by registration)."""

    EVENT: ClassVar[str] = "reject"
    file: Optional[str] = None
    attempt: Optional[int] = None
    reason: Optional[str] = None


@dataclass(frozen=True, kw_only=True)
class FaultRecord(JournalRecord):
    """A fault: ``kind`` (robot fault kind, ``camera_<code>``, interrupted...), and for a camera
    retry its ``code``, ``retry`` (0-based) and ``attempt``."""

    EVENT: ClassVar[str] = "fault"
    kind: Optional[str] = None
    code: Optional[str] = None
    message: Optional[str] = None
    retry: Optional[int] = None
    attempt: Optional[int] = None


@dataclass(frozen=True, kw_only=True)
class RunEndRecord(JournalRecord):
    EVENT: ClassVar[str] = "run_end"
    status: Optional[str] = None
    missing: Optional[list[int]] = None
    quarantined: Optional[list[int]] = None
    shots: Optional[int] = None


@dataclass(frozen=True, kw_only=True)
class SetupRecord(JournalRecord):
    """The part was turned and fixed in another fixture set-up (``setup``: its [[part.setup]] number,
    ``previous``: the one before, None at a run's start), with the pose it now has (``position_mm``,
    ``rotvec_rad``: base frame) and who confirmed it (``confirmed_by``: "operator" | "--yes")."""

    EVENT: ClassVar[str] = "setup"
    setup: Optional[int] = None
    previous: Optional[int] = None
    position_mm: Optional[list[float]] = None
    rotvec_rad: Optional[list[float]] = None
    confirmed_by: Optional[str] = None


_TYPES: dict[str, type[JournalRecord]] = {
    t.EVENT: t for t in (ShotTakenRecord, PoseRecord, RejectRecord, FaultRecord, RunStartRecord, RunEndRecord, SetupRecord)
}
EVENTS = tuple(_TYPES)
_FIELDS = {e: tuple(f.name for f in fields(t) if f.name != "extra") for e, t in _TYPES.items()}


def encode(record: JournalRecord) -> dict[str, Any]:
    """The record as its journal line's JSON object (None fields left out, but for ``KEEP_NONE``;
    the :class:`ArmPose` as its four keys in its place)."""
    doc: dict[str, Any] = {"event": record.EVENT}
    for name in _FIELDS[record.EVENT]:
        if name == "pose":
            for k in _POSE_KEYS:
                v = getattr(record.pose, k)
                if v is not None or k in record.KEEP_NONE:
                    doc[k] = v
            continue
        v = getattr(record, name)
        if v is not None or name in record.KEEP_NONE:
            doc[name] = v
    for k, v in record.extra.items():
        doc.setdefault(k, v)
    return doc


def decode(doc: dict[str, Any]) -> JournalRecord:
    """A journal line's JSON object as its typed record; ValueError for an unknown ``event``."""
    t = _TYPES.get(doc.get("event"))  # type: ignore[arg-type]
    if t is None:
        raise ValueError(f"journal record needs event in {EVENTS}, got {doc.get('event')!r}")
    known = _FIELDS[t.EVENT]
    kw = {k: doc[k] for k in known if k in doc and k != "pose"}
    if "pose" in known:
        kw["pose"] = ArmPose(**{k: doc[k] for k in _POSE_KEYS if k in doc})
        known = tuple(k for k in known if k != "pose") + _POSE_KEYS
    extra = {k: v for k, v in doc.items() if k not in known and k != "event"}
    return t(**kw, extra=extra)


def utc_now() -> str:
    """ISO 8601 UTC time with milliseconds, e.g. 2026-12-13T18:30:00.123Z."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class Journal:
    """``run_dir/journal.jsonl``: append-only, one fsynced JSON line per record."""

    def __init__(self, run_dir: Path | str):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / JOURNAL_NAME
        #: Lines that were not valid JSON in the last :meth:`records` call (torn writes).
        self.skipped = 0
        self._ident: Optional[tuple[int, int]] = None
        self._offset = 0
        self._cache: list[dict[str, Any]] = []
        self._cache_skipped = 0
        # Typed records decoded from _cache (decoded once each; None: an event this version does not know).
        self._typed: list[Optional[JournalRecord]] = []
        self._typed_of: Optional[list[dict[str, Any]]] = None

    def append(self, record: Union[JournalRecord, dict[str, Any]]) -> dict[str, Any]:
        """Append one record; returns its line's object (``time`` filled in).

        ``record``: a :class:`JournalRecord` (a plain object is decoded first,
        so its ``event`` must be one of :data:`EVENTS`). The call returns only
        after the line is on disk.
        """
        if not isinstance(record, JournalRecord):
            record = decode(record)
        if record.time is None:
            record = replace(record, time=utc_now())
        rec = {"time": record.time, **encode(record)}
        line = (json.dumps(rec, separators=(",", ":"), ensure_ascii=True, allow_nan=False) + "\n").encode("ascii")
        new = not self.path.exists()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            size = os.fstat(fd).st_size
            # A torn last line (crash mid-append) must not swallow this record.
            if size and os.pread(fd, 1, size - 1) != b"\n":
                line = b"\n" + line
            view = memoryview(line)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)  # releases the flock
        if new:
            fsync_dir(self.run_dir)
        return rec

    def records(self, event: Optional[str] = None) -> list[dict[str, Any]]:
        """Every readable record in order (optionally only one ``event``); torn lines are skipped.

        Complete lines already read are kept, so a long-lived reader (the
        daemon, once per shot) reads only what was appended since. A file
        that was replaced or shrank is read again from the start. The
        records are shared with that cache: treat them as read-only.
        """
        try:
            with open(self.path, "rb") as f:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH)
                st = os.fstat(f.fileno())
                ident = (st.st_dev, st.st_ino)
                if ident != self._ident or st.st_size < self._offset:
                    self._ident, self._offset, self._cache, self._cache_skipped = ident, 0, [], 0
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            self._ident, self._offset, self._cache, self._cache_skipped = None, 0, [], 0
            self.skipped = 0
            return []
        # Only whole lines are kept: a trailing fragment (a torn append) is parsed again next time.
        end = data.rfind(b"\n") + 1
        for raw in data[:end].split(b"\n"):
            if raw.strip():
                rec = _parse_line(raw)
                if rec is None:
                    self._cache_skipped += 1
                else:
                    self._cache.append(rec)
        self._offset += end
        tail = _parse_line(data[end:]) if data[end:].strip() else None
        self.skipped = self._cache_skipped + (1 if data[end:].strip() and tail is None else 0)
        out = self._cache + ([tail] if tail is not None else [])
        return out if event is None else [r for r in out if r.get("event") == event]

    def read(self, kind: Optional[type[JournalRecord]] = None) -> list[JournalRecord]:
        """Every readable record, typed (optionally only those of type ``kind``); see :meth:`records`."""
        docs = self.records()
        if self._typed_of is not self._cache:  # the file was read again from the start
            self._typed, self._typed_of = [], self._cache
        self._typed.extend(_try_decode(d) for d in self._cache[len(self._typed):])
        recs = self._typed + [_try_decode(d) for d in docs[len(self._cache):]]  # a tail without its newline
        return [r for r in recs if r is not None and (kind is None or isinstance(r, kind))]


def _try_decode(doc: dict[str, Any]) -> Optional[JournalRecord]:
    try:
        return decode(doc)
    except (ValueError, TypeError):
        return None  # an event this version does not know


def _parse_line(raw: bytes) -> Optional[dict[str, Any]]:
    """One journal line as a dict, or None when it is not a JSON object (a torn write)."""
    try:
        rec = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return rec if isinstance(rec, dict) else None


@dataclass(frozen=True)
class Selected:
    """The shot that counts for a region, and whether every shot of it was rejected."""

    shot: ShotTakenRecord
    rejected: bool


def _typed(records: Sequence[Union[JournalRecord, dict[str, Any]]]) -> list[JournalRecord]:
    out = []
    for r in records:
        if isinstance(r, JournalRecord):
            out.append(r)
            continue
        try:
            out.append(decode(r))
        except (ValueError, TypeError):
            continue
    return out


def select_shots(records: Sequence[Union[JournalRecord, dict[str, Any]]]) -> dict[int, Selected]:
    """The shot that counts for each region.

    The last shot of the region whose file no later ``reject`` record names;
    when every shot of a region was rejected, its last shot (flagged
    ``rejected``) so the run still lists the region.
    """
    shots: dict[int, list[tuple[int, ShotTakenRecord]]] = {}
    rejected_at: dict[str, int] = {}
    for i, r in enumerate(_typed(records)):
        if isinstance(r, ShotTakenRecord) and isinstance(r.region, int) and r.file:
            shots.setdefault(r.region, []).append((i, r))
        elif isinstance(r, RejectRecord) and r.file:
            rejected_at[r.file] = i
    out: dict[int, Selected] = {}
    for region, lst in shots.items():
        good = [r for i, r in lst if not (r.file in rejected_at and rejected_at[r.file] > i)]
        out[region] = Selected(good[-1], False) if good else Selected(lst[-1][1], True)
    return out


@dataclass(frozen=True)
class RegionState:
    """A region's shots in a run: how many were taken, and the file that counts (None: all rejected)."""

    attempts: int
    kept: Optional[str]


def region_states(records: Sequence[Union[JournalRecord, dict[str, Any]]]) -> dict[int, RegionState]:
    """Per region with a shot: :class:`RegionState` (same rule as :func:`select_shots`)."""
    typed = _typed(records)
    attempts: dict[int, int] = {}
    for r in typed:
        if isinstance(r, ShotTakenRecord) and isinstance(r.region, int):
            attempts[r.region] = max(attempts.get(r.region, 0) + 1, int(r.attempt or 0))
    chosen = select_shots(typed)
    return {k: RegionState(n, None if k not in chosen or chosen[k].rejected else chosen[k].shot.file)
            for k, n in attempts.items()}


def next_attempt(records: Sequence[Union[JournalRecord, dict[str, Any]]], region: int) -> int:
    """The attempt number of ``region``'s next shot: one more than the shots the journal has of it."""
    st = region_states(records).get(region)
    return 1 + (st.attempts if st else 0)


def write_manifest(run_dir: Path | str, *, part: int, run: str, journal: Optional[Journal] = None) -> dict[str, Any]:
    """Derive ``run_dir/manifest.json`` from the journal (atomic write) and return it.

    ``journal``: an open :class:`Journal` of ``run_dir`` whose read cache to use.

    One entry per region, sorted by region: region, file, sha256, attempt,
    joints, tcp_pose, nominal_tcp, plus files, settings, exif, retries, time
    and rejected. A pose the shot record lacks comes from the "pose" record of
    the same file (a daemon shot: the capture runner knows the joint angles).
    """
    run_dir = Path(run_dir)
    journal = journal if journal is not None else Journal(run_dir)
    records = [r for r in journal.read() if (r.run is None or r.run == run) and (r.part is None or r.part == part)]
    chosen = select_shots(records)
    poses = {r.file: r for r in records if isinstance(r, PoseRecord) and r.file}
    shots = []
    for region in sorted(chosen):
        r, rejected = chosen[region].shot, chosen[region].rejected
        pose = poses.get(r.file)

        def pick(name: str) -> Any:
            own = getattr(r.pose, name)
            return own if own is not None or pose is None else getattr(pose.pose, name)

        shots.append(
            {
                "region": region,
                "file": r.file,
                "sha256": r.sha256,
                "attempt": r.attempt if r.attempt is not None else 1,
                "joints": pick("joints"),
                "tcp_pose": pick("tcp_pose"),
                "nominal_tcp": pick("nominal_tcp"),
                "files": r.files if r.files is not None else [],
                "settings": r.settings if r.settings is not None else {},
                "exif": r.exif if r.exif is not None else {},
                "retries": r.retries if r.retries is not None else 0,
                "time": r.time,
                "rejected": rejected,
            }
        )
    manifest = {"part": part, "run": run, "shots": shots}
    # Atomic (rename) but not fsynced: the fsynced journal is the record, and the manifest is re-derived from it.
    atomic_write_bytes(run_dir / RUN_MANIFEST_NAME, (json.dumps(manifest, indent=1) + "\n").encode("utf-8"), fsync=False)
    return manifest


#: Version of ``IMG.pose.json`` (:func:`write_pose_record`).
POSE_RECORD_VERSION = 1


def write_pose_record(image: Path, shot: "ShotTakenRecord", run: str) -> Optional[Path]:
    """Record, beside an installed calibration image, the robot's pose at which it was shot (atomic).

    ``IMG.pose.json``: ``{"version": 1, "sha256": the image's (hex), "tcp_pose": [x, y, z, rx, ry, rz]
    (m, rad, base frame: the commanded ``nominal_tcp``, else the recorded ``tcp_pose``), "tcp_from":
    "nominal" | "actual", "joints": [q1..q6] rad or null, "run": the calibration run}``. None (nothing
    written) when the shot has no pose. Read by :func:`calibration_shot_pose`, so processing never
    climbs to the calibration runs' journals for an image installed with it.
    """
    arm = shot.pose
    pose, src = (arm.nominal_tcp, "nominal") if arm.nominal_tcp is not None else (arm.tcp_pose, "actual")
    if pose is None or len(pose) != 6 or shot.sha256 is None:
        return None
    rec = {"version": POSE_RECORD_VERSION, "sha256": shot.sha256, "tcp_pose": [float(v) for v in pose], "tcp_from": src,
           "joints": [float(v) for v in arm.joints] if arm.joints is not None else None, "run": run}
    path = pose_record_path(image)
    atomic_write_bytes(path, (json.dumps(rec, indent=1) + "\n").encode("utf-8"))
    return path


def _recorded_pose(image: Path, sha: str) -> Optional[tuple[float, ...]]:
    """The TCP pose of ``image``'s pose record when it records this image (its SHA-256) with 6 finite values in
    range (a UR5e's TCP within 5 m, rotations within 4 pi rad); else None."""
    try:
        rec = json.loads(pose_record_path(image).read_text(encoding="utf-8"))
        pose = [float(v) for v in rec["tcp_pose"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if rec.get("sha256") != sha or len(pose) != 6 or not all(math.isfinite(v) for v in pose):
        return None
    if max(abs(v) for v in pose[:3]) > 5.0 or max(abs(v) for v in pose[3:]) > 4 * math.pi:
        return None
    return tuple(pose)


def calibration_shot_pose(ws: Workspace, part: Part, region_id: int, *,
                          sha256: Optional[str] = None) -> tuple[Optional[tuple[float, ...]], str]:
    """The robot's TCP pose [x, y, z, rx, ry, rz] (m, rad, base frame) at which region
    ``region_id``'s installed calibration image was shot, and where it was found:

    - ``"recorded"``: the image's pose record (``IMG.pose.json``, :func:`write_pose_record`),
      written when the calibration run installed it, for this image's SHA-256;
    - ``"journal"``: an image installed before pose records: the kept calibration run
      (``calibration/part_<N>/runs/``, newest first) whose journal has a shot of the region with the
      image's SHA-256; its commanded pose (``nominal_tcp``: a real UR lands on it to 0.03 mm, and
      the calibration image defines the region's frame: the sim renders it there), else its
      recorded ``tcp_pose``;
    - ``"taught"``: no run recorded this image (copied in): the region's taught ``tcp_pose`` in
      part.toml;
    - ``(None, "none")``: neither (no calibration image, or a region without a TCP pose).

    ``sha256``: the installed image's SHA-256 (hex) when the caller has hashed it already.
    """
    region = part.region(region_id)
    image = part.calibration_target(region_id)
    taught = (tuple(float(v) for v in region.tcp_pose), "taught") if region.tcp_pose is not None else (None, "none")
    if not image.is_file():
        return None, "none"
    try:
        sha = sha256 or hashlib.sha256(image.read_bytes()).hexdigest()
    except OSError:
        return None, "none"
    recorded = _recorded_pose(image, sha)
    if recorded is not None:
        return recorded, "recorded"
    runs = ws.calibration_runs_dir(part.id)
    for run in sorted((p for p in runs.iterdir() if p.is_dir()), reverse=True) if runs.is_dir() else ():
        for rec in reversed(Journal(run).read()):
            if isinstance(rec, ShotTakenRecord) and rec.region == region_id and rec.sha256 == sha:
                pose = rec.pose.nominal_tcp or rec.pose.tcp_pose
                if pose is not None and len(pose) == 6:
                    return tuple(float(v) for v in pose), "journal"
    return taught
