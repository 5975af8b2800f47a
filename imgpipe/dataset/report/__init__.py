"""The run report: one self-contained HTML file next to a processed run's outputs.

``write_report(run_out_dir)`` reads the dataset manifest ``manifest.csv``
(through :mod:`imgpipe.dataset.records`) and writes
``report.html`` with every image embedded (no network, no side files):

- a contact sheet of the outputs with status badges and reasons;
- per shot, the input thumbnail with the region's mask outline mapped into
  the shot by the inverse of the registration (calibration -> shot px), the
  transform (shift px, rotation deg, scale), inliers and RMSE, QA metrics;
- plots: registration shift/rotation per region over the sibling runs of the
  same part (drift of gripper or stage), and QA metrics against thresholds;
- a simulated run (a truth beside its shots): the usable coverage measured on the twin and
  predicted by part.toml (:func:`imgpipe.dataset.usable_coverage.measure_usable_coverage`).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
from pathlib import Path
from typing import Callable, Optional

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
from imgpipe.dataset.report import plots, svg
from imgpipe.dataset.report.thumbs import (
    INPUT_PX,
    contours_of_mask,
    input_thumbnail,
    mask_outline_in_shot,
    defect_thumbnail,
    output_thumbnail,
    placeholder_thumbnail,
    thumb_paths,
)
from imgpipe.dataset.report.html import ReportData, Shot, render
from imgpipe.config import load_workspace_part
from imgpipe.dataset.scores import read_inspect_csv
import imgpipe.dataset as dataset_face
from imgpipe.errors import ImgpipeError
from imgpipe.workspace import INSPECT_NAME, REPORT_NAME, Workspace, anomaly_name, part_folder

__all__ = ["REPORT", "write_report", "build_report", "mask_outline_in_shot"]

REPORT = REPORT_NAME


def _region_contours(part: Part, region_id: int) -> list[np.ndarray]:
    region = part.region(region_id)
    spec = region.mask
    if spec is None or region.calibration is None:
        raise ValueError(f"region {region_id} has no {'mask' if spec is None else 'calibration image'} yet")
    if spec.kind == "image":
        m = mask_from_image(read_image(spec.path, allow_gray=True).image)
    else:
        m = rasterize(spec, image_size(region.calibration))
    return contours_of_mask(m)


def _load_part(info: RunInfo) -> Optional[Part]:
    if info.workspace is None or info.part is None:
        return None
    try:
        return load_workspace_part(Workspace(info.workspace), info.part)
    except (ConfigError, OSError):
        return None


def _input_thumb(rec: ShotRecord, info: RunInfo, part: Optional[Part], cache: dict) -> tuple[Optional[bytes], str]:
    """Fallback for a run without worker-made thumbnails: decode the shot again, if it was accepted.

    A refused shot (quarantined, skipped, failed) may be anything (a 9999x9999 px PNG of the wrong
    size is 300 MB decoded): it gets the placeholder; so does a shot whose bytes changed since."""
    if not rec.status.written:
        return placeholder_thumbnail(f"{rec.status.value}: not decoded"), f"not decoded: the shot is {rec.status.value}"
    src = input_path(rec, info)
    if src is None:
        return None, "input shot not found"
    try:
        data = src.read_bytes()
    except OSError as e:
        return None, f"{src}: cannot read ({e.strerror})"
    if rec.sha256 and hashlib.sha256(data).hexdigest() != rec.sha256:
        return placeholder_thumbnail("changed: not decoded"), f"{src.name}: changed since it was processed (SHA-256); not decoded"
    try:
        # 1/8 (a DCT-domain JPEG decode) unless the shot is small: keep the thumbnail sharp.
        r = 8 if src.suffix.lower() in (".jpg", ".jpeg") else 1
        while r > 1 and image_size(src)[0] / r < INPUT_PX:
            r //= 2
        d = read_image(src, reduction=r, allow_gray=True, data=data)
    except ImageError as e:
        return None, str(e)
    del data
    contours = None
    k = rec.region
    if rec.matrix is not None and part is not None:
        if k not in cache:
            try:
                cache[k] = _region_contours(part, k)
            except (KeyError, ValueError, ImageError, OSError) as e:
                cache[k] = f"mask unavailable ({e})"
        if isinstance(cache[k], str):
            img, _ = input_thumbnail(d.image, d.full_size, contours=None, H=None, status=rec.status.value)
            return img, cache[k]
        contours = cache[k]
    return input_thumbnail(d.image, d.full_size, contours=contours, H=rec.matrix, status=rec.status.value)


def _read_thumb(path: Path) -> Optional[bytes]:
    try:
        return path.read_bytes()
    except OSError:
        return None


def _output_thumb(rec: ShotRecord, out_dir: Path, report_dir: Path, made: Optional[bytes]) -> tuple[Optional[bytes], Optional[str]]:
    p = output_path(rec, out_dir) if rec.status.written else None  # a file left by an earlier verdict is not this shot's
    if p is None:
        return None, None
    href = os.path.relpath(p, report_dir).replace(os.sep, "/")
    if made is not None:
        return made, href
    try:
        img = read_image(p, allow_gray=True).image
    except ImageError:
        return None, None
    return output_thumbnail(img), href


def _inspections(out_dir: Path, notes: list[str]) -> dict[str, dict]:
    """inspect.csv's rows by shot file ({} when the run was not inspected; an unreadable file is a note)."""
    path = out_dir / INSPECT_NAME
    if not path.is_file():
        return {}
    try:
        return {r["file"]: r for r in read_inspect_csv(path)}
    except (OSError, ValueError, KeyError) as e:
        notes.append(f"{path}: not read ({type(e).__name__}: {e}); the defects are not shown")
        return {}


