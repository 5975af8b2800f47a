"""Usable coverage, measured after capture on the twin: the headline figure of a simulated run (issue 24).

The share of the part's selected surface that lies, in at least one region whose manifest row is
``ok``, inside that region's mask, glare-free and in focus. The plan predicts it
(:func:`imgpipe.plan.cell.write_cell_plan`'s ``usable_coverage``); this module measures it from what
the twin actually did, the truth beside each chosen shot (:mod:`imgpipe.sim.truth`):

- the surface: seeded samples uniform by area (:func:`imgpipe.plan.verify.uniform_samples`) on the
  part's mesh, on its selected faces (part.toml ``[part] select`` / ``exclude``), less what rests on
  the cell's table (camera_on_arm: the robot base frame's z = 0 plane with the part at its pose; with
  ``[[part.setup]]``, in every set-up) or lies on the gripper's side (part_in_gripper:
  :func:`imgpipe.plan.gripper.gripper_table`), as the planner leaves them out (0.5 mm contact);
- a sample is usable in a shot when, at the truth's pose (``K``, ``T_camera_part``), it faces the
  camera within the planner's incidence limit (45 deg), lies in the depth of field along the optical
  axis (:class:`imgpipe.geometry.camera.CameraModel` ``near_mm``..``far_mm``, "in focus"), nothing of
  the part lies between it and the camera (ray casting on the mesh), the twin's glare condition does
  not hold there (:func:`imgpipe.sim.glare_condition` with the light that view saw: cell.toml
  ``[light]`` at the shot's actual pose, and the imaged part's own form's normals), and its image
  point (full-resolution shot px), taken through the row's ``matrix`` into calibration px, lands on
  the region's mask.

:func:`measure_usable_coverage` gives the figure with its per-region detail and, with
``predicted=True``, the same figure predicted from part.toml alone (every region, its nominal
``tcp_pose``, the mask as drawn: the plan's model on the same samples). A run without truth (a real
run) gets ``fraction`` None and a one-line ``reason``. :func:`add_usable_coverage` adds the figure
to run summaries (:func:`imgpipe.dataset.summary.run_summary`), as the demos print it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np
from scipy.spatial import cKDTree

import imgpipe.plan as planner
from imgpipe.capture.journal import Journal, select_shots
from imgpipe.config import ConfigError, load_workspace_cell
from imgpipe.core.masks import rasterize
from imgpipe.dataset import twin
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.dataset.truth_labels import TruthLabels
from imgpipe.errors import ImgpipeError
from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import camera_in_base, view_light
from imgpipe.imageio import read_image
from imgpipe.plan.surface import SelectionError, read_faces, read_selection, surface_faces
from imgpipe.robot import kinematics
from imgpipe.status import Status
from imgpipe.workspace import Workspace

__all__ = ["UsableCoverage", "RegionUsable", "measure_usable_coverage", "measured_usable_coverage", "add_usable_coverage",
           "SAMPLES", "MAX_INCIDENCE_DEG", "CONTACT_MM"]

#: Fresh samples on the selected surface: the standard error of a share near 99 % is then 0.07 %.
SAMPLES = 20_000
#: A sample seen more obliquely than this is not counted (the planner's coverage model).
MAX_INCIDENCE_DEG = 45.0
#: Samples this close to the table (or the gripper's plane), or beyond it, rest on it (the planner's Scene.contact_mm).
CONTACT_MM = 0.5
#: The samples' seed: fixed, so a run's figure is the same every time it is measured.
SEED = 0


@dataclass(frozen=True)
class RegionUsable:
    """One region of a measured run: its row's ``status`` ("missing" without a row, "no truth" without a
    truth), ``share``: the share of the selected surface usable through its shot (whatever its status),
    ``exclusive``: the share usable through it and through no other ok region (0 unless it is ok)."""

    status: str
    share: float = 0.0
    exclusive: float = 0.0


@dataclass
class UsableCoverage:
    """A run's usable coverage (:func:`measure_usable_coverage`): ``fraction`` of the ``samples`` on the
    selected surface usable in some ok region (None: not measured, ``reason`` says why), per region the
    detail, and ``predicted``: the figure part.toml's regions and masks predict on the same samples
    (None unless asked). ``area_per_sample_mm2``: the surface each sample stands for."""

    fraction: Optional[float]
    samples: int = 0
    area_per_sample_mm2: float = 0.0
    regions: dict[int, RegionUsable] = field(default_factory=dict)
    predicted: Optional[float] = None
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain values (rounded to 4 digits), for JSON."""
        r4 = (lambda v: None if v is None else round(float(v), 4))
        return {"measured": r4(self.fraction), "predicted": r4(self.predicted), "samples": self.samples,
                "reason": self.reason, "regions": {str(k): {"status": v.status, "share": r4(v.share),
                                                            "exclusive": r4(v.exclusive)} for k, v in sorted(self.regions.items())}}


