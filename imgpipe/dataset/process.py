"""Batch processing of a capture run into classifier inputs.

A capture run folder (``capture/part_<N>/<run>/``) becomes
``<out>/part_<N>/<run>/region_<kk>.png`` plus the dataset manifest
``manifest.csv`` with one :class:`~imgpipe.dataset.records.ShotRecord` per
input (written and read only by :mod:`imgpipe.dataset.records`). Each shot
is decoded once (JPEG at the reduced scale its output needs), registered
against its region's cached calibration features, turned into the output in
one composed warp, checked (fit plausibility and image QA) and written
atomically. A shot that fails is quarantined with its reason;
the batch goes on. A re-run skips what is done; ``force`` redoes it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
import zipfile
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import cv2
import numpy as np

from imgpipe import __version__
from imgpipe.core import qa
from imgpipe.core import register as reg
from imgpipe.config import ConfigError, Limits, Part, Region, jsonable, load_part
from imgpipe.dataset import cluster
from imgpipe.dataset.pool import close_pool, get_pool
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image, sha256_file, write_png
from imgpipe.core.masks import MaskError, rasterize
from imgpipe.core.output import OutputGeometry, choose_reduction, output_geometry, render_output
from imgpipe.dataset.records import (
    Registration,
    ShotRecord,
    Status,
    read_dataset_manifest,
    record_order,
    write_dataset_manifest,
)
from imgpipe.dataset.report import write_report
from imgpipe.core.residual import render_output_residual
from imgpipe.dataset import twin
from imgpipe.dataset.report.thumbs import contours_of_mask, input_thumbnail, output_thumbnail, thumb_paths
from imgpipe.workspace import (
    DATASET_MANIFEST_NAME,
    LATEST,
    REPORT_NAME,
    RUN_RE,
    RUN_MANIFEST_NAME,
    Workspace,
    check_run_name,
    dataset_run_dir,
    output_name,
    parse_part_folder,
    part_folder,
    parse_shot_name,
)
from imgpipe.config import load_workspace_part

__all__ = [
    "ShotInput",
    "ProcessResult",
    "RegionContext",
    "discover_shots",
    "load_region",
    "process_shot",
    "process_run",
    "process_runs",
    "find_runs",
    "BatchResult",
    "submit_shot",
    "feature_cache_dir",
    "prune_feature_cache",
    "PruneResult",
    "DEFAULT_CACHE_MAX_MB",
    "region_params",
    "cached_region",
    "register_pair",
]

_PREFERRED_EXT = {".jpg": 0, ".jpeg": 0, ".tif": 1, ".tiff": 1, ".png": 2}


@dataclass(frozen=True)
class ShotInput:
    """One input of a run: the region it shows and its file (absolute)."""

    region: Optional[int]
    path: Path
    #: Set when the input cannot be processed at all (no region in the name...).
    problem: Optional[str] = None


@dataclass
class ProcessResult:
    """What :func:`process_run` made of a capture run."""

    part: int
    run: str
    out_dir: Path
    #: One record per input, in manifest order.
    records: list[ShotRecord] = field(default_factory=list)
    #: Records taken over unchanged from an earlier run.
    reused: int = 0
    seconds: float = 0.0
    #: Regions of the part with no shot in the run, ascending.
    missing_regions: list[int] = field(default_factory=list)
    #: The HTML report, when written.
    report: Optional[Path] = None
    #: One line, when the report could not be written (the dataset itself is complete).
    report_error: Optional[str] = None
    #: One line, when the last write of manifest.csv failed (a full disk): the file is behind.
    manifest_error: Optional[str] = None

    def count(self, status: Status | str) -> int:
        return sum(1 for r in self.records if r.status == status)

    def counts(self) -> dict[str, int]:
        """Records per status, every status listed (zeros included), in :class:`Status` order."""
        return {s.value: self.count(s) for s in Status}

    @property
    def ok(self) -> bool:
        """Every shot ok or flagged, and every region of the part shot."""
        return all(r.status.written for r in self.records) and not self.missing_regions and not self.manifest_error


# --------------------------------------------------------------------------- discovery


def discover_shots(run_dir: Path, *, part: Optional[int] = None) -> tuple[int, str, list[ShotInput]]:
    """Find a run's part, name and shots.

    With ``manifest.json`` its ``part``, ``run`` and ``shots`` are used;
    otherwise the part comes from the parent folder ``part_<N>`` (or
    ``part``) and each region from a ``region_<kk>.<ext>`` file name. Where a
    region has several files (RAW+JPEG, re-shoots ``_a<k>``), the newest
    attempt in the preferred format (JPEG, TIFF, PNG, raw) is used and the
    others are listed as superseded.

    Raises
    ------
    ConfigError : the folder is missing, or names no part.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir}: capture run folder not found; expected capture/part_<N>/<run>/")
    mpath = run_dir / RUN_MANIFEST_NAME
    if mpath.is_file():
        try:
            man = json.loads(mpath.read_text(encoding="utf-8"))
            mpart = int(man["part"])
            shots = [ShotInput(int(s["region"]), run_dir / str(s["file"])) for s in man["shots"]]
        except (ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"{mpath}: key {e}: expected {{'part': N, 'run': str, 'shots': [{{'region': k, 'file': str}}]}}") from None
        if part is not None and part != mpart:
            raise ConfigError(f"{mpath}: key 'part': manifest says part {mpart}, --part says {part}; drop --part or fix the manifest")
        for s in shots:
            if s.path.parent != run_dir:
                raise ConfigError(f"{mpath}: key 'shots': file {s.path.name!r} must be a plain file name inside the run folder")
        run = man.get("run", run_dir.name)
        try:  # the run name becomes a folder of the dataset: a path here would write anywhere
            check_run_name(run)
        except ConfigError as e:
            raise ConfigError(f"{mpath}: key 'run': {e}; fix the manifest or remove its 'run' key") from None
        return mpart, run, shots
    pid = part if part is not None else parse_part_folder(run_dir.parent.name)
    if pid is None:
        raise ConfigError(f"{run_dir}: cannot tell the part: no {RUN_MANIFEST_NAME} and the parent folder is not part_<N>; pass --part N")
    by_region: dict[int, list[Path]] = {}
    out: list[ShotInput] = []
    for f in sorted(run_dir.iterdir()):
        if not f.is_file() or f.name.startswith("."):
            continue
        named = parse_shot_name(f.name)
        if named:
            by_region.setdefault(named[0], []).append(f)
        elif f.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".cr2", ".dng"):
            out.append(ShotInput(None, f, f"file name does not name a region; rename it region_<kk>{f.suffix}"))
    for region, files in sorted(by_region.items()):

        def key(p: Path) -> tuple[int, int]:
            return (-parse_shot_name(p.name)[1], _PREFERRED_EXT.get(p.suffix.lower(), 3))

        files.sort(key=key)
        out.append(ShotInput(region, files[0]))
        for other in files[1:]:
            out.append(ShotInput(region, other, f"superseded by {files[0].name}"))
    return pid, run_dir.name, out


