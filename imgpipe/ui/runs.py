"""Capture runs as the workbench lists and follows them.

A run's status counts come from its dataset ``manifest.csv`` once processed
(ok, flagged, quarantined, failed, skipped), and from its capture journal
before (shots, rejects, faults). A capture in progress is followed by
:class:`RunFollow`: it tails the run's ``journal.jsonl`` (complete lines only,
a torn last line waits for its end) for the shots as they are taken, and the
dataset's ``manifest.csv`` (which live processing, ``imgpipe capture
--process``, rewrites atomically as each result lands) for each shot's status.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any, Iterator, Optional

from imgpipe.config import ConfigError
from imgpipe.dataset.scores import read_inspect_csv
from imgpipe.dataset.report import REPORT
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.ui.parts import NotFound, UIError
from imgpipe.workspace import DATASET_MANIFEST_NAME, INSPECT_NAME, JOURNAL_NAME, Workspace, check_run_name

__all__ = ["list_runs", "run_dir", "report_path", "run_defects", "MAX_INSPECT_BYTES", "JournalTail", "ManifestTail", "RunFollow"]

def _check_part(ws: Workspace, part_id: int) -> None:
    if not ws.part_toml(part_id).is_file():
        raise NotFound(f"part {part_id}: no such part; known parts: {', '.join(map(str, ws.parts())) or 'none'}")


def run_dir(ws: Workspace, part_id: int, run: str) -> Path:
    """The capture run folder, after checking the part and the run name (never a path)."""
    _check_part(ws, part_id)
    try:
        d = ws.run(part_id, run).capture_dir
    except ValueError as e:
        raise UIError(str(e)) from None
    if not d.is_dir():
        raise NotFound(f"run {run!r}: no {d}/")
    return d


def report_path(ws: Workspace, part_id: int, run: str) -> Path:
    p = ws.dataset_dir(part_id, run_dir(ws, part_id, run).name) / REPORT  # the name "latest" resolved
    if not p.is_file():
        raise NotFound(f"run {run}: no report yet (imgpipe process {ws.run(part_id, run).capture_dir}/ writes it)")
    return p


#: Largest inspect.csv read, bytes: a row per output of a long run with its blobs, many times over.
MAX_INSPECT_BYTES = 64 << 20


def _finite(v: Any, what: str, lo: float = -math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
        raise ValueError(f"{what}: expected a finite number{'' if lo == -math.inf else f' >= {lo:g}'}, got {v!r}")
    return float(v)


def _blob(b: Any, row: dict[str, Any], k: int) -> dict[str, Any]:
    what = f"row {row['file']!r} blob {k + 1}"
    if not isinstance(b, dict):
        raise ValueError(f"{what}: expected an object with area_px, centre_px, score, centre_mm")
    c = b.get("centre_mm")
    if c is not None and (not isinstance(c, list) or len(c) != 3):
        raise ValueError(f"{what}: centre_mm: expected [x, y, z] mm or null")
    px = b.get("centre_px")
    if not isinstance(px, list) or len(px) != 2:
        raise ValueError(f"{what}: centre_px: expected [x, y] px")
    return {"region": row["region"], "file": row["file"], "verdict": row["verdict"],
            "score": _finite(b.get("score"), f"{what}: score"), "area_px": _finite(b.get("area_px"), f"{what}: area_px", 0.0),
            "centre_px": [_finite(x, f"{what}: centre_px") for x in px],
            "centre_mm": None if c is None else [_finite(x, f"{what}: centre_mm") for x in c]}


def run_defects(ws: Workspace, part_id: int, run: str) -> dict[str, Any]:
    """A scored run's defect blobs from its inspect.csv (:mod:`imgpipe.dataset.scores`), for marks on the part.

    ``{run, outputs, scored, defects: [{region, file, verdict, score, area_px, centre_px, centre_mm}], unplaced}``:
    ``outputs`` rows, ``scored`` of them with a score; each blob's ``centre_mm`` is [x, y, z] in the part
    (mesh) frame, mm, or None where the output's pose is not known (``unplaced`` counts those); ``centre_px``
    output px; ``score`` threshold units. A missing inspect.csv is NotFound; a malformed one a one-line UIError.
    """
    name = run_dir(ws, part_id, run).name  # "latest" resolved
    path = ws.dataset_dir(part_id, name) / INSPECT_NAME
    if not path.is_file():
        raise NotFound(f"run {name}: not scored yet, no {path} (imgpipe inspect score --part {part_id} {name} writes it)")
    size = path.stat().st_size
    if size > MAX_INSPECT_BYTES:
        raise UIError(f"{path}: {size:,} bytes is more than the {MAX_INSPECT_BYTES:,} the workbench reads; score the run again")
    try:
        rows = read_inspect_csv(path)
        defects = []
        for r in rows:
            if r["score"] is not None:
                _finite(r["score"], f"row {r['file']!r}: score")
            if not isinstance(r["defects"], list):
                raise ValueError(f"row {r['file']!r}: defects: expected a JSON list of blobs")
            defects += [_blob(b, r, k) for k, b in enumerate(r["defects"])]
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
        what = f"column {e}" if isinstance(e, KeyError) else " ".join(str(e).split())[:300]
        raise UIError(f"{path}: not a readable inspect.csv ({what}); run imgpipe inspect score again") from None
    return {"run": name, "outputs": len(rows), "scored": sum(r["score"] is not None for r in rows), "defects": defects,
            "unplaced": sum(d["centre_mm"] is None for d in defects)}


def _journal_counts(path: Path) -> tuple[Counter, bool]:
    c: Counter = Counter()
    ended = False
    try:
        with open(path, "rb") as f:
            for line in f:
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a torn last line
                ev = rec.get("event")
                if ev in ("shot", "reject", "fault"):
                    c[ev + "s"] += 1
                ended |= ev == "run_end"
    except OSError:
        pass
    return c, ended


def list_runs(ws: Workspace, part_id: int) -> list[dict[str, Any]]:
    """Runs of a part, newest first: ``{run, captured: {shots, rejects, faults}, ended, status: {ok: n, ...}, report,
    inspected, manifest_error}``.

    ``status`` counts the processed run's manifest.csv rows by status;
    ``report`` is True when dataset/part_<N>/<run>/report.html exists, ``inspected`` when its inspect.csv does.
    """
    _check_part(ws, part_id)
    base = ws.capture_dir(part_id)
    out = []
    if base.is_dir():
        for d in base.iterdir():
            if not d.is_dir():
                continue
            try:
                check_run_name(d.name)
            except ValueError:
                continue
            journal, ended = _journal_counts(d / JOURNAL_NAME)
            status: Counter = Counter()
            problem = ""
            man = ws.dataset_dir(part_id, d.name) / DATASET_MANIFEST_NAME
            if man.is_file():
                try:
                    status.update(rec.status.value for rec in read_dataset_manifest(man))
                except ConfigError as e:
                    problem = str(e)
            out.append(
                {
                    "run": d.name,
                    "mtime": d.stat().st_mtime,
                    "captured": {k: journal.get(k, 0) for k in ("shots", "rejects", "faults")},
                    "ended": ended,
                    "status": dict(sorted(status.items())),
                    "report": (ws.dataset_dir(part_id, d.name) / REPORT).is_file(),
                    "inspected": (ws.dataset_dir(part_id, d.name) / INSPECT_NAME).is_file(),
                    "manifest_error": problem,
                }
            )
    out.sort(key=lambda r: (-r["mtime"], r["run"]))
    return out


class JournalTail:
    """New complete records of a run's journal.jsonl since the last :meth:`poll` (the file may not exist yet)."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / JOURNAL_NAME
        self.offset = 0
        self._partial = b""

    def poll(self, limit: int = 1 << 20) -> Iterator[dict[str, Any]]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read(limit)
        except FileNotFoundError:
            return
        self.offset += len(data)
        data = self._partial + data
        lines = data.split(b"\n")
        self._partial = lines.pop()  # incomplete (or empty) tail
        for line in lines:
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # a torn line from a crash: the journal skips it too
            if isinstance(rec, dict):
                yield rec

    def ended(self, rec: Optional[dict[str, Any]]) -> bool:
        return bool(rec) and rec.get("event") == "run_end"


