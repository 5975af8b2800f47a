"""One shot: the task a worker gets, the one worker function, and the one way to submit it.

Live processing (:mod:`imgpipe.dataset.live`), the batch
(:mod:`imgpipe.dataset.batch`) and a dask cluster
(:mod:`imgpipe.dataset.cluster`) all build a :class:`ShotTask` in the parent
(:class:`ShotTasks`: each region's fingerprint and calibration pose resolved
once, there) and hand it to :func:`submit_shot`, which runs :func:`run_shot`
on the executor: the shot is decoded once (JPEG at the reduced scale its
output needs), registered against its region's cached calibration features,
turned into the output in one composed warp, checked (fit plausibility and
image QA) and written atomically. The worker reads the shot, the part's
calibration image, mask and mesh, and the feature cache; it does not look for
a workspace, cell.toml or a calibration journal.
"""

from __future__ import annotations

import hashlib
import os
import time
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from imgpipe.config import ConfigError, Limits, Part
from imgpipe.core import qa
from imgpipe.core.register import prepare_reference, register
from imgpipe.core.output import render_output
from imgpipe.core.residual import render_output_residual
from imgpipe.dataset import twin
from imgpipe.dataset.records import Registration, ShotRecord, Status
from imgpipe.dataset.regions import RegionContext, cached_region, load_region, region_fingerprint, region_hashes
from imgpipe.dataset.report.thumbs import input_thumbnail, output_thumbnail, thumb_paths
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image, write_png
from imgpipe.workspace import Workspace

__all__ = ["ShotTask", "ShotTasks", "run_shot", "submit_shot", "prepare_regions", "process_shot", "register_pair",
           "PostProcess", "CalibrationPose"]

#: A step after a shot's output is written (e.g. scoring it for defects): called in the worker as
#: ``after(task, record)`` for each record with an output (ok or flagged), it returns the record to
#: keep. It travels with the task, so it must pickle by reference (a module-level function).
PostProcess = Callable[["ShotTask", ShotRecord], ShotRecord]

#: A calibration image's camera pose as a task carries it: ``T_camera_part`` (4x4 nested tuples, mm:
#: part frame -> OpenCV camera frame) and where the robot's pose came from ("recorded" | "journal" | "taught").
CalibrationPose = tuple[tuple[tuple[float, ...], ...], str]

_UNRESOLVED = object()


@dataclass(frozen=True)
class ShotTask:
    """One shot to process, with everything the worker needs as values (picklable).

    Made by :class:`ShotTasks` in the parent and run by :func:`run_shot`
    wherever :func:`submit_shot` sends it (this process, the local pool, a
    dask worker).
    """

    #: The shot file, absolute (opened read-only).
    shot: Path
    #: The part definition as the parent loaded it: regions, calibration images, masks, settings.
    part: Part
    #: The region the shot shows.
    region: int
    #: Where the 500x500 output PNG goes (atomic write); None: not written.
    out_path: Optional[Path]
    #: The feature cache (``.imgpipe-cache/features/``); None: prepare the region in memory only.
    cache_dir: Optional[Path] = None
    #: The region's fingerprint (:func:`~imgpipe.dataset.regions.region_params`), hashed once in the
    #: parent; None: the worker hashes the calibration image and the mask itself.
    params: Optional[str] = None
    #: The calibration image's pose (:data:`CalibrationPose`), from
    #: :func:`imgpipe.dataset.twin.calibration_pose` in the parent; None: the homography only (no mesh,
    #: no mount, no pose).
    calibration_pose: Optional[CalibrationPose] = None
    #: Quarantine shots that QA flags instead of flagging them.
    strict: bool = False
    #: Also write the report's thumbnails of the shot beside ``out_path``.
    thumbs: bool = True
    #: Regions to prepare after this shot, ``(region, params)`` each: live processing's next region,
    #: prepared while the robot moves there.
    prefetch: tuple[tuple[int, Optional[str]], ...] = ()
    #: A step after the output is written (see :data:`PostProcess`); None: none.
    after: Optional[PostProcess] = None


