"""The report's plots as SVG text, drawn in the page: no plotting library, no seconds spent.

Same content as the matplotlib figures of :mod:`imgpipe.dataset.report.plots`
(kept for notebooks): registration shift x, y (px) and rotation (deg) per
region over the runs of a part, one colour and marker per region, one legend
beside all three panels; QA metrics per region coloured by status, with the
part's thresholds as dashed lines. Every point carries a ``<title>`` (its
region, run and value), shown by the browser on hover.
"""

from __future__ import annotations

import html
import math
from typing import Iterable, Sequence

from imgpipe.config import QAThresholds
from imgpipe.dataset.records import ShotRecord
from imgpipe.dataset.report.plots import STATUS_COLOURS, Runs, qa_panels, region_colours

__all__ = ["drift_svg", "qa_svg"]

_W = 960
_FONT = 'font-family="system-ui,sans-serif"'


def _e(s: object) -> str:
    return html.escape(str(s), quote=True)


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi - lo < 1e-12:
        lo, hi = lo - 1.0, hi + 1.0
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _range(values: Iterable[float]) -> tuple[float, float]:
    vs = [v for v in values if math.isfinite(v)]
    if not vs:
        return 0.0, 1.0
    lo, hi = min(vs), max(vs)
    pad = (hi - lo) * 0.08 or max(abs(hi) * 0.1, 1e-3)
    return lo - pad, hi + pad


def _marker(kind: str, x: float, y: float, colour: str, title: str, r: float = 3.5) -> str:
    t = f"<title>{_e(title)}</title>"
    if kind == "s":
        return f'<rect x="{x - r:.1f}" y="{y - r:.1f}" width="{2 * r:.1f}" height="{2 * r:.1f}" fill="{colour}">{t}</rect>'
    if kind in ("^", "v", "D", "P", "X"):
        pts = {
            "^": [(0, -r * 1.2), (r * 1.1, r * 0.8), (-r * 1.1, r * 0.8)],
            "v": [(0, r * 1.2), (r * 1.1, -r * 0.8), (-r * 1.1, -r * 0.8)],
            "D": [(0, -r * 1.3), (r * 1.3, 0), (0, r * 1.3), (-r * 1.3, 0)],
            "P": [(-r, -r * 0.4), (-r * 0.4, -r * 0.4), (-r * 0.4, -r), (r * 0.4, -r), (r * 0.4, -r * 0.4), (r, -r * 0.4),
                  (r, r * 0.4), (r * 0.4, r * 0.4), (r * 0.4, r), (-r * 0.4, r), (-r * 0.4, r * 0.4), (-r, r * 0.4)],
            "X": [(-r, -r * 0.6), (-r * 0.6, -r), (0, -r * 0.4), (r * 0.6, -r), (r, -r * 0.6), (r * 0.4, 0), (r, r * 0.6),
                  (r * 0.6, r), (0, r * 0.4), (-r * 0.6, r), (-r, r * 0.6), (-r * 0.4, 0)],
        }[kind]
        p = " ".join(f"{x + dx:.1f},{y + dy:.1f}" for dx, dy in pts)
        return f'<polygon points="{p}" fill="{colour}">{t}</polygon>'
    return f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r:.1f}" fill="{colour}">{t}</circle>'


class _Panel:
    """One axes box: data -> SVG px, with grid, ticks and a label."""

    def __init__(self, x0: float, y0: float, w: float, h: float, xr: tuple[float, float], yr: tuple[float, float]):
        self.x0, self.y0, self.w, self.h, self.xr, self.yr = x0, y0, w, h, xr, yr

    def x(self, v: float) -> float:
        a, b = self.xr
        return self.x0 + (v - a) / ((b - a) or 1) * self.w

    def y(self, v: float) -> float:
        a, b = self.yr
        return self.y0 + self.h - (v - a) / ((b - a) or 1) * self.h

    def frame(self, ylabel: str, *, xticks: Sequence[tuple[float, str]] = (), xlabel: str = "", rotate: bool = False) -> str:
        out = [f'<rect x="{self.x0}" y="{self.y0}" width="{self.w}" height="{self.h}" fill="#fff" stroke="#999"/>']
        for t in _nice_ticks(*self.yr):
            yy = self.y(t)
            out.append(f'<line x1="{self.x0}" x2="{self.x0 + self.w}" y1="{yy:.1f}" y2="{yy:.1f}" stroke="#e4e4e4"/>')
            out.append(f'<text x="{self.x0 - 4}" y="{yy + 3:.1f}" font-size="10" text-anchor="end" {_FONT}>{t:g}</text>')
        for v, label in xticks:
            xx = self.x(v)
            out.append(f'<line x1="{xx:.1f}" x2="{xx:.1f}" y1="{self.y0}" y2="{self.y0 + self.h}" stroke="#f0f0f0"/>')
            if rotate:
                out.append(f'<text transform="translate({xx:.1f},{self.y0 + self.h + 10}) rotate(30)" font-size="9" {_FONT}>{_e(label)}</text>')
            else:
                out.append(f'<text x="{xx:.1f}" y="{self.y0 + self.h + 12}" font-size="9" text-anchor="middle" {_FONT}>{_e(label)}</text>')
        out.append(f'<text x="{self.x0 + self.w / 2}" y="{self.y0 - 5}" font-size="11" text-anchor="middle" {_FONT}>{_e(ylabel)}</text>')
        if xlabel:
            out.append(f'<text x="{self.x0 + self.w / 2}" y="{self.y0 + self.h + 24}" font-size="10" text-anchor="middle" {_FONT}>{_e(xlabel)}</text>')
        return "".join(out)


