"""``imgpipe export --format mvtec``: the MVTec AD layout, defect masks from the digital twin's truth.

::

    OUT/train/good/NNN.png              ok outputs without a defect, from the train runs
    OUT/test/good/NNN.png               ok outputs without a defect, from the test runs
    OUT/test/<kind>/NNN.png             ok outputs with a defect (scratch, pit, dent), test runs
    OUT/ground_truth/<kind>/NNN_mask.png    its mask (255 = defect), output px
    OUT/index.csv                       image, split, part, run, region, sha256, label, mask

The split is by run, so no run (one physical part) leaks across: the newest
``round(test_fraction * runs)`` processed runs of each part (at least one) are test, the
older ones train. An output of a train run that shows a defect is neither good nor allowed
into test: it is left out and counted (``skipped["defect_in_train_run"]``).

Each defect's mask is the twin's defect label mask of the shot (re-rendered from the truth
beside it, :func:`imgpipe.sim.render_geometry`) taken through the same composed warp as the
shot's output (:func:`imgpipe.core.output.render_output`, or the pose warp
:func:`imgpipe.core.residual.render_output_residual` where processing used it). An output
with several defect kinds goes to the folder of the kind with the most pixels; its mask holds
every defect. Only simulated runs (a truth beside every shot) can be exported this way.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Iterable, Optional

import cv2
import numpy as np

from imgpipe.config import ConfigError, load_workspace_part
from imgpipe.core import residual
from imgpipe.core.output import render_output
from imgpipe.dataset import twin
from imgpipe.dataset.export import ExportResult, _clear_previous, _runs
from imgpipe.dataset.regions import load_region
from imgpipe.dataset.records import Status, input_path, output_path, read_dataset_manifest, record_order, run_info
from imgpipe.imageio import atomic_write_bytes, read_image
from imgpipe.workspace import Workspace

__all__ = ["MVTEC_INDEX_COLUMNS", "export_mvtec", "defect_mask"]

MVTEC_INDEX_COLUMNS = ("image", "split", "part", "run", "region", "sha256", "label", "mask")


def _sim():
    try:
        from imgpipe import sim  # the twin ([sim], [plan] extras): masks come from its truth
    except ImportError as e:
        raise ConfigError(f"export --format mvtec needs the twin's extras ({e.name} is not installed): "
                          "pip install 'imgpipe[sim,plan]'") from None
    return sim


def defect_mask(sim, surface, truth: dict, shot: np.ndarray, reduction: int, H: np.ndarray, ctx,
                tw: Optional[twin.TwinRegion]) -> tuple[Optional[np.ndarray], dict[str, int]]:
    """The output-px defect mask (uint8 0/255) of one ok shot, and output px per defect kind.

    ``shot``: the shot decoded at ``1/reduction``; ``H``: its manifest matrix; ``ctx`` the
    region's :class:`imgpipe.dataset.regions.RegionContext`; ``tw`` its twin geometry (the pose
    warp is recomputed exactly as processing did, when processing used it)."""
    defects = sim.truth_defects(truth)
    if not defects:
        return None, {}
    w, h = truth["size"]
    r = int(reduction)
    size = (-(-w // r), -(-h // r))
    K = residual.scaled_intrinsics(truth["K"], (size[0] / w, size[1] / h))
    labels = sim.render_geometry(surface, K, truth["T_camera_part"], size, defects=defects).labels
    field = twin.correct(shot, r, H, tw)[0] if tw is not None else None
    kinds = {d.id: d.kind for d in defects}
    total = None
    per_kind: dict[str, int] = {}
    for kind in sorted(set(kinds.values())):
        ids = [i for i, k in kinds.items() if k == kind]
        m = np.isin(labels, ids).astype(np.uint8) * 255
        if not m.any():
            continue
        out = (render_output(m, H, ctx.geometry, reduction=r) if field is None
               else residual.render_output_residual(m, H, field, ctx.geometry, reduction=r)) >= 128
        n = int(out.sum())
        if n:
            per_kind[kind] = n
            total = out if total is None else (total | out)
    return (None if total is None else total.astype(np.uint8) * 255), per_kind


def _clear_masks(out: Path) -> None:
    """Remove the masks an earlier MVTec export listed (its images go with ``_clear_previous``)."""
    index = out / "index.csv"
    if not index.is_file():
        return
    root = out.resolve()
    with open(index, newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            rel = r.get("mask") or ""
            p = (out / rel).resolve()
            if rel and root in p.parents and p.is_file():
                p.unlink()


def export_mvtec(
    workspace: Workspace,
    out: Path | str,
    *,
    parts: Optional[Iterable[int]] = None,
    runs: Optional[Iterable[str]] = None,
    test_fraction: float = 0.5,
) -> ExportResult:
    """Write the ok outputs of the workspace's processed simulated runs in the MVTec AD layout.

    Parameters
    ----------
    workspace : the workspace (its ``dataset/``, ``capture/``, ``calibration/``).
    out : export folder: new, empty, or an earlier export (its images are replaced).
    parts, runs : only these part ids / run names.
    test_fraction : share of each part's runs (newest first) that are test, in (0, 1).

    Raises
    ------
    ConfigError : fewer than two processed runs of a part (no split by run possible), a shot
        without its truth, no processed runs, or a non-empty folder that is not an export.
    """
    if not 0 < test_fraction < 1:
        raise ConfigError(f"--test-fraction {test_fraction}: expected a share in (0, 1)")
    sim = _sim()
    out = Path(out)
    found = _runs(workspace.dataset, parts, runs)
    by_part: dict[int, list[tuple[str, Path]]] = {}
    for pid, run, rdir in found:
        by_part.setdefault(pid, []).append((run, rdir))
    split: dict[tuple[int, str], str] = {}
    for pid, rr in by_part.items():
        if len(rr) < 2:
            raise ConfigError(f"{workspace.dataset}: part {pid} has {len(rr)} processed run; the MVTec split is by run "
                              "and needs at least 2 (capture another run, or pass --run for several)")
        rr.sort()
        n_test = min(len(rr) - 1, max(1, round(test_fraction * len(rr))))
        for i, (run, _) in enumerate(rr):
            split[(pid, run)] = "test" if i >= len(rr) - n_test else "train"
    _clear_masks(out)
    _clear_previous(out)
    rows: list[dict[str, str]] = []
    counts: dict[str, int] = {}
    skipped: dict[str, int] = {}
    errors: list[str] = []
    numbers: dict[str, int] = {}
    surfaces: dict[int, object] = {}
    poses: dict[tuple[int, int], object] = {}  # each region's calibration pose, resolved once
    cache = workspace.feature_cache
    for pid, run, rdir in sorted(found):
        part = load_workspace_part(workspace, pid)
        if part.mesh is None:
            raise ConfigError(f"{part.source}: key 'part.mesh': missing; the MVTec export's masks come from the part's mesh")
        if pid not in surfaces:
            surfaces[pid] = twin.part_surface(sim, part.mesh)
        info = run_info(rdir, part=pid, workspace=workspace.root)
        for rec in sorted(read_dataset_manifest(rdir), key=record_order):
            if rec.status != Status.OK:
                skipped[rec.status.value] = skipped.get(rec.status.value, 0) + 1
                continue
            k = rec.region
            src, shot_path, H = output_path(rec, rdir), input_path(rec, info), rec.matrix
            if src is None or shot_path is None or H is None:
                errors.append(f"{rdir}: region {k}: output, shot or matrix missing; re-process the run")
                continue
            try:
                truth = sim.read_truth(shot_path)
            except ValueError as e:
                raise ConfigError(f"{e} (export --format mvtec needs simulated runs)") from None
            ctx = load_region(part, k, cache_dir=cache)
            dec = read_image(shot_path, reduction=ctx.reduction)
            if (pid, k) not in poses:
                poses[pid, k] = twin.calibration_pose(part, k, workspace=workspace)
            tw = twin.twin_region(part, k, ctx, poses[pid, k])
            mask, per_kind = defect_mask(sim, surfaces[pid], truth, dec.image, ctx.reduction, H, ctx, tw)
            sp = split[(pid, run)]
            if mask is not None and sp == "train":
                skipped["defect_in_train_run"] = skipped.get("defect_in_train_run", 0) + 1
                continue
            label = "good" if mask is None else max(per_kind, key=lambda kk: (per_kind[kk], kk))
            folder = f"{sp}/{label}"
            nnn = numbers.get(folder, 0)
            numbers[folder] = nnn + 1
            rel = f"{folder}/{nnn:03d}.png"
            atomic_write_bytes(out / rel, src.read_bytes(), fsync=False)
            mrel = ""
            if mask is not None:
                mrel = f"ground_truth/{label}/{nnn:03d}_mask.png"
                ok, buf = cv2.imencode(".png", mask)
                atomic_write_bytes(out / mrel, buf.tobytes(), fsync=False)
            rows.append({"image": rel, "split": sp, "part": str(pid), "run": run, "region": str(k),
                         "sha256": rec.sha256.lower(), "label": label, "mask": mrel})
            counts[folder] = counts.get(folder, 0) + 1
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=MVTEC_INDEX_COLUMNS, lineterminator="\n")
    wr.writeheader()
    wr.writerows(rows)
    atomic_write_bytes(out / "index.csv", buf.getvalue().encode("utf-8"))
    return ExportResult(out=out, format="mvtec", rows=rows, counts=counts, skipped=skipped, errors=errors)