def run_shot(task: ShotTask) -> ShotRecord:
    """The one shot worker (live, batch and cluster): process ``task``'s shot and return its record.

    The region's prepared calibration stays in this process's memory between
    shots (:func:`~imgpipe.dataset.regions.cached_region`).
    """
    ctx = cached_region(task.part, task.region, cache_dir=task.cache_dir, params=task.params)
    record = process_shot(task.shot, task.part, task.region, out_path=task.out_path, cache_dir=task.cache_dir,
                          strict=task.strict, context=ctx, thumbs=task.thumbs, calibration_pose=task.calibration_pose)
    if task.after is not None and record.output:
        record = task.after(task, record)
    prepare_regions(task.part, task.prefetch, task.cache_dir)
    return record


def submit_shot(executor: Executor, task: ShotTask) -> Future:
    """Submit one shot to ``executor``: the one place shots leave for a worker.

    Any :class:`concurrent.futures.Executor` whose futures resolve to
    :class:`ShotRecord` works: the local pool, the batch's inline executor,
    or a :class:`~imgpipe.dataset.cluster.ClusterPool`.
    """
    return executor.submit(run_shot, task)


def prepare_regions(part: Part, regions: Sequence[tuple[int, Optional[str]]], cache_dir: Optional[Path]) -> int:
    """Prepare regions ``(region, params)`` in this process ahead of their shots; returns the process id."""
    for region, params in regions:
        cached_region(part, region, cache_dir=cache_dir, params=params)
    return os.getpid()


class ShotTasks:
    """The :class:`ShotTask` of each shot of one part, made in the parent.

    Each region's fingerprint (its calibration image and mask hashed) and,
    for a part with a mesh, its calibration pose (cell.toml and the
    calibration runs' journals) are resolved here once per region, the pose
    only for a region that has a shot to process, so that workers get them
    as values.
    """

    def __init__(self, part: Part, *, workspace: Optional[Workspace], cache_dir: Optional[Path], strict: bool = False,
                 thumbs: bool = True, after: Optional[PostProcess] = None) -> None:
        self.part = part
        self.workspace = workspace
        self.cache_dir = cache_dir
        self.strict = strict
        self.thumbs = thumbs
        self.after = after
        self._hashes: dict[int, Optional[tuple[str, str]]] = {}
        self._poses: dict[int, Optional[CalibrationPose]] = {}
        self._cell: Any = _UNRESOLVED

    def params(self, region_id: int) -> Optional[str]:
        """The region's fingerprint (:func:`~imgpipe.dataset.regions.region_params`), None when it is not ready."""
        hashes = self._region_hashes(region_id)
        return None if hashes is None else region_fingerprint(self.part, region_id, *hashes)

    def task(self, shot: Path, region_id: int, out_path: Optional[Path], *, prefetch: Optional[int] = None) -> ShotTask:
        """The task of one shot of region ``region_id``; ``prefetch``: a region to prepare after it."""
        ahead = () if prefetch is None else ((prefetch, self.params(prefetch)),)
        return ShotTask(shot=Path(shot), part=self.part, region=region_id, out_path=out_path, cache_dir=self.cache_dir,
                        params=self.params(region_id), calibration_pose=self._pose(region_id), strict=self.strict,
                        thumbs=self.thumbs, prefetch=ahead, after=self.after)

    def _region_hashes(self, region_id: int) -> Optional[tuple[str, str]]:
        if region_id not in self._hashes:
            known = any(r.id == region_id for r in self.part.regions)  # else the worker quarantines the shot, saying why
            self._hashes[region_id] = region_hashes(self.part, region_id) if known else None
        return self._hashes[region_id]

    def _pose(self, region_id: int) -> Optional[CalibrationPose]:
        if self.part.mesh is None:  # a part without a mesh must not import the twin
            return None
        if region_id not in self._poses:
            hashes = self._region_hashes(region_id)
            if self._cell is _UNRESOLVED:
                self._cell = twin.workspace_cell(self.workspace, self.part)
            got = None if hashes is None else twin.calibration_pose(
                self.part, region_id, workspace=self.workspace, cell=self._cell, calibration_sha256=hashes[0])
            self._poses[region_id] = None if got is None else (tuple(tuple(float(v) for v in row) for row in got[0]), got[1])
        return self._poses[region_id]


