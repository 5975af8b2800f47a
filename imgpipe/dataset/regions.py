"""A region's prepared calibration: mask, output geometry, decode reduction and features.

:func:`load_region` prepares a region once and keeps it in the feature cache
(``.imgpipe-cache/features/``, keyed by :func:`region_params`, pruned by
:func:`prune_feature_cache`); :func:`cached_region` keeps it in a worker's
memory between shots.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from imgpipe import __version__
from imgpipe.config import ConfigError, Part, Region, jsonable
from imgpipe.core import qa
from imgpipe.core.masks import MaskError, rasterize
from imgpipe.core.output import OutputGeometry, choose_reduction, output_geometry, render_output
from imgpipe.core.register import Reference, prepare_reference
from imgpipe.dataset.report.thumbs import contours_of_mask
from imgpipe.imageio import ImageError, atomic_write_bytes, image_size, read_image, sha256_file
from imgpipe.workspace import Workspace

__all__ = [
    "RegionContext",
    "load_region",
    "cached_region",
    "region_params",
    "region_hashes",
    "region_fingerprint",
    "region_not_ready",
    "feature_cache_dir",
    "prune_feature_cache",
    "PruneResult",
    "DEFAULT_CACHE_MAX_MB",
]

#: Default size cap of the feature cache (``.imgpipe-cache/features/``), MB: about 20 parts of 23 full-size regions (about 4 MB each).
DEFAULT_CACHE_MAX_MB = 2048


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


def load_region(part: Part, region_id: int, *, cache_dir: Optional[Path] = None,
                params: Optional[str] = None) -> RegionContext:
    """Prepare a region: mask, output geometry, decode reduction, calibration features.

    Everything is cached in ``cache_dir`` under a key made of the calibration
    image's and the mask's SHA-256 and the processing settings
    (:func:`region_params`), so a production shot costs one feature detection
    and no mask rasterisation. ``params``: that key when the caller has it
    already (a :class:`~imgpipe.dataset.shot.ShotTask` carries it); None:
    the two files are hashed here.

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
    if params is None:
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
            reference = Reference.from_bytes(ref_path.read_bytes())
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
    reference = prepare_reference(dec.image, scale=1.0 / r, full_size=size)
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


def cached_region(part: Part, region_id: int, *, cache_dir: Optional[Path] = None,
                  params: Optional[str] = None) -> Optional[RegionContext]:
    """This process's prepared region (see :func:`load_region`), kept in memory
    while its part definition, calibration image and mask are unchanged.
    None when the region cannot be prepared (:func:`~imgpipe.dataset.shot.process_shot` then reports why)."""
    if not any(r.id == region_id for r in part.regions):
        return None
    rkey = (*_region_key(part, region_id), params)
    ctx = _worker_regions.get(rkey)
    if ctx is None:
        try:
            ctx = _worker_regions[rkey] = load_region(part, region_id, cache_dir=cache_dir, params=params)
        except (ImageError, ConfigError, OSError):
            return None
    return ctx


def region_hashes(part: Part, region_id: int) -> Optional[tuple[str, str]]:
    """The SHA-256 (hex) of the region's calibration image and of its mask (the mask image's file, or
    its shape's spec); None when the region is not ready or a file is missing."""
    region = part.region(region_id)
    if region_not_ready(part, region_id):
        return None
    try:
        cal_sha = _file_sha256(region.calibration)
        if region.mask.kind == "image":
            mask_sha = _file_sha256(region.mask.path)
        else:
            mask_sha = hashlib.sha256(repr(jsonable(region.mask)).encode()).hexdigest()
    except OSError:
        return None
    return cal_sha, mask_sha


_hashes: dict[tuple, str] = {}


def _file_sha256(path: Path) -> str:
    # Live processing and the batch that completes its run ask in the same process: hash each file once
    # while it is unchanged (the same stamp as the in-memory region cache).
    st = os.stat(path)
    key = (str(path), st.st_ino, st.st_mtime_ns, st.st_size)
    sha = _hashes.get(key)
    if sha is None:
        if len(_hashes) > 4096:
            _hashes.clear()
        sha = _hashes[key] = sha256_file(path)
    return sha


def region_fingerprint(part: Part, region_id: int, calibration_sha256: str, mask_sha256: str) -> str:
    """:func:`region_params` from the hashes :func:`region_hashes` gave (no file is read)."""
    return _params(part, part.region(region_id), calibration_sha256, mask_sha256)


def region_params(part: Part, region_id: int) -> Optional[str]:
    """The fingerprint of everything a region's output depends on (None if its files are missing)."""
    hashes = region_hashes(part, region_id)
    return None if hashes is None else region_fingerprint(part, region_id, *hashes)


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

