"""Batch processing of a capture run into classifier inputs.

A capture run folder (``capture/part_<N>/<run>/``) becomes
``<out>/part_<N>/<run>/region_<kk>.png`` plus ``manifest.csv`` with one row
per input. Each shot is decoded once (JPEG at the reduced scale its output
needs), registered against its region's cached calibration features, turned
into the output in one composed warp, checked (fit plausibility and image
QA) and written atomically. A shot that fails is quarantined with its reason;
the batch goes on. A re-run skips what is done; ``force`` redoes it.
"""

from __future__ import annotations

import atexit
import csv
import hashlib
import io
import json
import multiprocessing as mp
import os
import time
import zipfile
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np

from imgpipe import __version__
from imgpipe.core import qa
from imgpipe.config import ConfigError, Part, Region, load_part
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image, sha256_file, write_png
from imgpipe.core.masks import MaskError, rasterize
from imgpipe.core.output import OutputGeometry, choose_reduction, output_geometry, render_output
from imgpipe.core.residual import render_output_residual
from imgpipe.dataset import twin
from imgpipe.workspace import (
    DATASET_MANIFEST_NAME,
    RUN_MANIFEST_NAME,
    Workspace,
    dataset_run_dir,
    output_name,
    parse_part_folder,
    parse_shot_name,
)
from imgpipe.config import load_workspace_part

__all__ = [
    "COLUMNS",
    "ShotInput",
    "RunResult",
    "RegionContext",
    "discover_shots",
    "load_region",
    "process_shot",
    "process_run",
    "read_manifest_csv",
    "write_manifest_csv",
    "region_params",
    "cached_region",
]

QA_COLUMNS = list(qa.METRICS)
COLUMNS = [
    "file",
    "sha256",
    "region",
    "status",
    "reason",
    "model",
    "matches",
    "inliers",
    "inlier_ratio",
    "rmse_px",
    "matrix",
    "output",
    "shift_x_px",
    "shift_y_px",
    "rotation_deg",
    "scale",
    *QA_COLUMNS,
    "params",
    "seconds",
    *twin.TRUE_ERROR_COLUMNS,  # simulated runs: the warp's true error against the twin's truth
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
class RunResult:
    part: int
    run: str
    out_dir: Path
    rows: list[dict] = field(default_factory=list)
    reused: int = 0
    seconds: float = 0.0

    def count(self, status: str) -> int:
        return sum(1 for r in self.rows if r["status"] == status)

    @property
    def ok(self) -> bool:
        return all(r["status"] in ("ok", "flagged") for r in self.rows)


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
        return mpart, str(man.get("run", run_dir.name)), shots
    pid = part if part is not None else parse_part_folder(run_dir.parent.name)
    if pid is None:
        raise ConfigError(f"{run_dir}: cannot tell the part: no manifest.json and the parent folder is not part_<N>; pass --part N")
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
        "processing": part.processing.model_dump(mode="json"),
        "limits": part.limits_for(region.id).model_dump(mode="json"),
        "qa": part.qa.model_dump(mode="json"),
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
    ImageError : missing or unusable calibration image or mask (messages name the file).
    """
    from imgpipe.core import register as reg

    region = part.region(region_id)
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


def _sharpness(image: np.ndarray, geometry: OutputGeometry) -> float:
    return float(qa.sharpness(image, geometry.weights > 0.5))


# --------------------------------------------------------------------------- per shot


def _empty_row(shot: Path, region: Optional[int]) -> dict:
    row = {c: "" for c in COLUMNS}
    row.update(file=shot.name, region=region if region is not None else "")
    return row


def process_shot(
    path: Path,
    part: Part,
    region_id: int,
    *,
    out_path: Optional[Path] = None,
    cache_dir: Optional[Path] = None,
    strict: bool = False,
    context: Optional[RegionContext] = None,
) -> dict:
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
    One manifest row (see :data:`COLUMNS`). ``status`` is ``ok``,
    ``flagged`` (written, but QA failed), ``quarantined`` (not written) or
    ``failed`` (the output could not be written).
    """
    from imgpipe.core import register as reg

    t0 = time.perf_counter()
    path = Path(path)
    row = _empty_row(path, region_id)

    def done(status: str, reason: Optional[str] = None) -> dict:
        row.update(status=status, reason=reason or "", seconds=f"{time.perf_counter() - t0:.3f}")
        return row

    try:
        with open(path, "rb") as f:  # read once: the hash is of exactly the bytes decoded below
            data = f.read()
        row["sha256"] = hashlib.sha256(data).hexdigest()
    except OSError as e:
        return done("quarantined", f"{path}: cannot read ({e.strerror})")
    try:
        part.region(region_id)
    except KeyError:
        return done("quarantined", f"{path}: region {region_id} is not in {part.source}; check the file name or the part")
    try:
        ctx = context or load_region(part, region_id, cache_dir=cache_dir)
    except (ImageError, ConfigError, OSError) as e:
        return done("quarantined", str(e))
    row["params"] = ctx.params
    try:
        dec = read_image(path, reduction=ctx.reduction, data=data, expect_size=ctx.size)  # checked on the header
    except ImageError as e:
        return done("quarantined", str(e))
    del data  # 11 MB per worker, not needed past the decode
    if dec.full_size != ctx.size:
        w, h = dec.full_size
        return done(
            "quarantined",
            f"{path}: size {w}x{h} px differs from the calibration image {ctx.size[0]}x{ctx.size[1]} px; check the camera's image size setting",
        )
    tw = twin.twin_region(part, region_id, ctx)  # None unless the part has a mesh and its calibration image a pose
    fit = reg.register(
        dec.image, ctx.reference, scale=1.0 / ctx.reduction, model=part.processing.model,
        limits=twin.fit_limits(part.limits_for(region_id), tw),
    )
    row.update(
        model=fit.model,
        matches=fit.matches,
        inliers=fit.inliers,
        inlier_ratio=f"{fit.inlier_ratio:.4f}",
        rmse_px=f"{fit.rmse_px:.4f}" if fit.rmse_px == fit.rmse_px else "",
    )
    if fit.matrix is not None:
        row.update(
            shift_x_px=f"{fit.shift_px[0]:.3f}",
            shift_y_px=f"{fit.shift_px[1]:.3f}",
            rotation_deg=f"{fit.rotation_deg:.4f}",
            scale=f"{fit.scale:.6f}",
        )
    if not fit.ok:
        return done("quarantined", f"{path}: registration rejected: {fit.reason}")
    row["matrix"] = json.dumps([[float(v) for v in r] for r in fit.matrix])
    field, problem = twin.correct(dec.image, ctx.reduction, fit.matrix, tw) if tw is not None else (None, None)
    row.update(twin.true_error_columns(path, fit.matrix, field, tw))
    if problem:
        return done("quarantined", f"{path}: registration rejected: {problem}")
    if field is None:
        out = render_output(dec.image, fit.matrix, ctx.geometry, reduction=ctx.reduction)
    else:
        out = render_output_residual(dec.image, fit.matrix, field, ctx.geometry, reduction=ctx.reduction)
    status = "ok"
    metrics = qa.measure(out, ctx.geometry.weights > 0.5, reference_sharpness=ctx.reference_sharpness, thresholds=part.qa)
    row.update({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in metrics.items() if k in QA_COLUMNS})
    reasons = qa.judge(metrics, part.qa)
    if reasons:
        status = "quarantined" if strict else "flagged"
    if status == "quarantined":
        return done(status, f"{path}: QA: " + "; ".join(reasons))
    if out_path is not None:
        try:
            write_png(out_path, out)
        except OSError as e:
            return done("failed", f"{out_path}: cannot write output ({e.strerror or e}); free disk space or fix permissions, then re-run")
        row["output"] = out_path.name
    return done(status, "; ".join(reasons) if reasons else None)


# --------------------------------------------------------------------------- workers

_worker_parts: dict[tuple, Part] = {}
_worker_regions: dict[tuple, RegionContext] = {}


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)


