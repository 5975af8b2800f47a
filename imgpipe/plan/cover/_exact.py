"""Stage 4 of the cover method: the exact selection over the pool, held to a check on fresh dense samples
(and, beyond the exact solve's limits, CVT lattices as they are, judged by the check's statistical error)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from imgpipe.plan.budget import UNBOUNDED
from imgpipe.plan.coverage import coverage_matrix
from imgpipe.plan.sample import Samples, greedy_independent
from imgpipe.plan.select import lp_bound, lp_groups, select_ilp, select_window
from imgpipe.plan.verify import fresh_count, uniform_samples
from imgpipe.plan.cover._candidates import _tilted
from imgpipe.plan.cover._greedy import _prune2, greedy_cover
from imgpipe.plan.cover._params import CoverParams
from imgpipe.plan.cover._search import _Cat, _RowCache, _Rows, _lns


#: Seed offset of the check sets drawn during planning (the final check in verify.py uses another).
CHECK_SEED = 104729


class _Exact:
    """One exact selection (:func:`_exact`): the problem its steps share, and the pool (P, D, S, C) as it grows."""

    def __init__(self, samples, camera, scene, params, max_incidence_deg, seed, P, D, S, C, target, coverable, surface,
                 samples_tree, admit, lattice_at, smooth, budget=UNBOUNDED):
        self.budget = budget
        self.samples, self.camera, self.scene, self.params = samples, camera, scene, params
        self.max_incidence_deg, self.seed, self.target, self.coverable = max_incidence_deg, seed, target, coverable
        self.surface, self.samples_tree, self.admit, self.lattice_at = surface, samples_tree, admit, lattice_at
        self.P, self.D, self.S, self.C = P, D, S, C
        self.a = samples.area_per_sample_mm2
        self.cols = np.flatnonzero(coverable)
        self.need = min(params.target_coverage * float(target.sum()), float(len(self.cols))) * self.a - 1e-6
        self.exact_ok = params.selection == "ilp" and params.time_limit_s > 0
        if self.exact_ok and budget.stop("exact selection", "the exact solves (greedy plans only)"):
            self.exact_ok = False
        # Interior point on smooth closed parts, whatever their size: a 400 mm x 120 mm capsule's pooled
        # LP (1,891 merged samples) took 3.6 s by dual simplex and 1.0 s by interior point.
        self.lp_simplex = False if smooth else None
        self.smooth = smooth
        self.within = self.dens = None  # set by first_starts: they depend on the greedy plans
        self._bands: list = []

    def edge_band(self):
        """The inspectable edge-band samples (None: no sharp edge or rim), drawn once."""
        if not self._bands:
            b = _edge_band(self.scene.mesh, self.samples, self.params, self.seed, self.surface, self.dens)
            self._bands.append(b.subset(self.scene.inspectable(b.points)) if b is not None and len(b) else None)
        return self._bands[0]

    def pooled(self):
        """The covering problem of ``lp_bound`` over the pool: the planning samples and the edge band's pooled
        by area, at the target (+ ``ilp_margin``): (coverage, weights mm^2, need mm^2, whether a band joined)."""
        params, a, cols = self.params, self.a, self.cols
        Cm, wm, needm = self.C[:, cols], np.full(len(cols), a), self.need
        band = self.edge_band()
        if band is None:
            return Cm, wm, needm, False
        cb = coverage_matrix(band, self.P, self.D, self.camera, self.scene, max_incidence_deg=self.max_incidence_deg)
        ok = np.asarray(cb.sum(axis=0)).ravel() > 0
        # Dense samples where footprints end join the planning samples, each with its own (smaller) area.
        Cm = sp.hstack([Cm, cb[:, np.flatnonzero(ok)]]).tocsr()
        wm = np.r_[wm, np.full(int(ok.sum()), band.area_per_sample_mm2)]
        g = params.target_coverage + params.ilp_margin
        needm = min(g * float(self.target.sum()) * a + g * len(band) * band.area_per_sample_mm2, float(wm.sum())) - 1e-6
        return Cm, wm, needm, True

    def first_starts(self, greedy_all):
        """The starts before the dense check (every greedy plan; within the limits, the ILP's):
        (starts, lp bound, the pooled LP's fractional views or -1)."""
        params, cols, lp_simplex = self.params, self.cols, self.lp_simplex
        greedy_rows = greedy_all[0]
        starts = [(r, "greedy") for r in greedy_all]
        self.within = within = len(cols) <= params.ilp_max_samples and len(greedy_rows) <= params.ilp_max_views
        self.dens = params.exact_check_density if self.exact_ok and within and params.check_density > 0 else params.check_density
        lpb = float("nan")
        pooled_frac = -1  # the pooled LP's fractional candidates; -1: not solved

        tl = self.budget.solver_limit(params.time_limit_s)
        if self.exact_ok and (len(cols) > params.ilp_max_samples or len(greedy_rows) > params.ilp_max_views):
            starts = [(r, f"greedy ({len(cols)} samples, {len(r)} views: above the exact solve's limits of "
                          f"{params.ilp_max_samples}, {params.ilp_max_views})") for r in greedy_all]
            if params.lp_bound:
                # The same covering problem as within the limits (the edge band pooled): the planning samples
                # alone under-count the area where footprints end (a 1.28e6 mm^2 2 mm disc: 232.6 against 238.2).
                Cm, wm, needm, _ = self.pooled()
                lpb = lp_bound(Cm, wm, needm, time_limit_s=tl, simplex=lp_simplex)
        elif self.exact_ok:
            Cm, wm, needm, banded = self.pooled()
            upper = None if banded else len(greedy_rows)
            if params.exact_sets:
                # The exact solve comes after the dense check, over all sample sets at once (below); here
                # only the pooled LP bound, for the report.
                sel = None
                lpb, pooled_frac = lp_bound(Cm, wm, needm, time_limit_s=tl, fractional=True, simplex=lp_simplex)
            else:
                sel = select_ilp(Cm, wm, needm, upper=upper, node_limit=params.node_limit,
                                 max_fractional=params.ilp_max_fractional, time_limit_s=tl)
            if sel is not None:
                lpb = sel.lp_bound
                if sel.rows is None:
                    starts = [(r, f"greedy (ilp {sel.status})") for r in greedy_all]
                else:
                    starts.append((sel.rows, f"ilp ({sel.status})"))
        if self.exact_ok:
            self.budget.stop("exact selection", "HiGHS stopped at the time bound")
        return starts, lpb, pooled_frac

    def check(self, starts, raws):
        """Every start completed to the dense check (smallest first); the smallest wins: (rows, how, chk, ck, goal0)."""
        samples, camera, scene, params, seed = self.samples, self.camera, self.scene, self.params, self.seed
        max_incidence_deg, surface, samples_tree, admit = self.max_incidence_deg, self.surface, self.samples_tree, self.admit
        a, cols, need, within, dens, exact_ok = self.a, self.cols, self.need, self.within, self.dens, self.exact_ok
        lattice_at = self.lattice_at
        faces = None if surface is None else np.flatnonzero(surface)
        n_plan = len(samples) if surface is None else int(surface[samples.faces].sum())
        # At least check_per_footprint samples per footprint: on sparse planning samples a check only 4x
        # denser leaves holes between its own samples for the completion to miss (the sphere at the
        # thesis's 4,000 points: ~40 check samples per footprint, and fresh samples 99.12 % covered).
        per_fp = params.exact_check_per_footprint if exact_ok and within else params.check_per_footprint
        n_chk = int(max(dens * n_plan, per_fp * n_plan * samples.area_per_sample_mm2 / camera.usable_area_mm2, params.check_min_samples))
        chk = uniform_samples(scene.mesh, n_chk, seed=seed + CHECK_SEED, faces=faces)
        chk = chk.subset(scene.inspectable(chk.points))
        goal0 = int(math.ceil((params.target_coverage + params.check_margin) * len(chk)))
        aimed = np.zeros(len(chk), bool)  # check samples that got candidates of their own
        best = None
        R = camera.usable_radius_mm
        # One tree over the check samples and each view's check coverage computed once: the starts
        # share most of their views (building a tree over 4x samples per call was half the planning time).
        chk_tree = cKDTree(chk.points, balanced_tree=False)  # pair searches only: the faster build finds the same pairs
        ck = _RowCache(lambda r: coverage_matrix(chk, self.P[r], self.D[r], camera, scene, max_incidence_deg=max_incidence_deg, tree=chk_tree),
                       len(chk))
        if raws and not within and params.check_z > 0:
            def probe(k):
                p, d, s_ = lattice_at(k)
                rows = len(self.P) + np.arange(len(p))
                self.P, self.D, self.S = np.vstack([self.P, p]), np.vstack([self.D, d]), np.concatenate([self.S, s_])
                self.C = sp.vstack([self.C, coverage_matrix(samples, p, d, camera, scene, max_incidence_deg=max_incidence_deg,
                                                            tree=samples_tree)]).tocsr()
                return rows

            budget = self.budget
            starts += _as_is(raws, probe if lattice_at is not None and not budget.stop("exact selection", "lattice size probes")
                             else None, lambda r: int(ck.hit(r).sum()),
                             lambda r: int((np.asarray(self.C[r][:, cols].sum(axis=0)).ravel() > 0).sum()),
                             len(chk), fresh_count(n_plan), int(math.ceil(need / a)), params)
        # Smallest first (the exact plan first among equals): completion only adds views (pruning after
        # it rarely drops one), so a start no smaller than the best completed plan cannot win.
        starts.sort(key=lambda t: (len(t[0]), not t[1].startswith("ilp")))
        for rows, how in starts:
            if best is not None and len(rows) >= len(best[0]):
                break
            if best is not None and self.budget.stop("exact selection", "dense-check completions of the other starts"):
                break
            hit = ck.hit(rows)
            if hit.sum() < goal0 and not how.startswith(AS_IS):
                miss = np.flatnonzero(~hit)
                ms = chk.subset(miss)
                cm = coverage_matrix(ms, self.P, self.D, camera, scene, max_incidence_deg=max_incidence_deg)
                reach = np.asarray(cm.sum(axis=0)).ravel() > 0
                if not (reach | aimed[miss]).all():
                    # Check samples no candidate sees: new candidates aimed at them (square-on and tilted),
                    # once (with a robot cell those stay unseen when their views are unreachable).
                    u = np.flatnonzero(~reach & ~aimed[miss])
                    aimed[miss[u]] = True
                    u = u[greedy_independent(ms.points[u], 0.3 * R, ms.normals[u])]
                    tp, td, ts = _tilted(ms.points[u], ms.normals[u], (0.0,) + tuple(params.tilts_deg[:1]), params.n_azimuth // 2, camera.focus_mm)
                    ok = admit.mask(tp, td)
                    tp, td = tp[ok], td[ok]
                    if len(tp):
                        self.P, self.D = np.vstack([self.P, tp]), np.vstack([self.D, td])
                        _, near = samples_tree.query(ms.points[u][ts[ok]])
                        self.S = np.concatenate([self.S, near])
                        self.C = sp.vstack([self.C, coverage_matrix(samples, tp, td, camera, scene, max_incidence_deg=max_incidence_deg,
                                                                    tree=samples_tree)]).tocsr()
                        cm = sp.vstack([cm, coverage_matrix(ms, tp, td, camera, scene, max_incidence_deg=max_incidence_deg)]).tocsr()
                        reach = np.asarray(cm.sum(axis=0)).ravel() > 0
                goal = min(goal0, int(hit.sum() + reach.sum()))
                add = greedy_cover(cm, reach, need=goal - int(hit.sum()))
                if add:
                    rows = np.concatenate([rows, np.asarray(add, np.int64)])
                    both = sp.hstack([self.C[rows][:, cols], ck.rows(rows)]).tocsr()
                    keep = _prune2(both, len(cols), int(math.ceil(need / a)), goal)
                    how += f" + {len(add)} for the dense check - {len(rows) - len(keep)} pruned"
                    rows = rows[keep]
            if best is None or len(rows) < len(best[0]) or (len(rows) == len(best[0]) and how.startswith("ilp")):
                best = (rows, how)
        rows, how = best
        return rows, how, chk, ck, goal0

    def whole_and_search(self, rows, how, starts, chk, ck, goal0, lpb, pooled_frac):
        """The whole plan re-solved over all its sample sets at once, then the neighbourhood search: (rows, how, lp_bound_checked)."""
        camera, scene, params, target = self.camera, self.scene, self.params, self.target
        max_incidence_deg, P, D, C = self.max_incidence_deg, self.P, self.D, self.C
        a, cols, need, exact_ok, lp_simplex = self.a, self.cols, self.need, self.exact_ok, self.lp_simplex
        small = len(cols) <= params.ilp_max_samples and len(rows) <= params.ilp_max_views
        lg = params.target_coverage + params.lns_margin
        if params.band not in ("pooled", "own"):
            raise ValueError(f"CoverParams.band: {params.band!r}; expected 'pooled' or 'own'")
        # What a plan is held to: the covering problem (planning and edge-band samples pooled by
        # area, at the target: lp_bound's model) and the dense check samples at target + margin. Choosing
        # views against one finite sample set overfits it; the check's own constraint on independent
        # samples (8x on small parts, where the exact solve fits hardest) keeps the fresh verification
        # above the target. (``band="own"``: the band also on its own at target + margin, as before.)
        # Smooth parts (spheres) have LPs so fractional that HiGHS finds no integer plan in useful time;
        # the pooled LP's count tells before the larger LP over all three sets is solved.
        tractable = 0 <= pooled_frac <= min(params.exact_max_fractional, params.exact_max_fractional_per_view * lpb)
        # Parts whose plan the exact solve cannot take whole (above its limits, or an LP too fractional),
        # but for smooth closed ones (spheres: their search found nothing at 4e5 mm^2 and costs their speed target).
        wide = not self.smooth and (not small or (exact_ok and params.exact_sets and pooled_frac >= 0 and not tractable))
        lns = params.lns_windows > 0 and exact_ok and (params.lns_large or len(rows) <= params.ilp_max_views
                                                       or (wide and params.lns_wide))
        solve_whole = exact_ok and small and params.exact_sets  # the whole-plan solve is wanted (if tractable)
        whole = (solve_whole and tractable) or (exact_ok and params.lp_bound)
        if solve_whole and pooled_frac >= 0 and not tractable:
            how += f"; whole-plan solve skipped: {pooled_frac} fractional views in the LP of {lpb:.1f}"
        if (lns or whole) and self.budget.stop("exact selection", "the whole-plan solve and the neighbourhood search"):
            lns = whole = False
        if not (lns or whole):
            return rows, how, float("nan")
        C1 = C[:, cols].tocsr()
        # (row source, need, weight per column): weights in units of the set's own sample area (1 per
        # sample; band samples pooled into another set weigh their area relative to that set's).
        sets = [(_Rows(lambda r: C1[r], C1.shape[1]), int(math.ceil(need / a)), np.ones(len(cols))), (ck, goal0, np.ones(len(chk)))]
        band = self.edge_band()
        if band is not None:
            band_tree = cKDTree(band.points, balanced_tree=False)  # pair searches only
            bsrc = _RowCache(lambda r: coverage_matrix(band, P[r], D[r], camera, scene, max_incidence_deg=max_incidence_deg,
                                                        tree=band_tree), len(band))
            if params.band == "own":
                sets.append((bsrc, int(math.ceil(lg * len(band))), np.ones(len(band))))
            else:
                wb = np.full(len(band), band.area_per_sample_mm2 / a)
                src0, _, w0 = sets[0]
                sets[0] = (_Cat(src0, bsrc), params.target_coverage * (float(target.sum()) + wb.sum()) - 1e-6, np.r_[w0, wb])
        lpc = float("nan")
        if whole:
            # The whole plan at once over all its sets: its LP is the bound on what the plan is held to
            # (lp_bound_checked), and on small parts HiGHS solves it (same node budget).
            everyone = np.arange(len(P))
            blocks = [src.rows(everyone) for src, _, _ in sets]
            needs = [min(n, float(w[np.diff(b.tocsc().indptr) > 0].sum())) for b, (_, n, w) in zip(blocks, sets)]
            M = sp.hstack(blocks).tocsr()
            grp = np.concatenate([np.full(b.shape[1], g) for g, b in enumerate(blocks)])
            wts = np.concatenate([w for _, _, w in sets])
            # The pooled LP's fractional count tells which LP method is fast here (see lp_groups).
            lpc, x = lp_groups(M, grp, wts, np.array(needs, float), time_limit_s=self.budget.solver_limit(params.time_limit_s),
                               simplex=True if tractable else lp_simplex)
            self.budget.stop("exact selection", "HiGHS stopped at the time bound")
            frac = -1 if x is None else int(((x > 1e-6) & (x < 1 - 1e-6)).sum())
            if solve_whole and tractable and 0 <= frac <= params.exact_max_fractional:
                # Restricted to the LP's support and the views of every start: the full pool made HiGHS
                # take 10-60 s on a disc; the LP's support holds the views an optimum is made of.
                keep = np.unique(np.concatenate([np.flatnonzero(x > 1e-6), rows] + [r for r, _ in starts]))
                got = select_window(M[keep], grp, wts, np.array(needs, float), upper=len(rows) - 1,
                                    node_limit=params.node_limit, time_limit_s=self.budget.solver_limit(params.time_limit_s),
                                    min_reliable=params.exact_min_reliable)
                self.budget.stop("exact selection", "HiGHS stopped at the time bound")
                if got is not None and len(got) < len(rows):
                    how += f"; exact over the planning, check and edge-band samples at once: {len(rows)} -> {len(got)} views"
                    rows = keep[got]
                    # The search after it found no further view on any evidence mesh (and cost 1-8 s there).
                    lns = False
        if lns:
            sets[1] = (ck, int(math.ceil(lg * len(chk))), sets[1][2])
            rows, dropped, nw = _lns(rows, P, D, sets, camera, params, self.budget,
                                     radius=params.lns_radius_wide if wide and params.lns_wide else None,
                                     passes=params.lns_passes_wide if wide and params.lns_wide else 1)
            if nw:
                how += f"; neighbourhood search: {nw} windows re-solved exactly, -{dropped} views"
        return rows, how, lpc


def _exact(samples, camera, scene, params, max_incidence_deg, seed, P, D, S, C, greedy_all, target, coverable, surface, samples_tree,
           admit, raws=(), lattice_at=None, smooth=False, budget=UNBOUNDED):
    """Exact selection over the pool on the planning samples, then a check on fresh dense samples.

    The ILP (weights: sample areas) is bounded by the greedy count. Then uniform check samples
    ``check_density`` x denser than the planning samples are drawn: where footprints end between
    planning samples (rims, narrow faces, sharp edges, holes between circles) they find what the
    planning samples cannot. While the check is below ``target_coverage + check_margin``, the
    candidate covering the most missed check samples is added; views made redundant are dropped.
    Every greedy start and the ILP selection can be checked and completed so; the smallest
    completed plan wins (an exact plan is tight on the planning samples and can need more). Check samples
    no candidate sees get candidates of their own. On parts beyond the exact solve's limits, the CVT
    lattices as they are (``raws``: (cells, pool rows); more sizes from ``lattice_at(cells)``) are
    starts too, held to the check at ``check_z`` standard errors (:func:`_as_is`). Returns
    (rows, how, (lp_bound, lp_bound_checked), P, D, S, C): the pool as extended. ``smooth``: the
    target is a smooth closed surface (``plan_cover``'s ``closed``), whose LPs are highly fractional.
    ``budget``: the plan's time bound; the exact solves, probes, completions of further starts and the search
    stop when it is spent (:mod:`imgpipe.plan.budget`), keeping the best plan so far.
    """
    # Every lattice's greedy completion starts: the smallest on the planning samples need not stay
    # the smallest after the dense check.
    greedy_all = sorted((np.asarray(r, np.int64) for r in greedy_all), key=len)
    x = _Exact(samples, camera, scene, params, max_incidence_deg, seed, P, D, S, C, target, coverable, surface, samples_tree,
               admit, lattice_at, smooth, budget)
    starts, lpb, pooled_frac = x.first_starts(greedy_all)
    # The dense check's completion holds the verified coverage to the target: skipped only once the whole bound is spent.
    if params.check_density <= 0 or budget.stop("exact selection", "the dense check's completion", 1.0):
        rows, how = min(starts, key=lambda t: len(t[0]))
        return rows, how, (lpb, float("nan")), x.P, x.D, x.S, x.C
    rows, how, chk, ck, goal0 = x.check(starts, raws)
    rows, how, lpc = x.whole_and_search(rows, how, starts, chk, ck, goal0, lpb, pooled_frac)
    return rows, how, (lpb, lpc), x.P, x.D, x.S, x.C


AS_IS = "lattice as it is"


#: A probe below every passing lattice size goes at most this fraction lower (see _below).
LATTICE_STEP_DOWN = 0.05


def _stat_goal(t: float, z: float, n_a: int, n_b: int) -> float:
    """``t`` plus ``z`` standard errors of the difference between two independent coverage estimates
    of the same views, on ``n_a`` and ``n_b`` uniform samples (coverage near ``t``)."""
    return t + z * math.sqrt(t * (1 - t) * (1 / n_a + 1 / n_b))


def _below(sizes: list[int], misses: list[int], allowed: int) -> int | None:
    """A lattice size below the smallest of ``sizes`` (ascending, all passing) expected to miss about
    ``allowed`` check samples: log-linear in the size (a lattice's holes shrink about geometrically as
    cells are added) through the smallest size and the largest that misses fewer (the widest base:
    one lattice's misses scatter by ~10 % about the trend), at most ``LATTICE_STEP_DOWN`` of the
    smallest size lower; None when the sizes say nothing (no larger size that misses fewer) or
    when the size would be at most one below the smallest (a lattice's cost for one view)."""
    k1, m1 = sizes[0], misses[0]
    fewer = [(k, m) for k, m in zip(sizes[1:], misses[1:]) if 0 < m < m1]
    if not fewer or not m1 < allowed:
        return None
    k2, m2 = fewer[-1]
    k = math.ceil(k1 - (math.log(allowed) - math.log(m1)) / (math.log(m1) - math.log(m2)) * (k2 - k1))
    if k >= k1 - 1:
        return None  # a lattice for at most one view fewer
    return int(max(k, math.ceil((1 - LATTICE_STEP_DOWN) * k1)))


def _as_is(raws, probe, check_hits, plan_hits, n_chk: int, n_fresh: int, need_n: int, params: CoverParams):
    """The smallest CVT lattice that, as it is, passes the check at the statistical goal: [(rows, how)] or [].

    The goal is ``target_coverage + check_z * sqrt(t (1 - t) (1 / n_chk + 1 / n_fresh))``: the check's
    and the verification's coverage estimates of the same views differ by about that standard error
    (3e6 mm^2 sphere, 116k check samples, z = 2: +0.06 %). Only lattices on parts beyond the exact
    solve's limits come here: with no view chosen against the check samples, their coverage is an
    unbiased estimate, so the completion's wider ``check_margin`` (for overfitting) does not apply.
    A lattice must also cover ``need_n`` planning samples (``plan_hits(rows)``; ``check_hits(rows)``:
    check samples covered). Between the largest failing and the smallest passing size,
    ``params.lattice_probes`` more sizes are tried (``probe(cells)``: that lattice's pool rows), each
    where the two check coverages interpolate to the goal.
    """
    g = _stat_goal(params.target_coverage, params.check_z, n_chk, n_fresh)
    goal = int(math.ceil(g * n_chk))
    planned = [(k, r, plan_hits(r) >= need_n) for k, r in raws]
    if not any(ok for _, _, ok in planned):
        return []  # (the sphere at 4,000 points: coarse lattices; their check coverage is not needed)
    tried = {k: (check_hits(r), ok, r) for k, r, ok in planned}

    def passing():
        return [k for k in sorted(tried) if tried[k][0] >= goal and tried[k][1]]

    for _ in range(params.lattice_probes if probe is not None else 0):
        ok = passing()
        if not ok:
            break
        below = [k for k in sorted(tried) if k < ok[0]]
        if below:
            if ok[0] - below[-1] <= 1:
                break
            lo, hi = below[-1], ok[0]
            c_lo, c_hi = tried[lo][0], tried[hi][0]
            k = min(max(lo + int(math.ceil((goal - c_lo) / max(c_hi - c_lo, 1) * (hi - lo))), lo + 1), hi - 1)
        else:
            k = _below(sorted(tried), [n_chk - tried[k][0] for k in sorted(tried)], n_chk - goal)
            if k is None:
                break
        r = probe(k)
        tried[k] = (check_hits(r), plan_hits(r) >= need_n, r)
    ok = passing()
    if not ok:
        return []
    k = ok[0]
    return [(tried[k][2], f"{AS_IS}: {k} cells, check {100 * tried[k][0] / n_chk:.2f} % >= {100 * g:.2f} % "
             f"(sizes tried: {', '.join(map(str, sorted(tried)))})")]


def _edge_band(mesh, samples: Samples, params: CoverParams, seed: int, surface, density: float) -> Samples | None:
    """Uniform samples ``density`` x denser than the planning samples, within one planning
    sample spacing of a sharp edge (dihedral angle above ``edge_angle_deg``) or a rim of an open
    surface: where footprints end and sparse samples leave gaps. None when the mesh has no such edge."""
    ang = np.asarray(mesh.face_adjacency_angles)
    e = np.asarray(mesh.face_adjacency_edges)[ang > math.radians(params.edge_angle_deg)]
    rims = np.asarray(mesh.edges_sorted)[trimesh.grouping.group_rows(np.asarray(mesh.edges_sorted), require_count=1)]
    e = np.vstack([e.reshape(-1, 2), rims.reshape(-1, 2)])
    if len(e) == 0 or density <= 0:
        return None
    V = np.asarray(mesh.vertices)
    a, b = V[e[:, 0]], V[e[:, 1]]
    step = 0.5 * samples.spacing_mm
    k = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64))
    t = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
    pts = a.repeat(k, axis=0) + t[:, None] * (b - a).repeat(k, axis=0)
    faces = None if surface is None else np.flatnonzero(surface)
    n = int(density * (len(samples) if surface is None else int(surface[samples.faces].sum())))
    u = uniform_samples(mesh, n, seed=seed + 2 * CHECK_SEED, faces=faces)
    d, _ = cKDTree(pts).query(u.points, distance_upper_bound=samples.spacing_mm)
    return u.subset(np.isfinite(d))
