"""The re-shoot: a capture engine subscriber that re-takes each region processing quarantined, after the pass."""

from __future__ import annotations

from imgpipe.capture.engine import CaptureEngine
from imgpipe.capture.events import Event, PassEnded, Reshooting, Verdict
from imgpipe.status import Status

__all__ = ["Reshoot"]


class Reshoot:
    """Re-take each region whose shot processing quarantined, after the pass, up to ``rounds`` more passes.

    Subscribes itself to ``engine``; it needs a subscriber that reports verdicts
    (:class:`imgpipe.dataset.live.LiveProcessing`), which waits for them when a pass ends.
    """

    def __init__(self, engine: CaptureEngine, rounds: int = 1):
        if rounds < 0:
            raise ValueError("reshoot rounds must be >= 0")
        self.engine = engine
        self.rounds = rounds
        self._bad: dict[int, int] = {}
        engine.subscribe(self)

    def __call__(self, ev: Event) -> None:
        if isinstance(ev, Verdict):
            if ev.status == Status.QUARANTINED:
                self._bad[ev.region] = ev.attempt
            else:
                self._bad.pop(ev.region, None)
        elif isinstance(ev, PassEnded) and ev.round < self.rounds and self._bad:
            todo, self._bad = self._bad, {}
            for region, attempt in sorted(todo.items()):
                self.engine.enqueue(self.engine.plan.step_for(region, attempt + 1))
                self.engine.emit(Reshooting(region, attempt + 1, ev.round + 1))
