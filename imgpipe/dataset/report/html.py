"""The run report as one self-contained HTML page (images embedded as data: URIs, no network)."""

from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

from imgpipe.dataset.records import ShotRecord

__all__ = ["Shot", "ReportData", "render", "data_uri"]


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


@dataclass
class Shot:
    """One shot record with its rendered images."""

    record: ShotRecord
    #: JPEG bytes of the output thumbnail, or None when there is no output.
    output_thumb: Optional[bytes] = None
    #: Output path relative to the report (for the full-size link), or None.
    output_href: Optional[str] = None
    #: JPEG bytes of the input thumbnail with the mask outline, or None.
    input_thumb: Optional[bytes] = None
    #: Why there is no input thumbnail / outline, if so.
    input_note: str = ""
    #: The output's inspect.csv row (verdict, score, defects), or None when the run was not inspected.
    inspection: Optional[dict] = None
    #: JPEG bytes of the output with its defects outlined (a scored output), or None.
    defect_thumb: Optional[bytes] = None


@dataclass
class ReportData:
    title: str
    part: Optional[int]
    run: str
    generated: str
    shots: list[Shot]
    thresholds: dict
    #: (title, SVG text) per plot (:mod:`imgpipe.dataset.report.svg`).
    plots: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: Names of the runs of this part in the drift plot, oldest first.
    runs: list[str] = field(default_factory=list)
    #: Per-region drift trends (see :func:`imgpipe.dataset.report.plots.drift_trends`).
    trends: list[dict] = field(default_factory=list)
    #: A simulated run's usable coverage (:meth:`imgpipe.dataset.usable_coverage.UsableCoverage.to_dict`), else None.
    usable: Optional[dict] = None


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222;background:#fafafa}
h1{font-size:22px;margin:0 0 4px} h2{font-size:18px;margin:28px 0 10px;border-bottom:1px solid #ddd;padding-bottom:4px}
.meta{color:#666;font-size:13px}
.counts span{display:inline-block;margin-right:12px}
.sheet{display:grid;grid-template-columns:repeat(auto-fill,minmax(190px,1fr));gap:12px}
.card{background:#fff;border:1px solid #ddd;border-radius:6px;padding:6px;font-size:12px}
.card img,.card .noimg{width:100%;aspect-ratio:1/1;object-fit:contain;display:block;background:#eee}
.noimg{display:flex;align-items:center;justify-content:center;color:#888}
.badge{display:inline-block;padding:1px 7px;border-radius:9px;color:#fff;font-weight:600;font-size:11px}
.ok{background:#2e7d32}.flagged{background:#ef6c00}.quarantined{background:#c62828}.unknown{background:#555}
.reason{color:#a33;margin-top:3px;word-break:break-word}
.inspect{margin-top:2px}.inspect.defect b{color:#c62828}.inspect.good b{color:#2e7d32}
table{border-collapse:collapse;background:#fff;font-size:12px}
td,th{border:1px solid #ddd;padding:4px 6px;vertical-align:top;text-align:left}
th{background:#f0f0f0} td.num{text-align:right;font-variant-numeric:tabular-nums}
td.bad{background:#fde0dc;color:#a00;font-weight:600}
td img{width:320px;max-width:none;display:block}
.plot{max-width:100%;background:#fff;border:1px solid #ddd}
"""


def _e(v: object) -> str:
    return html.escape(str(v), quote=True)


def _badge(status: str) -> str:
    cls = status if status in ("ok", "flagged", "quarantined") else "unknown"
    return f'<span class="badge {cls}">{_e(status or "?")}</span>'


def _reason(rec: ShotRecord) -> str:
    """The record's reason without the leading "<path of the shot>: " the pipeline puts there."""
    r = rec.reason
    name = rec.file
    head, sep, rest = r.partition(": ")
    return rest if sep and name and head.endswith(name) else r


def _f(rec: ShotRecord, key: str, fmt: str) -> str:
    v = rec.number(key)
    return "&ndash;" if math.isnan(v) else format(v, fmt)


def _inspection(row: Optional[dict]) -> str:
    """A card's defect line: the verdict, the score (1.0 = the region's threshold) and the blobs."""
    if row is None:
        return ""
    verdict = str(row.get("verdict") or "?")
    score = row.get("score")
    blobs = len(row.get("defects") or [])
    what = f"score {score:.2f}" if isinstance(score, (int, float)) else "no model"
    if blobs:
        what += f", {blobs} blob{'s' if blobs != 1 else ''}"
    return f'<div class="inspect {_e(verdict)}">inspect: <b>{_e(verdict)}</b> ({_e(what)})</div>'


def _sheet(shots: Sequence[Shot]) -> str:
    cards = []
    for s in shots:
        r = s.record
        k = r.region or 0
        thumb = s.defect_thumb if s.defect_thumb is not None else s.output_thumb
        if thumb is not None:
            img = f'<img src="{data_uri(thumb, "image/jpeg")}" alt="region {k} output">'
            if s.output_href:
                img = f'<a href="{_e(s.output_href)}">{img}</a>'
        else:
            img = '<div class="noimg">no output</div>'
        reason = f'<div class="reason">{_e(_reason(r))}</div>' if r.reason else ""
        cards.append(
            f'<div class="card" id="sheet-{k}">{img}<div>region {k} {_badge(r.status.value)}</div>'
            f'{_inspection(s.inspection)}<div class="meta">{_e(r.file)}</div>{reason}</div>'
        )
    return '<div class="sheet">' + "".join(cards) + "</div>"


_QA_COLS = (
    ("sharpness_ratio", "sharp. ratio", ".2f"),
    ("luma_p1", "luma p1", ".0f"),
    ("luma_p50", "p50", ".0f"),
    ("luma_p99", "p99", ".0f"),
    ("clipped_dark", "clip dark", ".2%"),
    ("clipped_bright", "clip bright", ".2%"),
    ("glare_fraction", "glare", ".2%"),
    ("glare_blob_px", "glare blob px", ".0f"),
)


def _fails(key: str, v: float, t: dict) -> bool:
    """Whether metric ``key`` = ``v`` is outside the thresholds ``t`` (a QAThresholds dump)."""
    if math.isnan(v):
        return False
    rules = {
        "sharpness_ratio": lambda: v < t.get("min_sharpness_ratio", -math.inf),
        "luma_p50": lambda: v < t.get("min_median_luma", -math.inf) or v > t.get("max_median_luma", math.inf),
        "clipped_dark": lambda: v > t.get("max_clipped_dark", math.inf),
        "clipped_bright": lambda: v > t.get("max_clipped_bright", math.inf),
        "glare_fraction": lambda: v > t.get("max_glare_fraction", math.inf),
        "glare_blob_px": lambda: v > t.get("max_glare_blob_px", math.inf),
    }
    return bool(rules.get(key, lambda: False)())


def _shots_table(shots: Sequence[Shot], thresholds: Optional[dict] = None) -> str:
    head = (
        "<tr><th>region</th><th>input with registered mask</th><th>status</th><th>transform</th>"
        "<th>fit</th>" + "".join(f"<th>{_e(h)}</th>" for _, h, _ in _QA_COLS) + "</tr>"
    )
    body = []
    for s in shots:
        r = s.record
        k = r.region or 0
        if s.input_thumb is not None:
            thumb = f'<img src="{data_uri(s.input_thumb, "image/jpeg")}" alt="region {k} input">'
        else:
            thumb = ""
        note = f'<div class="meta">{_e(s.input_note)}</div>' if s.input_note else ""
        transform = (
            f"shift {_f(r, 'shift_x_px', '+.1f')}, {_f(r, 'shift_y_px', '+.1f')} px<br>"
            f"rotation {_f(r, 'rotation_deg', '+.3f')} deg<br>scale {_f(r, 'scale', '.4f')}"
        )
        fit = (
            f"model {_e(r.registration.model if r.registration else '') or '&ndash;'}<br>inliers {_f(r, 'inliers', '.0f')} / {_f(r, 'matches', '.0f')}"
            f" ({_f(r, 'inlier_ratio', '.0%')})<br>RMSE {_f(r, 'rmse_px', '.2f')} px"
        )
        reason = f'<div class="reason">{_e(_reason(r))}</div>' if r.reason else ""
        qa = "".join(
            f'<td class="num{" bad" if _fails(key, r.number(key), thresholds or {}) else ""}">{_f(r, key, fmt)}</td>'
            for key, _, fmt in _QA_COLS
        )
        body.append(
            f'<tr id="shot-{k}"><td>{k}<div class="meta">{_e(r.file)}</div></td><td>{thumb}{note}</td>'
            f"<td>{_badge(r.status.value)}{reason}</td><td>{transform}</td><td>{fit}</td>{qa}</tr>"
        )
    return "<table>" + head + "".join(body) + "</table>"


def _trends(trends: Sequence[dict]) -> str:
    if not trends:
        return '<p class="meta">drift trends need at least two processed runs of this part</p>'
    def cell(t: dict, key: str, fmt: str) -> str:
        v = t.get(key, math.nan)
        return "&ndash;" if math.isnan(v) else format(v, fmt)
    head = ("<tr><th>region</th><th>runs</th><th>shift x px/run</th><th>shift y px/run</th><th>rotation deg/run</th>"
            "<th>span x px</th><th>span y px</th><th>span deg</th></tr>")
    body = "".join(
        f'<tr id="trend-{t["region"]}"><td>{t["region"]}</td><td class="num">{t["runs"]}</td>'
        f'<td class="num">{cell(t, "shift_x_px_per_run", "+.2f")}</td><td class="num">{cell(t, "shift_y_px_per_run", "+.2f")}</td>'
        f'<td class="num">{cell(t, "rotation_deg_per_run", "+.4f")}</td><td class="num">{cell(t, "shift_x_px_span", ".2f")}</td>'
        f'<td class="num">{cell(t, "shift_y_px_span", ".2f")}</td><td class="num">{cell(t, "rotation_deg_span", ".4f")}</td></tr>'
        for t in trends
    )
    return ('<p class="meta">Least-squares trend per run: a steady non-zero trend is drift of the gripper or stage; '
            'a large span without a trend is repeatability.</p><table>' + head + body + "</table>")


def render(d: ReportData) -> str:
    """The whole page as a string."""
    counts: dict[str, int] = {}
    for s in d.shots:
        st = s.record.status.value
        counts[st] = counts.get(st, 0) + 1
    count_html = "".join(f"<span>{_badge(k)} {v}</span>" for k, v in sorted(counts.items()))
    verdicts: dict[str, int] = {}
    for s in d.shots:
        if s.inspection is not None:
            verdicts[str(s.inspection.get("verdict"))] = verdicts.get(str(s.inspection.get("verdict")), 0) + 1
    if verdicts:
        count_html += ('<span class="inspect-counts">inspect: '
                       + ", ".join(f"{v} {_e(k)}" for k, v in sorted(verdicts.items())) + "</span>")
    plots = "".join(
        f'<h3>{_e(title)}</h3><img class="plot" src="{data_uri(svg.encode("utf-8"), "image/svg+xml")}" alt="{_e(title)}">'
        for title, svg in d.plots
    )
    notes = "".join(f"<li>{_e(n)}</li>" for n in d.notes)
    thr = ", ".join(f"{_e(k)} = {_e(v)}" for k, v in d.thresholds.items())
    part = f"part {d.part}" if d.part is not None else "part ?"
    usable = ""
    if d.usable is not None:
        pred = "" if d.usable.get("predicted") is None else f"; predicted by part.toml {100 * d.usable['predicted']:.1f}%"
        usable = (f'<p class="usable" id="usable-coverage"><b>Usable coverage {100 * d.usable["measured"]:.1f}%</b> of the '
                  f"selected surface: inside an ok output's mask, glare-free and in focus, by the twin's truth "
                  f"({d.usable['samples']} samples{pred})</p>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(d.title)}</title><style>{_CSS}</style></head>
<body>
<h1>{_e(d.title)}</h1>
<div class="meta">{_e(part)} &middot; run {_e(d.run)} &middot; {len(d.shots)} shot(s) &middot; generated {_e(d.generated)}</div>
<p class="counts">{count_html}</p>
{usable}
{f'<ul class="meta">{notes}</ul>' if notes else ''}
<h2>Contact sheet</h2>
{_sheet(d.shots)}
<h2>Shots</h2>
<p class="meta">QA values outside this part's thresholds are highlighted. Input thumbnails show the region's mask mapped into the shot with the inverse of the registered transform
(calibration px &rarr; shot px). Shift and rotation are of the shot relative to the calibration image.</p>
{_shots_table(d.shots, d.thresholds)}
<h2>Plots</h2>
<p class="meta" id="runs">Runs of this part in the drift plot, oldest first: {_e(', '.join(d.runs) or d.run)}</p>
{plots or '<p class="meta">no plots</p>'}
<h3>Drift trends</h3>
{_trends(d.trends)}
<h2>QA thresholds</h2>
<p class="meta">{thr}</p>
</body></html>
"""
