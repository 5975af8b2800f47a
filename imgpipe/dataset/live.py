"""Live processing: a capture engine subscriber that processes each shot as it arrives.

Each saved shot goes to the shared worker pool (:mod:`imgpipe.dataset.pool`,
one worker: the machine's other core renders or downloads the shots, and
registering a shot takes less than a shot period, so no queue builds up).
Verdicts go back to the engine, which journals a quarantined shot as
rejected (and :class:`~imgpipe.capture.reshoot.Reshoot` re-takes it). Each
shot is one :class:`~imgpipe.dataset.shot.ShotTask` sent through
:func:`~imgpipe.dataset.shot.submit_shot`, as in the batch. Each result lands
in the dataset's manifest.csv as it comes, before the engine hears of it
(:class:`~imgpipe.dataset.records.ManifestWriter` rewrites the file
atomically: the durable per-shot record the workbench follows, and what a
batch after a crash reuses). When the run ends, the batch
(:func:`imgpipe.dataset.batch.process_run`) goes on with the same writer: it
checks the rows and processes anything left, and the HTML report is written
(:class:`ReportWriter`).

Dependencies point one way: this module knows the capture engine's events;
the engine knows nothing of processing.
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from pathlib import Path
from typing import Any, Optional, Sequence

from imgpipe.capture.engine import CaptureEngine
from imgpipe.capture.reshoot import Reshoot
from imgpipe.capture.events import Event, Faulted, PassEnding, RunEnded, RunStarted, ShotSaved
from imgpipe.config import ConfigError, Part
from imgpipe.dataset.batch import process_run
from imgpipe.dataset.pool import get_pool
from imgpipe.dataset.records import ManifestWriter, ShotRecord
from imgpipe.dataset.report import write_report
from imgpipe.dataset.shot import ShotTasks, prepare_regions, submit_shot
from imgpipe.workspace import DATASET_MANIFEST_NAME, Workspace, output_name
from imgpipe.status import Status

__all__ = ["ShotProcessor", "LiveProcessing", "ReportWriter", "attach"]

class ShotProcessor:
    """Submit shots of one part to the shared worker pool (``workers`` processes), one
    :class:`~imgpipe.dataset.shot.ShotTask` each through :func:`~imgpipe.dataset.shot.submit_shot`.

    ``workspace``: where the part's cell.toml and calibration runs are (each region's calibration
    pose is resolved here, once); ``prepare``: regions to prepare in the worker at once (the first
    ones, while the robot makes its first move)."""

    def __init__(self, part: Part, *, out_dir: Optional[Path] = None, cache_dir: Optional[Path] = None,
                 workers: int = 1, prepare: Sequence[int] = (), workspace: Optional[Workspace] = None):
        self.pool = get_pool(workers)
        self.part = part
        self.out_dir = out_dir
        self.tasks = ShotTasks(part, workspace=workspace, cache_dir=cache_dir)
        regions = [(r, self.tasks.params(r)) for r in prepare]
        self._warm = self.pool.submit(prepare_regions, part, regions, cache_dir)

    def submit(self, path: Path, region: int, prefetch: Optional[int] = None) -> cf.Future:
        """Process one shot of ``region``; then prepare region ``prefetch`` (the next one)."""
        out = self.out_dir / output_name(region) if self.out_dir is not None else None
        return submit_shot(self.pool, self.tasks.task(Path(path), region, out, prefetch=prefetch))

    def close(self) -> None:
        """Nothing to release: the pool is shared and kept (see :mod:`imgpipe.dataset.pool`)."""


class LiveProcessing:
    """Process each shot of ``engine``'s run as it arrives; complete the dataset when the run ends.

    Parameters
    ----------
    engine : the capture engine to subscribe to.
    workspace : where calibration/, masks/ and dataset/ are.
    processor : something with ``submit(path, region, prefetch) -> Future`` (tests); default a
        :class:`ShotProcessor` on the shared pool, started when the run starts. With a given
        processor the dataset is not completed at the end.

    After the run: ``processed`` (the batch's RunResult, or None) and ``processed_t``
    (time.monotonic() at the end of processing).
    """

    def __init__(self, engine: CaptureEngine, *, workspace: Workspace, processor: Any = None):
        self.engine = engine
        self.ws = workspace
        self.plan = engine.plan
        self.out_dir = workspace.dataset_dir(self.plan.part.id, self.plan.run)
        self.processor = processor
        self._own = processor is None
        self._started = False
        self.pending: dict[cf.Future, tuple[int, int, str]] = {}
        #: Worker results by shot file name.
        self.results: dict[str, Any] = {}
        self.processed: Any = None
        self.processed_t: Optional[float] = None
        #: The run's manifest.csv writer (with the rows of earlier passes, on resume), made at the first result.
        self.manifest: Optional[ManifestWriter] = None
        self._save_failed = False
        engine.subscribe(self)

    def __call__(self, ev: Event) -> None:
        if isinstance(ev, RunStarted):
            if self._own and ev.steps:
                self.processor = ShotProcessor(self.plan.part, out_dir=self.out_dir, cache_dir=self.ws.feature_cache,
                                               prepare=ev.regions[:1], workspace=self.ws)
            self._started = self.processor is not None
        elif isinstance(ev, ShotSaved):
            self._submit(ev)
            self._collect(block=False)
        elif isinstance(ev, (PassEnding, Faulted)):
            self._collect(block=True)
        elif isinstance(ev, RunEnded):
            self._collect(block=True)
            if self._started:
                self.processed_t = time.monotonic()
            if self._own and self._started and self.plan.kind == "capture" and not ev.crashed:
                self.processed = self._complete(ev.manifest)
                self.processed_t = time.monotonic()

    def _submit(self, ev: ShotSaved) -> None:
        if self.processor is None:
            return
        try:
            fut = self.processor.submit(ev.path, ev.region, ev.next_region)
        except cf.BrokenExecutor as e:
            # Processing is a convenience: the capture goes on, the end of the run processes.
            self.engine.warn(f"background processing stopped ({e}); shots are processed at the end")
            self.processor = None
            return
        self.pending[fut] = (ev.region, ev.attempt, ev.file)

    def _collect(self, *, block: bool) -> None:
        """Report the verdicts of finished jobs to the engine (with ``block``: wait for all), in the
        order the shots were submitted; each result is in manifest.csv before the engine hears of it."""
        for fut in list(self.pending):
            if not (block or fut.done()):
                continue
            region, attempt, file = self.pending.pop(fut)
            try:
                result = fut.result()
            except Exception as e:  # processing bugs must not kill the capture run
                self.engine.verdict(region, attempt, file, Status.FAILED, f"processing error: {type(e).__name__}: {e}")
                continue
            self.results[file] = result
            if self._own:
                self._save(result)
            self.engine.verdict(region, attempt, file, result.status, result.reason or None)

    def _save(self, result: ShotRecord) -> None:
        """Put one result in manifest.csv (beside the rows of earlier passes): the file is rewritten."""
        try:
            if self.manifest is None:
                self.manifest = ManifestWriter.resume(self.out_dir / DATASET_MANIFEST_NAME)
            self.manifest.put(result)
        except (ConfigError, OSError) as e:
            if not self._save_failed:  # say it once; the end of the run writes the file again
                self.engine.warn(f"results not saved as they come ({' '.join(str(e).split())}); manifest.csv is written when the run ends")
            self._save_failed = True

    def _complete(self, manifest: Optional[dict]) -> Any:
        """Complete the dataset with the batch, through this run's manifest writer: it reuses every
        finished row of the run's chosen shots (``manifest``, the capture run's shot list), processes
        anything left, and writes manifest.csv only where its rows change."""
        return process_run(self.plan.run_dir, workspace=self.ws, workers=1, report=False, manifest=self.manifest)


class ReportWriter:
    """Write the dataset's HTML report when the run ends, after ``live`` completed the dataset.

    Subscribe it after ``live``. After the run: ``report`` (what write_report returned) and ``report_s``.
    """

    def __init__(self, engine: CaptureEngine, live: LiveProcessing):
        self.engine = engine
        self.live = live
        self.report: Any = None
        self.report_s: Optional[float] = None
        engine.subscribe(self)

    def __call__(self, ev: Event) -> None:
        if not isinstance(ev, RunEnded) or self.live.processed is None:
            return
        # After the dataset is complete: the HTML report takes seconds and nothing waits on it.
        t = time.perf_counter()
        try:
            self.report = write_report(self.live.processed.out_dir)
        except Exception as e:  # the dataset is complete; a report problem must not fail the run
            self.engine.warn(f"report not written: {type(e).__name__}: {e}")
        self.report_s = time.perf_counter() - t


def attach(engine: CaptureEngine, *, workspace: Workspace, reshoot: int = 1, report: bool = True,
           processor: Any = None) -> LiveProcessing:
    """Subscribe live processing to ``engine``, then the re-shoot of quarantined regions (up to
    ``reshoot`` more passes; 0: none) and the report writer. Returns the live-processing subscriber."""
    live = LiveProcessing(engine, workspace=workspace, processor=processor)
    if reshoot:
        Reshoot(engine, reshoot)
    if report:
        ReportWriter(engine, live)
    return live
