"""Live defect scoring: ``imgpipe capture --process --inspect``.

A capture engine subscriber after live processing (:class:`imgpipe.dataset.live.LiveProcessing`):
each shot processing finds ok is scored with its region's model as its verdict comes, and its
anomaly map and inspect.csv row are written at once (the workbench and a person watching see
defects while the robot moves on). When the run ends and the dataset is complete, the run is
scored once more by :func:`~imgpipe.inspect.run.score_run`, so inspect.csv ends as
``imgpipe inspect score`` writes it, byte for byte (a re-shot region keeps its last ok output).

Files: those of :mod:`imgpipe.inspect.run` (``region_<kk>.anomaly.png``, ``inspect.csv``), in the
run's dataset folder; this object is their only writer during the run.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

from imgpipe.capture.engine import CaptureEngine
from imgpipe.capture.events import Event, RunEnded, Verdict
from imgpipe.dataset import live as live_processing
from imgpipe.dataset.live import LiveProcessing
from imgpipe.dataset.records import output_path
from imgpipe.errors import ConfigError
from imgpipe.imageio import ImageError, atomic_write_bytes
from imgpipe.inspect.run import Models, OutputScorer, RunScores, inspect_csv, score_run
from imgpipe.workspace import INSPECT_NAME, RunRef, Workspace, anomaly_name
from imgpipe.status import Status

__all__ = ["LiveInspect", "check_models", "attach"]


def check_models(ws: Workspace, part: int, regions: Sequence[int]) -> list[int]:
    """The regions of ``regions`` with a stored model in ``models/part_<N>/``.

    Raises ConfigError (one line) when none has one: scoring would only mark every shot unscored."""
    have = [r for r in regions if ws.model_path(part, r).is_file()]
    if regions and not have:
        raise ConfigError(f"{ws.models_dir(part)}: no defect model for any region of part {part}; train them first "
                          f"on five good parts' processed runs: imgpipe inspect train --part {part} RUN...")
    return have


class LiveInspect:
    """Score each ok shot of ``live``'s run as its verdict comes; score the complete run at its end.

    ``notify(text)``: one line per scored shot (the CLI prints it). After the run: ``scores`` (the
    final :class:`~imgpipe.inspect.run.RunScores`, or None) and ``problem`` (why scoring stopped, or
    None).
    """

    def __init__(self, engine: CaptureEngine, live: LiveProcessing, *, workspace: Workspace,
                 notify: Optional[Callable[[str], None]] = None):
        self.engine, self.live, self.ws = engine, live, workspace
        self.part = engine.plan.part.id
        self.models = Models(workspace, self.part)
        self.scorer = OutputScorer(workspace, self.part, models=self.models)
        self.notify = notify or (lambda text: None)
        #: inspect.csv's rows so far, by region (the last ok attempt wins).
        self.rows: dict[int, dict[str, Any]] = {}
        self.scores: Optional[RunScores] = None
        self.problem: Optional[str] = None
        engine.subscribe(self)

    def __call__(self, ev: Event) -> None:
        if isinstance(ev, Verdict) and ev.status == Status.OK and self.problem is None:
            self._score_one(ev)
        elif isinstance(ev, RunEnded) and self.live.processed is not None and self.problem is None:
            self._score_run()

    def _stop(self, why: str) -> None:
        self.problem = why
        self.engine.warn(f"defect scoring stopped: {why}")

    def _score_one(self, ev: Verdict) -> None:
        rec = self.live.results.get(ev.file)
        path = output_path(rec, self.live.out_dir) if rec is not None else None
        if rec is None or path is None:
            return
        try:
            row, png = self.scorer.score(rec, path, str(self.live.out_dir))
            if png is not None:
                atomic_write_bytes(self.live.out_dir / anomaly_name(rec.region), png, fsync=False)
            self.rows[rec.region] = row
            rows = [self.rows[k] for k in sorted(self.rows)]
            atomic_write_bytes(self.live.out_dir / INSPECT_NAME, inspect_csv(rows).encode("utf-8"))
        except (ConfigError, ImageError, OSError) as e:
            self._stop(" ".join(str(e).split()))
            return
        score = "-" if row["score"] is None else f"{row['score']:.2f}"
        blobs = len(row["defects"])
        self.notify(f"region {rec.region:2d}: {row['verdict']} (score {score}"
                    + (f", {blobs} blob{'s' if blobs != 1 else ''}" if blobs else "") + ")")

    def _score_run(self) -> None:
        ref = RunRef(self.ws, self.part, self.engine.plan.run)
        try:
            self.scores = score_run(self.ws, ref, models=self.models)
        except (ConfigError, ImageError, OSError) as e:
            self._stop(" ".join(str(e).split()))


def attach(engine: CaptureEngine, *, workspace: Workspace, reshoot: int = 1,
           notify: Optional[Callable[[str], None]] = None) -> LiveInspect:
    """Subscribe live processing (with ``reshoot`` passes), live scoring after it, then the report writer, to
    ``engine`` (:func:`imgpipe.dataset.live.attach` plus scoring). ``.live`` of the result is the processing."""
    live = live_processing.attach(engine, workspace=workspace, reshoot=reshoot, report=False)
    scoring = LiveInspect(engine, live, workspace=workspace, notify=notify)
    live_processing.ReportWriter(engine, live)
    return scoring
