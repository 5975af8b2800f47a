"""The run report: one self-contained HTML file next to a processed run's outputs.

``write_report(run_out_dir)`` reads the dataset manifest ``manifest.csv``
(through :mod:`imgpipe.dataset.records`) and writes
``report.html`` with every image embedded (no network, no side files):

- a contact sheet of the outputs with status badges and reasons;
- per shot, the input thumbnail with the region's mask outline mapped into
  the shot by the inverse of the registration (calibration -> shot px), the
  transform (shift px, rotation deg, scale), inliers and RMSE, QA metrics;
- plots: registration shift/rotation per region over the sibling runs of the
  same part (drift of gripper or stage), and QA metrics against thresholds.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from imgpipe.config import ConfigError, Part, QAThresholds, jsonable
from imgpipe.core.masks import mask_from_image, rasterize
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image
from imgpipe.dataset.records import (
    RunInfo,
    ShotRecord,
    input_path,
    output_path,
    read_dataset_manifest,
    run_info,
    sibling_runs,
)
from imgpipe.dataset.report import plots
from imgpipe.dataset.report.html import ReportData, Shot, render
from imgpipe.config import load_workspace_part
from imgpipe.workspace import REPORT_NAME, Workspace, part_folder

__all__ = ["REPORT", "write_report", "build_report", "mask_outline_in_shot"]

REPORT = REPORT_NAME
_SHEET_PX = 220
_INPUT_PX = 360
_OUTLINE_BGR = {"ok": (60, 220, 60), "flagged": (0, 160, 255), "quarantined": (40, 40, 230)}


def _jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def _fit(img: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    """Resize to ``width`` px (keeping aspect); returns the image and the factor new/old."""
    f = width / img.shape[1]
    if f >= 1:
        return img, 1.0
    return cv2.resize(img, (width, max(1, round(img.shape[0] * f))), interpolation=cv2.INTER_AREA), f


def mask_outline_in_shot(contours: list[np.ndarray], H: np.ndarray) -> list[np.ndarray]:
    """Map mask contours from calibration px into shot px (full res) with ``inv(H)``.

    Parameters
    ----------
    contours : (n, 2) arrays of (x, y), calibration px.
    H : 3x3, shot px -> calibration px (the manifest's matrix).

    Returns
    -------
    list of (n, 2) arrays, shot px.
    """
    Hi = np.linalg.inv(np.asarray(H, np.float64))
    out = []
    for c in contours:
        p = np.c_[c, np.ones(len(c))] @ Hi.T
        out.append(p[:, :2] / p[:, 2:3])
    return out


def _densify(c: np.ndarray, step: float = 8.0) -> np.ndarray:
    # A homography bends straight edges only under perspective; sampling the edges keeps the drawn outline right.
    pts = [c[0]]
    for a, b in zip(c, np.roll(c, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts += [a + (b - a) * t for t in np.linspace(0, 1, n + 1)[1:]]
    return np.asarray(pts)


def _region_contours(part: Part, region_id: int) -> list[np.ndarray]:
    region = part.region(region_id)
    spec = region.mask
    if spec is None or region.calibration is None:
        raise ValueError(f"region {region_id} has no {'mask' if spec is None else 'calibration image'} yet")
    if spec.kind == "image":
        m = mask_from_image(read_image(spec.path, allow_gray=True).image)
    else:
        m = rasterize(spec, image_size(region.calibration))
    # Outer contours and holes (a bore in the part), calibration px.
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    return [_densify(c[:, 0, :].astype(np.float64)) for c in contours if len(c) >= 2]


def _load_part(info: RunInfo) -> Optional[Part]:
    if info.workspace is None or info.part is None:
        return None
    try:
        return load_workspace_part(Workspace(info.workspace), info.part)
    except (ConfigError, OSError):
        return None


def _input_thumb(rec: ShotRecord, info: RunInfo, part: Optional[Part], cache: dict) -> tuple[Optional[bytes], str]:
    src = input_path(rec, info)
    if src is None:
        return None, "input shot not found"
    try:
        # 1/8 (a DCT-domain JPEG decode) unless the shot is small: keep the thumbnail sharp.
        r = 8 if src.suffix.lower() in (".jpg", ".jpeg") else 1
        while r > 1 and image_size(src)[0] / r < _INPUT_PX:
            r //= 2
        d = read_image(src, reduction=r, allow_gray=True)
    except ImageError as e:
        return None, str(e)
    img, f = _fit(d.image, _INPUT_PX)
    # full-res shot px -> thumbnail px (pixel centres at integers)
    s = img.shape[1] / d.full_size[0]
    note = ""
    H = rec.matrix
    k = rec.region
    if H is None:
        note = "no registration: mask outline not drawn"
    elif part is None:
        note = "part definition not found: mask outline not drawn"
    else:
        if k not in cache:
            try:
                cache[k] = _region_contours(part, k)
            except (KeyError, ValueError, ImageError, OSError) as e:
                cache[k] = f"mask unavailable ({e})"
        cont = cache[k]
        if isinstance(cont, str):
            note = cont
        else:
            try:
                shot_pts = mask_outline_in_shot(cont, H)
            except np.linalg.LinAlgError:
                shot_pts, note = [], "singular matrix: mask outline not drawn"
            colour = _OUTLINE_BGR.get(rec.status.value, (255, 255, 255))
            lines = [np.round(((p + 0.5) * s - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2) for p in shot_pts]
            img = img.copy()
            cv2.polylines(img, lines, True, colour, 2, cv2.LINE_AA, shift=4)
    return _jpeg(img), note


def _output_thumb(rec: ShotRecord, out_dir: Path, report_dir: Path) -> tuple[Optional[bytes], Optional[str]]:
    p = output_path(rec, out_dir)
    if p is None:
        return None, None
    try:
        img = read_image(p, allow_gray=True).image
    except ImageError:
        return None, None
    img, _ = _fit(img, _SHEET_PX)
    return _jpeg(img), os.path.relpath(p, report_dir).replace(os.sep, "/")


#: ``progress(done, total, what)``: the report's steps (one per shot, then one per plot).
ReportProgress = Callable[[int, int, str], None]


def build_report(run_out_dir: Path | str, *, workspace: Path | str | None = None, part: Optional[int] = None,
                 progress: Optional[ReportProgress] = None) -> ReportData:
    """Gather everything the report shows (see :func:`write_report`)."""
    info = run_info(run_out_dir, part=part, workspace=workspace)
    rows = read_dataset_manifest(info.out_dir)
    rows.sort(key=lambda r: r.region or 0)
    part_def = _load_part(info)
    thresholds = part_def.qa if part_def is not None else QAThresholds()
    notes = []
    if part_def is None:
        notes.append("part definition not found (the run is not under <workspace>/dataset/part_<N>/); default QA thresholds shown")
    cache: dict = {}
    shots = []
    steps = len(rows) + 2
    for i, r in enumerate(rows):
        if progress:
            progress(i, steps, f"shot {r.file}")
        sheet, href = _output_thumb(r, info.out_dir, info.out_dir)
        inp, note = _input_thumb(r, info, part_def, cache)
        shots.append(Shot(record=r, output_thumb=sheet, output_href=href, input_thumb=inp, input_note=note))
    runs = []
    for d in sibling_runs(info):
        try:
            runs.append((d.name, rows if d == info.out_dir else read_dataset_manifest(d)))
        except ConfigError as e:
            notes.append(str(e))
    if not runs:
        runs = [(info.run, rows)]
    figs = []
    for i, (title, make) in enumerate((
        ("Registration drift over runs of this part", lambda: plots.drift_plot(runs, current=info.run)),
        ("QA metrics per region", lambda: plots.qa_plot(rows, thresholds)),
    )):
        if progress:
            progress(len(rows) + i, steps, f"plot: {title}")
        try:
            figs.append((title, make()))
        except Exception as e:  # a plot is an extra: the report (and the process run that writes it) goes on
            notes.append(f"plot '{title}' failed: {type(e).__name__}: {e}")
    title = f"imgpipe run report: {part_folder(info.part) + '/' if info.part is not None else ''}{info.run}"
    return ReportData(
        title=title,
        part=info.part,
        run=info.run,
        generated=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        shots=shots,
        thresholds=jsonable(thresholds),
        plots=figs,
        notes=notes,
        runs=[n for n, _ in runs],
        trends=plots.drift_trends(runs),
    )


def write_report(run_out_dir: Path | str, *, workspace: Path | str | None = None, part: Optional[int] = None,
                 progress: Optional[ReportProgress] = None) -> Path:
    """Write ``<run_out_dir>/report.html`` (atomically) and return its path.

    Parameters
    ----------
    run_out_dir : a processed run: ``manifest.csv`` and its outputs.
    workspace, part : where the part definition and input shots are; by
        default inferred from ``<workspace>/dataset/part_<N>/<run>/``.
        Without them the report has no mask outlines and uses default thresholds.
    progress : called as ``progress(done, total, what)`` while the report is built.

    Raises
    ------
    ConfigError : no readable manifest.csv in ``run_out_dir``.
    """
    data = build_report(run_out_dir, workspace=workspace, part=part, progress=progress)
    path = Path(run_out_dir) / REPORT
    atomic_write_bytes(path, render(data).encode("utf-8"))
    if progress:
        n = len(data.shots) + 2
        progress(n, n, "written")
    return path