# --------------------------------------------------------------------------- per region


@dataclass
class RegionContext:
    """Everything one region's shots need, computed once per worker."""

    region: Region
    size: tuple[int, int]
    geometry: OutputGeometry
    reduction: int
    reference: object
    reference_sharpness: Optional[float]
    params: str
    #: The mask's outline (outer contours and holes, densified), calibration px: the report's overlay.
    contours: tuple = ()


def _params(part: Part, region: Region, cal_sha: str, mask_sha: str) -> str:
    spec = {
        "v": __version__,
        "cal": cal_sha,
        "mask": mask_sha,
        "processing": jsonable(part.processing),
        "limits": jsonable(part.limits_for(region.id)),
        "qa": jsonable(part.qa),
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def load_region(part: Part, region_id: int, *, cache_dir: Optional[Path] = None) -> RegionContext:
    """Prepare a region: mask, output geometry, decode reduction, calibration features.

    Everything is cached in ``cache_dir`` under a key made of the calibration
    image's and the mask's SHA-256 and the processing settings
    (:func:`region_params`), so a production shot costs one feature detection
    and no mask rasterisation.

    Raises
    ------
    ImageError : a region not ready yet (:func:`region_not_ready`), a missing or
        unusable calibration image or mask (messages name the file).
    """
    region = part.region(region_id)
    not_ready = region_not_ready(part, region_id)
    if not_ready:
        raise ImageError(not_ready)
    cal = region.calibration
    if not cal.is_file():
        raise ImageError(f"{cal}: calibration image not found; run 'imgpipe calibrate --part {part.id}' or fix region {region_id}'s calibration key")
    if region.mask.kind == "image" and not region.mask.path.is_file():
        raise ImageError(f"{region.mask.path}: mask image not found; fix region {region_id}'s mask key or add the file")
    params = region_params(part, region_id) or ""
    ref_path = geom_path = None
    if cache_dir is not None:
        ref_path, geom_path = cache_dir / f"{params}.ref", cache_dir / f"{params}.geom.npz"
        try:
            with np.load(geom_path) as g:
                geometry = OutputGeometry(
                    bbox=tuple(int(v) for v in g["bbox"]),
                    size=tuple(int(v) for v in g["out_size"]),
                    content=tuple(int(v) for v in g["content"]),
                    weights=g["weights"],
                )
                size, r, sharp = tuple(int(v) for v in g["size"]), int(g["reduction"]), float(g["reference_sharpness"])
                contours = tuple(np.split(g["contour_pts"], np.cumsum(g["contour_len"])[:-1])) if len(g["contour_len"]) else ()
            reference = reg.Reference.from_bytes(ref_path.read_bytes())
            _touch(ref_path, geom_path)
            return RegionContext(region, size, geometry, r, reference, sharp if sharp == sharp else None, params, contours)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            pass  # not cached yet, or a stale or corrupt entry: prepare it again
    size = image_size(cal)
    mask_img = read_image(region.mask.path, allow_gray=True).image if region.mask.kind == "image" else None
    try:
        mask = rasterize(region.mask, size, image=mask_img)
    except MaskError as e:
        where = region.mask.path if region.mask.kind == "image" else part.source
        raise ImageError(f"{where}: region {region_id}: {e}") from None
    geometry = output_geometry(mask, size=part.processing.output_size, aspect=part.processing.aspect)
    contours = tuple(contours_of_mask(mask))
    del mask
    r = choose_reduction(geometry)
    dec = read_image(cal, reduction=r)
    if dec.full_size != size:
        raise ImageError(f"{cal}: header size {size} differs from decoded size {dec.full_size}; re-make the calibration image")
    reference = reg.prepare_reference(dec.image, scale=1.0 / r, full_size=size)
    sharp = _sharpness(render_output(dec.image, np.eye(3), geometry, reduction=r), geometry)
    if cache_dir is not None:
        buf = io.BytesIO()
        np.savez(
            buf,
            bbox=geometry.bbox,
            out_size=geometry.size,
            content=geometry.content,
            weights=geometry.weights,
            size=size,
            reduction=r,
            reference_sharpness=np.nan if sharp is None else sharp,
            contour_pts=np.concatenate(contours) if contours else np.zeros((0, 2)),
            contour_len=np.array([len(c) for c in contours], dtype=np.int64),
        )
        try:
            atomic_write_bytes(ref_path, reference.to_bytes(), fsync=False)
            atomic_write_bytes(geom_path, buf.getvalue(), fsync=False)
        except OSError:
            pass  # the cache is an optimisation; a read-only workspace still processes
    return RegionContext(region, size, geometry, r, reference, sharp, params, contours)


def _touch(*paths: Path) -> None:
    # The feature cache is pruned least recently used first (prune_feature_cache): mark the use,
    # explicitly, since many file systems are mounted noatime or relatime.
    now = time.time_ns()
    for p in paths:
        try:
            os.utime(p, ns=(now, os.stat(p).st_mtime_ns))
        except OSError:
            pass


def region_not_ready(part: Part, region_id: int) -> Optional[str]:
    """Why a region of ``part`` cannot process shots yet (one line), or None.

    A region may be defined before its calibration image is shot or its mask
    drawn (``calibration`` / ``mask`` unset in part.toml).
    """
    region = part.region(region_id)
    if region.calibration is None:
        return f"region {region_id} has no calibration image yet; run imgpipe calibrate --part {part.id}"
    if region.mask is None:
        return f"region {region_id} has no mask yet; set region {region_id}'s mask key in {part.source}"
    return None


def _sharpness(image: np.ndarray, geometry: OutputGeometry) -> float:
    return float(qa.sharpness(image, geometry.weights > 0.5))


# --------------------------------------------------------------------------- per shot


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
    tw = twin.twin_region(part, region_id, ctx)  # None unless the part has a mesh and its calibration image a pose
    fit = reg.register(
        dec.image, ctx.reference, scale=1.0 / ctx.reduction, model=part.processing.model,
        limits=twin.fit_limits(part.limits_for(region_id), tw),
    )
    has_matrix = fit.matrix is not None
    got["registration"] = Registration(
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
    if not fit.ok:
        return finish(Status.QUARANTINED, f"{path}: registration rejected: {fit.reason}")
    field, problem = twin.correct(dec.image, ctx.reduction, fit.matrix, tw) if tw is not None else (None, None)
    got.update(twin.true_error_values(path, fit.matrix, field, tw))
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


# --------------------------------------------------------------------------- workers

_worker_parts: dict[tuple, Part] = {}
_worker_regions: dict[tuple, RegionContext] = {}


def _stamp(path: Optional[Path]) -> tuple:
    try:
        st = os.stat(path)
        return (st.st_mtime_ns, st.st_size)
    except (OSError, TypeError):
        return ()


def _region_key(part: Part, region_id: int) -> tuple:
    # everything load_region's result depends on: the region, the part-wide settings, the files
    r = part.region(region_id)
    return (str(part.source), region_id, r, part.processing, part.qa, _stamp(r.calibration), _stamp(r.mask and r.mask.path))


def cached_region(part: Part, region_id: int, *, cache_dir: Optional[Path] = None) -> Optional[RegionContext]:
    """This process's prepared region (see :func:`load_region`), kept in memory
    while its part definition, calibration image and mask are unchanged.
    None when the region cannot be prepared (:func:`process_shot` then reports why)."""
    if not any(r.id == region_id for r in part.regions):
        return None
    rkey = _region_key(part, region_id)
    ctx = _worker_regions.get(rkey)
    if ctx is None:
        try:
            ctx = _worker_regions[rkey] = load_region(part, region_id, cache_dir=cache_dir)
        except (ImageError, ConfigError, OSError):
            return None
    return ctx


def _run_task(task: tuple) -> ShotRecord:
    part_toml, masks_dir, region_id, shot, out_path, cache_dir, strict = task
    pkey = (part_toml, masks_dir, _stamp(Path(part_toml)))
    part = _worker_parts.get(pkey)
    if part is None:
        part = _worker_parts[pkey] = load_part(part_toml, masks_dir=masks_dir)
    ctx = cached_region(part, region_id, cache_dir=Path(cache_dir) if cache_dir else None)
    return process_shot(Path(shot), part, region_id, out_path=Path(out_path), strict=strict, context=ctx, thumbs=True)


def region_params(part: Part, region_id: int) -> Optional[str]:
    """The fingerprint of everything a region's output depends on (None if its files are missing)."""
    region = part.region(region_id)
    if region_not_ready(part, region_id):
        return None
    try:
        cal_sha = sha256_file(region.calibration)
        if region.mask.kind == "image":
            mask_sha = sha256_file(region.mask.path)
        else:
            mask_sha = hashlib.sha256(repr(jsonable(region.mask)).encode()).hexdigest()
    except OSError:
        return None
    return _params(part, region, cal_sha, mask_sha)


# --------------------------------------------------------------------------- manifest


def _check_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / f".write-probe-{os.getpid()}.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"{out_dir}: output folder is not writable ({e.strerror}); choose another --out or fix permissions") from None


# --------------------------------------------------------------------------- batch


#: Default size cap of the feature cache (``.imgpipe-cache/features/``), MB: about 20 parts of 23 full-size regions (about 4 MB each).
DEFAULT_CACHE_MAX_MB = 2048

#: ``progress(done, total, what)``: shots done of all runs, and what just happened (one line).
BatchProgress = Callable[[int, int, str], None]


@dataclass
class BatchResult:
    """What :func:`process_runs` made of several capture runs (one pool, one summary)."""

    #: One result per run, in the order the runs were found.
    runs: list[ProcessResult] = field(default_factory=list)
    #: One line per run that could not be started (bad folder, shot list or part definition): bad input.
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    #: What the feature cache prune removed (None when nothing was over the cap).
    pruned: Optional["PruneResult"] = None

    def counts(self) -> dict[str, int]:
        """Records per status over every run, every status listed, in :class:`Status` order."""
        return {s.value: sum(r.count(s) for r in self.runs) for s in Status}

    @property
    def reused(self) -> int:
        return sum(r.reused for r in self.runs)

    @property
    def ok(self) -> bool:
        return not self.errors and all(r.ok and not r.report_error for r in self.runs)


def find_runs(paths: Sequence[Path | str]) -> list[Path]:
    """The capture run folders under ``paths``, each once, in order.

    A path is a run folder (``capture/part_<N>/<run>/``: shots or a shot list in
    it), a part folder (``capture/part_<N>/``: every run in it; the ``latest``
    pointer is not a run) or a capture folder (``capture/``: every run of every
    part). A run given twice, through ``latest``, or inside a part folder also
    given, is listed once (by its resolved path).

    Raises
    ------
    ConfigError : a path that is not a folder.
    """
    out: dict[Path, None] = {}
    for given in paths:
        p = Path(given).resolve()
        if not p.is_dir():
            raise ConfigError(f"{given}: capture run folder not found; expected capture/, capture/part_<N>/ or capture/part_<N>/<run>/")
        if _is_run_folder(p):
            out.setdefault(p, None)
        elif parse_part_folder(p.name) is not None:
            for r in _runs_of_part(p):
                out.setdefault(r, None)
        else:
            parts = sorted(d for d in p.iterdir() if d.is_dir() and parse_part_folder(d.name) is not None)
            if not parts:
                out.setdefault(p, None)  # discover_shots says what is wrong with it
            for d in parts:
                for r in _runs_of_part(d):
                    out.setdefault(r, None)
    return list(out)


def _is_run_folder(p: Path) -> bool:
    if (p / RUN_MANIFEST_NAME).is_file() or parse_part_folder(p.parent.name) is not None:
        return True
    return any(f.is_file() and parse_shot_name(f.name) for f in p.iterdir())


def _runs_of_part(part_dir: Path) -> list[Path]:
    return sorted({d.resolve() for d in part_dir.iterdir()
                   if d.name != LATEST and not d.name.startswith(".") and d.is_dir() and RUN_RE.fullmatch(d.name)})


@dataclass
class _RunJob:
    """One run of a batch: its result so far, its outputs' manifest, the shots left to do."""

    result: ProcessResult
    workspace: Workspace
    manifest_path: Path
    records: dict = field(default_factory=dict)
    tasks: list = field(default_factory=list)
    left: int = 0

    def save(self) -> None:
        try:
            write_dataset_manifest(self.manifest_path, self.records.values())
            self.result.manifest_error = None
        except OSError as e:  # a full disk: keep processing; every later shot tries again
            self.result.manifest_error = (f"{self.manifest_path}: not written ({e.strerror or e}); free disk space, "
                                          "then re-run the same command (finished shots are redone)")


def _remove_stale_outputs(out_dir: Path, records: Sequence[ShotRecord]) -> None:
    """Delete the output PNG of every region of this run that now has no written shot: an earlier run wrote it,
    and a dataset folder must not hold an image that its manifest.csv calls quarantined or failed."""
    written = {r.region for r in records if r.status.written}
    for region in {r.region for r in records if r.region is not None} - written:
        (out_dir / output_name(region)).unlink(missing_ok=True)


def _plan_run(run_dir: Path, *, workspace: Optional[Workspace], out: Optional[Path], part: Optional[int], force: bool,
              strict: bool) -> _RunJob:
    """Discover a run's shots, check its part and output folder, and list the shots left to do (raises ConfigError)."""
    if workspace is None:
        workspace = Workspace.of_run_folder(run_dir) or Workspace.find()
    pid, run, shots = discover_shots(run_dir, part=part)
    p = load_workspace_part(workspace, pid)
    out_root = Path(out) if out is not None else workspace.dataset
    out_dir = dataset_run_dir(out_root, pid, run)
    if out_root.resolve() not in out_dir.resolve().parents:  # discover_shots checked the name; a symlink may still point out
        raise ConfigError(f"{out_dir}: resolves outside the dataset root {out_root}; remove the link or choose another --out")
    _check_writable(out_dir)
    cache_dir = feature_cache_dir(workspace)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError:
        cache_dir = None
    manifest_path = out_dir / DATASET_MANIFEST_NAME
    previous = {r.file: r for r in read_dataset_manifest(manifest_path, missing_ok=True)}
    job = _RunJob(ProcessResult(part=pid, run=run, out_dir=out_dir), workspace, manifest_path)
    params: dict[int, Optional[str]] = {}
    region_ids = {r.id for r in p.regions}
    job.result.missing_regions = sorted(region_ids - {s.region for s in shots if s.region is not None})
    for s in shots:
        if s.problem is not None or s.region not in region_ids or not s.path.is_file():
            if s.problem and s.problem.startswith("superseded"):
                status, reason = Status.SKIPPED, f"{s.path}: {s.problem}"
            elif s.problem:
                status, reason = Status.QUARANTINED, f"{s.path}: {s.problem}"
            elif not s.path.is_file():
                status, reason = Status.QUARANTINED, f"{s.path}: listed in {RUN_MANIFEST_NAME} but not found; re-shoot region {s.region}"
            else:
                status, reason = Status.QUARANTINED, f"{s.path}: region {s.region} is not defined in {p.source}"
            job.records[s.path.name] = ShotRecord(file=s.path.name, region=s.region, status=status, reason=reason)
            continue
        prev = previous.get(s.path.name)
        if prev is not None and not force and _is_done(prev, s.path, out_dir, params.setdefault(s.region, region_params(p, s.region))):
            job.records[s.path.name] = prev
            job.result.reused += 1
            continue
        out_path = out_dir / output_name(s.region)
        job.tasks.append((str(p.source), str(p.masks_dir), s.region, str(s.path), str(out_path), str(cache_dir) if cache_dir else "", strict))
    job.left = len(job.tasks)
    return job


class _InlineExecutor(Executor):
    """Runs each submitted shot at once in this process (``workers=1``): the same loop as a pool."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - handed to the caller through the future, as a pool does
            f.set_exception(e)
        return f


def submit_shot(executor: Executor, task: tuple) -> Future:
    """Submit one shot task to ``executor``: the one place shots leave for a worker.

    Any :class:`concurrent.futures.Executor` whose futures resolve to
    :class:`ShotRecord` works: the local pool, :class:`_InlineExecutor`, or a
    cluster's executor.
    """
    return executor.submit(_run_task, task)


def process_runs(
    run_dirs: Sequence[Path | str],
    *,
    workspace: Optional[Workspace] = None,
    out: Optional[Path] = None,
    part: Optional[int] = None,
    workers: Optional[int] = None,
    force: bool = False,
    strict: bool = False,
    progress: Optional[BatchProgress] = None,
    report: bool = True,
    cache_max_mb: Optional[float] = DEFAULT_CACHE_MAX_MB,
    executor: Optional[Executor] = None,
    scheduler: Optional[str] = None,
    _single: bool = False,
    _shot_progress: Optional[Callable[[int, int, Optional[ShotRecord]], None]] = None,
) -> BatchResult:
    """Process several capture runs with one worker pool: every shot of every run, one progress count.

    Parameters
    ----------
    run_dirs : run folders, part folders (``capture/part_<N>/``) or capture
        folders (``capture/``); see :func:`find_runs`. Each run is processed once.
    workspace, out, part, workers, force, strict : as :func:`process_run`.
    progress : called as ``progress(done, total, what)`` over the shots of all runs.
    report : write each run's report.html as soon as its last shot is done.
    cache_max_mb : afterwards, prune the feature cache to this size, MB
        (least recently used first; None: never). See :func:`prune_feature_cache`.
    executor : run the shots there instead of the local pool (an Executor whose
        futures resolve to :class:`ShotRecord`).
    scheduler : a dask.distributed scheduler, ``tcp://HOST:PORT``: the shots run
        on its workers (:mod:`imgpipe.dataset.cluster`); ``workers`` does not apply.

    Returns
    -------
    :class:`BatchResult`. A run that cannot be started (bad shot list, part
    definition, output folder) is one line in ``errors``; the others go on.
    """
    t0 = time.perf_counter()
    if executor is None and scheduler:
        # before anything is written: a scheduler that does not answer is a one-line ConfigError within its deadline
        executor = cluster.get_cluster(scheduler)
    batch = BatchResult()
    jobs: list[_RunJob] = []
    by_out: dict[Path, Path] = {}
    for d in find_runs(run_dirs):
        try:
            job = _plan_run(d, workspace=workspace, out=out, part=part, force=force, strict=strict)
            first = by_out.setdefault(job.result.out_dir.resolve(), d)
            if first != d:
                raise ConfigError(f"{d}: writes the same dataset folder {job.result.out_dir} as {first}; process one of them")
        except ConfigError as e:
            if _single:
                raise
            batch.errors.append(str(e))
            continue
        jobs.append(job)
    batch.runs = [j.result for j in jobs]
    total = sum(len(j.records) + len(j.tasks) for j in jobs)
    done_n = sum(len(j.records) for j in jobs)
    n_tasks = sum(len(j.tasks) for j in jobs)
    k = workers or os.cpu_count() or 1
    own = executor is None
    if executor is None:
        executor = get_pool(k) if k > 1 and n_tasks > 1 else _InlineExecutor()
    inline = isinstance(executor, _InlineExecutor)
    many = len(jobs) > 1

    def say(rec: Optional[ShotRecord], job: Optional[_RunJob], what: str) -> None:
        if _shot_progress and what != "report":
            _shot_progress(done_n, total, rec)
        if progress:
            where = f"{part_folder(job.result.part)}/{job.result.run}: " if job is not None and many else ""
            progress(done_n, total, where + (f"{rec.file}: {rec.status}" if rec is not None else what))

    def run_done(job: _RunJob) -> None:
        job.result.records = sorted(job.records.values(), key=record_order)
        _remove_stale_outputs(job.result.out_dir, job.result.records)
        if report:
            say(None, job, "report")
            out_dir = job.result.out_dir
            try:
                job.result.report = write_report(out_dir, workspace=job.workspace.root, part=job.result.part)
            except OSError as e:  # a full disk: the outputs and manifest.csv that fit are written; say so, do not end here
                job.result.report_error = f"{out_dir / REPORT_NAME}: not written ({e.strerror or e}); free disk space, then run imgpipe report {out_dir}"
        job.result.seconds = time.perf_counter() - t0

    say(None, None, "")
    for job in jobs:
        job.save()
        if not job.tasks:
            run_done(job)
    queue = deque((job, t) for job in jobs for t in job.tasks)
    # the inline executor runs a shot as it is submitted: one at a time, so that each is reported as it ends;
    # a pool gets every shot at once (its queue keeps the workers fed; Ctrl-C cancels what has not started)
    window = 1 if inline else len(queue)
    pending: dict[Future, _RunJob] = {}
    threads = cv2.getNumThreads()
    if inline:
        cv2.setNumThreads(1)  # one worker means one core, here as in the pool
    try:
        while queue or pending:
            while queue and len(pending) < window:
                job, t = queue.popleft()
                pending[submit_shot(executor, t)] = job
            ready, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in ready:
                job = pending.pop(f)
                rec = f.result()
                job.records[rec.file] = rec
                job.left -= 1
                done_n += 1
                job.save()
                say(rec, job, "")
                if job.left == 0:
                    run_done(job)
    except BaseException:
        for f in pending:
            f.cancel()
        if own and not inline:
            close_pool()
        raise
    finally:
        cv2.setNumThreads(threads)
    if cache_max_mb is not None:
        for cache_dir in {feature_cache_dir(j.workspace) for j in jobs}:
            pruned = prune_feature_cache(cache_dir, max_mb=cache_max_mb)
            if pruned.removed:
                batch.pruned = pruned
    batch.seconds = time.perf_counter() - t0
    return batch


def process_run(
    run_dir: Path | str,
    *,
    workspace: Optional[Workspace] = None,
    out: Optional[Path] = None,
    part: Optional[int] = None,
    workers: Optional[int] = None,
    force: bool = False,
    strict: bool = False,
    progress: Optional[Callable[[int, int, Optional[ShotRecord]], None]] = None,
    report: bool = True,
    cache_max_mb: Optional[float] = DEFAULT_CACHE_MAX_MB,
    scheduler: Optional[str] = None,
) -> ProcessResult:
    """Process a capture run folder into ``<out>/part_<N>/<run>/``.

    Parameters
    ----------
    run_dir : ``capture/part_<N>/<run>/``.
    workspace : where calibration/ and masks/ are; default: the workspace the
        run folder sits in if it holds calibration/, else the current workspace.
    out : dataset root; default ``<workspace>/dataset``.
    workers : worker processes; default all cores. 1 runs in this process.
    force : redo shots that are already done.
    progress : called as ``progress(done, total, record)`` (record None at the start).
    report : also write the HTML run report. A report that cannot be written
        (a full disk) does not fail the run: ``report_error`` says why.
    cache_max_mb : prune the feature cache to this size afterwards, MB (None: never).

    Returns
    -------
    :class:`ProcessResult` with one record per input; ``seconds`` counts
    everything, the report included.

    Raises
    ------
    ConfigError : bad run folder, shot list (manifest.json), part definition or
        output folder (before any work).
    """
    run_dir = Path(run_dir).resolve()
    if not run_dir.is_dir():
        discover_shots(run_dir)  # raises the one-line error
    batch = process_runs([run_dir], workspace=workspace, out=out, part=part, workers=workers, force=force, strict=strict,
                         report=report, cache_max_mb=cache_max_mb, scheduler=scheduler, _single=True,
                         _shot_progress=progress)
    return batch.runs[0]


# --------------------------------------------------------------------------- the feature cache


def feature_cache_dir(workspace: Workspace) -> Path:
    """``.imgpipe-cache/features/`` of a workspace: each region's calibration features and output geometry."""
    return workspace.feature_cache


@dataclass(frozen=True)
class PruneResult:
    """What :func:`prune_feature_cache` did: entries (a region's features and geometry) and bytes."""

    removed: int
    freed_bytes: int
    kept: int
    kept_bytes: int


def prune_feature_cache(cache_dir: Path, *, max_mb: float = DEFAULT_CACHE_MAX_MB) -> PruneResult:
    """Remove least recently used entries until the cache holds at most ``max_mb`` MB (10^6 bytes).

    An entry is one region's prepared calibration (``<key>.ref`` and
    ``<key>.geom.npz``); its last use is the newest access time of its files
    (:func:`load_region` marks each use). A removed entry is made again when
    next needed (one feature detection of the calibration image).
    """
    if max_mb < 0 or max_mb != max_mb:
        raise ValueError(f"max_mb: expected a size >= 0 MB; got {max_mb}")
    entries: dict[str, list] = {}
    try:
        files = list(Path(cache_dir).iterdir())
    except OSError:
        return PruneResult(0, 0, 0, 0)
    for f in files:
        try:
            st = f.stat()
        except OSError:
            continue
        if not f.is_file():
            continue
        e = entries.setdefault(f.name.lstrip(".").split(".")[0], [0.0, 0, []])
        e[0] = max(e[0], st.st_atime, st.st_mtime)
        e[1] += st.st_size
        e[2].append(f)
    total = sum(e[1] for e in entries.values())
    cap = max_mb * 1e6
    removed = freed = 0
    for _, size, fs in sorted(entries.values(), key=lambda e: e[0]):
        if total <= cap:
            break
        for f in fs:
            try:
                f.unlink()
            except OSError:
                pass
        total -= size
        freed += size
        removed += 1
    return PruneResult(removed, freed, len(entries) - removed, total)


def _is_done(prev: ShotRecord, shot: Path, out_dir: Path, params: Optional[str]) -> bool:
    """A previous record stands when the shot, and everything its output depends on, is unchanged."""
    if not params or prev.params != params:
        return False
    try:
        if prev.sha256 != sha256_file(shot):
            return False
    except OSError:
        return False
    if prev.status == Status.QUARANTINED:
        return True
    if prev.status.written:
        return bool(prev.output) and (out_dir / prev.output).is_file()
    return False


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
    ref = reg.prepare_reference(cal.image, scale=1.0 / r, full_size=cal.full_size)
    return reg.register(shot.image, ref, scale=1.0 / r, model=model, limits=limits or Limits())
