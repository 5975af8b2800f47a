"""Plans over several fixture set-ups (issue 29): the part turned over and fixed again between them.

A set-up is a fixture pose: the rotation that takes the part's mesh frame into the fixture's frame
(+z up, the part resting on the table at its lowest point) and, in a camera-on-arm cell, where
the part then sits in the robot base frame (:class:`Setup`). Each set-up is planned by the
ordinary planner in the mesh frame, with the table as a plane through the part's lowest point
(so the face on the fixture is not inspectable in that set-up, and views must keep their
clearance above it) and, in a cell, that set-up's part pose for the reach check.

Choice (deterministic): set-ups are added greedily, each the candidate whose plan makes the
largest share of the still-uncovered surface inspectable (ties: the earlier candidate). Every
set-up after the first is planned only on the faces some planning sample of which no earlier
set-up covers. The union coverage is verified on fresh uniform samples of the whole surface (the
faces on the fixture included): a sample counts as covered when a view of some set-up covers it
in that set-up's scene.

Candidates: the user's list (``[[part.setup]]`` in part.toml), all chosen greedily; else the part's
own pose first (the plan of today) and then its stable resting poses
(:func:`trimesh.poses.compute_stable_poses`, most probable first), placed where the first set-up
sits (same footprint centre, same lowest height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from imgpipe.geometry.mesh import MeshError
from imgpipe.plan.coverage import Plane, Scene, coverage_matrix
from imgpipe.plan.planner import PlanResult
from imgpipe.plan.verify import SEED_OFFSET, fresh_count, uniform_samples

__all__ = ["Setup", "SetupPlan", "SetupsPlan", "table_plane", "stable_setups", "candidate_setups", "plan_setups",
           "MAX_STABLE", "MAX_SETUPS"]

#: Stable resting poses tried as candidates (the most probable ones): each costs a plan per set-up chosen.
MAX_STABLE = 6
#: --setups above this is refused (each set-up is an operator's turn of the part).
MAX_SETUPS = 8
#: Two poses whose down directions differ by less than this are the same set-up for inspection, deg.
SAME_DOWN_DEG = 1.0


@dataclass(frozen=True)
class Setup:
    """One fixture pose: ``rotvec_rad`` turns the mesh frame into the fixture frame (+z up; in a cell the
    robot base frame's orientation), ``position_mm`` is the mesh origin in the base frame (None: no cell),
    ``source`` says where it came from ("pose", "given N", "stable N")."""

    rotvec_rad: tuple[float, float, float]
    position_mm: Optional[tuple[float, float, float]] = None
    source: str = "pose"

    @property
    def rotation(self) -> np.ndarray:
        return Rotation.from_rotvec(np.asarray(self.rotvec_rad, float)).as_matrix()

    def pose(self) -> Optional[tuple[tuple[float, ...], tuple[float, ...]]]:
        """(position_mm, rotvec_rad): the part pose in the base frame, None without a position."""
        return None if self.position_mm is None else (tuple(self.position_mm), tuple(self.rotvec_rad))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"source": self.source, "rotvec_rad": [round(float(x), 6) for x in self.rotvec_rad]}
        if self.position_mm is not None:
            d["position_mm"] = [round(float(x), 3) for x in self.position_mm]
        return d


def table_plane(mesh: trimesh.Trimesh, setup: Setup) -> Plane:
    """The fixture's table in the mesh frame (mm): through the part's lowest vertex in the set-up, normal up."""
    up = setup.rotation.T @ np.array([0.0, 0.0, 1.0])
    v = np.asarray(mesh.vertices, float)
    low = v[int(np.argmin(v @ up))]
    return Plane(tuple(float(x) for x in low), tuple(float(x) for x in up))


def _down(rotvec) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix().T @ np.array([0.0, 0.0, -1.0])


def stable_setups(mesh: trimesh.Trimesh, limit: int = MAX_STABLE) -> list[tuple[tuple[float, float, float], float]]:
    """The part's stable resting poses, most probable first: (rotvec_rad mesh -> fixture frame, probability).

    Deterministic (no perturbation of the centre of mass, a fixed seed)."""
    try:
        T, p = trimesh.poses.compute_stable_poses(mesh, sigma=0.0, n_samples=1, seed=0)
    except Exception as e:  # qhull on a degenerate mesh
        raise MeshError(f"the mesh's stable resting poses could not be computed ({e}); give the set-ups as "
                        "[[part.setup]] poses in part.toml") from None
    order = sorted(range(len(p)), key=lambda i: (-round(float(p[i]), 9), i))
    out = []
    for i in order[:limit]:
        rv = Rotation.from_matrix(np.asarray(T[i])[:3, :3]).as_rotvec()
        out.append((tuple(round(float(x), 9) for x in rv), float(p[i])))
    return out


def _placed(mesh: trimesh.Trimesh, rotvec, ref: Setup) -> tuple[float, float, float]:
    """Where a part turned by ``rotvec`` sits at ``ref``'s spot: the same footprint centre (x, y) and lowest height, mm."""
    v = np.asarray(mesh.vertices, float)
    a = v @ ref.rotation.T + np.asarray(ref.position_mm, float)
    b = v @ Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix().T
    ca, cb = (a.min(0) + a.max(0)) / 2, (b.min(0) + b.max(0)) / 2
    t = np.array([ca[0] - cb[0], ca[1] - cb[1], a[:, 2].min() - b[:, 2].min()])
    return tuple(round(float(x), 3) for x in t)


def candidate_setups(mesh: trimesh.Trimesh, *, given: Sequence[tuple] = (), pose=None) -> tuple[list[Setup], bool]:
    """The set-ups to choose from and whether the first is fixed (the part's own pose).

    ``given``: (position_mm, rotvec_rad) poses ([[part.setup]]); all are chosen greedily.
    Else ``pose`` (the part's pose, (position_mm, rotvec_rad), or None: the mesh frame as it is) comes
    first and the stable poses not resting on the same side follow."""
    if given:
        return [Setup(tuple(map(float, r)), None if p is None else tuple(map(float, p)), f"given {k}")
                for k, (p, r) in enumerate(given, start=1)], False
    first = Setup((0.0, 0.0, 0.0)) if pose is None else Setup(tuple(map(float, pose[1])), tuple(map(float, pose[0])), "pose")
    out, downs = [first], [_down(first.rotvec_rad)]
    for k, (rv, _p) in enumerate(stable_setups(mesh), start=1):
        d = _down(rv)
        if any(math.degrees(math.acos(max(-1.0, min(1.0, float(d @ e))))) < SAME_DOWN_DEG for e in downs):
            continue
        downs.append(d)
        out.append(Setup(rv, None if first.position_mm is None else _placed(mesh, rv, first), f"stable {k}"))
    return out, True


@dataclass
class SetupPlan:
    """One chosen set-up: its plan (mesh frame), the table it was planned with, the share of the surface
    still uncovered before it that it made inspectable (planning samples), and its share of the whole
    surface covered (fresh samples)."""

    setup: Setup
    result: PlanResult
    table: Plane
    new_share: float
    surface_share: float = float("nan")
    #: The regions written for it (a camera-on-arm cell), set by :func:`imgpipe.plan.cell.plan_for_cell`.
    extra: Any = None

    def to_dict(self) -> dict[str, Any]:
        r = self.result
        return {**self.setup.to_dict(), "views": r.n_views, "new_share": round(self.new_share, 6),
                "surface_share": round(self.surface_share, 6), "verified_coverage": round(r.verified, 6),
                "table": {"point": [round(x, 3) for x in self.table.point], "normal": [round(x, 6) for x in self.table.normal]},
                "plan": r.to_dict()}


@dataclass
class SetupsPlan:
    """Set-ups in the order they are visited, and the union's coverage of the whole surface
    (fresh uniform samples, the faces on the fixture included)."""

    setups: list[SetupPlan]
    verified: float
    verified_samples: int
    candidates: int
    notes: list[str]

    @property
    def n_views(self) -> int:
        return sum(s.result.n_views for s in self.setups)

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` document of a plan with ``--setups`` (deterministic for a seed)."""
        return {"setups": [s.to_dict() for s in self.setups], "candidates": self.candidates,
                "union": {"verified_coverage": round(self.verified, 6), "verified_samples": self.verified_samples,
                          "views": self.n_views},
                "notes": list(self.notes)}


PlanOne = Callable[[Setup, Plane, Optional[np.ndarray]], PlanResult]


def _covered(res: PlanResult, table: Plane, contact_mm: float) -> np.ndarray:
    """Planning samples a set-up's views cover, off its table (bool per sample)."""
    hit = np.zeros(len(res.samples), bool)
    if res.cov.nnz:
        hit[np.unique(res.cov.tocoo().col)] = True
    return hit & (table.signed_distance(res.samples.points) > contact_mm)


def plan_setups(mesh: trimesh.Trimesh, candidates: Sequence[Setup], k: int, plan_one: PlanOne, *, fixed_first: bool = False,
                surface: Optional[np.ndarray] = None, seed: int = 0, max_incidence_deg: float = 45.0,
                clearance_mm: float = 50.0, contact_mm: float = 0.5) -> SetupsPlan:
    """Choose up to ``k`` of ``candidates`` greedily and plan each on what is left (see the module).

    ``mesh``: the part, mm, as the planner loaded it (its samples are the same in every set-up).
    ``plan_one(setup, table, faces)`` plans a set-up with that table plane (mesh frame) on ``faces``
    (bool per face; None: the whole ``surface``). ``surface``: the faces to inspect (None: all).
    """
    if k < 1:
        raise ValueError(f"--setups: {k} is not at least 1")
    nf = len(mesh.faces)
    allowed = np.ones(nf, bool) if surface is None else np.asarray(surface, bool)
    chosen: list[SetupPlan] = []
    covered: Optional[np.ndarray] = None
    notes: list[str] = []
    left = list(range(len(candidates)))
    for step in range(min(k, len(candidates))):
        if covered is None:
            faces = None
        else:
            res0 = chosen[0].result
            want = allowed[res0.samples.faces] & ~covered
            if not want.any():
                notes.append(f"set-up {step} already covers every planning sample: no further set-up is needed")
                break
            faces = np.zeros(nf, bool)
            faces[res0.samples.faces[want]] = True
        pick = left[:1] if (fixed_first and step == 0) else left
        best: Optional[tuple[int, SetupPlan, np.ndarray]] = None
        for ci in pick:
            s = candidates[ci]
            tbl = table_plane(mesh, s)
            try:
                res = plan_one(s, tbl, faces)
            except MeshError as e:  # nothing left to inspect from this pose
                notes.append(f"set-up candidate {s.source}: {e}")
                continue
            gone = np.zeros(len(res.samples), bool) if covered is None else covered
            if covered is not None and len(covered) != len(res.samples):
                raise RuntimeError("set-ups planned on different samples")  # one mesh, one seed: never
            todo = allowed[res.samples.faces] & ~gone
            gain = float((res.inspectable & todo).sum() / max(1, todo.sum()))
            if best is None or gain > best[1].new_share:
                best = (ci, SetupPlan(s, res, tbl, gain), _covered(res, tbl, contact_mm))
        if best is None or best[1].new_share <= 0.0:
            if step:
                notes.append(f"no further candidate set-up makes any of the {int((~covered & allowed[chosen[0].result.samples.faces]).sum())} "
                             "uncovered planning samples inspectable")
            break
        ci, sp_, cov = best
        left.remove(ci)
        chosen.append(sp_)
        covered = cov if covered is None else covered | cov
    if not chosen:
        raise MeshError("no set-up makes any of the surface inspectable")
    verified, n = _union_verified(mesh, chosen, allowed, seed=seed, max_incidence_deg=max_incidence_deg,
                                  clearance_mm=clearance_mm, contact_mm=contact_mm)
    return SetupsPlan(chosen, verified, n, len(candidates), notes)


def _union_verified(mesh, chosen: list[SetupPlan], allowed: np.ndarray, *, seed: int, max_incidence_deg: float,
                    clearance_mm: float, contact_mm: float) -> tuple[float, int]:
    """The union's coverage of the surface ``allowed`` on fresh uniform samples; sets each set-up's surface_share."""
    res0 = chosen[0].result
    n_plan = int(allowed[res0.samples.faces].sum())
    faces = None if allowed.all() else np.flatnonzero(allowed)
    s = uniform_samples(mesh, fresh_count(n_plan), seed=seed + SEED_OFFSET, faces=faces)
    union = np.zeros(len(s), bool)
    for sp_ in chosen:
        r = sp_.result
        scene = Scene(mesh, table=sp_.table, clearance_mm=clearance_mm, contact_mm=contact_mm)
        ok = np.flatnonzero(scene.inspectable(s.points))
        hit = np.zeros(len(s), bool)
        if len(ok) and r.n_views:
            c = coverage_matrix(s.subset(ok), r.views.positions, r.views.directions, r.camera, scene,
                                max_incidence_deg=max_incidence_deg)
            if c.nnz:
                hit[ok[np.unique(c.tocoo().col)]] = True
        sp_.surface_share = float(hit.mean()) if len(s) else 0.0
        union |= hit
    return (float(union.mean()) if len(s) else 1.0), len(s)
