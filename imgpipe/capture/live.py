"""A capture run with live processing: what ``imgpipe capture --process [--inspect]`` does, in one function.

:func:`capture_live` opens the devices cell.toml names (or uses devices already open), builds the
:class:`~imgpipe.capture.engine.CaptureEngine` for a plan, subscribes the caller's subscribers,
then live processing (:func:`imgpipe.dataset.live.attach`: each shot processed as it lands,
re-shoots of quarantined regions, the report) or live processing with defect scoring
(:func:`imgpipe.inspect.live.attach`), and runs the plan. The CLI, the workbench, the demo and
the rehearsal all capture through it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Optional, Sequence

from imgpipe.capture.devices import Devices, devices
from imgpipe.capture.engine import CaptureEngine, CaptureResult, Plan, RunOptions, Subscriber
from imgpipe.config import Cell
from imgpipe.dataset import live as live_processing
from imgpipe.dataset.live import LiveProcessing
from imgpipe.inspect import live as live_inspect
from imgpipe.inspect.live import LiveInspect
from imgpipe.workspace import Workspace

__all__ = ["LiveCapture", "capture_live"]


@dataclass
class LiveCapture:
    """What :func:`capture_live` did: the engine, its result (None when ``ready`` said not to run),
    the live processing (None without ``process``) and the defect scoring (None without ``inspect``)."""

    plan: Plan
    engine: CaptureEngine
    result: Optional[CaptureResult] = None
    live: Optional[LiveProcessing] = None
    scoring: Optional[LiveInspect] = None

    @property
    def processed(self) -> Any:
        """The processed dataset (:func:`imgpipe.dataset.batch.process_run`'s result) once the run ended, else None."""
        return self.live.processed if self.live is not None else None


@contextlib.contextmanager
def _opened(cell: Optional[Cell], ws: Workspace, dev: Optional[Devices], use_daemon: Optional[bool],
            on_open: Optional[Callable[[Devices], None]]) -> Iterator[Devices]:
    if dev is not None:
        yield dev
        return
    if cell is None:
        raise ValueError("capture_live: pass the cell (to open its devices) or devices already open")
    with devices(cell, ws, use_daemon=use_daemon, on_open=on_open) as opened:
        yield opened


def capture_live(
    ws: Workspace,
    plan: Plan,
    *,
    cell: Optional[Cell] = None,
    dev: Optional[Devices] = None,
    use_daemon: Optional[bool] = None,
    on_open: Optional[Callable[[Devices], None]] = None,
    options: RunOptions = RunOptions(),
    subscribers: Sequence[Optional[Subscriber]] = (),
    process: bool = True,
    reshoot: int = 1,
    report: bool = True,
    inspect: bool = False,
    notify: Optional[Callable[[str], None]] = None,
    ready: Optional[Callable[[CaptureEngine], bool]] = None,
) -> LiveCapture:
    """Run ``plan`` on the cell's devices, each shot processed as it lands.

    Parameters
    ----------
    ws : the workspace the plan is of (the dataset goes to ``dataset/part_<N>/<run>/``).
    plan : :func:`~imgpipe.capture.engine.plan_capture`'s plan.
    cell, use_daemon, on_open : open the devices ``cell`` names for this run
        (:func:`~imgpipe.capture.devices.devices`; ``on_open`` sees them first) and close them after;
    dev : or use devices already open (and leave them open).
    options : how the engine runs (confirmation, set-up turns).
    subscribers : engine subscribers, subscribed in order before processing (None entries skipped).
    process : process each shot live; False runs the capture alone (no re-shoots, no report).
    reshoot : with ``process``, more passes over quarantined regions (0: none).
    report : with ``process``, write the HTML report when the run ends.
    inspect : with ``process``, score each ok output for defects (the models of models/part_<N>/);
        ``notify(text)`` gets one line per scored shot. Scoring writes the report itself.
    ready : called with the engine once it is built, before anything moves; False: do not run.

    Raises
    ------
    ConfigError, RobotFault, CameraError, DaemonError, NotConfirmed : as the devices and the engine do.
    """
    with _opened(cell, ws, dev, use_daemon, on_open) as d:
        engine = CaptureEngine(plan, robot=d.robot, shooter=d.shooter(), options=options)
        for s in subscribers:
            if s is not None:
                engine.subscribe(s)
        out = LiveCapture(plan, engine)
        if process and inspect:
            out.scoring = live_inspect.attach(engine, workspace=ws, reshoot=reshoot, notify=notify)
            out.live = out.scoring.live
        elif process:
            out.live = live_processing.attach(engine, workspace=ws, reshoot=reshoot, report=report)
        if ready is not None and not ready(engine):
            return out
        out.result = engine.run()
    return out