class ManifestTail:
    """Rows of a processed run's ``manifest.csv`` that are new or changed since the last :meth:`poll`.

    The file is replaced atomically on every write, so it is read again
    whenever its inode, size or mtime changes. A row is ``{file, region,
    status, reason, output}`` (:meth:`ShotRecord.to_json`'s values).
    """

    KEYS = ("file", "region", "status", "reason", "output")

    def __init__(self, path: Path):
        self.path = Path(path)
        self._stamp: Optional[tuple[int, int, int]] = None
        self._rows: dict[str, dict[str, Any]] = {}
        #: The files the last read listed, in file order.
        self.current: list[str] = []
        #: The last read's problem (a damaged manifest.csv), "" when it read.
        self.error = ""

    @property
    def exists(self) -> bool:
        return self._stamp is not None

    @property
    def rows(self) -> dict[str, dict[str, Any]]:
        """Every row seen, by shot file name (the latest version of each)."""
        return dict(self._rows)

    def poll(self) -> list[dict[str, Any]]:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return []
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        if stamp == self._stamp:
            return []
        self._stamp = stamp
        try:
            records = read_dataset_manifest(self.path)
        except ConfigError as e:
            self.error = " ".join(str(e).split())
            return []
        self.error = ""
        self.current = [rec.file for rec in records]
        out = []
        for rec in records:
            j = rec.to_json()
            row = {k: j[k] for k in self.KEYS}
            if self._rows.get(rec.file) != row:
                self._rows[rec.file] = row
                out.append(row)
        return out


