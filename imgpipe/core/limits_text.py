"""How a reason shows a measured value against the limit it is past (QA, registration, residual field)."""

from __future__ import annotations

import math

__all__ = ["shown_past"]


def shown_past(value: float, limit: float, digits: int, *, percent: bool = False, limit_text: str = "") -> str:
    """``value`` as a message shows it against the ``limit`` it is past, with ``digits`` decimals or as many
    more (up to 6) as it takes to read as past it: 0.7512 against 0.75 is "0.751", never "0.75 > 0.75".

    ``percent``: a fraction shown in % (format ``.N%``); ``limit_text``: the limit as the message shows it
    (default: ``limit`` with ``digits`` decimals, the same format).
    """
    def fmt(x: float, d: int) -> str:
        return f"{x:.{d}%}" if percent else f"{x:.{d}f}"

    lim = float((limit_text or fmt(limit, digits)).rstrip("%"))
    if not math.isfinite(value):
        return fmt(value, digits)
    for d in range(digits, digits + 7):
        v = fmt(value, d)
        shown = float(v.rstrip("%"))
        if (shown > lim) if value > limit else (shown < lim):
            return v
    return v
