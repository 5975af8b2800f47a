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
import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Optional

from imgpipe.imageio import atomic_write_bytes, fsync_dir
from imgpipe.workspace import JOURNAL_NAME, RUN_MANIFEST_NAME

__all__ = ["Journal", "utc_now", "write_manifest", "select_shots"]

EVENTS = ("shot", "pose", "reject", "fault", "run_start", "run_end")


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

    def append(self, record: dict[str, Any]) -> dict[str, Any]:
        """Append one record; returns it with ``time`` filled in.

        ``record["event"]`` must be one of shot, pose, reject, fault,
        run_start, run_end. The call returns only after the line is on disk.
        """
        if record.get("event") not in EVENTS:
            raise ValueError(f"journal record needs event in {EVENTS}, got {record.get('event')!r}")
        rec = {"time": utc_now(), **record} if "time" not in record else dict(record)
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


def _parse_line(raw: bytes) -> Optional[dict[str, Any]]:
    """One journal line as a dict, or None when it is not a JSON object (a torn write)."""
    try:
        rec = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return rec if isinstance(rec, dict) else None


def select_shots(records: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """The shot that counts for each region.

    The last shot of the region whose file no later ``reject`` record names;
    when every shot of a region was rejected, its last shot (flagged
    ``rejected``) so the run still lists the region.
    """
    shots: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    rejected_at: dict[str, int] = {}
    for i, r in enumerate(records):
        ev = r.get("event")
        if ev == "shot" and isinstance(r.get("region"), int) and r.get("file"):
            shots.setdefault(r["region"], []).append((i, r))
        elif ev == "reject" and r.get("file"):
            rejected_at[r["file"]] = i
    out: dict[int, dict[str, Any]] = {}
    for region, lst in shots.items():
        good = [r for i, r in lst if not (r["file"] in rejected_at and rejected_at[r["file"]] > i)]
        if good:
            out[region] = {**good[-1], "rejected": False}
        else:
            out[region] = {**lst[-1][1], "rejected": True}
    return out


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
    records = [r for r in journal.records() if r.get("run", run) == run and r.get("part", part) == part]
    chosen = select_shots(records)
    poses = {r["file"]: r for r in records if r.get("event") == "pose" and r.get("file")}
    shots = []
    for region in sorted(chosen):
        r = chosen[region]
        pose = poses.get(r["file"], {})
        shots.append(
            {
                "region": region,
                "file": r["file"],
                "sha256": r.get("sha256"),
                "attempt": r.get("attempt", 1),
                "joints": r.get("joints") if r.get("joints") is not None else pose.get("joints"),
                "tcp_pose": r.get("tcp_pose") if r.get("tcp_pose") is not None else pose.get("tcp_pose"),
                "nominal_tcp": r.get("nominal_tcp") if r.get("nominal_tcp") is not None else pose.get("nominal_tcp"),
                "files": r.get("files", []),
                "settings": r.get("settings", {}),
                "exif": r.get("exif", {}),
                "retries": r.get("retries", 0),
                "time": r.get("time"),
                "rejected": r["rejected"],
            }
        )
    manifest = {"part": part, "run": run, "shots": shots}
    # Atomic (rename) but not fsynced: the fsynced journal is the record, and the manifest is re-derived from it.
    atomic_write_bytes(run_dir / RUN_MANIFEST_NAME, (json.dumps(manifest, indent=1) + "\n").encode("utf-8"), fsync=False)
    return manifest
