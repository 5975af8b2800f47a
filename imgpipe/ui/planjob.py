"""Planning from the workbench: the planner on a part's selected surfaces, as a background job.

Each job runs :func:`imgpipe.plan.cell.plan_for_cell` (the planner for the cell's mount, as
``imgpipe plan --part`` does) in a worker thread and reports the planner's stages and progress
(its ``progress`` callback); its result is kept in memory so the page can show it and the user
can write its regions and masks into part.toml (:func:`imgpipe.plan.cell.write_cell_plan`).
:func:`footprint_rims` puts each view's footprint circle on the surface.
"""

from __future__ import annotations

import re
import secrets
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from imgpipe.config import CellGeometry, ConfigError, cell_geometry, load_cell
from imgpipe.plan import CameraModel, CoverParams, MeshError, PlanResult
from imgpipe.plan.cell import CellPlan, plan_for_cell, write_cell_plan
from imgpipe.plan.choices import TIME_LIMIT_S
from imgpipe.ui.meshes import part_mesh, read_selection
from imgpipe.ui.parts import NotFound, UIError, conditional_edit, file_etag
from imgpipe.workspace import Workspace

__all__ = ["PlanOptions", "Job", "Jobs", "plan_selection", "footprint_rims", "result_view", "write_regions"]

#: Points on each drawn footprint rim.
RIM_POINTS = 64

#: Share of a job's progress that is the planner's; the rest is making the page's view of the result.
PLANNER_SHARE = 0.95


@dataclass(frozen=True)
class PlanOptions:
    """What the page may set: area per coverage sample (mm^2), a view budget, the seed, and the plan's time
    bound, s (as ``imgpipe plan --time-limit``: the best verified plan so far when it is hit)."""

    sample_area_mm2: float = 100.0
    max_views: Optional[int] = None
    seed: int = 0
    time_limit_s: float = TIME_LIMIT_S

    @classmethod
    def parse(cls, d: Any) -> "PlanOptions":
        d = d or {}
        if not isinstance(d, dict) or set(d) - {"sample_area_mm2", "max_views", "seed", "time_limit_s"}:
            raise UIError("plan options: expected {sample_area_mm2, max_views, seed, time_limit_s}")
        sa = d.get("sample_area_mm2", 100.0)
        if isinstance(sa, bool) or not isinstance(sa, (int, float)) or not 1 <= sa <= 1e6:
            raise UIError(f"sample_area_mm2 {sa!r}: expected a number 1..1e6 (mm^2 per coverage sample)")
        mv = d.get("max_views")
        if mv is not None and (isinstance(mv, bool) or not isinstance(mv, int) or not 1 <= mv <= 10000):
            raise UIError(f"max_views {mv!r}: expected an integer 1..10000 or null")
        seed = d.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
            raise UIError(f"seed {seed!r}: expected an integer 0..2^32-1")
        top = PLANNER_SHARE * Jobs.TIME_LIMIT_S
        if "time_limit_s" not in d:  # the default: the CLI's bound, within the job's own
            return cls(float(sa), mv, seed, float(min(TIME_LIMIT_S, max(top, 1.0))))
        tl = d["time_limit_s"]
        if isinstance(tl, bool) or not isinstance(tl, (int, float)) or not 1 <= tl <= top:
            raise UIError(f"time_limit_s {tl!r}: expected a number 1..{top:g} (s, the plan's time bound)")
        return cls(float(sa), mv, seed, float(tl))


def _selected_faces(n_faces: int, selection: dict[str, list[int]]) -> np.ndarray:
    """Face indices to inspect: the chosen faces (all when none are chosen) minus the excluded ones."""
    faces = np.asarray(selection.get("faces") or np.arange(n_faces), dtype=np.int64)
    return np.setdiff1d(faces, np.asarray(selection.get("exclude", []), dtype=np.int64))


def plan_selection(mesh: trimesh.Trimesh, faces: np.ndarray, geometry: CellGeometry, **kw: Any) -> CellPlan:
    """Plan the faces ``faces`` of ``mesh`` (indices into mesh.faces) for the cell ``geometry``; the
    other faces still occlude views."""
    if len(faces) == 0:
        raise UIError("selection: no faces left to inspect (everything is excluded); select a surface")
    return plan_for_cell(mesh, geometry, select=None if len(faces) == len(mesh.faces) else faces, **kw)


