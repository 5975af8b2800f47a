"""Plan, preview every view on the twin, re-plan the ones that fail: ``imgpipe plan MESH --part N --rehearse``.

One round: plan the part for the cell (:func:`imgpipe.plan.cell.plan_for_cell`), write its regions
and masks (:func:`imgpipe.plan.cell.write_cell_plan`), rehearse its capture on the twin
(:func:`imgpipe.capture.rehearsal.rehearse`: calibration and ``runs`` captures through the production
registration, gates and QA). Every region predicted not ok has its view banned
(:class:`imgpipe.plan.banned.BannedViews`: by geometry, since candidates are regenerated each plan)
and the part is planned again, until every region is predicted ok or ``max_rounds`` rounds ran.
What the banned views covered is then covered by other views or reported as lost: a face most of
whose samples only failed views covered, in :data:`GIVE_UP_AFTER` rounds, is left out of the next
plans (a thin edge no view images well: moving the view a little does not help). The headline is
the usable coverage: the share of the first round's inspectable surface inside an ok-predicted
region's mask.

The last round's regions stay in part.toml, and each region's predicted status and reason go to
``rehearsal.json`` beside it (:data:`SIDECAR`), which the workbench can read. Same inputs and seeds,
same rounds: the planner and the twin are seeded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from imgpipe.capture.forecast import SIDECAR, write_forecast
from imgpipe.capture.rehearsal import Rehearsal, RegionForecast, rehearse
from imgpipe.config import CellGeometry
from imgpipe.plan.banned import BannedViews
from imgpipe.plan.cell import CellPlan, plan_for_cell, write_cell_plan
from imgpipe.workspace import Workspace

__all__ = ["ReplanRound", "Replan", "replan", "usable_coverage", "SIDECAR", "MAX_ROUNDS", "GIVE_UP_AFTER"]

#: Default round limit (plan + rehearsal each).
MAX_ROUNDS = 4
#: A sample that only failed views covered in this many rounds is lost; so is a face with half its samples lost.
GIVE_UP_AFTER = 2


@dataclass
class ReplanRound:
    """One round: the views (plan indices) its regions were planned from, region by region (ids from 1),
    the views banned going in, each region's forecast, and the usable coverage (fractions of the first
    round's inspectable samples): ``usable_ok`` counting only regions predicted ok, ``usable_all`` every region."""

    round: int
    views: list[int]
    banned: int
    forecast: dict[int, RegionForecast]
    usable_ok: float
    usable_all: float
    calibration_problem: str = ""
    #: Faces left out of this round's plan as lost (mesh face indices).
    lost_faces: list[int] = field(default_factory=list)

    @property
    def failed(self) -> list[int]:
        """Regions predicted not ok (a region without a forecast is not ok)."""
        return [k for k in range(1, len(self.views) + 1) if self.forecast.get(k, RegionForecast(k)).status != "ok"]

    def to_dict(self) -> dict[str, Any]:
        return {"round": self.round, "regions": len(self.views), "banned_before": self.banned,
                "failed": self.failed, "usable_coverage": round(self.usable_ok, 6),
                "usable_coverage_all_regions": round(self.usable_all, 6), "calibration_problem": self.calibration_problem,
                "lost_faces": len(self.lost_faces),
                "statuses": {str(k): self.forecast.get(k, RegionForecast(k)).status for k in range(1, len(self.views) + 1)},
                "true_p95_px": {str(k): self.forecast.get(k, RegionForecast(k)).to_dict()["true_p95_px"]
                                for k in range(1, len(self.views) + 1)}}


@dataclass
class Replan:
    """The re-plan: the last plan (written), :func:`write_cell_plan`'s summary of it, its rehearsal, every round,
    the banned views."""

    plan: CellPlan
    info: dict[str, Any]
    rehearsal: Rehearsal
    rounds: list[ReplanRound] = field(default_factory=list)
    banned: BannedViews = field(default_factory=BannedViews)
    runs: int = 2
    seed: int = 0

    @property
    def ok(self) -> bool:
        """Every region of the last round predicted ok."""
        return bool(self.rounds) and not self.rounds[-1].failed and not self.rounds[-1].calibration_problem

    def regions(self) -> list[dict[str, Any]]:
        """Per region of the last round: id, plan view, predicted status and reason, per-run statuses and true p95 (px)."""
        last = self.rounds[-1]
        out = []
        for k, v in enumerate(last.views, start=1):
            fc = last.forecast.get(k, RegionForecast(k, "missing", "no rehearsal shot"))
            d = fc.to_dict()
            d["view"] = v
            out.append(d)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The preview's record (deterministic: no paths, no timings)."""
        first, last = self.rounds[0], self.rounds[-1]
        return {"ok": self.ok, "runs": self.runs, "seed": self.seed, "rounds": [r.to_dict() for r in self.rounds],
                "regions": self.regions(), "banned": self.banned.to_dict(),
                "usable_coverage": {"first": round(first.usable_ok, 6), "last": round(last.usable_ok, 6),
                                    "lost": round(max(0.0, first.usable_all - last.usable_ok), 6)}}


