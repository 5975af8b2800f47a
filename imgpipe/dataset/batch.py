"""The batch: every shot of one or more capture runs through one pool, into ``<dataset>/part_<N>/<run>/``.

A capture run folder (``capture/part_<N>/<run>/``) becomes
``<out>/part_<N>/<run>/region_<kk>.png`` plus the dataset manifest
``manifest.csv`` with one :class:`~imgpipe.dataset.records.ShotRecord` per
input, kept by the run's :class:`~imgpipe.dataset.records.ManifestWriter`
(rewritten atomically after every result). Each shot is one
:class:`~imgpipe.dataset.shot.ShotTask`, sent through
:func:`~imgpipe.dataset.shot.submit_shot` to this process, the local pool or
a dask cluster. A shot that fails is quarantined with its reason; the batch
goes on. A re-run skips what is done (the shot's SHA-256 as the run's shot
list records it, and its region's fingerprint, unchanged); ``force`` redoes it.
"""

from __future__ import annotations

import os
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import cv2

from imgpipe.config import ConfigError, load_workspace_part
from imgpipe.dataset import cluster
from imgpipe.dataset.discover import ShotInput, discover_shots, find_runs
from imgpipe.dataset.pool import close_pool, get_pool
from imgpipe.dataset.records import ManifestWriter, ShotRecord, Status, read_dataset_manifest, record_order
from imgpipe.dataset.regions import DEFAULT_CACHE_MAX_MB, PruneResult, feature_cache_dir, prune_feature_cache
from imgpipe.dataset.report import write_report
from imgpipe.dataset.shot import ShotTasks, submit_shot
from imgpipe.imageio import sha256_file
from imgpipe.workspace import (
    DATASET_MANIFEST_NAME,
    REPORT_NAME,
    RUN_MANIFEST_NAME,
    Workspace,
    dataset_run_dir,
    output_name,
    part_folder,
)

__all__ = ["ProcessResult", "BatchResult", "BatchProgress", "process_run", "process_runs"]

#: ``progress(done, total, what)``: shots done of all runs, and what just happened (one line).
BatchProgress = Callable[[int, int, str], None]


@dataclass
class ProcessResult:
    """What :func:`process_run` made of a capture run."""

    part: int
    run: str
    out_dir: Path
    #: One record per input, in manifest order.
    records: list[ShotRecord] = field(default_factory=list)
    #: Records taken over unchanged from an earlier run.
    reused: int = 0
    seconds: float = 0.0
    #: Regions of the part with no shot in the run, ascending.
    missing_regions: list[int] = field(default_factory=list)
    #: The HTML report, when written.
    report: Optional[Path] = None
    #: One line, when the report could not be written (the dataset itself is complete).
    report_error: Optional[str] = None
    #: One line, when the last write of manifest.csv failed (a full disk): the file is behind.
    manifest_error: Optional[str] = None
    #: One line each, once per run: what the rows do not say (:attr:`ShotRecord.warnings`, counted over the shots).
    warnings: list[str] = field(default_factory=list)

    def count(self, status: Status | str) -> int:
        return sum(1 for r in self.records if r.status == status)

    def counts(self) -> dict[str, int]:
        """Records per status, every status listed (zeros included), in :class:`Status` order."""
        return {s.value: self.count(s) for s in Status}

    @property
    def ok(self) -> bool:
        """Every shot ok or flagged, and every region of the part shot."""
        return all(r.status.written for r in self.records) and not self.missing_regions and not self.manifest_error


@dataclass
class BatchResult:
    """What :func:`process_runs` made of several capture runs (one pool, one summary)."""

    #: One result per run, in the order the runs were found.
    runs: list[ProcessResult] = field(default_factory=list)
    #: One line per run that could not be started (bad folder, shot list or part definition): bad input.
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    #: What the feature cache prune removed (None when nothing was over the cap).
    pruned: Optional["PruneResult"] = None

    def counts(self) -> dict[str, int]:
        """Records per status over every run, every status listed, in :class:`Status` order."""
        return {s.value: sum(r.count(s) for r in self.runs) for s in Status}

    @property
    def reused(self) -> int:
        return sum(r.reused for r in self.runs)

    @property
    def ok(self) -> bool:
        return not self.errors and all(r.ok and not r.report_error for r in self.runs)


