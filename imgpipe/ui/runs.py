"""Capture runs as the workbench lists and follows them.

A run's status counts come from its dataset ``manifest.csv`` once processed
(ok, flagged, quarantined, failed, skipped), and from its capture journal
before (shots, rejects, faults). A capture in progress is followed by tailing
its ``journal.jsonl``: complete lines only, a torn last line waits for its end.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any, Iterator, Optional

from imgpipe.config import ConfigError
from imgpipe.dataset.report import REPORT
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.ui.parts import NotFound, UIError
from imgpipe.workspace import DATASET_MANIFEST_NAME, JOURNAL_NAME, Workspace, check_run_name

__all__ = ["list_runs", "run_dir", "report_path", "JournalTail"]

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
    run_dir(ws, part_id, run)
    p = ws.dataset_dir(part_id, run) / REPORT
    if not p.is_file():
        raise NotFound(f"run {run}: no report yet (imgpipe process {ws.run(part_id, run).capture_dir}/ writes it)")
    return p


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
    """Runs of a part, newest first: ``{run, captured: {shots, rejects, faults}, ended, status: {ok: n, ...}, report, manifest_error}``.

    ``status`` counts the processed run's manifest.csv rows by status;
    ``report`` is True when dataset/part_<N>/<run>/report.html exists.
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