def _svg(height: float, body: Iterable[str], title: str) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {_W} {height:.0f}" width="{_W}" height="{height:.0f}" '
            f'role="img"><title>{_e(title)}</title><rect width="100%" height="100%" fill="#fafafa"/>' + "".join(body) + "</svg>")


def drift_svg(runs: Runs, *, current: str | None = None) -> str:
    """Registration shift (x, y, px) and rotation (deg) per region over runs of one part, as SVG.

    Parameters
    ----------
    runs : (run name, shot records), oldest first; the x axis is the run index.
    current : run name to highlight (a grey band).
    """
    names = [n for n, _ in runs]
    regions = sorted({r.region for _, rows in runs for r in rows if r.region})
    style = region_colours(regions)
    ncols = 1 + (len(regions) - 1) // 24 if regions else 1
    legend_w = 90 * ncols
    left, top, ph, gap = 60, 30, 150, 28
    pw = _W - left - legend_w - 20
    xr = (-0.5, max(len(names) - 0.5, 0.5))
    keys = (("shift_x_px", "shift x (px)"), ("shift_y_px", "shift y (px)"), ("rotation_deg", "rotation (deg)"))
    body = [f'<text x="{_W / 2}" y="16" font-size="13" text-anchor="middle" {_FONT}>'
            f"Registration per region over {len(names)} run(s) of this part</text>"]
    for i, (key, label) in enumerate(keys):
        series = {k: [(j, r.number(key)) for j, (_, rows) in enumerate(runs) for r in rows if r.region == k] for k in regions}
        series = {k: [(j, v) for j, v in pts if not math.isnan(v)] for k, pts in series.items()}
        p = _Panel(left, top + i * (ph + gap), pw, ph, xr, _range(v for pts in series.values() for _, v in pts))
        last = i == len(keys) - 1
        body.append(p.frame(label, xticks=[(j, n) for j, n in enumerate(names)] if last else (), rotate=True))
        if current in names:
            xx = p.x(names.index(current))
            body.append(f'<rect x="{xx - 4:.1f}" y="{p.y0}" width="8" height="{p.h}" fill="#888" opacity="0.25"/>')
        for k, pts in series.items():
            if not pts:
                continue
            colour, marker = style[k]
            line = " ".join(f"{p.x(j):.1f},{p.y(v):.1f}" for j, v in pts)
            body.append(f'<polyline class="series" data-region="{k}" points="{line}" fill="none" stroke="{colour}" stroke-width="1"/>')
            body += [_marker(marker, p.x(j), p.y(v), colour, f"region {k}, {names[j]}: {label} {v:.4g}") for j, v in pts]
    # one legend for all three panels, beside them
    lx0 = left + pw + 16
    for n, k in enumerate(regions):
        colour, marker = style[k]
        lx, ly = lx0 + (n // 24) * 90, top + 6 + (n % 24) * 14
        body.append(f'<g class="legend-entry">{_marker(marker, lx + 5, ly, colour, f"region {k}")}'
                    f'<text x="{lx + 14}" y="{ly + 3.5}" font-size="10" {_FONT}>region {k}</text></g>')
    height = top + 3 * (ph + gap) + 50
    return _svg(height, body, "Registration drift over runs of this part")


def qa_svg(rows: Sequence[ShotRecord], thresholds: QAThresholds) -> str:
    """QA metrics per region (one run), with the part's thresholds as dashed lines, as SVG.

    Points are coloured by shot status (ok / flagged / quarantined).
    """
    panels = qa_panels(thresholds)
    regions = sorted({r.region for r in rows if r.region})
    xr = (min(regions) - 0.7, max(regions) + 0.7) if regions else (0.0, 1.0)
    left, top, pw, ph, gx, gy = 60, 30, (_W - 60 - 40 - 60) / 2, 140, 60, 48
    body = [f'<text x="{_W / 2}" y="16" font-size="13" text-anchor="middle" {_FONT}>'
            "QA metrics per region against this part's thresholds (dashed)</text>"]
    for i, (key, label, lines) in enumerate(panels):
        pts = [(r.region, r.number(key), r.status.value) for r in rows if r.region]
        pts = [(k, v, s) for k, v, s in pts if not math.isnan(v)]
        limits = [v for _, v in lines if math.isfinite(v)]
        p = _Panel(left + (i % 2) * (pw + gx), top + (i // 2) * (ph + gy), pw, ph, xr, _range([v for _, v, _ in pts] + limits))
        body.append(p.frame(label, xticks=[(k, str(k)) for k in regions], xlabel="region"))
        for kind, value in lines:
            if math.isfinite(value) and p.yr[0] <= value <= p.yr[1]:
                yy = p.y(value)
                body.append(f'<line class="threshold" x1="{p.x0}" x2="{p.x0 + p.w}" y1="{yy:.1f}" y2="{yy:.1f}" stroke="#c62828" '
                            f'stroke-dasharray="5,3"/><text x="{p.x0 + p.w - 2}" y="{yy - 3:.1f}" font-size="9" fill="#c62828" '
                            f'text-anchor="end" {_FONT}>{kind} {value:g}</text>')
        body += [_marker("o", p.x(k), p.y(v), STATUS_COLOURS.get(s, "#555"), f"region {k} ({s}): {label} {v:.4g}") for k, v, s in pts]
    ly = top + 3 * (ph + gy) - 6
    for n, (s, c) in enumerate(STATUS_COLOURS.items()):
        lx = _W / 2 - 150 + n * 110
        body.append(f'{_marker("o", lx, ly, c, s)}<text x="{lx + 8}" y="{ly + 3.5}" font-size="10" {_FONT}>{s}</text>')
    return _svg(ly + 16, body, "QA metrics per region")