@dataclass
class _RunJob:
    """One run of a batch: its result so far, its manifest's writer, the shots left to do."""

    result: ProcessResult
    workspace: Workspace
    manifest: ManifestWriter
    records: dict = field(default_factory=dict)
    tasks: list = field(default_factory=list)
    left: int = 0

    def save(self) -> None:
        try:
            self.manifest.replace(self.records.values())
            self.result.manifest_error = None
        except OSError as e:  # a full disk: keep processing; every later shot tries again
            self.result.manifest_error = (f"{self.manifest.path}: not written ({e.strerror or e}); free disk space, "
                                          "then re-run the same command (finished shots are redone)")


def _remove_stale_outputs(out_dir: Path, durable: Sequence[ShotRecord]) -> None:
    """Delete the output PNG of every region of this run that now has no written shot: an earlier run wrote it,
    and a dataset folder must not hold an image that its manifest.csv calls quarantined or failed.

    ``durable``: the rows manifest.csv holds on disk now (:attr:`ManifestWriter.durable`), never the rows
    still in memory: on a full disk the file may still say ok for an output, which then stays."""
    written = {r.region for r in durable if r.status.written}
    for region in {r.region for r in durable if r.region is not None} - written:
        (out_dir / output_name(region)).unlink(missing_ok=True)


def _plan_run(run_dir: Path, *, workspace: Optional[Workspace], out: Optional[Path], part: Optional[int], force: bool,
              strict: bool, manifest: Optional[ManifestWriter] = None) -> _RunJob:
    """Discover a run's shots, check its part and output folder, and list the shots left to do (raises ConfigError).

    ``manifest``: the run's writer when the caller holds one (live processing): its rows are the
    previous results, and the batch goes on writing through it."""
    if workspace is None:
        workspace = Workspace.of_run_folder(run_dir) or Workspace.find()
    pid, run, shots = discover_shots(run_dir, part=part)
    p = load_workspace_part(workspace, pid)
    out_root = Path(out) if out is not None else workspace.dataset
    out_dir = dataset_run_dir(out_root, pid, run)
    if out_root.resolve() not in out_dir.resolve().parents:  # discover_shots checked the name; a symlink may still point out
        raise ConfigError(f"{out_dir}: resolves outside the dataset root {out_root}; remove the link or choose another --out")
    _check_writable(out_dir)
    cache_dir = feature_cache_dir(workspace)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError:
        cache_dir = None
    manifest_path = out_dir / DATASET_MANIFEST_NAME
    if manifest is None or manifest.path != manifest_path:
        manifest = ManifestWriter(manifest_path, read_dataset_manifest(manifest_path, missing_ok=True))
    previous = dict(manifest.records)
    job = _RunJob(ProcessResult(part=pid, run=run, out_dir=out_dir), workspace, manifest)
    tasks = ShotTasks(p, workspace=workspace, cache_dir=cache_dir, strict=strict)
    region_ids = {r.id for r in p.regions}
    job.result.missing_regions = sorted(region_ids - {s.region for s in shots if s.region is not None})
    for s in shots:
        if s.problem is not None or s.region not in region_ids or not s.path.is_file():
            if s.problem and s.problem.startswith("superseded"):
                status, reason = Status.SKIPPED, f"{s.path}: {s.problem}"
            elif s.problem:
                status, reason = Status.QUARANTINED, f"{s.path}: {s.problem}"
            elif not s.path.is_file():
                status, reason = Status.QUARANTINED, f"{s.path}: listed in {RUN_MANIFEST_NAME} but not found; re-shoot region {s.region}"
            else:
                status, reason = Status.QUARANTINED, f"{s.path}: region {s.region} is not defined in {p.source}"
            job.records[s.path.name] = ShotRecord(file=s.path.name, region=s.region, status=status, reason=reason)
            continue
        prev = previous.get(s.path.name)
        if prev is not None and not force and _is_done(prev, s, out_dir, tasks.params(s.region)):
            job.records[s.path.name] = prev
            job.result.reused += 1
            continue
        job.tasks.append(tasks.task(s.path, s.region, out_dir / output_name(s.region)))
    job.left = len(job.tasks)
    return job


def _plan_runs(run_dirs: Sequence[Path | str], errors: list[str], *, single: bool,
               manifest: Optional[ManifestWriter], **options) -> list[_RunJob]:
    """A job per run found (:func:`_plan_run`); a run that cannot start is a line in ``errors``
    (raised with ``single``)."""
    jobs: list[_RunJob] = []
    by_out: dict[Path, Path] = {}
    for d in find_runs(run_dirs):
        try:
            job = _plan_run(d, manifest=manifest, **options)
            first = by_out.setdefault(job.result.out_dir.resolve(), d)
            if first != d:
                raise ConfigError(f"{d}: writes the same dataset folder {job.result.out_dir} as {first}; process one of them")
        except ConfigError as e:
            if single:
                raise
            errors.append(str(e))
            continue
        jobs.append(job)
    return jobs