def process_shot(
    path: Path,
    part: Part,
    region_id: int,
    *,
    out_path: Optional[Path] = None,
    cache_dir: Optional[Path] = None,
    strict: bool = False,
    context: Optional[RegionContext] = None,
    thumbs: bool = False,
    calibration_pose: Optional[CalibrationPose] = None,
) -> ShotRecord:
    """Register, mask, crop and resize one shot; write its output PNG.

    Parameters
    ----------
    path : the shot file (opened read-only).
    part, region_id : which calibration image and mask apply.
    out_path : where the 500x500 PNG goes (atomic write); None = do not write.
    strict : quarantine shots that QA flags instead of flagging them.
    context : a prepared :class:`RegionContext` (else one is loaded).
    thumbs : also write the report's thumbnails of this shot beside ``out_path``
        (:mod:`imgpipe.dataset.report.thumbs`), from the image decoded here.
    calibration_pose : for a part with a mesh, the calibration image's
        ``(T_camera_part, source)`` (:data:`CalibrationPose`, or the 4x4 array
        :func:`imgpipe.dataset.twin.calibration_pose` gives): the pose warp;
        None: the homography only.

    Returns
    -------
    The shot's :class:`~imgpipe.dataset.records.ShotRecord` (picklable).
    ``status`` is ``ok``, ``flagged`` (written, but QA failed),
    ``quarantined`` (not written; ``reason`` says why, one line) or
    ``failed`` (the output could not be written).
    """
    t0 = time.perf_counter()
    path = Path(path)
    got: dict = {}

    def done(status: Status, reason: Optional[str] = None) -> ShotRecord:
        return ShotRecord(file=path.name, region=region_id, status=status, reason=reason or "",
                          seconds=time.perf_counter() - t0, **got)

    try:
        with open(path, "rb") as f:  # read once: the hash is of exactly the bytes decoded below
            data = f.read()
        got["sha256"] = hashlib.sha256(data).hexdigest()
    except OSError as e:
        return done(Status.QUARANTINED, f"{path}: cannot read ({e.strerror})")
    try:
        part.region(region_id)
    except KeyError:
        return done(Status.QUARANTINED, f"{path}: region {region_id} is not in {part.source}; check the file name or the part")
    try:
        ctx = context or load_region(part, region_id, cache_dir=cache_dir)
    except (ImageError, ConfigError, OSError) as e:
        return done(Status.QUARANTINED, str(e))
    got["params"] = ctx.params
    try:
        dec = read_image(path, reduction=ctx.reduction, data=data, expect_size=ctx.size)  # checked on the header
    except ImageError as e:
        return done(Status.QUARANTINED, str(e))
    del data  # 11 MB per worker, not needed past the decode
    out: Optional[np.ndarray] = None
    fit = None

    def finish(status: Status, reason: Optional[str] = None) -> ShotRecord:
        if thumbs and out_path is not None:
            _write_thumbs(Path(out_path).parent, path.name, got["sha256"], status, dec, ctx,
                          fit.matrix if fit is not None and fit.ok else None, out if status.written else None)
        return done(status, reason)

    if dec.full_size != ctx.size:
        w, h = dec.full_size
        return finish(
            Status.QUARANTINED,
            f"{path}: size {w}x{h} px differs from the calibration image {ctx.size[0]}x{ctx.size[1]} px; check the camera's image size setting",
        )
    tw = twin.twin_region(part, region_id, ctx, calibration_pose)  # None unless the part has a mesh and a calibration pose
    fit = register(
        dec.image, ctx.reference, scale=1.0 / ctx.reduction, model=part.processing.model,
        limits=twin.fit_limits(part.limits_for(region_id), tw),
    )
    got["registration"] = _registration(fit)
    if not fit.ok:
        return finish(Status.QUARANTINED, f"{path}: registration rejected: {fit.reason}")
    field, problem = twin.correct(dec.image, ctx.reduction, fit.matrix, tw) if tw is not None else (None, None)
    values, truth_problem = twin.true_error_values(path, fit.matrix, field, tw)
    got.update(values)
    if truth_problem:
        got["warnings"] = (truth_problem,)
    if problem:
        return finish(Status.QUARANTINED, f"{path}: registration rejected: {problem}")
    if field is None:
        out = render_output(dec.image, fit.matrix, ctx.geometry, reduction=ctx.reduction)
    else:
        out = render_output_residual(dec.image, fit.matrix, field, ctx.geometry, reduction=ctx.reduction)
    status = Status.OK
    metrics = qa.measure(out, ctx.geometry.weights > 0.5, reference_sharpness=ctx.reference_sharpness, thresholds=part.qa)
    got["qa"] = {k: metrics[k] for k in qa.METRICS if k in metrics}
    reasons = qa.judge(metrics, part.qa)
    if reasons:
        status = Status.QUARANTINED if strict else Status.FLAGGED
    if status == Status.QUARANTINED:
        return finish(status, f"{path}: QA: " + "; ".join(reasons))
    if out_path is not None:
        try:
            write_png(out_path, out)
        except OSError as e:
            return finish(Status.FAILED, f"{out_path}: cannot write output ({e.strerror or e}); free disk space or fix permissions, then re-run")
        got["output"] = out_path.name
    return finish(status, "; ".join(reasons) if reasons else None)


