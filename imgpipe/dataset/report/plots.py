"""Report plots (matplotlib, Agg, PNG bytes): registration drift over runs, QA metrics against thresholds.

Figures are built with :class:`matplotlib.figure.Figure` directly (no
pyplot global state), so this is safe to call from worker threads.
"""

from __future__ import annotations

import io
import math
from typing import Sequence

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from imgpipe.config import QAThresholds
from imgpipe.dataset.report.manifest import num, region_of

__all__ = ["drift_plot", "drift_trends", "qa_plot", "STATUS_COLOURS"]

STATUS_COLOURS = {"ok": "#2e7d32", "flagged": "#ef6c00", "quarantined": "#c62828"}


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=96)
    return buf.getvalue()


def drift_plot(runs: Sequence[tuple[str, Sequence[dict]]], *, current: str | None = None) -> bytes:
    """Registration shift (x, y, px) and rotation (deg) per region over runs of one part.

    Parameters
    ----------
    runs : (run name, manifest rows), oldest first.
    current : run name to highlight.

    Returns
    -------
    PNG bytes. A steady trend in one direction across runs is drift of the
    gripper or the stage; scatter alone is robot repeatability.
    """
    names = [n for n, _ in runs]
    regions = sorted({region_of(r) for _, rows in runs for r in rows} - {0})
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    keys = (("shift_x_px", "shift x (px)"), ("shift_y_px", "shift y (px)"), ("rotation_deg", "rotation (deg)"))
    for ax, (key, label) in zip(axes, keys):
        for k in regions:
            xs, ys = [], []
            for i, (_, rows) in enumerate(runs):
                for r in rows:
                    v = num(r, key)
                    if region_of(r) == k and not math.isnan(v):
                        xs.append(i)
                        ys.append(v)
            if xs:
                ax.plot(xs, ys, marker="o", ms=4, lw=1, label=f"region {k}")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if current in names:
            ax.axvline(names.index(current), color="#888", lw=4, alpha=0.25)
    axes[-1].set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    axes[-1].set_xlabel("run")
    if regions:
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.suptitle(f"Registration per region over {len(names)} run(s) of this part")
    return _png(fig)


def drift_trends(runs: Sequence[tuple[str, Sequence[dict]]]) -> list[dict]:
    """Per region, the least-squares trend of shift and rotation over runs.

    Parameters
    ----------
    runs : (run name, manifest rows), oldest first; the x axis is the run index.

    Returns
    -------
    One dict per region seen in at least two runs: region, runs (count),
    shift_x_px_per_run, shift_y_px_per_run, rotation_deg_per_run (slopes), and
    shift_x_px_span, shift_y_px_span, rotation_deg_span (max - min).
    """
    out = []
    regions = sorted({region_of(r) for _, rows in runs for r in rows} - {0})
    for k in regions:
        rec: dict = {"region": k}
        n = 0
        for key in ("shift_x_px", "shift_y_px", "rotation_deg"):
            xs, ys = [], []
            for i, (_, rows) in enumerate(runs):
                for r in rows:
                    v = num(r, key)
                    if region_of(r) == k and not math.isnan(v):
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


def qa_plot(rows: Sequence[dict], thresholds: QAThresholds) -> bytes:
    """QA metrics per region (one run), with the part's thresholds as lines.

    Points are coloured by shot status (ok / flagged / quarantined).
    """
    t = thresholds
    panels = (
        ("sharpness_ratio", "sharpness / calibration", [("min", t.min_sharpness_ratio)]),
        ("luma_p50", "median luma", [("min", t.min_median_luma), ("max", t.max_median_luma)]),
        ("clipped_dark", f"fraction luma <= {t.dark_level}", [("max", t.max_clipped_dark)]),
        ("clipped_bright", f"fraction luma >= {t.bright_level}", [("max", t.max_clipped_bright)]),
        ("glare_fraction", "glare fraction", [("max", t.max_glare_fraction)]),
        ("glare_blob_px", "largest glare blob (px)", [("max", float(t.max_glare_blob_px))]),
    )
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    axes = fig.subplots(3, 2).ravel()
    regions = sorted({region_of(r) for r in rows} - {0})
    for ax, (key, label, lines) in zip(axes, panels):
        for r in rows:
            v = num(r, key)
            if not math.isnan(v):
                ax.scatter([region_of(r)], [v], s=28, color=STATUS_COLOURS.get(r.get("status", ""), "#555"), zorder=3)
        for kind, value in lines:
            ax.axhline(value, color="#c62828", ls="--", lw=1)
            ax.annotate(f"{kind} {value:g}", (1.0, value), xycoords=("axes fraction", "data"), fontsize=7,
                        color="#c62828", ha="right", va="bottom")
        ax.set_title(label, fontsize=9)
        ax.grid(True, alpha=0.3)
        if regions:
            ax.set_xticks(regions)
        ax.set_xlabel("region", fontsize=8)
    handles = [axes[0].scatter([], [], color=c, label=s) for s, c in STATUS_COLOURS.items()]
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8)
    fig.suptitle("QA metrics per region against this part's thresholds (dashed)")
    return _png(fig)
