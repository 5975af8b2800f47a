"""The planner: a part's CAD mesh to checked, reachable, ordered views (issue 6).

Entry point: :func:`plan_mesh` (re-exported as :func:`imgpipe.plan.plan_mesh`). Methods: ``cover`` (default: lattice views
plus greedy set cover with a checked coverage model) and ``thesis`` (the
K-means baseline, reimplemented faithfully). All geometry is in the mesh's
own frame, mm; nothing is re-centred.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from imgpipe.extras import missing_extra

try:
    import trimesh
except ImportError as _e:  # the 'plan' extra is not installed
    raise missing_extra("plan", _e, what="imgpipe plan (views from a CAD mesh)") from None

from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import CameraLight, Panel
from imgpipe.plan.banned import BannedViews
from imgpipe.plan.budget import ORDER_SHARE, Budget
from imgpipe.plan.cover import CoverParams, ViewSet, patches, plan_cover
from imgpipe.plan.coverage import Box, Plane, Scene, coverage_fraction, coverage_matrix
from imgpipe.geometry.mesh import UNITS, MeshError, check_mesh, load_mesh
from imgpipe.plan.order import OrderResult, order_branches, order_views, route_stats
from imgpipe.plan.reach import MoveCheck, ReachConfig, ViewReach, check_moves, check_reach, view_states
from imgpipe.plan.sample import Samples, poisson_disk
from imgpipe.plan.surface import SelectionError, parse_faces, read_faces, read_selection, surface_faces
from imgpipe.plan.thesis import plan_thesis
from imgpipe.plan.verify import Fresh, fresh_coverage, fresh_count
from imgpipe.plan.choices import METHODS

__all__ = ["PlanResult", "plan_mesh", "plan_views", "load_for_plan", "MAX_SAMPLES"]

#: Refuse plans with more samples than this (memory: the coverage matrix and rays).
MAX_SAMPLES = 3_000_000


@dataclass
class PlanResult:
    method: str
    seed: int
    camera: CameraModel
    mesh: trimesh.Trimesh
    source: str
    samples: Samples
    sample_patch: np.ndarray  # patch label per sample
    inspectable: np.ndarray  # bool per sample
    views: ViewSet
    cov: sp.csr_matrix  # views x samples
    coverage: float
    lower_bound: float
    notes: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    reach: Optional[list[ViewReach]] = None
    order: Optional[OrderResult] = None
    #: Coverage on fresh uniform samples VERIFY_DENSITY x denser, at least VERIFY_MIN_SAMPLES (independent
    #: seed): the figure the exit code uses.
    verified: float = float("nan")
    verified_samples: int = 0
    #: The route's joint moves, collision-checked (with reach and order).
    moves: Optional[list[MoveCheck]] = None
    #: Faces to inspect (select minus exclude), None = all.
    surface: Optional[np.ndarray] = None
    #: Faces of the surface that no allowed view can see from this pose (left out of the coverage).
    unseen_faces: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: Area within the other faces that no allowed view sees, mm^2 (estimated from the fresh samples).
    unseen_within_mm2: float = 0.0
    #: The plan's time bound: None when nothing was cut short, else ``{"limit_s", "cut_short": [{"stage", "what"}]}``
    #: (:meth:`imgpipe.plan.budget.Budget.report`).
    time_limit: Optional[dict] = None
    #: The verification's fresh samples and the views' coverage of them (:class:`imgpipe.plan.verify.Fresh`).
    fresh: Optional[Fresh] = None

    @property
    def n_views(self) -> int:
        return len(self.views.positions)

    def visit_order(self) -> np.ndarray:
        """Indices of the views in visiting order (reachable ones only when reach was checked)."""
        return self.order.order if self.order is not None else np.arange(self.n_views)

    def waypoints(self) -> list[dict[str, Any]]:
        covers = np.diff(self.cov.tocsr().indptr)
        out = []
        for i in self.visit_order():
            w = {
                "position": [round(float(x), 3) for x in self.views.positions[i]],
                "direction": [round(float(x), 6) for x in self.views.directions[i]],
                "standoff": round(self.camera.focus_mm, 3),
                "roll": 0.0,
                "patch": int(self.views.patch[i]),
                "covers": int(covers[i]),
                "view": int(i),
            }
            if self.reach is not None:
                r = self.reach[i]
                w["roll"] = round(r.roll_rad, 6)
                w["reachable"] = r.reachable
                w["tcp_pose"] = [round(float(x), 6) for x in r.tcp_pose]
                if r.q is not None:
                    w["joints"] = [round(float(x), 6) for x in r.q]
                if r.reason:
                    w["reason"] = r.reason if not r.reachable else f"{r.reason} at roll 0; reachable at roll {math.degrees(r.roll_rad):.0f} deg"
            out.append(w)
        return out

    def unreachable(self) -> list[dict[str, Any]]:
        if self.reach is None:
            return []
        return [
            {"view": i, "position": [round(float(x), 3) for x in self.views.positions[i]], "reason": r.reason}
            for i, r in enumerate(self.reach)
            if not r.reachable
        ]

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` document (deterministic for a fixed seed: no timings)."""
        d: dict[str, Any] = {
            "waypoints": self.waypoints(),
            "camera": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.camera.to_dict().items()},
            "coverage": round(self.coverage, 6),
            "views": self.n_views,
            "lower_bound": round(self.lower_bound, 3),
            "lp_bound": None if math.isnan(self.views.lp_bound) else round(self.views.lp_bound, 3),
            "lp_bound_checked": None if math.isnan(self.views.lp_bound_checked) else round(self.views.lp_bound_checked, 3),
            "verified_coverage": round(self.verified, 6),
            "verified_samples": self.verified_samples,
            "selection": self.views.selection,
            "method": self.method,
            "seed": self.seed,
            "mesh": {
                "source": self.source,
                "area_mm2": round(float(self.mesh.area), 3),
                "bounds_mm": [[round(float(x), 3) for x in row] for row in self.mesh.bounds],
                "faces": int(len(self.mesh.faces)),
                "watertight": bool(self.mesh.is_watertight),
            },
            "samples": {
                "count": len(self.samples),
                "inspectable": int(self.inspectable.sum()),
                "covered": int(round(self.coverage * self.inspectable.sum())),
                "area_per_sample_mm2": round(self.samples.area_per_sample_mm2, 3),
            },
            "mask": {"circle": [round(x, 1) for x in self.camera.mask_circle_px()]},
            "notes": list(self.notes),
            "surface": {
                "faces": int(len(self.mesh.faces) if self.surface is None else self.surface.sum()),
                "area_mm2": round(float(self.mesh.area if self.surface is None else self.mesh.area_faces[self.surface].sum()), 3),
                "not_inspectable_from_pose": {
                    "faces": int(len(self.unseen_faces)),
                    "area_mm2": round(float(self.mesh.area_faces[self.unseen_faces].sum()), 3),
                    "within_other_faces_mm2": round(self.unseen_within_mm2, 3),
                },
            },
            "info": self.info,
        }
        if self.time_limit is not None:
            # Only when the bound cut a stage short: a plan within it is the same document as without one.
            d["time_limit"] = self.time_limit
        if self.reach is not None:
            d["reach"] = {
                "reachable": sum(r.reachable for r in self.reach),
                "fixed_by_roll": sum(r.fixed_by_roll for r in self.reach),
                "unreachable": self.unreachable(),
            }
        if self.order is not None:
            d["order"] = self.order.to_dict()
        if self.moves is not None:
            d["moves"] = {
                "checked": len(self.moves),
                "via_home": [[m.a, m.b] for m in self.moves if m.via_home],
                "blocked": [{"from": m.a, "to": m.b, "reason": m.reason} for m in self.moves if m.blocked],
            }
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, indent=1) + "\n"


