"""Report plots: registration drift over runs (a matplotlib figure, its trends), the QA panels against thresholds.

Figures are built with :class:`matplotlib.figure.Figure` directly (no
pyplot global state), so this is safe to call from worker threads.
matplotlib is imported when a plot is made, not when the report module is
imported (it costs about 0.3 s, and ``imgpipe process`` imports the report).
"""

from __future__ import annotations

import colorsys
import math
from typing import Any, Sequence

from imgpipe.config import QAThresholds
from imgpipe.dataset.records import ShotRecord

__all__ = ["drift_figure", "drift_trends", "qa_panels", "region_colours", "STATUS_COLOURS"]

STATUS_COLOURS = {"ok": "#2e7d32", "flagged": "#ef6c00", "quarantined": "#c62828"}
_MARKERS = ("o", "s", "^", "D", "v", "P", "X")

Runs = Sequence[tuple[str, Sequence[ShotRecord]]]


def _figure(**kw: Any) -> Any:
    from matplotlib.figure import Figure  # heavy: only when a plot is made

    return Figure(**kw)


def _regions(records: Sequence[ShotRecord]) -> list[int]:
    return sorted({r.region for r in records if r.region})


def region_colours(regions: Sequence[int]) -> dict[int, tuple[str, str]]:
    """A (colour, marker) per region, all pairs distinct however many regions there are.

    Up to 20 regions: matplotlib's tab20 order (dark then light of each hue);
    beyond: hues spread evenly round the circle in 3 lightness bands, and the
    marker changes too, so neighbours stay apart.
    """
    n = len(regions)
    out = {}
    for i, k in enumerate(regions):
        if n <= 20:
            # tab20: 10 hues, each dark then light; the even entries first so few regions get the strong colours
            tab20 = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
                     "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7",
                     "#dbdb8d", "#9edae5")
            colour = tab20[i]
        else:
            h = (i * 0.618033988749895) % 1.0  # golden-ratio hue steps: consecutive regions far apart
            light = (0.35, 0.5, 0.65)[i % 3]
            r, g, b = colorsys.hls_to_rgb(h, light, 0.75)
            colour = "#%02x%02x%02x" % (round(255 * r), round(255 * g), round(255 * b))
        out[k] = (colour, _MARKERS[(i // 10) % len(_MARKERS)])
    return out


def drift_figure(runs: Runs, *, current: str | None = None) -> Any:
    """Registration shift (x, y, px) and rotation (deg) per region over runs of one part (a :class:`matplotlib.figure.Figure`)."""
    names = [n for n, _ in runs]
    regions = sorted({k for _, rows in runs for k in _regions(rows)})
    style = region_colours(regions)
    fig = _figure(figsize=(10, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    keys = (("shift_x_px", "shift x (px)"), ("shift_y_px", "shift y (px)"), ("rotation_deg", "rotation (deg)"))
    handles: dict[int, Any] = {}
    for ax, (key, label) in zip(axes, keys):
        for k in regions:
            xs, ys = [], []
            for i, (_, rows) in enumerate(runs):
                for r in rows:
                    v = r.number(key)
                    if r.region == k and not math.isnan(v):
                        xs.append(i)
                        ys.append(v)
            if xs:
                colour, marker = style[k]
                (line,) = ax.plot(xs, ys, marker=marker, ms=4, lw=1, color=colour, label=f"region {k}")
                handles.setdefault(k, line)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if current in names:
            ax.axvline(names.index(current), color="#888", lw=4, alpha=0.25)
    axes[-1].set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    axes[-1].set_xlabel("run")
    if handles:
        # One legend for the figure, beside all three panels: a legend on the top panel alone
        # made constrained layout narrow that panel only, leaving a gap beside the other two.
        ks = sorted(handles)
        fig.legend([handles[k] for k in ks], [f"region {k}" for k in ks], loc="outside right upper", fontsize=8,
                   ncols=1 + (len(ks) - 1) // 24)
    fig.suptitle(f"Registration per region over {len(names)} run(s) of this part")
    return fig


def drift_trends(runs: Runs) -> list[dict]:
    """Per region, the least-squares trend of shift and rotation over runs.

    Parameters
    ----------
    runs : (run name, shot records), oldest first; the x axis is the run index.

    Returns
    -------
    One dict per region seen in at least two runs: region, runs (count),
    shift_x_px_per_run, shift_y_px_per_run, rotation_deg_per_run (slopes), and
    shift_x_px_span, shift_y_px_span, rotation_deg_span (max - min).
    """
    out = []
    regions = sorted({k for _, rows in runs for k in _regions(rows)})
    for k in regions:
        rec: dict = {"region": k}
        n = 0
        for key in ("shift_x_px", "shift_y_px", "rotation_deg"):
            xs, ys = [], []
            for i, (_, rows) in enumerate(runs):
                for r in rows:
                    v = r.number(key)
                    if r.region == k and not math.isnan(v):
                        xs.append(float(i))
                        ys.append(v)
            n = max(n, len(set(xs)))
            if len(set(xs)) >= 2:
                mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
                sxx = sum((x - mx) ** 2 for x in xs)
                rec[f"{key}_per_run"] = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx
                rec[f"{key}_span"] = max(ys) - min(ys)
            else:
                rec[f"{key}_per_run"] = math.nan
                rec[f"{key}_span"] = math.nan
        rec["runs"] = n
        if n >= 2:
            out.append(rec)
    return out


def qa_panels(thresholds: QAThresholds) -> tuple[tuple[str, str, list[tuple[str, float]]], ...]:
    """The QA plot's panels: (metric, axis label, [("min" | "max", threshold)]), for both renderers."""
    t = thresholds
    return (
        ("sharpness_ratio", "sharpness / calibration", [("min", t.min_sharpness_ratio)]),
        ("luma_p50", "median luma", [("min", t.min_median_luma), ("max", t.max_median_luma)]),
        ("clipped_dark", f"fraction luma <= {t.dark_level}", [("max", t.max_clipped_dark)]),
        ("clipped_bright", f"fraction luma >= {t.bright_level}", [("max", t.max_clipped_bright)]),
        ("glare_fraction", "glare fraction", [("max", t.max_glare_fraction)]),
        ("glare_blob_px", "largest glare blob (px)", [("max", float(t.max_glare_blob_px))]),
    )
