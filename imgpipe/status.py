"""What became of a shot: the one status vocabulary of capture, processing, the dataset and the workbench.

Below both the capture engine (verdicts, re-shoots, the run's result) and the dataset
(``manifest.csv``'s ``status`` column), so neither passes plain strings. A ``str`` enum: it
compares equal to, and serialises as, its value (``Status.OK == "ok"``).
"""

from __future__ import annotations

from enum import Enum

__all__ = ["Status"]


class Status(str, Enum):
    """What became of a shot.

    ``ok``: output written; ``flagged``: written, but image QA failed;
    ``quarantined``: not written (bad file, rejected fit, wrong region, QA
    with ``--strict``, a region not ready...); ``failed``: the output could
    not be made or written (a full disk, a processing error); ``skipped``:
    superseded by a re-shoot.
    """

    OK = "ok"
    FLAGGED = "flagged"
    QUARANTINED = "quarantined"
    FAILED = "failed"
    SKIPPED = "skipped"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @property
    def written(self) -> bool:
        """An output exists for this status (ok or flagged)."""
        return self in (Status.OK, Status.FLAGGED)