def _geometry(ws: Workspace, part_id: int) -> CellGeometry:
    """The cell's geometry for the part (:func:`imgpipe.config.cell_geometry`, as ``imgpipe plan``)."""
    cell = load_cell(ws.cell_toml) if ws.cell_toml.is_file() else None
    return cell_geometry(cell, part_toml=ws.part_toml(part_id))


@dataclass
class Job:
    id: str
    part: int
    state: str = "queued"  # queued, running, done, failed, cancelled
    stage: str = "queued"
    progress: float = 0.0
    started: float = field(default_factory=time.monotonic)
    error: str = ""
    result: Optional[CellPlan] = None
    view: Optional[dict[str, Any]] = None
    mesh_key: Any = None
    #: The part pose used for reachability when it came from cell.toml (written to part.toml with the regions).
    cell_pose: Optional[tuple] = None
    #: Every stage as it started: ``{"stage", "progress", "t_s"}`` (s since the job started).
    history: list = field(default_factory=list)
    #: time.monotonic() when it ended (done, failed, cancelled) and when its regions were last written.
    ended: Optional[float] = None
    written: Optional[float] = None
    #: Set by a cancel or the overall time bound: the worker stops at the planner's next stage.
    stop: threading.Event = field(default_factory=threading.Event)
    #: time.monotonic() past which the job stops at its next stage (:attr:`Jobs.TIME_LIMIT_S` after it started).
    deadline: float = float("inf")
    thread: Optional[threading.Thread] = None

    def advance(self, stage: str, progress: float) -> None:
        """Enter ``stage`` at ``progress`` (0..1; never goes back).

        Every stage is where a job can stop: raises :class:`_Stopped` once it was cancelled or is past its
        ``deadline`` (the planner's progress callback calls this at each of its stages).
        """
        if self.stop.is_set() or time.monotonic() > self.deadline:
            self.stop.set()
            raise _Stopped()
        self.progress = max(self.progress, min(float(progress), 1.0))
        self.stage = stage
        self.history.append({"stage": stage, "progress": round(self.progress, 3), "t_s": round(time.monotonic() - self.started, 3)})

    def status(self) -> dict[str, Any]:
        return {
            "job": self.id,
            "part": self.part,
            "state": self.state,
            "stage": self.stage,
            "progress": round(self.progress, 3),
            "elapsed_s": round(time.monotonic() - self.started, 2),
            "error": self.error,
            "history": list(self.history),
            "written": self.written is not None,
        }

    @property
    def working(self) -> bool:
        """Its worker thread still runs (also just after a cancel, until the planner's next stage)."""
        return self.thread is not None and self.thread.is_alive()

    def end(self, state: str, error: str = "") -> None:
        """Finish as ``state`` (the first end wins: a cancel is not undone by the worker finishing later)."""
        if self.ended is None:
            self.state, self.error, self.ended = state, error, time.monotonic()
            if state != "done":
                self.stage = state
                self.result = self.view = None


class _Stopped(BaseException):
    """Raised in the worker at the planner's next stage once the job was cancelled or ran out of time.

    A BaseException, as asyncio's CancelledError: the worker's handlers for planner errors must not take a
    stop for a failure; :meth:`Jobs._work` ends the job instead.
    """