class _Surface:
    """A part's samples and what every view of it needs: the mesh's ray caster, the twin's prepared
    surface and the map from the mesh's faces to the surface's (the renderer's triangles, split at creases)."""

    def __init__(self, labels: TruthLabels, part_id: int, cell, count, seed: int):
        part = labels.part(part_id)
        self.part, self.cell, self.sim = part, cell, labels.sim
        self.surface = labels.surface(part_id)
        mesh = self.surface.mesh
        if isinstance(count, int):
            faces = _selected_faces(part, len(mesh.faces))
            s = planner.uniform_samples(mesh, count, seed=seed, faces=None if faces is None else np.flatnonzero(faces))
            keep = ~_resting(part, cell, s.points)
        else:  # the caller's samples (a plan's inspectable ones), counted as they are
            s, keep = count, np.ones(len(count), bool)
        self.count, self.area = len(s), s.area_per_sample_mm2
        self.points, self.normals, self.faces = s.points[keep], s.normals[keep], s.faces[keep]
        self.scene = planner.Scene(mesh)
        tri = self.surface.vertices[self.surface.faces].astype(np.float64)
        self.tri = cKDTree(tri.mean(axis=1)).query(np.asarray(mesh.triangles_center))[1][self.faces]
        corners = tri[self.tri]
        self.bary = _barycentric(corners, self.points)
        self.masks: dict[tuple[int, tuple[int, int]], np.ndarray] = {}

    def mask(self, region: int, size: tuple[int, int]) -> np.ndarray:
        """The region's mask (bool, calibration px) at ``size`` (w, h)."""
        key = (region, size)
        if key not in self.masks:
            reg = self.part.region(region)
            img = read_image(reg.mask.path, allow_gray=True).image if reg.mask.kind == "image" else None
            self.masks[key] = rasterize(reg.mask, size, image=img) > 0
        return self.masks[key]

    def usable(self, region: int, T: np.ndarray, K: np.ndarray, size: tuple[int, int], H: Optional[np.ndarray],
               light: Optional[tuple], form, max_incidence_deg: float) -> np.ndarray:
        """(n,) bool: the samples usable in one view (see the module): ``T`` part -> camera (mm), ``K`` px at
        ``size``; ``H`` shot px -> calibration px (None: the same); ``light`` (direction in the camera frame,
        angular radius deg) or None (no glare); ``form`` the imaged part's (:func:`imgpipe.sim.truth_form`)."""
        P, R, t = self.points, T[:3, :3], T[:3, 3]
        p = P @ R.T + t
        cam = CameraModel(image_px=size)
        eye = -R.T @ t
        to_eye = eye - P
        dist = np.linalg.norm(to_eye, axis=1)
        ok = (p[:, 2] >= cam.near_mm) & (p[:, 2] <= cam.far_mm)
        ok &= np.einsum("ij,ij->i", self.normals, to_eye) >= math.cos(math.radians(max_incidence_deg)) * dist
        uv = np.zeros((len(P), 2))
        uv[ok] = p[ok, :2] / p[ok, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]  # full-res px, centres at integers
        ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] < size[0] - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < size[1] - 0.5)  # in the shot
        idx = np.flatnonzero(ok)
        uv = uv[idx]
        q = np.c_[uv, np.ones(len(uv))] @ (np.eye(3) if H is None else np.asarray(H, float)).T
        q = np.rint(q[:, :2] / q[:, 2:3])
        m = self.mask(region, size)
        inside = (q[:, 0] >= 0) & (q[:, 0] < m.shape[1]) & (q[:, 1] >= 0) & (q[:, 1] < m.shape[0])
        hit = np.zeros(len(idx), bool)
        qi = q[inside].astype(np.int64)
        hit[inside] = m[qi[:, 1], qi[:, 0]]
        idx = idx[hit]
        if light is not None and len(idx):
            idx = idx[~self._glare(idx, T, light, form)]
        if len(idx):
            o = P[idx] + 1e-4 * self.surface.mesh.scale * self.normals[idx]  # off the surface, as the planner's rays start
            idx = idx[self.scene.unoccluded(o, np.repeat(eye[None], len(idx), axis=0))]
        out = np.zeros(len(P), bool)
        out[idx] = True
        return out

    def _glare(self, idx: np.ndarray, T: np.ndarray, light: tuple, form) -> np.ndarray:
        """The twin's glare condition at samples ``idx``: the imaged part's normals (its form's vertex normals,
        interpolated as the renderer interpolates them) mirroring the panel into the camera."""
        sim = self.sim
        s = sim.vary_form(self.surface, form)
        n = np.einsum("nc,ncj->nj", self.bary[idx], s.normals[s.faces[self.tri[idx]]].astype(np.float64))
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        P = self.points[idx]
        g = sim.Geometry(point=P[None], normal=n[None], depth=np.ones((1, len(P))), labels=np.zeros((1, len(P)), np.uint8),
                         mask=np.ones((1, len(P)), bool))
        return sim.glare_condition(g, T, sim.RenderOptions(light_dir=light[0], light_half_angle_deg=light[1]))[0]