def _as_mesh(mesh, units: str, notes: list[str]) -> tuple[trimesh.Trimesh, str]:
    if isinstance(mesh, (str, Path)):
        lm = load_mesh(mesh, units=units)
    else:
        m = mesh.copy()
        if units != "mm":
            m.apply_scale(UNITS[units])
        lm = check_mesh(m, "<mesh>")
    notes.extend(lm.notes)
    return lm.mesh, lm.source


def plan_mesh(
    mesh: trimesh.Trimesh | str | Path,
    *,
    method: str = "cover",
    camera: CameraModel = CameraModel(),
    seed: int = 0,
    units: str = "mm",
    area_per_sample_mm2: float = 100.0,
    table: Plane | None = None,
    fixtures: tuple[Box, ...] = (),
    clearance_mm: float = 50.0,
    max_incidence_deg: float = 45.0,
    params: CoverParams = CoverParams(),
    reach: ReachConfig | None = None,
    order: bool = True,
    select=None,
    exclude=None,
    exclude_unseen: bool = True,
    progress: Callable[[str, float], None] | None = None,
    time_limit_s: float | Budget | None = None,
    banned_views: BannedViews | None = None,
    light: Panel | CameraLight | None = None,
) -> PlanResult:
    """Plan inspection views for a mesh.

    Parameters
    ----------
    mesh : a mesh in ``units`` or a path to STL/PLY/OBJ.
    method : ``cover`` or ``thesis``.
    camera : camera model (standoff, DOF, usable circle).
    seed : all randomness (sampling, seeds, K-means) comes from it.
    area_per_sample_mm2 : surface area per coverage sample (thesis: 100).
    table, fixtures : excluded regions (mesh frame), see :class:`Scene`.
    reach : place the part in the robot frame and check every view with UR5e IK.
    order : order the views (TSP; joint space when ``reach`` is given).
    select, exclude : face indices (array-like, or a JSON file: a list or {"faces": [...]}) of
        the surface to inspect / to leave out; coverage is then measured over that surface only.
    exclude_unseen : leave out, and report apart, the faces no allowed view can see
        (``not inspectable from this pose``; cover only).
    progress : called as ``progress(stage, fraction)`` when a stage starts (sampling, candidate
        visibility, selection, exact selection, verification, reachability, ordering) and
        ``("done", 1.0)`` at the end; ``fraction`` (0..1, never decreasing) is the typical share of
        the time spent before it.
    time_limit_s : a bound on the whole plan, s (None: none). Stages that only improve the plan stop
        when their share of it is spent and the best plan so far is verified and returned; the plan's
        ``time_limit`` then names the stages cut short (see :mod:`imgpipe.plan.budget`). A
        :class:`~imgpipe.plan.budget.Budget` (with a clock of its own: tests) stands in for the number.
    banned_views : views no candidate may come near (:class:`imgpipe.plan.banned.BannedViews`, mesh
        frame): the ones a rehearsal predicted to fail (:mod:`imgpipe.plan.replan`). Cover only.
    light : the cell's light as :class:`Scene` takes it: a sample a view would see mirroring it is not
        covered by that view, so the plan chooses views for glare-free surface.

    Returns
    -------
    PlanResult with views in the mesh frame, coverage by the checked model.
    """
    _check_method(method, banned_views)
    budget = time_limit_s if isinstance(time_limit_s, Budget) else Budget(time_limit_s)
    notes: list[str] = []
    tm: dict[str, float] = {}
    say = progress or (lambda stage, fraction: None)
    say("sampling", 0.0)
    t0 = time.perf_counter()
    m, source = _as_mesh(mesh, units, notes)
    tm["load_s"] = time.perf_counter() - t0
    _check_sample_area(m, source, area_per_sample_mm2, camera)
    t = time.perf_counter()
    samples = poisson_disk(m, area_per_sample_mm2, seed=seed)
    tree = cKDTree(samples.points)
    scene = Scene(m, table=table, fixtures=tuple(fixtures), clearance_mm=clearance_mm, light=light)
    tm["sample_s"] = time.perf_counter() - t
    surface = _surface(m, source, notes, select, exclude)
    target = scene.inspectable(samples.points)
    if surface is not None:
        target &= surface[samples.faces]
    if not target.any():
        raise MeshError(f"{source}: no inspectable surface (every sample rests on the table, inside a fixture or outside the selection)")
    if (~target).any():
        notes.append(f"{int((~target).sum())} of {len(samples)} samples rest on the table or in a fixture and are not counted")
    t = time.perf_counter()
    info: dict[str, Any] = {}
    lab = patches(samples, angle_deg=params.patch_angle_deg, tree=tree)
    if method == "cover":
        say("candidate visibility", 0.05)
        views, cov = plan_cover(
            samples, camera, scene, seed=seed, params=params, max_incidence_deg=max_incidence_deg, tree=tree, labels=lab,
            surface=surface, reach=reach, progress=lambda stage, f: say(stage, 0.05 + 0.75 * f), budget=budget,
            banned=banned_views,
        )
        info = {"candidates": views.n_candidates, "rejected_candidates": views.n_rejected,
                "unreachable_candidates": views.n_unreachable, "thin_edge_candidates": views.n_thin}
    else:
        say("selection", 0.05)
        views, info = plan_thesis(samples if surface is None else samples.subset(target), camera, scene, seed=seed)
        cov = coverage_matrix(samples, views.positions, views.directions, camera, scene, max_incidence_deg=max_incidence_deg, tree=tree)
    tm["plan_s"] = time.perf_counter() - t
    unseen, pool = np.zeros(0, np.int64), None
    if exclude_unseen and views.seen is not None and not views.seen.all():
        unseen, surface, target, pool = _set_unseen_apart(m, samples, views, surface, target, notes)
    frac = coverage_fraction(cov, target)
    lb = float(target.sum() * samples.area_per_sample_mm2 / camera.usable_area_mm2)
    res = PlanResult(method, seed, camera, m, source, samples, lab, target, views, cov, frac, lb, notes, info, tm)
    res.surface, res.unseen_faces = surface, unseen
    say("verification", 0.8)
    t = time.perf_counter()
    _verify(res, scene, pool, max_incidence_deg)
    tm["verify_s"] = time.perf_counter() - t
    if reach is not None:
        say("reachability", 0.85)
        t = time.perf_counter()
        res.reach = check_reach(views.positions, views.directions, reach, part_points_mm=samples.points)
        tm["reach_s"] = time.perf_counter() - t
    if order and res.n_views:
        say("ordering", 0.9)
        t = time.perf_counter()
        _order(res, reach, samples, budget)
        tm["order_s"] = time.perf_counter() - t
    _note_time_limit(res, budget)
    say("done", 1.0)
    return res