class _InlineExecutor(Executor):
    """Runs each submitted shot at once in this process (``workers=1``): the same loop as a pool."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - handed to the caller through the future, as a pool does
            f.set_exception(e)
        return f


def process_runs(
    run_dirs: Sequence[Path | str],
    *,
    workspace: Optional[Workspace] = None,
    out: Optional[Path] = None,
    part: Optional[int] = None,
    workers: Optional[int] = None,
    force: bool = False,
    strict: bool = False,
    progress: Optional[BatchProgress] = None,
    report: bool = True,
    cache_max_mb: Optional[float] = DEFAULT_CACHE_MAX_MB,
    executor: Optional[Executor] = None,
    scheduler: Optional[str] = None,
    _single: bool = False,
    _manifest: Optional[ManifestWriter] = None,
    _shot_progress: Optional[Callable[[int, int, Optional[ShotRecord]], None]] = None,
) -> BatchResult:
    """Process several capture runs with one worker pool: every shot of every run, one progress count.

    Parameters
    ----------
    run_dirs : run folders, part folders (``capture/part_<N>/``) or capture
        folders (``capture/``); see :func:`find_runs`. Each run is processed once.
    workspace, out, part, workers, force, strict : as :func:`process_run`.
    progress : called as ``progress(done, total, what)`` over the shots of all runs.
    report : write each run's report.html as soon as its last shot is done.
    cache_max_mb : afterwards, prune the feature cache to this size, MB
        (least recently used first; None: never). See :func:`prune_feature_cache`.
    executor : run the shots there instead of the local pool (an Executor whose
        futures resolve to :class:`ShotRecord`).
    scheduler : a dask.distributed scheduler, ``tcp://HOST:PORT``: the shots run
        on its workers (:mod:`imgpipe.dataset.cluster`); ``workers`` does not apply.

    Returns
    -------
    :class:`BatchResult`. A run that cannot be started (bad shot list, part
    definition, output folder) is one line in ``errors``; the others go on.
    """
    t0 = time.perf_counter()
    if executor is None and scheduler:
        # before anything is written: a scheduler that does not answer is a one-line ConfigError within its deadline
        executor = cluster.get_cluster(scheduler)
    batch = BatchResult()
    jobs = _plan_runs(run_dirs, batch.errors, single=_single, manifest=_manifest, workspace=workspace, out=out, part=part,
                      force=force, strict=strict)
    batch.runs = [j.result for j in jobs]
    total = sum(len(j.records) + len(j.tasks) for j in jobs)
    done_n = sum(len(j.records) for j in jobs)
    n_tasks = sum(len(j.tasks) for j in jobs)
    k = workers or os.cpu_count() or 1
    own = executor is None
    if executor is None:
        executor = get_pool(k) if k > 1 and n_tasks > 1 else _InlineExecutor()
    inline = isinstance(executor, _InlineExecutor)
    many = len(jobs) > 1

    def say(rec: Optional[ShotRecord], job: Optional[_RunJob], what: str) -> None:
        if _shot_progress and what != "report":
            _shot_progress(done_n, total, rec)
        if progress:
            where = f"{part_folder(job.result.part)}/{job.result.run}: " if job is not None and many else ""
            progress(done_n, total, where + (f"{rec.file}: {rec.status}" if rec is not None else what))

    def run_done(job: _RunJob) -> None:
        job.result.records = sorted(job.records.values(), key=record_order)
        job.result.warnings = _run_warnings(job.result.records)
        _remove_stale_outputs(job.result.out_dir, list(job.manifest.durable.values()))
        if report:
            say(None, job, "report")
            out_dir = job.result.out_dir
            try:
                job.result.report = write_report(out_dir, workspace=job.workspace.root, part=job.result.part)
            except OSError as e:  # a full disk: the outputs and manifest.csv that fit are written; say so, do not end here
                job.result.report_error = f"{out_dir / REPORT_NAME}: not written ({e.strerror or e}); free disk space, then run imgpipe report {out_dir}"
        job.result.seconds = time.perf_counter() - t0

    say(None, None, "")
    for job in jobs:
        job.save()
        if not job.tasks:
            run_done(job)
    queue = deque((job, t) for job in jobs for t in job.tasks)
    # the inline executor runs a shot as it is submitted: one at a time, so that each is reported as it ends;
    # a pool gets every shot at once (its queue keeps the workers fed; Ctrl-C cancels what has not started)
    window = 1 if inline else len(queue)
    pending: dict[Future, _RunJob] = {}
    threads = cv2.getNumThreads()
    if inline:
        cv2.setNumThreads(1)  # one worker means one core, here as in the pool
    try:
        while queue or pending:
            while queue and len(pending) < window:
                job, t = queue.popleft()
                pending[submit_shot(executor, t)] = job
            ready, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in ready:
                job = pending.pop(f)
                rec = f.result()
                job.records[rec.file] = rec
                job.left -= 1
                done_n += 1
                job.save()
                say(rec, job, "")
                if job.left == 0:
                    run_done(job)
    except BaseException:
        for f in pending:
            f.cancel()
        if own and not inline:
            close_pool()
        raise
    finally:
        cv2.setNumThreads(threads)
    if cache_max_mb is not None:
        batch.pruned = _prune(jobs, cache_max_mb)
    batch.seconds = time.perf_counter() - t0
    return batch


def _run_warnings(records: Sequence[ShotRecord]) -> list[str]:
    """The shots' warnings, once per run: the first shot's line, and how many more shots had one."""
    hit = [r for r in records if r.warnings]
    if not hit:
        return []
    more = f" (and {len(hit) - 1} more shot{'s' if len(hit) > 2 else ''} of this run)" if len(hit) > 1 else ""
    return [hit[0].warnings[0] + more]


def _prune(jobs: Sequence[_RunJob], cache_max_mb: float) -> Optional[PruneResult]:
    """Prune each workspace's feature cache to ``cache_max_mb`` MB: what was removed, None when nothing was."""
    pruned = None
    for cache_dir in {feature_cache_dir(j.workspace) for j in jobs}:
        got = prune_feature_cache(cache_dir, max_mb=cache_max_mb)
        if got.removed:
            pruned = got
    return pruned