class Jobs:
    """Planning jobs of one server: one worker thread each.

    Bounded: at most ``MAX_WORKING`` workers at once (a cancelled one counts until it has stopped), each
    job at most ``TIME_LIMIT_S`` in all; a finished plan is kept until ``KEEP_S`` after it ended (or
    ``KEEP_WRITTEN_S`` after its regions were written), and at most ``MAX_KEPT`` unwritten ones: never
    dropped for a newer job while someone may still write it. Ids are random, so a job cannot be
    guessed or counted from another's.
    """

    MAX_WORKING = 2
    TIME_LIMIT_S = 600.0
    KEEP_S = 3600.0
    KEEP_WRITTEN_S = 600.0
    MAX_KEPT = 32

    def __init__(self, ws: Workspace):
        self.ws = ws
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()

    def _expire(self) -> None:
        """Forget finished jobs past their keep time, and end those past the time bound (hold the lock)."""
        now = time.monotonic()
        for job in list(self._jobs.values()):
            if job.ended is None and now > job.deadline:
                job.stop.set()
                job.end("failed", self._too_long())
            if job.ended is not None and not job.working:
                keep = self.KEEP_WRITTEN_S if job.written is not None else self.KEEP_S
                if now - max(job.ended, job.written or 0.0) > keep:
                    del self._jobs[job.id]

    def start(self, part_id: int, options: PlanOptions) -> Job:
        """Start planning part ``part_id``'s saved selection (validated now, planned in the background).

        Raises UIError 429 when ``MAX_WORKING`` plans are running, or ``MAX_KEPT`` finished plans wait to be
        written or discarded.
        """
        mc = part_mesh(self.ws, part_id)  # raises for a wrong part / no mesh before the job exists
        sel = read_selection(self.ws, part_id)
        try:
            geo = _geometry(self.ws, part_id)
        except ConfigError as e:
            raise UIError(str(e)) from None
        faces = _selected_faces(len(mc.mesh.faces), sel)
        if len(faces) == 0:
            raise UIError("selection: no faces left to inspect (everything is excluded); select a surface")
        with self._lock:
            self._expire()
            working = [j.id for j in self._jobs.values() if j.working or j.ended is None]
            if len(working) >= self.MAX_WORKING:
                raise UIError(f"{len(working)} plans are running already ({', '.join(working)}); wait for one to "
                              "finish or cancel it (DELETE /api/jobs/<job>)", status=429)
            kept = [j for j in self._jobs.values() if j.state == "done" and j.written is None]
            if len(kept) >= self.MAX_KEPT:
                raise UIError(f"{len(kept)} finished plans wait to be written; write or discard one "
                              f"(DELETE /api/jobs/<job>), or wait {self.KEEP_S / 60:g} min for them to expire", status=429)
            job = Job(f"plan-{secrets.token_hex(8)}", part_id, mesh_key=mc.key)
            job.deadline = job.started + self.TIME_LIMIT_S
            if not geo.gripper and geo.part_pose is not None and geo.part_pose_from.endswith("[part_pose]"):
                job.cell_pose = geo.part_pose
            self._jobs[job.id] = job
            job.thread = threading.Thread(target=self._work, args=(job, mc.mesh, faces, options, geo), daemon=True,
                                          name=job.id)
        job.thread.start()
        return job

    def list(self) -> list[Job]:
        """The jobs kept, oldest first."""
        with self._lock:
            self._expire()
            return list(self._jobs.values())

    def get(self, job_id: str) -> Job:
        with self._lock:
            self._expire()
            job = self._jobs.get(job_id)
        if job is None:
            raise NotFound(f"job {job_id[:40]!r}: no such planning job (finished plans are kept "
                           f"{self.KEEP_S / 60:g} min, or {self.KEEP_WRITTEN_S / 60:g} min once written)")
        return job

    def cancel(self, job_id: str) -> Job:
        """Cancel a queued or running job (its worker stops at the planner's next stage), or discard a finished one."""
        job = self.get(job_id)
        with self._lock:
            job.stop.set()
            if job.ended is None:
                job.end("cancelled", "cancelled")
            elif not job.working:  # a worker still stopping stays listed: it still counts against MAX_WORKING
                self._jobs.pop(job.id, None)
        return job

    def _work(self, job: Job, *args: Any) -> None:
        """The worker: :meth:`_run` (the planner and the page's view of its result), then the job's end time
        for retention; a cancel or the time bound stops it at the planner's next stage."""
        try:
            if not job.stop.is_set():
                self._run(job, *args)
        except _Stopped:
            pass
        finally:
            with self._lock:
                if job.ended is None and job.stop.is_set():
                    job.end("failed", self._too_long())  # a cancel ended the job already: only the time bound is left
                job.end(job.state, job.error)  # (no-op when already ended)
                if job.state != "done":  # a result that came after a cancel is not kept
                    job.result = job.view = None

    def _too_long(self) -> str:
        return (f"planning took longer than {self.TIME_LIMIT_S:g} s and was stopped; select fewer faces or a larger "
                "sample area, then plan again")

    def mark_written(self, job: Job) -> None:
        """Its regions are in part.toml: keep it only ``KEEP_WRITTEN_S`` more (to write it again)."""
        with self._lock:
            job.written = time.monotonic()

    def _run(self, job: Job, mesh: trimesh.Trimesh, faces: np.ndarray, opt: PlanOptions, geo: CellGeometry) -> None:
        job.state = "running"

        def planner(stage: str, f: float) -> None:
            if stage != "done":  # the job is done only when the page's view of the plan is made
                job.advance(stage, PLANNER_SHARE * f)

        try:
            cp = plan_selection(
                mesh, faces, geo, camera=CameraModel(image_px=geo.image_px), seed=opt.seed,
                area_per_sample_mm2=opt.sample_area_mm2, params=CoverParams(max_views=opt.max_views), progress=planner,
                time_limit_s=opt.time_limit_s,
                check_reach=geo.gripper or geo.part_pose is not None,
            )
            job.advance("coverage map and footprints", PLANNER_SHARE)
            job.result = cp
            job.view = result_view(cp.result, mesh, faces, regions=cp if cp.reach_checked else None)
            job.advance("done", 1.0)
            job.state = "done"
        except (UIError, MeshError, ValueError) as e:
            job.error, job.state, job.stage = " ".join(str(e).split()), "failed", "failed"
        except Exception as e:  # a planner bug must still end the job with a reason
            job.error = f"planner failed: {type(e).__name__}: {e}"
            job.state, job.stage = "failed", "failed"
            traceback.print_exc()