def _stamp(path: Optional[Path]) -> tuple:
    try:
        st = os.stat(path)
        return (st.st_mtime_ns, st.st_size)
    except (OSError, TypeError):
        return ()


def _region_key(part: Part, region_id: int) -> tuple:
    # everything load_region's result depends on: the region, the part-wide settings, the files
    r = part.region(region_id)
    return (str(part.source), region_id, r, part.processing, part.qa, _stamp(r.calibration), _stamp(r.mask.path))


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


def _run_task(task: tuple) -> dict:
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
    try:
        cal_sha = sha256_file(region.calibration)
        if region.mask.kind == "image":
            mask_sha = sha256_file(region.mask.path)
        else:
            mask_sha = hashlib.sha256(repr(region.mask.model_dump(mode="json")).encode()).hexdigest()
    except OSError:
        return None
    return _params(part, region, cal_sha, mask_sha)


_pool: Optional[ProcessPoolExecutor] = None
_pool_size = 0


def _get_pool(k: int) -> ProcessPoolExecutor:
    """A pool of ``k`` worker processes, kept for the next run in this process
    (workers keep their regions' features in memory between runs)."""
    global _pool, _pool_size
    if _pool is None or _pool_size != k or getattr(_pool, "_broken", False):
        _close_pool()
        ctx = mp.get_context("forkserver")  # fork is unsafe with OpenCV's and BLAS's threads
        ctx.set_forkserver_preload(["imgpipe.dataset.process", "imgpipe.core.register"])
        _pool, _pool_size = ProcessPoolExecutor(max_workers=k, mp_context=ctx, initializer=_worker_init), k
        _pool.submit(int)  # start the workers now, not at the first shot
    return _pool


def _close_pool() -> None:
    global _pool
    if _pool is not None:
        _pool.shutdown(wait=False, cancel_futures=True)
        _pool = None


atexit.register(_close_pool)


# --------------------------------------------------------------------------- manifest