def process_run(
    run_dir: Path | str,
    *,
    workspace: Optional[Workspace] = None,
    out: Optional[Path] = None,
    part: Optional[int] = None,
    workers: Optional[int] = None,
    force: bool = False,
    strict: bool = False,
    progress: Optional[Callable[[int, int, Optional[ShotRecord]], None]] = None,
    report: bool = True,
    cache_max_mb: Optional[float] = DEFAULT_CACHE_MAX_MB,
    scheduler: Optional[str] = None,
    manifest: Optional[ManifestWriter] = None,
) -> ProcessResult:
    """Process a capture run folder into ``<out>/part_<N>/<run>/``.

    Parameters
    ----------
    run_dir : ``capture/part_<N>/<run>/``.
    workspace : where calibration/ and masks/ are; default: the workspace the
        run folder sits in if it holds calibration/, else the current workspace.
    out : dataset root; default ``<workspace>/dataset``.
    workers : worker processes; default all cores. 1 runs in this process.
    force : redo shots that are already done.
    progress : called as ``progress(done, total, record)`` (record None at the start).
    report : also write the HTML run report. A report that cannot be written
        (a full disk) does not fail the run: ``report_error`` says why.
    cache_max_mb : prune the feature cache to this size afterwards, MB (None: never).
    manifest : the run's manifest.csv writer when the caller holds one (live
        processing completing its run): its rows are the previous results, and
        it goes on writing the file (nothing is written that it holds already).

    Returns
    -------
    :class:`ProcessResult` with one record per input; ``seconds`` counts
    everything, the report included.

    Raises
    ------
    ConfigError : bad run folder, shot list (manifest.json), part definition or
        output folder (before any work).
    """
    run_dir = Path(run_dir).resolve()
    if not run_dir.is_dir():
        discover_shots(run_dir)  # raises the one-line error
    batch = process_runs([run_dir], workspace=workspace, out=out, part=part, workers=workers, force=force, strict=strict,
                         report=report, cache_max_mb=cache_max_mb, scheduler=scheduler, _single=True, _manifest=manifest,
                         _shot_progress=progress)
    return batch.runs[0]


def _is_done(prev: ShotRecord, shot: ShotInput, out_dir: Path, params: Optional[str]) -> bool:
    """A previous record stands when the shot, and everything its output depends on, is unchanged.

    The shot's SHA-256 is the one the run's shot list records (the journal's, as it was taken); only
    a run without one is hashed here."""
    if not params or prev.params != params:
        return False
    try:
        sha = shot.sha256 or sha256_file(shot.path)
    except OSError:
        return False
    if prev.sha256 != sha:
        return False
    if prev.status == Status.QUARANTINED:
        return True
    if prev.status.written:
        return bool(prev.output) and (out_dir / prev.output).is_file()
    return False



def _check_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / f".write-probe-{os.getpid()}.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"{out_dir}: output folder is not writable ({e.strerror}); choose another --out or fix permissions") from None

