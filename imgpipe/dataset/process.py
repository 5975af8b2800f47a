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
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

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
from imgpipe.workspace import (
    DATASET_MANIFEST_NAME,
    REPORT_NAME,
    RUN_MANIFEST_NAME,
    Workspace,
    check_run_name,
    dataset_run_dir,
    output_name,
    parse_part_folder,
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

    @property
    def rows(self) -> list[ShotRecord]:
        # The capture runner and its CLI still call them rows (and index them by column name).
        return self.records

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
            reference = reg.Reference.from_bytes(ref_path.read_bytes())
            return RegionContext(region, size, geometry, r, reference, sharp if sharp == sharp else None, params)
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
        )
        try:
            atomic_write_bytes(ref_path, reference.to_bytes(), fsync=False)
            atomic_write_bytes(geom_path, buf.getvalue(), fsync=False)
        except OSError:
            pass  # the cache is an optimisation; a read-only workspace still processes
    return RegionContext(region, size, geometry, r, reference, sharp, params)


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
) -> ShotRecord:
    """Register, mask, crop and resize one shot; write its output PNG.

    Parameters
    ----------
    path : the shot file (opened read-only).
    part, region_id : which calibration image and mask apply.
    out_path : where the 500x500 PNG goes (atomic write); None = do not write.
    strict : quarantine shots that QA flags instead of flagging them.
    context : a prepared :class:`RegionContext` (else one is loaded).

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
    if dec.full_size != ctx.size:
        w, h = dec.full_size
        return done(
            Status.QUARANTINED,
            f"{path}: size {w}x{h} px differs from the calibration image {ctx.size[0]}x{ctx.size[1]} px; check the camera's image size setting",
        )
    fit = reg.register(
        dec.image, ctx.reference, scale=1.0 / ctx.reduction, model=part.processing.model, limits=part.limits_for(region_id)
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
        return done(Status.QUARANTINED, f"{path}: registration rejected: {fit.reason}")
    out = render_output(dec.image, fit.matrix, ctx.geometry, reduction=ctx.reduction)
    status = Status.OK
    metrics = qa.measure(out, ctx.geometry.weights > 0.5, reference_sharpness=ctx.reference_sharpness, thresholds=part.qa)
    got["qa"] = {k: metrics[k] for k in qa.METRICS if k in metrics}
    reasons = qa.judge(metrics, part.qa)
    if reasons:
        status = Status.QUARANTINED if strict else Status.FLAGGED
    if status == Status.QUARANTINED:
        return done(status, f"{path}: QA: " + "; ".join(reasons))
    if out_path is not None:
        try:
            write_png(out_path, out)
        except OSError as e:
            return done(Status.FAILED, f"{out_path}: cannot write output ({e.strerror or e}); free disk space or fix permissions, then re-run")
        got["output"] = out_path.name
    return done(status, "; ".join(reasons) if reasons else None)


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
    return process_shot(Path(shot), part, region_id, out_path=Path(out_path), strict=strict, context=ctx)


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


# The capture runner (imgpipe.capture.runner) reads and writes the dataset manifest under these
# names; they are the codec's own functions, not other readers.
def read_manifest_csv(path: Path) -> list[ShotRecord]:
    return read_dataset_manifest(path, missing_ok=True)


def write_manifest_csv(path: Path, records) -> None:
    write_dataset_manifest(path, records)


def _check_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / f".write-probe-{os.getpid()}.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"{out_dir}: output folder is not writable ({e.strerror}); choose another --out or fix permissions") from None


# --------------------------------------------------------------------------- batch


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
    scheduler : a dask.distributed scheduler, ``tcp://HOST:PORT``: the shots run
        on its workers (:mod:`imgpipe.dataset.cluster`) instead; ``workers`` does not apply.

    Returns
    -------
    :class:`ProcessResult` with one record per input.

    Raises
    ------
    ConfigError : bad run folder, shot list (manifest.json), part definition or
        output folder, or a scheduler that does not answer (before any work).
    """
    t0 = time.perf_counter()
    run_dir = Path(run_dir).resolve()
    if workspace is None:
        workspace = Workspace.of_run_folder(run_dir) or Workspace.find()
    pid, run, shots = discover_shots(run_dir, part=part)
    p = load_workspace_part(workspace, pid)
    out_root = Path(out) if out is not None else workspace.dataset
    out_dir = dataset_run_dir(out_root, pid, run)
    if out_root.resolve() not in out_dir.resolve().parents:  # discover_shots checked the name; a symlink may still point out
        raise ConfigError(f"{out_dir}: resolves outside the dataset root {out_root}; remove the link or choose another --out")
    _check_writable(out_dir)
    k = workers or os.cpu_count() or 1
    if scheduler:
        pool = cluster.get_cluster(scheduler)
    else:
        pool = get_pool(k) if k > 1 and len(shots) > 1 else None  # starts the workers while this process hashes
    cache_dir = workspace.cache / "features"
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError:
        cache_dir = None
    manifest_path = out_dir / DATASET_MANIFEST_NAME
    previous = {r.file: r for r in read_dataset_manifest(manifest_path, missing_ok=True)}
    result = ProcessResult(part=pid, run=run, out_dir=out_dir)
    records: dict[str, ShotRecord] = {}
    tasks: list[tuple] = []
    params: dict[int, Optional[str]] = {}
    region_ids = {r.id for r in p.regions}
    result.missing_regions = sorted(region_ids - {s.region for s in shots if s.region is not None})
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
            records[s.path.name] = ShotRecord(file=s.path.name, region=s.region, status=status, reason=reason)
            continue
        prev = previous.get(s.path.name)
        if prev is not None and not force and _is_done(prev, s.path, out_dir, params.setdefault(s.region, region_params(p, s.region))):
            records[s.path.name] = prev
            result.reused += 1
            continue
        out_path = out_dir / output_name(s.region)
        tasks.append((str(p.source), str(p.masks_dir), s.region, str(s.path), str(out_path), str(cache_dir) if cache_dir else "", strict))
    total = len(records) + len(tasks)
    done_n = len(records)
    if progress:
        progress(done_n, total, None)

    def save() -> None:
        try:
            write_dataset_manifest(manifest_path, records.values())
            result.manifest_error = None
        except OSError as e:  # a full disk: keep processing; every later shot tries again
            result.manifest_error = (f"{manifest_path}: not written ({e.strerror or e}); free disk space, "
                                     "then re-run the same command (finished shots are redone)")

    save()

    def finished(rec: ShotRecord) -> None:
        nonlocal done_n
        records[rec.file] = rec
        done_n += 1
        save()
        if progress:
            progress(done_n, total, rec)

    if not scheduler and (k <= 1 or len(tasks) <= 1):
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)  # one worker means one core, here as in the pool
        try:
            for t in tasks:
                finished(_run_task(t))
        finally:
            cv2.setNumThreads(threads)
    else:
        pending: set[Future] = {pool.submit(_run_task, t) for t in tasks}
        try:
            while pending:
                ready, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in ready:
                    finished(f.result())
        except BaseException:
            for f in pending:
                f.cancel()
            close_pool()
            raise
    result.records = sorted(records.values(), key=record_order)
    if report:
        try:
            result.report = write_report(out_dir, workspace=workspace.root, part=pid)
        except OSError as e:  # a full disk: the outputs and manifest.csv that fit are written; say so, do not end here
            result.report_error = f"{out_dir / REPORT_NAME}: not written ({e.strerror or e}); free disk space, then run imgpipe report {out_dir}"
    result.seconds = time.perf_counter() - t0
    return result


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