def _selected_faces(part, n_faces: int) -> Optional[np.ndarray]:
    """The faces part.toml selects (bool per face; None: all): ``select`` minus ``exclude``, as the planner reads them.

    Raises
    ------
    ConfigError : a selection file that is not a list of this mesh's faces (one line naming it).
    """
    if part.select is None and part.exclude is None:
        return None
    try:
        select, exclude = (None, None) if part.select is None else read_selection(part.calibration_dir / part.select, n_faces)
        if part.exclude is not None:
            more = read_faces(part.calibration_dir / part.exclude, n_faces)
            exclude = more if exclude is None else np.union1d(exclude, more)
        return surface_faces(n_faces, select, exclude)
    except SelectionError as e:
        raise ConfigError(f"{part.source}: key 'part.select' / 'part.exclude': {e}") from None


def _resting(part, cell, points: np.ndarray) -> np.ndarray:
    """(n,) bool: part-frame samples (mm) that rest on the cell's table or lie on the gripper's side (see the module)."""
    if cell.mount == "part_in_gripper":
        if cell.grip_offset is None:
            return np.zeros(len(points), bool)
        plane = planner.gripper_table((cell.grip_offset.position_mm, cell.grip_offset.rotvec_rad))
        return plane.signed_distance(points) <= CONTACT_MM
    poses = {(tuple(p.position_mm), tuple(p.rotvec_rad)) for p in
             ((part.pose_for(r.id) or cell.part_pose) for r in part.regions) if p is not None}
    if not poses:
        return np.zeros(len(points), bool)
    rest = np.ones(len(points), bool)
    for pos, rot in poses:
        T = kinematics.pose_to_matrix([*pos, *rot])  # part -> base, mm
        rest &= points @ T[2, :3] + T[2, 3] <= CONTACT_MM  # the table: the base frame's z = 0
    return rest