def _registration(fit) -> Registration:
    # the fit as manifest.csv records it (a matrix only for an accepted fit)
    has_matrix = fit.matrix is not None
    return Registration(
        model=fit.model,
        matches=int(fit.matches),
        inliers=int(fit.inliers),
        inlier_ratio=float(fit.inlier_ratio),
        rmse_px=float(fit.rmse_px) if fit.rmse_px == fit.rmse_px else None,
        matrix=tuple(tuple(float(v) for v in r) for r in fit.matrix) if fit.ok else None,
        shift_x_px=float(fit.shift_px[0]) if has_matrix else None,
        shift_y_px=float(fit.shift_px[1]) if has_matrix else None,
        rotation_deg=float(fit.rotation_deg) if has_matrix else None,
        scale=float(fit.scale) if has_matrix else None,
    )


def _write_thumbs(out_dir: Path, file: str, sha: str, status: Status, dec, ctx: RegionContext,
                  H: Optional[np.ndarray], output: Optional[np.ndarray]) -> None:
    in_path, out_path = thumb_paths(out_dir, file, sha, status.value)
    try:
        jpeg, _ = input_thumbnail(dec.image, dec.full_size, contours=ctx.contours, H=H, status=status.value)
        atomic_write_bytes(in_path, jpeg, fsync=False)
        if output is not None:
            atomic_write_bytes(out_path, output_thumbnail(output), fsync=False)
        for old in in_path.parent.iterdir():  # earlier versions or verdicts of this shot
            if old.name.startswith(file + ".") and old not in (in_path, out_path):
                old.unlink()
    except (OSError, ValueError):
        pass  # a thumbnail is an extra: the report decodes the shot instead



def register_pair(calibration: Path | str, image: Path | str, *, model: str = "auto", limits=None):
    """Register one shot to one calibration image, both read from files.

    Returns the :class:`imgpipe.core.register.Registration` (matrix: IMAGE px ->
    CALIB px, full resolution).

    Raises
    ------
    ImageError : an unreadable file, or the two sizes differ.
    """
    size = image_size(calibration)
    # Register from a half-size decode where the image is large: the fit is refined to sub-pixel there.
    r = 2 if max(size) >= 2000 else 1
    cal = read_image(calibration, reduction=r)
    shot = read_image(image, reduction=r, expect_size=cal.full_size)
    if shot.full_size != cal.full_size:
        raise ImageError(
            f"{image}: size {shot.full_size[0]}x{shot.full_size[1]} px differs from the calibration image "
            f"{cal.full_size[0]}x{cal.full_size[1]} px; check the camera's image size setting"
        )
    ref = prepare_reference(cal.image, scale=1.0 / r, full_size=cal.full_size)
    return register(shot.image, ref, scale=1.0 / r, model=model, limits=limits or Limits())