class RunFollow:
    """A capture run as a follower sees it: journal records as they are written, then each shot's
    processing result as it lands in the dataset's manifest.csv.

    :meth:`poll` returns ``(kind, data)`` pairs, ``kind`` "record" (a journal
    line) or "result" (a manifest.csv row, :class:`ManifestTail`); the journal
    is read first, so a shot's record always comes before its result.
    :attr:`done` is set (with :attr:`why`) once the run has ended (its journal's
    last record is run_end: a resumed run goes on after an earlier one) and its
    processing is over: no manifest.csv when it ended (not processed live), or
    a report.html written after the run ended (live processing writes it last),
    or manifest.csv unchanged for ``quiet_s`` seconds after the end.
    """

    def __init__(self, ws: Workspace, part_id: int, run: str, *, quiet_s: float = 10.0):
        d = run_dir(ws, part_id, run)
        self.journal = JournalTail(d)
        out = ws.dataset_dir(part_id, d.name)  # the name "latest" resolved
        self.results = ManifestTail(out / DATASET_MANIFEST_NAME)
        self.report = out / REPORT
        self.quiet_s = quiet_s
        self.done = False
        self.why = ""
        self._last: Optional[dict[str, Any]] = None
        self._ended_at: Optional[float] = None
        self._changed = time.monotonic()

    def poll(self) -> list[tuple[str, dict[str, Any]]]:
        out: list[tuple[str, dict[str, Any]]] = [("record", rec) for rec in self.journal.poll()]
        if out:
            self._last = out[-1][1]
        ended = self.journal.ended(self._last)
        rows = self.results.poll()
        out += [("result", row) for row in rows]
        now = time.monotonic()
        if rows or (out and not ended):
            self._changed = now
        if not ended:
            self._ended_at = None
        elif self._ended_at is None:
            self._ended_at = now
            if not self.results.exists:
                self.done, self.why = True, "not processed during the run"
        if ended and not self.done:
            if self._report_after_end():
                self.done, self.why = True, "processed"
            elif now - max(self._changed, self._ended_at) >= self.quiet_s:
                self.done, self.why = True, f"manifest.csv unchanged for {self.quiet_s:g} s after the run ended"
        return out

    def summary(self) -> dict[str, Any]:
        """The end: why, the status counts of manifest.csv as it now is, and the files it lists
        (a shot re-taken since is not among them)."""
        rows = self.results.rows
        counts = Counter(rows[f]["status"] for f in self.results.current)
        return {"why": self.why, "counts": dict(sorted(counts.items())), "files": list(self.results.current),
                "manifest_error": self.results.error}

    def _report_after_end(self) -> bool:
        try:
            return os.stat(self.report).st_mtime_ns >= os.stat(self.journal.path).st_mtime_ns
        except FileNotFoundError:
            return False