def _barycentric(tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(n, 3) barycentric coordinates of points ``p`` (n, 3) in triangles ``tri`` (n, 3, 3)."""
    a = tri[:, 0]
    v0, v1, v2 = tri[:, 1] - a, tri[:, 2] - a, p - a
    d00, d01, d11 = (np.einsum("ij,ij->i", x, y) for x, y in ((v0, v0), (v0, v1), (v1, v1)))
    d20, d21 = np.einsum("ij,ij->i", v2, v0), np.einsum("ij,ij->i", v2, v1)
    den = np.where(np.abs(d00 * d11 - d01 ** 2) > 0, d00 * d11 - d01 ** 2, 1.0)
    v, w = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    return np.c_[1.0 - v - w, v, w]


def _light(cell, truth: dict, region_tcp) -> Optional[tuple]:
    """The light the shot saw (:func:`imgpipe.geometry.light.view_light`) at the truth's actual TCP pose
    (the region's nominal one when the truth names none); None: the panel faces away."""
    tcp = (truth.get("pose") or {}).get("tcp") or region_tcp
    mount = cell.mount or "camera_on_arm"
    cam = None if cell.camera_pose is None else (cell.camera_pose.position_mm, cell.camera_pose.rotvec_rad)
    if tcp is None and mount == "camera_on_arm":
        return None
    return view_light(cell.light, camera_in_base(mount, tcp, camera_pose_mm=cam), CameraModel().focus_mm)


def _run_truths(labels: TruthLabels, ws: Workspace, part_id: int, run: str) -> tuple[dict, dict]:
    """(region -> (shot file, truth) of the chosen shots with a readable truth, region -> "no truth" for the rest)."""
    run_dir = ws.capture_dir(part_id) / run
    truths, missing = {}, {}
    for region, sel in sorted(select_shots(Journal(run_dir).records()).items()):
        try:
            t = labels.sim.read_truth(run_dir / sel.shot.file)
            labels.sim.truth_form(t)
            truths[region] = (sel.shot.file, t)
        except ValueError:
            missing[region] = RegionUsable("no truth")
    return truths, missing


def _measure(labels: TruthLabels, surf: Optional[_Surface], ws: Workspace, part_id: int, run: str, *, samples: Any,
             seed: int, predicted: bool, max_incidence_deg: float) -> tuple[UsableCoverage, Optional[_Surface]]:
    truths, missing = _run_truths(labels, ws, part_id, run)
    if not truths:
        why = "no shots in its journal" if not missing else "no truth beside its shots (a real run)"
        return UsableCoverage(None, regions=missing, reason=f"run {run}: {why}; usable coverage is measured on the "
                                                            "twin, from the truth beside each simulated shot"), surf
    if surf is None:
        surf = _Surface(labels, part_id, load_workspace_cell(ws), samples, seed)
    n = len(surf.points)
    if n == 0:
        return UsableCoverage(None, surf.count, surf.area, reason="no sample of the selected surface is off the "
                                                                  "table or the gripper's side"), surf
    rows = {r.file: r for r in read_dataset_manifest(ws.dataset_dir(part_id, run), missing_ok=True)}
    use, status = {}, {}
    for region, (file, t) in truths.items():
        rec = rows.get(file)
        status[region] = "missing" if rec is None else rec.status.value
        if rec is None or rec.matrix is None or region not in {r.id for r in surf.part.regions}:
            use[region] = np.zeros(n, bool)  # not registered: nothing of it can be placed in the mask
            continue
        w, h = t["size"]
        use[region] = surf.usable(region, t["T_camera_part"], t["K"], (w, h), rec.matrix,
                                  _light(surf.cell, t, surf.part.region(region).tcp_pose), labels.sim.truth_form(t),
                                  max_incidence_deg)
    ok = [k for k in use if status[k] == Status.OK.value]
    hits = np.sum([use[k] for k in ok], axis=0) if ok else np.zeros(n, int)
    regions = dict(missing)
    for k in use:
        regions[k] = RegionUsable(status[k], float(use[k].sum()) / n,
                                  float((use[k] & (hits == 1)).sum()) / n if k in ok else 0.0)
    out = UsableCoverage(float((hits > 0).sum()) / n, n, surf.area, dict(sorted(regions.items())))
    if predicted:
        out.predicted = _predicted(surf, labels.sim, tuple(next(iter(truths.values()))[1]["size"]), max_incidence_deg)
    return out, surf


def _predicted(surf: _Surface, sim, size: tuple[int, int], max_incidence_deg: float) -> float:
    """The share of the samples part.toml's regions predict usable: each at its nominal ``tcp_pose`` in the
    cell's layout, its mask as drawn at ``size`` px (calibration px = shot px; the mask holds the predicted glare)."""
    K = sim.intrinsics(CameraModel(), size)
    hit = np.zeros(len(surf.points), bool)
    for r in surf.part.regions:
        T = None if r.tcp_pose is None or r.mask is None else twin.cell_camera_part(sim, surf.cell, surf.part, r.tcp_pose, r.id)
        if T is not None:
            hit |= surf.usable(r.id, T, K, size, None, None, None, max_incidence_deg)
    return float(hit.sum()) / len(hit) if len(hit) else 0.0


def measure_usable_coverage(ws: Workspace, part_id: int, run: str, *, samples: Any = SAMPLES, seed: int = SEED,
                            predicted: bool = False, max_incidence_deg: float = MAX_INCIDENCE_DEG) -> UsableCoverage:
    """The usable coverage of capture run ``run`` of part ``part_id`` in ``ws``, measured from the truth beside
    its chosen shots and the statuses of its dataset manifest (see the module): a share of ``samples`` seeded
    uniform samples (``seed``) of the selected surface, 0..1, with per-region detail; ``predicted``: also the
    share part.toml's regions predict on the same samples. A run without truth: ``fraction`` None and ``reason``.

    ``samples`` may instead be the samples to count (:class:`imgpipe.plan.sample.Samples`, part frame mm, on the
    part's mesh), e.g. a plan's inspectable ones (``res.samples.subset(res.inspectable)``): the measured figure is
    then the same share as the plan's ``usable_coverage``, of the same points.

    Raises
    ------
    ConfigError : the twin's extras are missing, the part has no mesh, or its cell.toml or selection is bad (one line).
    """
    return _measure(TruthLabels(ws), None, ws, part_id, run, samples=samples, seed=seed, predicted=predicted,
                    max_incidence_deg=max_incidence_deg)[0]


def measured_usable_coverage(ws: Workspace, part_id: int, run: str, **kw: Any) -> Optional[float]:
    """:func:`measure_usable_coverage`'s share (0..1), or None for a run without truth (a real run)."""
    return measure_usable_coverage(ws, part_id, run, **kw).fraction


def add_usable_coverage(ws: Workspace, part_id: int, runs: Sequence[dict[str, Any]], **kw: Any) -> UsableCoverage:
    """Add ``"usable_coverage"`` (the measured share rounded to 4 digits, None when not measured) to each run
    summary (``{"run": name, ...}``) of ``part_id``, and return the last run's :class:`UsableCoverage` with the
    predicted figure. A failure (no twin extras, no mesh) leaves None in each run and its one line in ``reason``."""
    try:
        labels = TruthLabels(ws)
        surf, res = None, UsableCoverage(None, reason="no run")
        for k, r in enumerate(runs):
            res, surf = _measure(labels, surf, ws, part_id, r["run"], predicted=k == len(runs) - 1,
                                 samples=kw.get("samples", SAMPLES), seed=kw.get("seed", SEED),
                                 max_incidence_deg=kw.get("max_incidence_deg", MAX_INCIDENCE_DEG))
            r["usable_coverage"] = None if res.fraction is None else round(res.fraction, 4)
        return res
    except ImgpipeError as e:
        for r in runs:
            r["usable_coverage"] = None
        return UsableCoverage(None, reason=str(e))