def _check_method(method: str, banned_views: "BannedViews | None") -> None:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if banned_views is not None and len(banned_views) and method != "cover":
        raise ValueError(f"banned views need method 'cover' (the {method} method does not choose among candidates)")


def _note_time_limit(res: PlanResult, budget: Budget) -> None:
    """Record which stages the plan's time bound cut short (``res.time_limit``), with a note; nothing within it."""
    res.time_limit = budget.report()
    if res.time_limit is not None:
        res.timings["cut_short_at_s"] = [c["at_s"] for c in budget.cut]
        res.notes.append(f"time limit {budget.limit_s:g} s reached: cut short "
                         + "; ".join(f"{c['stage']} ({c['what']})" for c in budget.cut)
                         + "; this is the best verified plan so far (a longer limit may give fewer views)")


def _check_sample_area(m: trimesh.Trimesh, source: str, area_per_sample_mm2: float, camera: CameraModel) -> None:
    """Refuse (MeshError, one line) a sample area that would need too many samples or leaves gaps between views."""
    if (est := m.area / area_per_sample_mm2) > MAX_SAMPLES:
        raise MeshError(f"{source}: {est:,.0f} samples at {area_per_sample_mm2:g} mm^2 each is more than {MAX_SAMPLES:,} "
                        "(memory); raise --sample-area or check --units")
    if area_per_sample_mm2 > camera.usable_area_mm2:  # no sample between views: coverage could not see a gap
        raise MeshError(f"{source}: --sample-area {area_per_sample_mm2:g} mm^2 is more than a view's usable footprint "
                        f"({camera.usable_area_mm2:.0f} mm^2), so the samples cannot tell covered surface from a gap; "
                        "use a smaller --sample-area (default 100)")


