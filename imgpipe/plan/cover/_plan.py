"""The cover method's driver, :func:`plan_cover`: candidates, lattices and their greedy completions, then the exact
solve (or, with a view budget, the swap search)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from imgpipe.plan.banned import BannedViews
from imgpipe.plan.budget import SELECT_SHARE, UNBOUNDED, Budget
from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.geometry.camera import CameraModel
from imgpipe.plan.reach import ReachConfig
from imgpipe.plan.sample import Samples, greedy_independent
from imgpipe.plan.thesis import plan_thesis
from imgpipe.plan.views import ViewSet
from imgpipe.plan.cover._candidates import _Admit, _targeted, _tilted, candidates
from imgpipe.plan.cover._exact import _exact
from imgpipe.plan.cover._greedy import _prune, greedy_cover, swap_improve
from imgpipe.plan.cover._lattice import SOFT_MIN_PTS, lattice_views, planar_lattice_views
from imgpipe.plan.cover._params import CoverParams
from imgpipe.plan.cover._patches import patches


@dataclass(frozen=True)
class _Problem:
    """What every selection step of :func:`plan_cover` shares: the samples, the scene and the candidate pool."""

    samples: Samples
    camera: CameraModel
    scene: Scene
    seed: int
    params: CoverParams
    max_incidence_deg: float
    tree: cKDTree
    labels: np.ndarray  # patch per sample
    target: np.ndarray  # inspectable samples
    coverable: np.ndarray  # inspectable samples some candidate covers
    pos: np.ndarray  # candidate views (k, 3) mm
    dirs: np.ndarray
    src: np.ndarray  # source sample per candidate
    cov: sp.csr_matrix  # candidates x samples
    admit: _Admit  # which views may be used (scene, robot reach); counts the refused
    surface: np.ndarray | None = None  # faces to inspect
    reach: ReachConfig | None = None
    budget: Budget = UNBOUNDED

    def allowed(self, p, d, s):
        return self.admit(p, d, s)

    def covm(self, p, d):
        return coverage_matrix(self.samples, p, d, self.camera, self.scene, max_incidence_deg=self.max_incidence_deg, tree=self.tree)


def _plan_budget(pb: _Problem):
    """At most ``params.max_views`` views, maximising coverage (see :func:`plan_cover`)."""
    samples, camera, scene, seed, params = pb.samples, pb.camera, pb.scene, pb.seed, pb.params
    tree, lab, target, coverable = pb.tree, pb.labels, pb.target, pb.coverable
    allowed, covm = pb.allowed, pb.covm
    n = max(1, int(params.max_views))
    pos, dirs, src, cov = pb.pos, pb.dirs, pb.src, pb.cov
    budget = pb.budget
    full, fcov = plan_cover(samples, camera, scene, seed=seed, params=replace(params, max_views=None),
                            max_incidence_deg=pb.max_incidence_deg, tree=tree, labels=lab, surface=pb.surface, reach=pb.reach,
                            budget=budget, banned=pb.admit.banned, _pool=(pb.pos, pb.dirs, pb.src, pb.cov))
    if budget.stop("selection", "the view budget's lattice and K-means starts"):
        lp, ld, ls = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
        kv = ViewSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64))
    else:
        lp, ld, ls = allowed(*lattice_views(samples, camera, n, seed=seed, iters=params.lloyd_iters, subset=target, tree=tree))
        # One more start: the thesis's K-means clustering with k = n (swaps can only improve on it).
        kv, _ = plan_thesis(samples, camera, scene, seed=seed, k=n)
        if pb.reach is not None or pb.admit.active:
            ok = pb.admit.mask(kv.positions, kv.directions)
            kv = ViewSet(kv.positions[ok], kv.directions[ok], kv.patch[ok])
    _, kn = tree.query(kv.positions + camera.focus_mm * kv.directions) if len(kv.positions) else (None, np.zeros(0, np.int64))
    nf, nl, nk = len(full.positions), len(lp), len(kv.positions)
    P = np.vstack([full.positions, lp, kv.positions, pos])
    D = np.vstack([full.directions, ld, kv.directions, dirs])
    C = sp.vstack([fcov, covm(lp, ld), covm(kv.positions, kv.directions), cov]).tocsr()
    L = np.concatenate([full.patch, lab[ls], lab[kn], lab[src]])
    if nf <= n:
        # The full plan fits: spend the rest of the budget on what it leaves uncovered.
        hit = np.asarray(fcov.sum(axis=0)).ravel() > 0
        extra = greedy_cover(C, coverable & ~hit, max_views=n - nf)
        picks = [list(range(nf)) + [j for j in extra if j >= nf]]
    else:
        c = fcov[:, np.flatnonzero(coverable)].tocsr()
        covered = np.zeros(c.shape[1], bool)
        left, prefix = list(range(nf)), []
        for _ in range(n):
            g = [int((~covered[c.indices[c.indptr[j] : c.indptr[j + 1]]]).sum()) for j in left]
            j = left.pop(int(np.argmax(g)))
            covered[c.indices[c.indptr[j] : c.indptr[j + 1]]] = True
            prefix.append(j)
        picks = [prefix] + ([] if budget.over(SELECT_SHARE) else [list(range(nf, nf + nl)), list(range(nf + nl, nf + nl + nk)),
                                                                     greedy_cover(C, coverable, max_views=n)])
    c_t = C[:, np.flatnonzero(coverable)].tocsr()

    def extend(rows):
        # Spend any budget left (greedy drops redundant views) on the largest gains.
        rows = list(rows)
        hit = np.asarray(c_t[rows].sum(axis=0)).ravel() > 0 if rows else np.zeros(c_t.shape[1], bool)
        while len(rows) < n:
            gain = c_t @ (~hit).astype(np.int64)
            j = int(np.argmax(gain))
            if gain[j] <= 0:
                break
            rows.append(j)
            hit[c_t.indices[c_t.indptr[j] : c_t.indptr[j + 1]]] = True
        return rows

    scored = []
    for rows in picks:
        rows = extend(rows)
        if not (scored and budget.stop("selection", "swap search of the view budget's other starts")):
            rows = swap_improve(C, rows, coverable)
        hit = np.asarray(C[rows].sum(axis=0)).ravel() > 0 if rows else np.zeros(C.shape[1], bool)
        scored.append((int((hit & target).sum()), -len(rows), rows))
    rows = np.asarray(max(scored, key=lambda t: (t[0], t[1]))[2], dtype=np.int64)
    views = ViewSet(P[rows], D[rows], L[rows], n_candidates=C.shape[0], n_rejected=pb.admit.rejected,
                    n_unreachable=pb.admit.unreachable, n_thin=pb.admit.thin, seen=pb.coverable | ~target,
                    pool_positions=P, pool_directions=D)
    return views, C[rows]


def plan_cover(
    samples: Samples,
    camera: CameraModel,
    scene: Scene,
    *,
    seed: int = 0,
    params: CoverParams = CoverParams(),
    max_incidence_deg: float = 45.0,
    tree: cKDTree | None = None,
    labels: np.ndarray | None = None,
    surface: np.ndarray | None = None,
    reach: ReachConfig | None = None,
    progress: Callable[[str, float], None] | None = None,
    budget: Budget = UNBOUNDED,
    banned: BannedViews | None = None,
    _pool: tuple | None = None,
) -> tuple[ViewSet, sp.csr_matrix]:
    """Plan views that cover the inspectable samples.

    Lattice views (CVT) for a few sizes k around the area bound, completed by
    greedy set cover from seed and targeted candidates until
    ``params.target_coverage`` of the coverable samples is reached, then
    pruned; the smallest plan wins.

    ``surface``: (faces,) bool, the faces to inspect (default all). ``reach``: the robot cell;
    then only candidates the UR5e reaches (:func:`reach.check_reach`, the samples as the part's
    collision points) are selected from, so every planned view is reachable. ``progress(stage, fraction)``:
    called as selection and its exact solve start (fraction of this call's typical time, 0..1). ``budget``:
    the plan's time bound; the steps that only improve a plan stop when it is spent (:mod:`imgpipe.plan.budget`).
    ``banned``: views no candidate may come near (:class:`imgpipe.plan.banned.BannedViews`).

    Returns the chosen views and their coverage matrix (views x samples); ``views.seen``
    marks the samples some candidate covers.
    """
    tree = tree or cKDTree(samples.points)
    lab = labels if labels is not None else patches(samples, angle_deg=params.patch_angle_deg, tree=tree)
    target = scene.inspectable(samples.points)
    if surface is not None:
        target &= surface[samples.faces]
    allowed = _Admit(scene, reach, samples.points, banned, support=_support(samples, camera, params, tree, target))

    def covm(p, d):
        return coverage_matrix(samples, p, d, camera, scene, max_incidence_deg=max_incidence_deg, tree=tree)

    # (_pool: the same call's candidates, computed already: the view budget's full plan.)
    pos, dirs, src, cov = _pool if _pool is not None else _candidate_pool(samples, camera, params, seed, tree, target, allowed, covm)
    # Sampling and the candidates run to the end whatever the bound (a plan needs them): say when they alone overran it.
    budget.stop("candidate visibility", "sampling and the candidates alone took the whole bound; raise the area per sample", 1.0)
    if progress is not None:
        progress("selection", 0.1)
    coverable = target & (np.asarray(cov.sum(axis=0)).ravel() > 0)
    need = int(math.ceil(params.target_coverage * target.sum()))
    need = min(need, int(coverable.sum()))
    lb = target.sum() * samples.area_per_sample_mm2 / camera.usable_area_mm2
    if params.max_views is not None:
        return _plan_budget(_Problem(samples, camera, scene, seed, params, max_incidence_deg, tree, lab, target, coverable,
                                     pos, dirs, src, cov, allowed, surface, reach, budget))
    # The whole of a smooth closed genus-0 surface (a sphere's topology, one patch but for a stray
    # sample or two: the feature-space cells do not cross sharp edges, so those act as boundaries): see lattice_views.
    closed = bool(target.all() and np.bincount(lab).max() >= 0.99 * len(lab) and scene.mesh.is_watertight
                  and scene.mesh.euler_number == 2)
    lat = _Lattices(samples, camera, params, seed, tree, lab, target, coverable, allowed, covm, (pos, dirs, src, cov), need, closed,
                    budget)
    best = lat.starts(lb)
    if best is None:  # tiny part: plain greedy
        rows = greedy_cover(cov, coverable, need=need)
        best = np.asarray(_prune(cov, rows, coverable, need), dtype=np.int64)
    pool = lat.pool
    P = np.vstack([q[0] for q in pool])
    D = np.vstack([q[1] for q in pool])
    S = np.concatenate([q[2] for q in pool])
    C = sp.vstack([q[3] for q in pool]).tocsr()
    rows = np.asarray(best, dtype=np.int64)
    if progress is not None:
        progress("exact selection", 0.3)
    rows, how, lpb, P, D, S, C = _exact(samples, camera, scene, params, max_incidence_deg, seed, P, D, S, C, lat.tried_rows or [rows],
                                        target, coverable, surface, tree, allowed, lat.raws, lat.lattice_at, smooth=closed,
                                        budget=budget)
    if allowed.unreachable:
        how += f"; {allowed.unreachable} unreachable candidates left out"
    views = ViewSet(P[rows], D[rows], lab[S[rows]], n_candidates=C.shape[0], n_rejected=allowed.rejected,
                    n_unreachable=allowed.unreachable, n_thin=allowed.thin, selection=how, lp_bound=lpb[0], lp_bound_checked=lpb[1], seen=coverable | ~target,
                    pool_positions=P, pool_directions=D)
    return views, C[rows]


def _support(samples, camera, params, tree, target):
    """The thin-edge check's (samples, camera, tree, share bar, spread bar mm) for :class:`_Admit` (None: off). On a
    part too small for them the bars are half the part's mean projected share and a quarter of its size."""
    if params.min_support_share <= 0 and params.min_support_minor_mm <= 0:
        return None
    area = float(target.sum()) * samples.area_per_sample_mm2
    small = 0.5 * area / 4.0 / camera.usable_area_mm2
    size = 0.25 * math.sqrt(area / 4.0)
    return samples, camera, tree, min(params.min_support_share, small), min(params.min_support_minor_mm, size)


def _candidate_pool(samples, camera, params, seed, tree, target, allowed, covm):
    """The base candidates, and repair rounds of tilted views at samples no candidate sees: (pos, dirs, src, cov)."""
    pos, dirs, src = allowed(*candidates(samples, camera, params, seed=seed, tree=tree))
    cov = covm(pos, dirs)
    for r in range(params.repair_rounds):
        hit = np.asarray(cov.sum(axis=0)).ravel() > 0
        miss = np.flatnonzero(target & ~hit)
        if len(miss) == 0:
            break
        # Extra tilted views aimed at spread-out samples no candidate sees yet.
        sel = miss[greedy_independent(samples.points[miss], 0.3 * camera.usable_radius_mm, samples.normals[miss])]
        tilts = (0.0,) + tuple(params.tilts_deg) + ((10.0, 30.0, 44.0) if r else ())
        tp, td, ts = _tilted(samples.points[sel], samples.normals[sel], tilts, params.n_azimuth, camera.focus_mm)
        tp, td, ts = allowed(tp, td, sel[ts])
        if not len(tp):
            break
        cov = sp.vstack([cov, covm(tp, td)]).tocsr()
        pos, dirs, src = np.vstack([pos, tp]), np.vstack([dirs, td]), np.concatenate([src, ts])
    return pos, dirs, src, cov


class _Lattices:
    """The lattice starts of :func:`plan_cover`, and the candidate pool for the exact selection they grow: the
    base candidates, then every lattice and targeted set tried, each at its offset."""

    def __init__(self, samples, camera, params, seed, tree, lab, target, coverable, allowed, covm, base, need, closed,
                 budget=UNBOUNDED):
        self.budget = budget
        self.samples, self.camera, self.params, self.seed, self.tree, self.lab = samples, camera, params, seed, tree, lab
        self.target, self.coverable, self.allowed, self.covm = target, coverable, allowed, covm
        self.pos, _, _, self.cov = base
        self.need, self.closed = need, closed
        self.pool = [base]
        self.n_pool = len(base[0])
        self.raws: list[tuple[int, np.ndarray]] = []  # (cells, pool rows) of each CVT lattice as it is
        self.tried_rows: list[np.ndarray] = []
        self.n_target = int(target.sum())

    def add_pool(self, p, d, s_, c):
        off = self.n_pool
        self.pool.append((p, d, s_, c))
        self.n_pool += len(p)
        return off

    def complete(self, lp, ld, ls, cells=None):
        """Lattice views completed to the target by greedy fill, then pruned (rows index the pool)."""
        samples, params, coverable, target, covm = self.samples, self.params, self.coverable, self.target, self.covm
        lcov = covm(lp, ld)
        hit = np.asarray(lcov.sum(axis=0)).ravel() > 0
        miss = np.flatnonzero(coverable & ~hit)
        allc = [lcov, self.cov]
        gidx = [self.add_pool(lp, ld, ls, lcov) + np.arange(len(lp)), np.arange(len(self.pos))]
        if cells is not None:
            self.raws.append((cells, gidx[0]))
        if len(miss):
            tp, td, ts = self.allowed(*_targeted(samples, self.camera, miss, self.tree, params))
            tc = covm(tp, td)
            allc.append(tc)
            gidx.append(self.add_pool(tp, td, ts, tc) + np.arange(len(tp)))
        C = sp.vstack(allc).tocsr()
        g = np.concatenate(gidx)

        def fill_to(need_):
            fill = greedy_cover(C[len(lp) :], coverable & ~hit, need=max(0, need_ - int((hit & coverable).sum())))
            rows = _prune(C, list(range(len(lp))) + [len(lp) + j for j in fill], coverable, need_)
            return g[np.asarray(rows, dtype=np.int64)]

        out = fill_to(self.need)
        # The same lattice completed to higher targets: more slack for the dense check to choose from.
        for tg in params.extra_targets if params.check_density > 0 else ():
            self.tried_rows.append(fill_to(min(int(math.ceil(tg * target.sum())), int(coverable.sum()))))
        return out

    def lattice_at(self, k, soft=True):
        """The admitted views of a k-cell CVT lattice over the target samples."""
        return self.allowed(*lattice_views(self.samples, self.camera, k, seed=self.seed, iters=self.params.lloyd_iters,
                                           subset=self.target, tree=self.tree, soft=soft, closed=self.closed))

    def soft_ok(self, k):
        """Enough samples for a k-cell lattice's soft rounds (lattice_views)."""
        return SOFT_MIN_PTS * k <= self.n_target

    def starts(self, lb):
        """Try the lattices (flat patches square-on; CVT lattices for a few sizes around the area bound ``lb``):
        the smallest completed plan, or None on a tiny part."""
        samples, camera, params, seed, tree = self.samples, self.camera, self.params, self.seed, self.tree
        target, coverable, allowed, complete, lattice_at, soft_ok = (self.target, self.coverable, self.allowed, self.complete,
                                                                     self.lattice_at, self.soft_ok)
        lab, tried_rows, n_target, best = self.lab, self.tried_rows, self.n_target, None
        flat = np.zeros(len(samples), bool)
        if lb >= 4:
            # Flat patches: staggered lattices square-on; the rest: a CVT lattice (below).
            fp, fd, fs, flat = planar_lattice_views(samples, camera, lab, target, min(1.0, params.target_coverage + 0.002), seed=seed,
                                                    stop=lambda: self.budget.stop("selection", "flat-patch lattices"))
            if len(fp):
                rest = target & ~flat
                lb_rest = rest.sum() * samples.area_per_sample_mm2 / camera.usable_area_mm2
                if lb_rest >= 2 and not self.budget.stop("selection", "a CVT lattice beside the flat-patch lattices"):
                    k = int(math.ceil(params.lattice_factors[0] * lb_rest))
                    cp, cd, cs = lattice_views(samples, camera, k, seed=seed, iters=params.lloyd_iters, subset=rest, tree=tree)
                    fp, fd, fs = np.vstack([fp, cp]), np.vstack([fd, cd]), np.concatenate([fs, cs])
                best = complete(*allowed(fp, fd, fs))
                tried_rows.append(best)
        # Mostly flat parts (boxes, plates, brackets) keep the flat-lattice plan; else CVT lattices compete.
        factors = list(params.lattice_factors) if lb >= 4 and flat[target].mean() < 0.9 else []
        k0 = math.ceil(factors[0] * lb) if factors else 0
        if (params.coarse_lattices is not None and not soft_ok(k0)
                and (k0 > params.ilp_max_views or int(coverable.sum()) > params.ilp_max_samples)):
            factors = factors[-params.coarse_lattices :]
        tried = 0
        while factors:
            # (With no plan yet, the plain greedy cover below is the cheapest one.)
            if self.budget.stop("selection", "CVT lattices" if best is None else "more CVT lattice sizes"):
                break
            f = factors.pop(0)
            tried += 1
            k = int(math.ceil(f * lb))
            cand = complete(*lattice_at(k), cells=k)
            tried_rows.append(cand)
            if soft_ok(k) and n_target <= params.ilp_max_samples and not self.budget.stop("selection", "hard-edged CVT lattices"):
                # Small parts whose lattice had soft rounds: the hard-edged lattice too, as a start and in
                # the exact solve's pool (cheap here; each lattice's views are different views to choose from).
                hard = complete(*lattice_at(k, soft=False))
                tried_rows.append(hard)
                cand = min(cand, hard, key=len)
            if best is None or len(cand) < len(best):
                improved = best is not None
                best = cand
                # Still improving with a denser lattice (boxy parts): try one step further.
                if improved and not factors and tried < 4:
                    factors.append(f + params.lattice_factors[-1] - params.lattice_factors[-2] if len(params.lattice_factors) > 1 else f + 0.06)
        if (params.flat_cvt_pool and lb >= 4 and flat[target].mean() >= 0.9 and int(coverable.sum()) <= params.ilp_max_samples
                and not self.budget.stop("selection", "CVT lattices in the exact solve's pool")):
            # Mostly flat parts within the exact solve's limits: CVT lattices as they are join the pool
            # (not starts): views across faces and edges that the flat-patch lattices do not have.
            for f in params.lattice_factors[: params.flat_cvt_pool]:
                k = int(math.ceil(f * lb))
                for soft in (True, False) if soft_ok(k) else (False,):
                    lp_, ld_, ls_ = lattice_at(k, soft=soft)
                    self.add_pool(lp_, ld_, ls_, self.covm(lp_, ld_))
        return best