def read_manifest_csv(path: Path) -> list[dict]:
    """Rows of a ``manifest.csv`` (empty when there is none)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    return list(csv.DictReader(io.StringIO(text)))


def _row_order(r: dict) -> tuple:
    """Manifest order: by region, then file; rows without a region last."""
    return (int(r["region"]) if str(r["region"]).isdigit() else 10**6, r["file"])


def write_manifest_csv(path: Path, rows: Iterable[dict]) -> None:
    """Atomically write ``manifest.csv`` rows (sorted by region, then file)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()

    for r in sorted(rows, key=_row_order):
        w.writerow(r)
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))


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
    progress: Optional[Callable[[int, int, Optional[dict]], None]] = None,
    report: bool = True,
) -> RunResult:
    """Process a capture run folder into ``<out>/part_<N>/<run>/``.

    Parameters
    ----------
    run_dir : ``capture/part_<N>/<run>/``.
    workspace : where calibration/ and masks/ are; default: found from the
        run folder (three levels up) if it holds calibration/, else the
        current workspace.
    out : dataset root; default ``<workspace>/dataset``.
    workers : worker processes; default all cores. 1 runs in this process.
    force : redo shots that are already done.
    progress : called as ``progress(done, total, row)``.
    report : also write the HTML run report.

    Returns
    -------
    :class:`RunResult` with one row per input.

    Raises
    ------
    ConfigError : bad run folder, part definition or output folder (before any work).
    """
    t0 = time.perf_counter()
    run_dir = Path(run_dir).resolve()
    if workspace is None:
        workspace = Workspace.of_run_folder(run_dir) or Workspace.find()
    pid, run, shots = discover_shots(run_dir, part=part)
    p = load_workspace_part(workspace, pid)
    out_root = Path(out) if out is not None else workspace.dataset
    out_dir = dataset_run_dir(out_root, pid, run)
    _check_writable(out_dir)
    k = workers or os.cpu_count() or 1
    pool = _get_pool(k) if k > 1 and len(shots) > 1 else None  # starts the workers while this process hashes
    cache_dir = workspace.cache / "features"
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError:
        cache_dir = None
    manifest_path = out_dir / DATASET_MANIFEST_NAME
    previous = {r["file"]: r for r in read_manifest_csv(manifest_path)}
    result = RunResult(part=pid, run=run, out_dir=out_dir)
    rows: dict[str, dict] = {}
    tasks: list[tuple] = []
    params: dict[int, Optional[str]] = {}
    region_ids = {r.id for r in p.regions}
    for s in shots:
        if s.problem is not None or s.region not in region_ids or not s.path.is_file():
            row = _empty_row(s.path, s.region)
            if s.problem and s.problem.startswith("superseded"):
                row.update(status="skipped", reason=f"{s.path}: {s.problem}")
            elif s.problem:
                row.update(status="quarantined", reason=f"{s.path}: {s.problem}")
            elif not s.path.is_file():
                row.update(status="quarantined", reason=f"{s.path}: listed in manifest.json but not found; re-shoot region {s.region}")
            else:
                row.update(status="quarantined", reason=f"{s.path}: region {s.region} is not defined in {p.source}")
            rows[s.path.name] = row
            continue
        prev = previous.get(s.path.name)
        if prev is not None and not force and _is_done(prev, s.path, out_dir, params.setdefault(s.region, region_params(p, s.region))):
            rows[s.path.name] = prev
            result.reused += 1
            continue
        out_path = out_dir / output_name(s.region)
        tasks.append((str(p.source), str(p.masks_dir), s.region, str(s.path), str(out_path), str(cache_dir) if cache_dir else "", strict))
    total = len(rows) + len(tasks)
    done_n = len(rows)
    if progress:
        progress(done_n, total, None)
    write_manifest_csv(manifest_path, rows.values())

    def finished(row: dict) -> None:
        nonlocal done_n
        rows[row["file"]] = row
        done_n += 1
        write_manifest_csv(manifest_path, rows.values())
        if progress:
            progress(done_n, total, row)

    if k <= 1 or len(tasks) <= 1:
        import cv2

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
            _close_pool()
            raise
    result.rows = sorted(rows.values(), key=_row_order)
    result.seconds = time.perf_counter() - t0
    if report:
        from imgpipe.dataset.report import write_report

        write_report(out_dir, workspace=workspace.root, part=pid)
    return result


def _is_done(prev: dict, shot: Path, out_dir: Path, params: Optional[str]) -> bool:
    """A previous row stands when the shot, and everything its output depends on, is unchanged."""
    if not params or prev.get("params") != params:
        return False
    try:
        if prev.get("sha256") != sha256_file(shot):
            return False
    except OSError:
        return False
    status = prev.get("status")
    if status == "quarantined":
        return True
    if status in ("ok", "flagged"):
        return bool(prev.get("output")) and (out_dir / prev["output"]).is_file()
    return False


def register_pair(calibration: Path | str, image: Path | str, *, model: str = "auto", limits=None):
    """Register one shot to one calibration image, both read from files.

    Returns the :class:`imgpipe.core.register.Registration` (matrix: IMAGE px ->
    CALIB px, full resolution).

    Raises
    ------
    ImageError : an unreadable file, or the two sizes differ.
    """
    from imgpipe.core import register as reg
    from imgpipe.config import Limits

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