def _defect_thumb(rec: ShotRecord, row: Optional[dict], out_dir: Path) -> Optional[bytes]:
    """The output with its anomaly map's defects outlined, for a scored output whose map is there (else None)."""
    if row is None or row.get("score") is None or not rec.status.written or rec.region is None:
        return None
    out = output_path(rec, out_dir)
    try:
        output = read_image(out, allow_gray=True).image if out is not None else None
        anomaly = read_image(out_dir / anomaly_name(rec.region), allow_gray=True).image
        return defect_thumbnail(output, anomaly) if output is not None else None
    except (ImageError, ValueError):
        return None


def _usable(info: RunInfo, notes: list[str]) -> Optional[dict]:
    """The usable coverage of a simulated run (:meth:`UsableCoverage.to_dict`), None for a real run (no truth
    beside its shots) or one whose part is unknown; a failure to measure it is a note."""
    if info.workspace is None or info.part is None:
        return None
    ws = Workspace(info.workspace)
    if not any((ws.capture_dir(info.part) / info.run).glob("*.truth.json")):
        return None
    try:
        u = dataset_face.measure_usable_coverage(ws, info.part, info.run, predicted=True)
    except ImgpipeError as e:
        notes.append(f"usable coverage not measured: {e}")
        return None
    return u.to_dict() if u.fraction is not None else None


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
    inspected = _inspections(info.out_dir, notes)
    steps = len(rows) + 2
    for i, r in enumerate(rows):
        if progress:
            progress(i, steps, f"shot {r.file}")
        in_path, out_path = thumb_paths(info.out_dir, r.file, r.sha256, r.status.value)
        sheet, href = _output_thumb(r, info.out_dir, info.out_dir, _read_thumb(out_path) if r.status.written else None)
        inp = _read_thumb(in_path)  # drawn by the worker from the image it decoded
        if inp is not None:
            note = "no registration: mask outline not drawn" if r.matrix is None else ""
        else:
            inp, note = _input_thumb(r, info, part_def, cache)
        row = inspected.get(r.file) if r.status.written else None
        shots.append(Shot(record=r, output_thumb=sheet, output_href=href, input_thumb=inp, input_note=note,
                          inspection=row, defect_thumb=_defect_thumb(r, row, info.out_dir)))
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
        ("Registration drift over runs of this part", lambda: svg.drift_svg(runs, current=info.run)),
        ("QA metrics per region", lambda: svg.qa_svg(rows, thresholds)),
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
        usable=_usable(info, notes),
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