def _verify(res: PlanResult, scene: Scene, pool: Any, max_incidence_deg: float) -> None:
    """The plan's coverage on fresh samples 4x denser (``res.verified``), and the surface no allowed view sees."""
    samples, surface, views = res.samples, res.surface, res.views
    n_chk = fresh_count(len(samples) if surface is None else int(surface[samples.faces].sum()))
    fresh = fresh_coverage(
        scene, views.positions, views.directions, res.camera, n_chk, seed=res.seed, max_incidence_deg=max_incidence_deg,
        faces=None if surface is None else np.flatnonzero(surface), pool=pool,
    )
    res.verified, res.verified_samples, res.fresh = fresh.fraction, fresh.counted, fresh
    res.unseen_within_mm2 = fresh.unseen * fresh.area_per_sample_mm2
    if fresh.unseen:
        res.notes.append(f"about {res.unseen_within_mm2:.0f} mm^2 of the other faces ({fresh.unseen} of "
                         f"{fresh.unseen + fresh.counted} fresh samples) are not inspectable from this pose either (no "
                         "allowed view sees them) and are left out of the verified coverage")


def _set_unseen_apart(m: trimesh.Trimesh, samples: Samples, views: ViewSet, surface: np.ndarray | None, target: np.ndarray,
                      notes: list[str]):
    """Faces, and parts of faces, that no allowed view sees (``views.seen``): not inspectable from this pose, so
    left out of the coverage (and noted). Returns (unseen faces, surface, target, the pool the fresh check may use)."""
    # Faces none of whose samples any allowed view sees: not inspectable from this pose.
    nf = len(m.faces)
    tot = np.bincount(samples.faces[target], minlength=nf)
    vis = np.bincount(samples.faces[target & views.seen], minlength=nf)
    unseen = np.flatnonzero((tot > 0) & (vis == 0))
    if len(unseen):
        surface = np.ones(nf, bool) if surface is None else surface.copy()
        surface[unseen] = False
        target = target & surface[samples.faces]
        notes.append(f"{len(unseen)} face(s), {float(m.area_faces[unseen].sum()):.0f} mm^2, are not inspectable from this pose "
                     "(no allowed view sees them) and are left out of the coverage")
    # Within the faces some view sees, parts no allowed view sees either (a face half out of reach):
    # set apart as well, on the planning samples here and, finer, on the fresh samples below.
    pool = None
    if views.pool_positions is not None:
        target = target & views.seen
        pool = (views.pool_positions, views.pool_directions)
    return unseen, surface, target, pool