def _r(a: np.ndarray, nd: int = 2) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def footprint_rims(mesh: trimesh.Trimesh, positions: np.ndarray, directions: np.ndarray, tan_half_angle: float,
                   *, n: int = RIM_POINTS) -> np.ndarray:
    """Where each view's usable footprint circle meets the surface: (views, n, 3), mesh frame, mm.

    The footprint is the usable cone (half-angle ``atan(tan_half_angle)``, the
    planner's :attr:`CameraModel.tan_half_angle`) from the camera centre
    ``positions[i]`` along the unit ``directions[i]``; rim point k is the first
    hit of the ray at azimuth ``2 pi k / n`` around the axis with the mesh
    (trimesh's ray engine: embree when installed). NaN where that ray misses
    the part (the rim runs off its edge).
    """
    P = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    # Any orthonormal (u, v) across each axis: the circle has no preferred start.
    a = np.where(np.abs(D[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(D, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(D, u)
    ang = 2 * np.pi * np.arange(n) / n
    rays = D[:, None, :] + tan_half_angle * (np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :])
    rays = (rays / np.linalg.norm(rays, axis=2, keepdims=True)).reshape(-1, 3)
    origins = np.repeat(P, n, axis=0)
    out = np.full((len(P) * n, 3), np.nan)
    if len(origins):
        _, idx, loc = mesh.ray.intersects_id(origins, rays, multiple_hits=False, return_locations=True)
        out[idx] = loc
    return out.reshape(len(P), n, 3)


#: The planner's note on the samples it leaves out (every one it does not count, on the table or not).
_LEFT_OUT = re.compile(r"(\d+) of (\d+) samples rest on the table or in a fixture and are not counted")


def _notes(res: PlanResult, faces: np.ndarray) -> list[str]:
    """The planner's notes, with the one on left-out samples told apart: those on faces the selection leaves
    out, and those that rest on the table or in a fixture (the planner counts both as resting)."""
    out = []
    for note in res.notes:
        m = _LEFT_OUT.fullmatch(note)
        if m is None:
            out.append(note)
            continue
        left, total = int(m.group(1)), int(m.group(2))
        unselected = int((~np.isin(res.samples.faces, faces)).sum())
        resting = max(left - unselected, 0)
        why = ([f"{unselected} of {total} samples lie on faces not selected for inspection"] if unselected else []) + (
            [f"{resting}{'' if unselected else f' of {total}'} samples rest on the table or in a fixture"] if resting else [])
        out.append(" and ".join(why) + (" and are not counted" if len(why) == 1 else "; neither is counted") if why else note)
    return out


def result_view(res: PlanResult, mesh: trimesh.Trimesh, faces: np.ndarray, *, regions: Optional[CellPlan] = None) -> dict[str, Any]:
    """A plan as the page draws it (mesh frame, mm).

    ``views``: position, unit direction, reachable and the reason, and
    ``footprint``: :data:`RIM_POINTS` points of the footprint rim on the surface
    (:func:`footprint_rims`; null where the rim runs off the part); ``order``:
    view indices in visiting order; ``samples``: points with how many
    reachable views cover each (0 = uncovered, -1 = not inspectable);
    ``coverage`` is the planner's, ``coverage_reachable`` that of the
    reachable views only; ``face_coverage``:
    per mesh face (full mesh indices), the cover count of its nearest sample,
    -1 for faces not planned. ``regions``: the cell plan whose waypoints say which views are
    reachable (the manual cell's grip poses; camera-on-arm plans carry theirs in ``res.reach``).
    """
    cam = res.camera
    reach = res.reach
    reachable = np.ones(res.n_views, bool)
    if reach is not None:
        reachable = np.array([r.reachable for r in reach], bool)
    elif regions is not None:
        reachable = np.isin(np.arange(res.n_views), [r.view for r in regions.regions])
    # What will really be shot: unreachable views cover nothing.
    rows = np.flatnonzero(reachable)
    cov = res.cov.tocsr()[rows]
    cover = np.asarray(cov.sum(axis=0)).ravel().astype(np.int64)
    shot = float((cover[res.inspectable] > 0).mean()) if res.inspectable.any() else 0.0
    cover[~res.inspectable] = -1
    face_cov = np.full(len(mesh.faces), -1, np.int64)
    on = np.flatnonzero(np.isin(res.samples.faces, faces))  # samples on the chosen faces only
    if len(faces) and len(on):
        _, nn = cKDTree(res.samples.points[on]).query(mesh.triangles_center[faces])
        face_cov[faces] = cover[on[nn]]
    rims = footprint_rims(mesh, res.views.positions, res.views.directions, cam.tan_half_angle)
    views = []
    for i in range(res.n_views):
        v: dict[str, Any] = {
            "index": i,
            "position": _r(res.views.positions[i]),
            "direction": _r(res.views.directions[i], 5),
            "reachable": bool(reachable[i]),
            "reason": ("" if reachable[i] else "no grip pose shows it to the fixed camera") if reach is None
                      else ("" if reach[i].reachable else str(reach[i].reason)),
            # The footprint rim on the surface; null where it runs off the part.
            "footprint": [None if np.isnan(p[0]) else [round(float(x), 2) for x in p] for p in rims[i]],
        }
        views.append(v)
    return {
        "views": views,
        "view_count": res.n_views,
        "order": [int(i) for i in res.visit_order()],
        "standoff_mm": cam.focus_mm,
        "footprint_radius_mm": round(cam.usable_radius_mm, 2),
        "fov_deg": [round(float(np.degrees(a)), 3) for a in cam.fov_rad],
        "coverage": round(res.coverage, 4),
        "coverage_reachable": round(shot, 4),
        # The plan's time bound, when it cut a stage short (as in the plan's JSON).
        "time_limit": res.time_limit,
        "reach_checked": reach is not None or regions is not None,
        "samples": {"points": _r(res.samples.points, 1), "cover": cover.tolist()},
        "face_coverage": face_cov.tolist(),
        "notes": _notes(res, faces),
        # The selected area over one view's usable footprint: no plan has fewer views.
        "lower_bound": round(res.lower_bound, 2),
    }


def write_regions(ws: Workspace, jobs: Jobs, part_id: int, job_id: str, etag: Optional[str], *, force: bool = False) -> dict[str, Any]:
    """Write a finished plan's reachable views as [[region]] tables (waypoints) with their masks into part.toml.

    Conditional on ``etag`` like every save; refused when the mesh changed since the plan.
    """
    job = jobs.get(job_id)
    if job.part != part_id:
        raise UIError(f"job {job_id}: planned part {job.part}, not part {part_id}")
    if job.state != "done" or job.result is None:
        raise UIError(f"job {job_id}: is {job.state}; wait for it to finish", status=409)
    if part_mesh(ws, part_id).key != job.mesh_key:
        raise UIError(f"job {job_id}: the part's mesh changed since this plan; plan again", status=409)
    if not job.result.reach_checked:
        raise UIError(
            "writing regions needs TCP poses: set [part.pose] in part.toml or [part_pose] in cell.toml, then plan again"
        )
    path = ws.part_toml(part_id)
    # The outer edit only holds the precondition and the lock; write_cell_plan makes the (atomic,
    # comment-keeping) edit, and the outer one then finds its own copy unchanged and writes nothing.
    with conditional_edit(path, etag):
        try:
            # As `imgpipe plan --part`: the pose the TCP poses were computed with goes into part.toml
            # unless it came from there.
            info = write_cell_plan(job.result, path, part_id, force=force, pose=job.cell_pose)
        except ConfigError as e:
            raise UIError(str(e), status=409) from None
    masks = info.pop("masks")
    info["masks"] = None if masks is None else {"images": masks.images, "circles": masks.circles,
                                                  "empty": {str(k): round(v, 4) for k, v in masks.empty.items()},
                                                  "note": masks.note}
    return {**info, "etag": file_etag(path)}
