"""Labels and defect masks of ok outputs from the digital twin's truth (simulated runs).

The MVTec export (:mod:`imgpipe.dataset.mvtec`), the ImageFolder and anomalib exports without a
labels CSV (:mod:`imgpipe.dataset.export`) and the detector's evaluation (:mod:`imgpipe.inspect`)
all label an output this way: the twin's defect label mask of its shot, re-rendered from the
truth beside it (:func:`imgpipe.sim.render_geometry`), taken through the same composed warp as the
shot's output (:func:`imgpipe.core.output.render_output`, or the pose warp
:func:`imgpipe.core.residual.render_output_residual` where processing used it).

Labels: ``good`` (no defect px in the output), the kind (``scratch``, ``pit``, ``dent``), or
``combined`` (defects of several kinds: MVTec AD's name for it).

:func:`defects_in_outputs` counts a simulated run's defects that landed inside an ok output's mask.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from imgpipe.capture.journal import Journal, select_shots
from imgpipe.config import ConfigError, load_workspace_part
from imgpipe.core import residual
from imgpipe.core.masks import rasterize
from imgpipe.core.output import render_output
from imgpipe.dataset import twin
from imgpipe.dataset.records import input_path, read_dataset_manifest, run_info
from imgpipe.dataset.regions import load_region
from imgpipe.imageio import read_image
from imgpipe.status import Status
from imgpipe.workspace import Workspace

__all__ = ["COMBINED", "truth_label", "defect_labels", "defect_mask", "TruthLabels", "is_good_run", "defects_in_outputs"]

#: The label of an output with defects of several kinds (MVTec AD's folder name for them).
COMBINED = "combined"


def _sim():
    try:
        from imgpipe import sim  # the twin ([sim], [plan] extras): masks come from its truth
    except ImportError as e:
        raise ConfigError(f"labels from the truth need the twin's extras ({e.name} is not installed): "
                          "pip install 'imgpipe[sim,plan]'") from None
    return sim


def truth_label(per_kind: dict[str, int]) -> str:
    """The label of an output from its defect px per kind: ``good``, the kind, or ``combined``."""
    return "good" if not per_kind else (next(iter(per_kind)) if len(per_kind) == 1 else COMBINED)


def defect_labels(sim, surface, truth: dict, shot: np.ndarray, reduction: int, H: np.ndarray, ctx,
                  tw: Optional[twin.TwinRegion]) -> tuple[Optional[np.ndarray], dict[int, int]]:
    """The output-px defect label image (int32, the truth's defect id per px, 0 = none) of one ok
    shot, and output px per defect id (only ids with pixels in the output).

    ``shot``: the shot decoded at ``1/reduction``; ``H``: its manifest matrix (full-resolution shot
    px -> calibration px); ``ctx`` the region's :class:`imgpipe.dataset.regions.RegionContext`;
    ``tw`` its twin geometry (the pose warp is recomputed exactly as processing did, when
    processing used it). Each defect's label mask is taken through the output warp on its own and
    kept where it covers at least half an output px; where two overlap, the larger id wins."""
    defects = sim.truth_defects(truth)
    if not defects:
        return None, {}
    w, h = truth["size"]
    r = int(reduction)
    size = (-(-w // r), -(-h // r))
    K = residual.scaled_intrinsics(truth["K"], (size[0] / w, size[1] / h))
    # The imaged part's own form: its defects land where that part has them.
    labels = sim.render_geometry(sim.vary_form(surface, sim.truth_form(truth)), K, truth["T_camera_part"], size,
                                 defects=defects).labels
    present = [int(i) for i in np.unique(labels) if i > 0]
    if not present:
        return None, {}
    field = twin.correct(shot, r, H, tw)[0] if tw is not None else None
    out_lab: Optional[np.ndarray] = None
    per_id: dict[int, int] = {}
    for j in range(0, len(present), 4):  # up to 4 masks as the channels of one warp (OpenCV: the same px as one by one)
        ids = present[j:j + 4]
        m = np.stack([labels == i for i in ids], -1).astype(np.uint8) * 255
        m = m if len(ids) > 1 else m[..., 0]  # OpenCV drops a lone channel
        o = (render_output(m, H, ctx.geometry, reduction=r) if field is None
             else residual.render_output_residual(m, H, field, ctx.geometry, reduction=r))
        o = o.reshape(o.shape[:2] + (-1,)) >= 128
        for c, i in enumerate(ids):
            if o[..., c].any():
                if out_lab is None:
                    out_lab = np.zeros(o.shape[:2], np.int32)
                out_lab[o[..., c]] = i
    if out_lab is not None:
        ids, counts = np.unique(out_lab[out_lab > 0], return_counts=True)
        per_id = {int(i): int(c) for i, c in zip(ids, counts)}
    return (out_lab if per_id else None), per_id


def defect_mask(sim, surface, truth: dict, shot: np.ndarray, reduction: int, H: np.ndarray, ctx,
                tw: Optional[twin.TwinRegion]) -> tuple[Optional[np.ndarray], dict[str, int]]:
    """The output-px defect mask (uint8 0/255) of one ok shot, and output px per defect kind
    (from :func:`defect_labels`; the arguments are its)."""
    return _by_kind(*defect_labels(sim, surface, truth, shot, reduction, H, ctx, tw), truth)


def _by_kind(lab: Optional[np.ndarray], per_id: dict[int, int], truth: dict) -> tuple[Optional[np.ndarray], dict[str, int]]:
    """A label image and its px per defect id as (uint8 0/255 mask or None, px per defect kind)."""
    if lab is None:
        return None, {}
    kinds = {int(d["id"]): str(d["kind"]) for d in truth.get("defects", [])}
    per_kind: dict[str, int] = {}
    for i, n in per_id.items():
        per_kind[kinds[i]] = per_kind.get(kinds[i], 0) + n
    return (lab > 0).astype(np.uint8) * 255, per_kind


class TruthLabels:
    """Labels and masks of ok outputs from the twin's truth, one shot at a time (caches the part's
    surface and each region's context). ``workspace``: where the runs' capture folders and parts are."""

    def __init__(self, workspace: Workspace):
        self.ws = workspace
        self.sim = _sim()
        self._parts: dict[int, object] = {}
        self._surfaces: dict[int, object] = {}
        self._poses: dict[tuple[int, int], object] = {}  # each region's calibration pose, resolved once

    def part(self, pid: int):
        if pid not in self._parts:
            part = load_workspace_part(self.ws, pid)
            if part.mesh is None:
                raise ConfigError(f"{part.source}: key 'part.mesh': missing; masks from the truth need the part's mesh")
            self._parts[pid] = part
            self._surfaces[pid] = twin.part_surface(self.sim, part.mesh)
        return self._parts[pid]

    def pose(self, pid: int, region: int):
        """The region's calibration pose (:func:`imgpipe.dataset.twin.calibration_pose`), resolved once."""
        if (pid, region) not in self._poses:
            self._poses[pid, region] = twin.calibration_pose(self.part(pid), region, workspace=self.ws)
        return self._poses[pid, region]

    def surface(self, pid: int):
        """The part's prepared mesh surface (:func:`imgpipe.sim.surface_mesh`)."""
        self.part(pid)
        return self._surfaces[pid]

    def truth(self, pid: int, run: str, rec) -> Optional[dict]:
        """The truth beside a record's shot, or None (a real shot, or the shot is gone)."""
        shot = input_path(rec, run_info(self.ws.dataset_dir(pid, run), part=pid, workspace=self.ws.root))
        if shot is None:
            return None
        try:
            truth = self.sim.read_truth(shot)
            self.sim.truth_form(truth)  # checked here: labels() reads it
            return truth
        except ValueError:
            return None

    def labels(self, pid: int, run: str, rec, truth: dict) -> tuple[Optional[np.ndarray], dict[int, int]]:
        """(int32 output-px defect-id labels or None, output px per defect id) of an ok record
        (:func:`defect_labels`)."""
        if not truth.get("defects"):
            return None, {}
        ctx, dec, tw = self.warp_inputs(pid, run, rec)
        return defect_labels(self.sim, self._surfaces[pid], truth, dec.image, ctx.reduction, rec.matrix, ctx, tw)

    def warp_inputs(self, pid: int, run: str, rec):
        """What processing warped a record's shot with: the region's context (:func:`load_region`), the shot
        decoded at its reduction (:func:`read_image`) and the region's twin geometry (:func:`twin.twin_region`,
        None without a calibration pose); ``twin.correct(dec.image, ctx.reduction, rec.matrix, tw)`` then
        recomputes the pose warp exactly."""
        part = self.part(pid)
        ctx = load_region(part, rec.region, cache_dir=self.ws.feature_cache)
        shot = input_path(rec, run_info(self.ws.dataset_dir(pid, run), part=pid, workspace=self.ws.root))
        dec = read_image(shot, reduction=ctx.reduction)
        return ctx, dec, twin.twin_region(part, rec.region, ctx, self.pose(pid, rec.region))

    def mask(self, pid: int, run: str, rec, truth: dict) -> tuple[Optional[np.ndarray], dict[str, int]]:
        """(uint8 0/255 output-px defect mask or None, output px per defect kind) of an ok record."""
        return _by_kind(*self.labels(pid, run, rec, truth), truth)


def is_good_run(labels: TruthLabels, pid: int, run: str, records) -> Optional[bool]:
    """True when every shot of a simulated run has a truth without defects (a good part, ``[sim_camera]
    defects = 0``), False when some truth lists one, None when a shot has no truth (a real run)."""
    good = True
    for rec in records:
        if not rec.file:
            continue
        t = labels.truth(pid, run, rec)
        if t is None:
            return None
        good = good and not t.get("defects")
    return good


def defects_in_outputs(ws: Workspace, part_id: int, run: str) -> tuple[int, int]:
    """(defects in ok outputs, defects seen in any chosen shot) of a simulated run, by the truth.

    A defect is seen when the truth beside a shot says it has visible pixels. It lands in an ok
    output when, in a shot whose manifest row is ``ok``, some pixel of it (the shot's defect labels,
    rendered from its truth at half size) falls, through the row's matrix into calibration px,
    inside the region's mask: a defect straddling the mask's edge counts. Each defect counts once."""
    sim = _sim()
    part = load_workspace_part(ws, part_id)
    run_dir = ws.capture_dir(part_id) / run
    chosen = select_shots(Journal(run_dir).records())
    records = {r.file: r for r in read_dataset_manifest(ws.dataset_dir(part_id, run), missing_ok=True)}
    seen: set[int] = set()
    landed: set[int] = set()
    masks: dict[int, np.ndarray] = {}
    for region, sel in chosen.items():
        try:
            truth = sim.read_truth(run_dir / sel.shot.file)
            form = sim.truth_form(truth)
        except ValueError:
            continue
        vis = [d for d in truth["defects"] if d.get("visible_px", 0) > 0]
        seen.update(d["id"] for d in vis)
        rec = records.get(sel.shot.file)
        if not vis or rec is None or rec.status != Status.OK or rec.matrix is None or part.mesh is None:
            continue
        if region not in masks:
            reg = part.region(region)
            img = read_image(reg.mask.path, allow_gray=True).image if reg.mask.kind == "image" else None
            masks[region] = rasterize(reg.mask, tuple(truth["size"]), image=img)
        m = masks[region]
        # Half size: a defect is ~40 full-size px across here, and the render is 4x cheaper.
        w, h = (int(v) // 2 for v in truth["size"])
        S = np.diag([w / truth["size"][0], h / truth["size"][1], 1.0])
        lab = sim.render_geometry(sim.vary_form(twin.part_surface(sim, part.mesh), form), S @ np.asarray(truth["K"], float),
                                  np.asarray(truth["T_camera_part"], float), (w, h), defects=sim.truth_defects(truth)).labels
        ys, xs = np.nonzero(lab)
        if not len(xs):
            continue
        # Half-size pixel centres -> full-size shot px -> calibration px.
        src = np.c_[(xs + 0.5) / S[0, 0] - 0.5, (ys + 0.5) / S[1, 1] - 0.5, np.ones(len(xs))]
        q = src @ np.asarray(rec.matrix, float).T
        q = np.rint(q[:, :2] / q[:, 2:3]).astype(np.int64)
        mh, mw = m.shape
        inside = (q[:, 0] >= 0) & (q[:, 0] < mw) & (q[:, 1] >= 0) & (q[:, 1] < mh)
        hit = np.zeros(len(q), bool)
        hit[inside] = m[q[inside, 1], q[inside, 0]]
        landed.update(int(d) for d in np.unique(lab[ys[hit], xs[hit]]))
    return len(landed), len(seen)