def load_for_plan(mesh, *, units: str = "mm", select=None, exclude=None) -> tuple[trimesh.Trimesh, str, list[str], np.ndarray | None]:
    """The mesh as :func:`plan_mesh` loads it (mm, checked), its source, the loading notes and the faces to
    inspect (bool per face, None: all; ``select`` minus ``exclude``, as in :func:`plan_mesh`). Raises MeshError."""
    notes: list[str] = []
    m, source = _as_mesh(mesh, units, notes)
    return m, source, notes, _surface(m, source, notes, select, exclude)


def _surface(m: trimesh.Trimesh, source: str, notes: list[str], select, exclude) -> np.ndarray | None:
    """The faces to inspect (bool per face; None: all): ``select`` minus ``exclude`` (see :func:`plan_mesh`)."""
    try:
        if (select is not None or exclude is not None) and any(n.startswith("removed") for n in notes):
            raise SelectionError(
                "faces were removed while repairing the mesh, so face indices of a selection no longer match; "
                "re-export the mesh without degenerate or duplicate faces"
            )
        exclude = read_faces(exclude, len(m.faces)) if isinstance(exclude, (str, Path)) else exclude
        if isinstance(select, (str, Path)):
            select, also = read_selection(select, len(m.faces))
            if also is not None:
                exclude = also if exclude is None else np.union1d(parse_faces(exclude, len(m.faces)), also)
        surface = surface_faces(len(m.faces), select, exclude)
    except SelectionError as e:
        raise MeshError(f"{source}: {e}" if str(e).startswith(("select", "exclude", "faces were")) else str(e)) from None
    return surface