def usable_coverage(plan: CellPlan, info: dict[str, Any], keep, base: Optional[np.ndarray] = None) -> float:
    """The share of ``base`` (bool per planning sample; default the plan's inspectable samples) that some region
    in ``keep`` (ids from 1) sees inside its mask (:func:`write_cell_plan`'s masks; the whole footprint when there
    are no mask images)."""
    res = plan.result
    base = res.inspectable if base is None else base
    cov = res.cov.tocsr()
    inside = getattr(info.get("masks"), "inside", None) or {}
    usable = np.zeros(len(res.samples.points), bool)
    for k in keep:
        seen = cov[plan.regions[k - 1].view].indices
        usable[seen[inside[k]] if k in inside else seen] = True
    n = int(base.sum())
    return float((usable & base).sum() / n) if n else 0.0


def _lost_faces(res, cp: CellPlan, ok: list[int], bad: list[int], strikes: np.ndarray) -> np.ndarray:
    """Count a strike on each sample only failed regions' views covered this round; return the faces at least half of
    whose inspectable samples have :data:`GIVE_UP_AFTER` strikes."""
    if len(strikes) != len(res.samples.points):  # another sampling (cannot happen with one mesh and seed): no memory
        return np.zeros(0, np.int64)
    cov = res.cov.tocsr()
    good = np.zeros(len(strikes), bool)
    for i in ok:
        good[cov[cp.regions[i - 1].view].indices] = True
    hit = np.zeros(len(strikes), bool)
    for i in bad:
        hit[cov[cp.regions[i - 1].view].indices] = True
    strikes[hit & ~good] += 1
    nf = len(res.mesh.faces)
    t = res.inspectable
    tot = np.bincount(res.samples.faces[t], minlength=nf)
    out = np.bincount(res.samples.faces[t & (strikes >= GIVE_UP_AFTER)], minlength=nf)
    return np.flatnonzero((tot > 0) & (2 * out >= tot))


def replan(ws: Workspace, part_id: int, mesh: Any, geometry: CellGeometry, *, runs: int = 2, seed: int = 0,
           max_rounds: int = MAX_ROUNDS, ban: BannedViews = BannedViews(), force: bool = False, pose=None,
           mesh_file=None, on_round: Optional[Callable[[ReplanRound], None]] = None, **plan_kw: Any) -> Replan:
    """Plan ``mesh`` for part ``part_id`` of workspace ``ws``, rehearse it on the twin and re-plan the views predicted
    to fail (see the module), at most ``max_rounds`` rounds.

    ``runs``: the rehearsal's captures per round; ``seed``: the planner's and the twin's. ``ban``: the ban radius (and views
    banned from the start). ``force``, ``pose``, ``mesh_file``: the first write's (:func:`write_cell_plan`; later
    rounds replace their own regions). ``plan_kw``: :func:`plan_for_cell`'s. ``on_round`` is called after each round.
    Writes part.toml's regions, their masks and :data:`SIDECAR` beside part.toml.

    Raises
    ------
    ConfigError : the part or cell cannot be planned, written or rehearsed (one line).
    ValueError : ``max_rounds`` or ``runs`` below 1.
    """
    if max_rounds < 1:
        raise ValueError("max_rounds must be >= 1")
    part_toml = ws.part_toml(part_id)
    banned, rounds, base, kw, lost = ban, [], None, dict(plan_kw), np.zeros(0, np.int64)
    strikes = None  # per planning sample: rounds in which only failed views covered it
    for k in range(max_rounds):
        cp = plan_for_cell(mesh, geometry, banned_views=banned, seed=seed, **kw)
        info = write_cell_plan(cp, part_toml, part_id, force=force or k > 0, pose=pose, mesh_file=mesh_file)
        res = cp.result
        if base is None:
            base, surface0 = res.inspectable.copy(), (np.ones(len(res.mesh.faces), bool) if res.surface is None
                                                      else res.surface.copy())
            strikes = np.zeros(len(base), np.int64)
        reh = rehearse(ws, part_id, runs=runs, seed=seed)
        views = [r.view for r in cp.regions]
        ids = range(1, len(views) + 1)
        ok = [i for i in ids if reh.regions.get(i, RegionForecast(i)).status == "ok"] if not reh.calibration_problem else []
        rd = ReplanRound(k + 1, views, len(banned), dict(reh.regions), usable_coverage(cp, info, ok, base),
                         usable_coverage(cp, info, list(ids), base), reh.calibration_problem, [int(f) for f in lost])
        rounds.append(rd)
        if on_round is not None:
            on_round(rd)
        if not rd.failed or k == max_rounds - 1:
            break
        bad = rd.failed
        new_lost = _lost_faces(res, cp, ok, bad, strikes)
        if len(new_lost) and len(strikes) == len(res.samples.points):
            if any(n.startswith("removed") for n in res.notes):
                pass  # face indices no longer match the file's after a repair: keep banning only
            else:
                lost = np.union1d(lost, new_lost)
                kw.update(select=None, exclude=np.union1d(np.flatnonzero(~surface0), lost))
        why = [f"round {k + 1} region {i}: {rd.forecast.get(i, RegionForecast(i, 'missing')).status}"
               f" ({rd.forecast.get(i, RegionForecast(i)).reason or 'no reason'})" for i in bad]
        vi = np.array([views[i - 1] for i in bad], dtype=np.int64)
        banned = banned.add(res.views.positions[vi], res.views.directions[vi], res.camera.focus_mm, why)
    out = Replan(cp, info, reh, rounds, banned, runs, seed)
    write_forecast(ws, part_id, {**out.to_dict(), "inputs_sha256": reh.inputs_sha256})
    return out