def _order(res: PlanResult, reach: ReachConfig | None, samples: Samples, budget: Budget) -> None:
    """Order ``res``'s views: with reach, the joint-space route with each view's IK branch and roll chosen
    together (its moves collision-checked); else the TSP (the thesis: its z order, the TSP beside it)."""
    if res.reach is not None:
        ok = np.flatnonzero([r.reachable for r in res.reach])
        if len(ok):
            # Every time is the robot's: the moveJ profile the sim robot moves by, at the cell's speed and acceleration.
            v, a, dwell = reach.speed_rad_s, reach.accel_rad_s2, reach.dwell_s
            q = np.array([res.reach[i].q for i in ok])
            o = order_views(res.views.positions[ok], q, speed=v, accel=a, dwell_s=dwell)
            home = np.asarray(reach.q_home, float)
            before = route_stats(q[o.order], home, v, a, dwell)
            if budget.stop("ordering", "IK branches and rolls not chosen with the order", ORDER_SHARE):
                o.order = ok[o.order]
                o.route = {"before": before, "unordered": route_stats(q, home, v, a, dwell)}
                o.tsp_cycle_s, o.unordered_cycle_s = before["cycle_s"], o.route["unordered"]["cycle_s"]
                res.order = o
                qs = np.zeros((res.n_views, 6))
                qs[ok] = q
                res.moves = check_moves(qs, o.order, reach, part_points_mm=samples.points)
                return
            # The order and each view's IK branch and roll chosen together (a generalized TSP),
            # from today's order and states (they are among the states: never worse).
            st = view_states(res.views.positions[ok], res.views.directions[ok], reach, part_points_mm=samples.points,
                             extra=[(res.reach[i].roll_rad, res.reach[i].q) for i in ok])
            o2, pick, _ = order_branches([s.q for s in st], home, o.order, speed=v, accel=a)
            q = np.array([st[k].q[pick[k]] for k in range(len(ok))])
            for k, i in enumerate(ok):
                r = res.reach[i]
                r.q, r.roll_rad, r.tcp_pose = q[k], float(st[k].roll[pick[k]]), st[k].tcp[pick[k]]
            after = route_stats(q[o2], home, v, a, dwell)
            o.order = ok[o2]
            o.tsp_path, o.tsp_cycle_s, o.used = after["path_rad"], after["cycle_s"], "gtsp"
            # "unordered": the same states visited in the plan's own order (view index), the cycle without the order.
            o.route = {"gtsp": after, "before": before, "unordered": route_stats(q, home, v, a, dwell),
                       "states": int(sum(len(s.q) for s in st))}
            o.unordered_cycle_s = o.route["unordered"]["cycle_s"]
            res.order = o
            qs = np.zeros((res.n_views, 6))
            qs[ok] = q
            res.moves = check_moves(qs, o.order, reach, part_points_mm=samples.points)
        else:
            res.order = OrderResult(np.zeros(0, np.int64), "joint", 0.0, 0.0, 0.0, 0.0)
    elif res.method == "thesis":
        zs = order_views(res.views.positions)
        # The thesis visits in z order; report the TSP beside it but keep its order.
        zs.order = np.lexsort((np.arange(res.n_views), res.views.positions[:, 2]))
        zs.used = "zsort"
        res.order = zs
    else:
        res.order = order_views(res.views.positions)


def plan_views(mesh: trimesh.Trimesh | str | Path, *, select=None, exclude=None, **kw) -> PlanResult:
    """Plan views for the faces ``select`` (array of face indices; default all) minus ``exclude``.

    The entry point for a caller holding a selection in memory (the workbench):
    same as :func:`plan_mesh`, whose keyword options it takes.
    """
    return plan_mesh(mesh, select=select, exclude=exclude, **kw)

