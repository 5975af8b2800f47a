"""``--method cover``: lattice views plus candidate views per surface patch, then set cover.

1. Patches: smooth regions of the sample graph (neighbours closer than
   twice the sample spacing whose normals differ by < 20 deg), i.e. region
   growing that stops at sharp edges.
2. Lattice: on flat patches, the smallest staggered circle lattice seen
   square-on (:func:`planar_lattice_views`); elsewhere a centroidal Voronoi
   tessellation of the samples (features [position, R * normal]; Lloyd with
   soft cell edges, :mod:`covering`; on smooth closed parts from a start refined coarse to fine)
   with minimax pushes, one view per cell (:func:`lattice_views`), for a few sizes around the area bound.
3. Candidates: seeds spread evenly at ``seed_spacing`` x the footprint radius;
   each seed gets a view along its neighbourhood's mean normal. Seeds where
   the normal varies (edges, rims, concave corners) and samples no candidate
   covers also get views tilted by ``tilts_deg`` at ``n_azimuth`` azimuths;
   clumps the lattice misses get views aimed at them.
4. Selection: greedy set cover (largest number of newly covered samples
   first, ties by candidate index) completes the lattice to the target
   coverage, then views are dropped while the target holds; a check on
   4x denser samples completes each start; on plans of up to 200 views
   HiGHS then re-solves the whole plan over the planning, check and
   edge-band samples at once (else a neighbourhood search). On larger
   parts a CVT lattice as it is, not fitted to the check samples, also
   competes, judged by the check's statistical error (:func:`_as_is`). With a robot
   cell only reachable candidates are used. With a view budget, coverage
   is maximised instead (swap local search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from imgpipe.plan.coverage import Scene, coverage_matrix
from imgpipe.plan.covering import NearestCentre, lloyd_hard, lloyd_soft, refined_start, workers_for
from imgpipe.plan.optics import CameraModel
from imgpipe.plan.reach import ReachConfig, camera_frames, check_reach, part_pose_matrix
from imgpipe.robot.kinematics import as_matrix, ik
from imgpipe.plan.sample import Samples, greedy_independent
from imgpipe.plan.select import lp_bound, lp_groups, select_ilp, select_window
from imgpipe.plan.verify import fresh_count, uniform_samples
from imgpipe.plan.thesis import plan_thesis
from imgpipe.plan.views import ViewSet

__all__ = ["CoverParams", "ViewSet", "patches", "candidates", "greedy_cover", "plan_cover"]


@dataclass(frozen=True)
class CoverParams:
    #: Seed spacing over the usable footprint radius.
    seed_spacing: float = 0.5
    #: Tilts (deg) of extra candidates at edges and uncovered samples.
    tilts_deg: tuple[float, ...] = (20.0, 40.0)
    n_azimuth: int = 8
    #: A seed is an "edge" seed when some neighbour's normal differs by more than this.
    edge_angle_deg: float = 25.0
    #: Normals differing by less than this stay in one patch.
    patch_angle_deg: float = 20.0
    #: Rounds of extra candidates aimed at still uncoverable samples.
    repair_rounds: int = 2
    #: Stop adding views once this fraction of the inspectable samples is covered.
    target_coverage: float = 0.995
    #: Lattice sizes tried, as multiples of the area lower bound (the best is kept; while the
    #: last one still improves, the next step is tried too, up to 4 sizes). 1.37 was the third
    #: size before the soft-edged lattices; it gave no evidence mesh fewer views since.
    lattice_factors: tuple[float, ...] = (1.25, 1.31)
    #: On parts beyond the exact solve's limits whose samples are too coarse for the soft rounds
    #: (fewer than SOFT_MIN_PTS per cell of the smallest lattice), only this many of the largest
    #: ``lattice_factors`` (None: all). The cells are then hard-edged and irregular, and the denser
    #: lattice's completion was the smaller on 13 of 14 3e6 mm^2 spheres at 4,000-12,000 points (by
    #: 0.3-2.3 %), while each lattice costs a third of such a plan. (Within the limits the exact solve
    #: gains from every lattice's views: small spheres at ~9 samples per footprint got -3 to +3 views.)
    coarse_lattices: int | None = 1
    #: On mostly flat parts (>= 90 % of the samples in flat patches) within the exact solve's limits,
    #: the soft- and hard-edged CVT lattices of this many ``lattice_factors`` join the candidate pool
    #: as they are (0: none, as before). Measured, plan seeds 0-2: L-bracket 69/67/68 -> 68/67/67
    #: views, 6 mm disc 42/41/41 -> 41/40/41, 2 mm disc 41/40/41 -> 40/40/40, at most 1.09 x their
    #: (lower) lp_bound and >= 99.58 % of the true area; planning 1.5-2x slower (2 mm disc 4 -> 8.5 s).
    flat_cvt_pool: int = 1
    lloyd_iters: int = 16
    #: A view budget: maximise coverage with at most this many views instead.
    max_views: int | None = None
    #: ``ilp``: exact selection over the candidate pool (HiGHS), bounded by greedy; ``greedy``: greedy only.
    selection: str = "ilp"
    #: Skip branch and bound when the LP optimum has more fractional candidates than this (see select_ilp).
    ilp_max_fractional: int = 120
    #: The exact solve aims this much above ``target_coverage`` on the planning samples (fewer
    #: views to add for the dense check afterwards).
    ilp_margin: float = 0.0
    #: Branch-and-bound nodes of the exact solve (a deterministic budget); the best solution found is kept.
    node_limit: int = 200
    #: Wall-clock safety limit of the exact solve, s; when it binds, results may vary between runs.
    time_limit_s: float = 30.0
    #: Above this many coverable planning samples the exact solve is skipped (HiGHS does not finish
    #: the sphere's 29k samples x 5k candidates in a useful time, and its presolve overruns the limit).
    ilp_max_samples: int = 8000
    #: ... or when greedy needs more views than this (large parts: the lattice is close to optimal there,
    #: and the LP alone takes seconds).
    ilp_max_views: int = 200
    #: Solve the LP relaxation for ``lp_bound`` even where the exact solve is skipped (slow on large parts).
    lp_bound: bool = False
    #: A check during planning: uniform samples this many times denser than the planning samples;
    #: views are added for what they find uncovered (0: no check).
    check_density: float = 4.0
    #: A check passes at ``target_coverage + check_margin`` (a plan completed against it: fitted to it).
    check_margin: float = 0.003
    #: A lattice left as it is (no view chosen against the check samples) is not fitted to them, so
    #: their coverage estimates its area coverage without bias: on parts beyond the exact solve's
    #: limits it passes at ``target_coverage`` plus this many standard errors of the difference
    #: between the check's estimate and the verification's (0: never as it is).
    check_z: float = 2.0
    #: ... and lattices of sizes between the largest failing and the smallest passing one are tried,
    #: this many, each at the size the two bracketing check coverages interpolate to.
    lattice_probes: int = 3
    #: Every lattice is also completed to these targets (on the planning samples); the dense check
    #: then picks the smallest plan that passes.
    extra_targets: tuple[float, ...] = ()
    #: Neighbourhood search after selection: at most this many windows re-solved exactly (0: none).
    lns_windows: int = 200
    #: Window radius, x the usable footprint radius R (views aimed within it are freed).
    lns_radius: float = 2.0
    #: The search keeps the dense check samples at ``target_coverage`` + this (or as covered as
    #: they are, if less): choosing views against one sample set overfits it, so the margin is
    #: wider than ``check_margin``.
    lns_margin: float = 0.003
    #: ... also on plans of more than ``ilp_max_views`` views (the sphere of 3e6 mm^2: 145 windows,
    #: -13 views, 4x its planning time; off by default for the planning-time target).
    lns_large: bool = False
    #: Before the search, on plans within the exact solve's limits: the whole plan re-solved by HiGHS
    #: over the planning, check and edge-band samples at once (see ``band``; bounded by the plan so
    #: far; the same node budget).
    exact_sets: bool = True
    #: ... skipped (the LP bound kept) when that LP's optimum has more fractional candidates than this:
    #: a 3e5 mm^2 sphere has 408 and HiGHS found nothing in 30 s; the 6 mm disc, 152, solves in ~5 s.
    exact_max_fractional: int = 250
    #: ... or more than this many per view of that LP's optimum: a 1e5 mm^2 sphere has 147 for
    #: 16.0 views, its LP over all three sets took 5.3 s and HiGHS then found no plan; the
    #: evidence meshes, whose solves all find smaller plans, have at most 3.7 (6 mm disc: 137 for 37.5).
    exact_max_fractional_per_view: float = 6.0
    #: The edge band in the whole-plan solve and the search: ``pooled`` (with the planning samples,
    #: each weighted by its area, at the target: the covering problem of ``lp_bound``) or ``own``
    #: (a constraint of its own at ``target_coverage + lns_margin``; stricter: the vane's LP alone
    #: is then 35.9 > 1.10 x its ``lp_bound`` of 32.5).
    band: str = "pooled"
    #: The density of the dense check and the edge band (x the planning samples) on parts within the
    #: exact solve's limits (``ilp_max_samples``, ``ilp_max_views``), where the exact solve fits the
    #: plan tightly to its sample sets (with the band pooled and a 4x check, the 6 mm disc overfit
    #: its check set: fresh sets below 99.5 %; see docs/concepts/planning-evidence.md); larger parts keep ``check_density``.
    exact_check_density: float = 8.0
    #: ... and at least this many check samples per usable footprint area, however sparse the planning samples.
    check_per_footprint: float = 125.0
    #: ... this many within the exact solve's limits, where the exact solve and the search fit the
    #: plan to the check: at 125 per footprint, spheres of 4e5 and 6e5 mm^2 at ~9 planning samples
    #: per footprint got plans whose true coverage was 99.49-99.52 %; at 250, 99.63-99.71 % (+-1 view).
    #: Plans at 100 or 200 mm^2 per sample have several times more anyway (8x the planning samples).
    exact_check_per_footprint: float = 250.0
    #: ... and at least this many however small the part: on a 40 x 12 mm vane at 100 mm^2 per
    #: sample the 8x check had 112 samples, which the exact solve covered in full while 1-2 % of the
    #: area stayed uncovered (small vanes and discs, twelve plans: true coverage 98.1-99.9 %, ten
    #: below 99.5 %; with 8,000: 99.7-100 %, +0-3 views). Of the evidence meshes only the twisted
    #: plate had fewer (7,888).
    check_min_samples: int = 8000
    #: HiGHS's strong-branching reliability in the whole-plan solve (``select_window(min_reliable=)``;
    #: None: HiGHS's default, 8).
    exact_min_reliable: int | None = 0


#: Minimax pushes of the lattice: target radius (x R), iterations, step.
PUSH_R, PUSH_IT, PUSH_A = 0.92, 10, 0.5
#: Soft-edged Lloyd rounds after the hard ones (:func:`covering.lloyd_soft`): rounds, ramp width (x the
#: sample spacing), over-relaxation; only with at least SOFT_MIN_PTS samples per cell (fewer do not
#: resolve a cell's edge, and the soft rounds then only cost time).
SOFT_IT, SOFT_W, SOFT_RELAX, SOFT_MIN_PTS = 30, 2.0, 1.8, 30
#: Lattices of at least this many cells (with soft rounds) start from :func:`covering.refined_start`
#: instead of a dart-throwing spread.
REFINE_MIN_CELLS = 100
#: Edge offsets (x R) tried for flat-patch lattices.
EDGE_OFFSETS = np.arange(0.3, 0.71, 0.05)
#: Lloyd uses at most this many samples per cell (subsampling further hurt view counts).
LLOYD_PTS = 1000


class _Admit:
    """Which candidate views may be used: the scene allows the camera there (not below the table,
    not in a fixture) and, with a robot cell (``reach``), the UR5e reaches the view at some roll
    without collision (:func:`reach.check_reach`, the same check the plan's views get afterwards).
    Dropping unreachable candidates before selection keeps the chosen set complete: trimming
    redundancy away (ILP, neighbourhood search) cannot leave a hole that only an unreachable view
    covered. Counts what it refuses."""

    def __init__(self, scene: Scene, reach: ReachConfig | None, part_points_mm: np.ndarray):
        self.scene, self.reach, self.part_points = scene, reach, part_points_mm
        self.rejected = 0  # by the scene (table, fixtures)
        self.unreachable = 0  # by the robot cell

    def mask(self, p: np.ndarray, d: np.ndarray) -> np.ndarray:
        ok = np.array([r is None for r in self.scene.view_rejections(p)], bool)
        self.rejected += int((~ok).sum())
        if self.reach is not None and ok.any():
            # A camera centre below the table plus the camera capsule's radius collides at every
            # roll and IK branch (the TCP is the camera): no IK needed for those.
            cfg = self.reach
            T = part_pose_matrix(cfg.part_position_mm, cfg.part_rotvec_rad)
            zb = (np.asarray(p, float) / 1000.0) @ T[2, :3] + T[2, 3]
            low = ok & (zb < cfg.table_z_m + cfg.camera_radius_m)
            ok &= ~low
            self.unreachable += int(low.sum())
            tool = as_matrix(np.asarray(cfg.tool, float))
            if np.allclose(tool[:3, 2], (0.0, 0.0, 1.0)) and np.allclose(tool[:2, 3], 0.0):
                # With the camera on tool0's axis the flange position and axis do not depend on the roll,
                # nor does the existence of an IK solution (joint limits aside): one solve at roll 0
                # rules out what is out of reach at every roll (check_reach would try 12 rolls, twice).
                free = np.array([[-1e9, 1e9]] * 6)
                q0 = np.asarray(cfg.q_home, float)
                for i in np.flatnonzero(ok):
                    Tbc = T @ camera_frames(p[i : i + 1], d[i : i + 1], np.zeros(1))[0]
                    if not len(ik(Tbc, tool=tool, q_near=q0, limits=free)):
                        ok[i] = False
                        self.unreachable += 1
            k = np.flatnonzero(ok)
            # Rolls every 90 deg instead of every 30: a candidate refused here that a finer roll would
            # rescue is only a candidate lost (what is admitted is reachable), and the refused ones,
            # most of them, cost 3x less.
            rolls = tuple(r for r in cfg.rolls_rad if abs(math.remainder(r, math.pi / 2)) < 1e-9)
            coarse = replace(cfg, rolls_rad=rolls or cfg.rolls_rad)
            rr = check_reach(p[k], d[k], coarse, part_points_mm=self.part_points)
            bad = k[~np.array([r.reachable for r in rr], bool)]
            ok[bad] = False
            self.unreachable += len(bad)
        return ok

    def __call__(self, p, d, s):
        ok = self.mask(p, d)
        return p[ok], d[ok], s[ok]


def patches(samples: Samples, *, angle_deg: float = 20.0, tree: cKDTree | None = None) -> np.ndarray:
    """Patch label per sample: smooth regions bounded by sharp edges (deterministic).

    ``tree``: a cKDTree over ``samples.points`` to reuse."""
    pairs = (tree or cKDTree(samples.points)).query_pairs(2.0 * samples.spacing_mm, output_type="ndarray")
    if len(pairs):
        dot = np.einsum("ij,ij->i", samples.normals[pairs[:, 0]], samples.normals[pairs[:, 1]])
        pairs = pairs[dot > math.cos(math.radians(angle_deg))]
    n = len(samples)
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else sp.coo_matrix((n, n))
    _, lab = connected_components(g, directed=False)
    # Renumber by size (largest first), ties by first sample: stable across runs.
    sizes = np.bincount(lab)
    first = np.full(len(sizes), n)
    np.minimum.at(first, lab, np.arange(n))
    order = np.lexsort((first, -sizes))
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[lab]


def _perp_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to each row of d (deterministic)."""
    ref = np.where(np.abs(d[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    u = np.cross(d, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)
    return u, w


def _tilted(points: np.ndarray, normals: np.ndarray, tilts_deg, n_az: int, standoff: float):
    """Views aimed at each point at depth ``standoff``, axis tilted away from -normal."""
    u, w = _perp_basis(normals)
    pos, dirs, src = [], [], []
    for t in tilts_deg:
        ct, st = math.cos(math.radians(t)), math.sin(math.radians(t))
        for k in range(n_az):
            a = 2 * math.pi * k / n_az
            back = ct * normals + st * (math.cos(a) * u + math.sin(a) * w)  # from the surface toward the camera
            pos.append(points + standoff * back)
            dirs.append(-back)
            src.append(np.arange(len(points)))
    return np.vstack(pos), np.vstack(dirs), np.concatenate(src)


def candidates(samples: Samples, camera: CameraModel, params: CoverParams, *, seed: int, tree: cKDTree):
    """Seed-based candidate views: (positions, directions, seed sample index, is-edge flag per seed)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(samples))
    R = camera.usable_radius_mm
    seeds = order[greedy_independent(samples.points[order], params.seed_spacing * R, samples.normals[order])]
    seeds.sort()
    # Mean normal of each seed's neighbourhood (same side only: thin parts have two).
    st = cKDTree(samples.points[seeds])
    pairs = st.sparse_distance_matrix(tree, R, output_type="ndarray")
    si, nj = pairs["i"], pairs["j"]
    dots = np.einsum("ij,ij->i", samples.normals[nj], samples.normals[seeds][si])
    same = dots > 0.5
    v = np.stack([np.bincount(si[same], samples.normals[nj[same], j], minlength=len(seeds)) for j in range(3)], axis=1)
    nbar = v / np.linalg.norm(v, axis=1, keepdims=True)
    cos_edge = math.cos(math.radians(params.edge_angle_deg))
    edge = np.zeros(len(seeds), bool)
    edge[si[same & (dots < cos_edge)]] = True
    pos = samples.points[seeds] + camera.focus_mm * nbar
    dirs = -nbar
    src = seeds.copy()
    if edge.any():
        e = seeds[edge]
        # Own normal as well as the mean: at an edge they differ.
        own = samples.normals[e]
        tp, td, ts = _tilted(samples.points[e], own, params.tilts_deg, params.n_azimuth, camera.focus_mm)
        pos = np.vstack([pos, samples.points[e] + camera.focus_mm * own, tp])
        dirs = np.vstack([dirs, -own, td])
        src = np.concatenate([src, e, e[ts]])
    return pos, dirs, src


def greedy_cover(cov: sp.csr_matrix, target: np.ndarray, need: int | None = None, max_views: int | None = None) -> list[int]:
    """Greedy set cover of the ``target`` samples (bool mask), then redundant views dropped.

    ``need``: stop once this many target samples are covered (default: all coverable).
    Returns the chosen rows of ``cov`` in the order chosen.
    """
    c = cov[:, np.flatnonzero(target)].tocsr()
    c.sum_duplicates()
    # Only rows with a target sample can be chosen: argmax over them picks the same first maximum.
    live = np.flatnonzero(np.diff(c.indptr) > 0)
    c = c[live]
    ct = c.T.tocsr()
    tind, tptr = ct.indices, ct.indptr
    gain = np.diff(c.indptr).astype(np.int64)
    covered = np.zeros(c.shape[1], bool)
    n_covered = 0
    chosen: list[int] = []
    while True:
        if need is not None and n_covered >= need:
            break
        if max_views is not None and len(chosen) >= max_views:
            break
        if not len(gain):
            break
        j = int(np.argmax(gain))
        if gain[j] <= 0:
            break
        cols = c.indices[c.indptr[j] : c.indptr[j + 1]]
        new = cols[~covered[cols]]
        covered[new] = True
        n_covered += len(new)
        chosen.append(j)
        if len(new):
            # The rows covering the new samples lose one each (a row repeats once per new sample it covers).
            np.subtract.at(gain, np.concatenate([tind[tptr[s] : tptr[s + 1]] for s in new.tolist()]), 1)
    # Drop views whose samples all have another chosen view, smallest first.
    count = np.bincount(c[chosen].indices, minlength=c.shape[1]).astype(np.int64) if chosen else np.zeros(c.shape[1], np.int64)
    sizes = {j: c.indptr[j + 1] - c.indptr[j] for j in chosen}
    drop = set()
    for j in sorted(chosen, key=lambda j: (sizes[j], j)):
        cols = c.indices[c.indptr[j] : c.indptr[j + 1]]
        if (count[cols] >= 2).all():
            count[cols] -= 1
            drop.add(j)
    return [int(live[j]) for j in chosen if j not in drop]


def _farthest_per_cell(dist: np.ndarray, lab: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Occupied cells (ascending) and, per cell, its farthest point (ties: the last index)."""
    top = np.full(k, -np.inf)
    np.maximum.at(top, lab, dist)
    at_top = np.flatnonzero(dist == top[lab])
    far = np.full(k, -1)
    np.maximum.at(far, lab[at_top], at_top)
    cells = np.flatnonzero(far >= 0)
    return cells, far[cells]


def lattice_views(
    samples: Samples, camera: CameraModel, k: int, *, seed: int, iters: int, subset: np.ndarray, tree: cKDTree | None = None,
    soft: bool = True, closed: bool = False,
):
    """``k`` views from a centroidal Voronoi tessellation of the samples (Lloyd).

    Features are [position, R * normal] so that cells do not wrap around sharp
    edges or across thin walls; CVT cells are close to hexagons, the best
    shape for covering with circles. Hard-edged Lloyd rounds, then (with at
    least ``SOFT_MIN_PTS`` samples per cell) soft-edged ones
    (:func:`covering.lloyd_soft`), then minimax pushes. Returns positions, directions and the
    sample nearest to each cell centre. ``tree``: a cKDTree over all sample points to reuse.
    ``closed``: the subset is a smooth closed surface of genus 0; then a lattice of at least
    ``REFINE_MIN_CELLS`` cells (with soft rounds) starts from :func:`covering.refined_start`, whose
    cell counts hold there, and skips the soft rounds (they flip edges of such a lattice and covered
    no more). Elsewhere it did worse (plans, seed 0): a 1.2e6 mm^2 dome 115 views instead of 108, a
    twisted plate of 9.1e5 mm^2 259 instead of 239, a closed cylinder (sharp rims) 488 instead of 466;
    a capsule 545 instead of 564, the 3e6 mm^2 sphere 475 instead of 511. Where the refined start
    declines (its cells do not triangulate a closed surface: long thin parts) the dart start stays.
    """
    R = camera.usable_radius_mm
    rng = np.random.default_rng(seed)
    idx = np.flatnonzero(subset)
    if len(idx) > 100 * k:  # ~100 points per cell place a cell well; more only cost time
        idx = np.sort(rng.choice(idx, 100 * k, replace=False))
    X = np.hstack([samples.points[idx], R * samples.normals[idx]])
    order = rng.permutation(len(idx))[: max(8 * k, 1)]
    refined = closed and soft and len(idx) >= SOFT_MIN_PTS * k and k >= REFINE_MIN_CELLS
    cen = refined_start(X, k, rng) if refined else None
    refined = cen is not None
    if cen is None:
        # Start from an even spread: dart throwing over a sparse random subset (draws nothing more).
        area = subset.sum() * samples.area_per_sample_mm2
        r0 = 0.9 * math.sqrt(0.53 * area / k)
        init = order[greedy_independent(samples.points[idx][order], r0, samples.normals[idx][order])]
        if len(init) < k:
            init = np.concatenate([init, np.setdiff1d(order, init, assume_unique=False)[: k - len(init)]])
        cen = X[np.sort(init[:k])].copy()
    # Lloyd on a random subset (LLOYD_PTS per cell are plenty for the centroids).
    sub = X if len(X) <= LLOYD_PTS * k else X[np.sort(rng.choice(len(X), LLOYD_PTS * k, replace=False))]
    near_sub = NearestCentre(sub)
    # With few samples per cell Lloyd settles within a few rounds.
    lloyd_hard(sub, cen, iters if len(sub) >= 30 * k else max(4, iters // 3), near=near_sub)
    # Soft cell edges: hard-edged centroids of a few dozen samples jitter, and an irregular CVT leaves
    # holes (the 3e6 mm^2 sphere's 516-cell lattice: 99.14 -> 99.70 % of fresh samples covered).
    if soft and not refined and len(sub) >= SOFT_MIN_PTS * k:
        cen = lloyd_soft(sub, cen, iters=SOFT_IT, width=SOFT_W * samples.spacing_mm, relax=SOFT_RELAX)
    # Minimax pushes: a cell whose farthest sample lies beyond the target radius moves its
    # centre toward that sample, which evens out cell radii (covering needs max, not mean).
    near = near_sub if sub is X else NearestCentre(X)
    rt = PUSH_R * R
    for _ in range(PUSH_IT):
        dist, lab = near(cen)
        cells, far = _farthest_per_cell(dist, lab, k)
        step = PUSH_A * np.clip(1 - rt / np.maximum(dist[far], 1e-9), 0, None)
        cen[cells] += step[:, None] * (X[far] - cen[cells])
    _, lab = near(cen)
    live = np.bincount(lab, minlength=k) > 0
    nb = np.stack([np.bincount(lab, samples.normals[idx][:, j], minlength=k) for j in range(3)], axis=1)[live]
    nb /= np.linalg.norm(nb, axis=1, keepdims=True)
    c = cen[live, :3]
    # Axis through the (pushed) centre; along it, put the cell's mean depth at the standoff.
    remap = np.cumsum(live) - 1
    li = remap[lab]
    h = np.einsum("ij,ij->i", samples.points[idx] - c[li], nb[li])
    cnt = np.bincount(li, minlength=len(c))
    off = np.bincount(li, h, minlength=len(c)) / np.maximum(cnt, 1)
    if tree is not None and len(idx) == len(samples):  # idx is every sample: reuse the caller's tree
        src = tree.query(c)[1]
    else:
        src = idx[cKDTree(samples.points[idx]).query(c)[1]]
    return c + (camera.focus_mm + off)[:, None] * nb, -nb, src


def _min_rect_frame(p2: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Angle (rad) of the minimum-area bounding rectangle of 2-D points, and its lo/hi corners in that frame."""

    try:
        h = p2[ConvexHull(p2).vertices]
    except (QhullError, ValueError):
        h = p2
    e = np.roll(h, -1, axis=0) - h
    ang = np.arctan2(e[:, 1], e[:, 0])
    best = None
    for a in np.unique(np.round(np.mod(ang, np.pi / 2), 9)):
        c, s_ = math.cos(a), math.sin(a)
        q = h @ np.array([[c, -s_], [s_, c]])
        lo, hi = q.min(axis=0), q.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0]:
            best = (area, a, lo, hi)
    return best[1], best[2], best[3]


def _staggered(W: float, H: float, nr: int, nc: int, e: float, f: float) -> np.ndarray:
    """Centres of a staggered lattice over [0, W] x [0, H]: nr rows, nc per even row, edge offsets e (rows), f (columns)."""
    ys = np.array([H / 2]) if nr == 1 else e + np.arange(nr) * (H - 2 * e) / (nr - 1)
    xs = np.array([W / 2]) if nc == 1 else f + np.arange(nc) * (W - 2 * f) / (nc - 1)
    w = (W - 2 * f) / max(nc - 1, 1)
    out = []
    for i, y in enumerate(ys):
        if i % 2 and nc > 1:
            row = np.r_[f / 2, xs[:-1] + w / 2, W - f / 2]
        else:
            row = xs
        out.append(np.c_[row, np.full(len(row), y)])
    return np.vstack(out)


def planar_lattice_views(samples: Samples, camera: CameraModel, labels: np.ndarray, target: np.ndarray, goal: float, seed: int = 0):
    """Staggered circle lattices on flat patches (views perpendicular to them).

    On a plane seen square-on every sample sits at the standoff, so coverage is the
    2-D disc model: the smallest staggered lattice (rows x columns, edge offsets)
    that covers ``goal`` of the patch's samples is searched in order of size.
    Returns positions, directions, source samples and a mask of the samples on flat patches.
    """
    R = camera.usable_radius_mm
    pos, dirs, src = [], [], []
    flat = np.zeros(len(samples), bool)
    for p in np.unique(labels[target]):
        idx = np.flatnonzero((labels == p) & target)
        if len(idx) < 20:
            continue
        n = samples.normals[idx].mean(axis=0)
        n /= np.linalg.norm(n)
        if (samples.normals[idx] @ n).min() < math.cos(math.radians(1.0)):
            continue
        off = samples.points[idx] @ n
        if np.ptp(off) > 1e-3 * R:
            continue
        u, w = _perp_basis(n[None])
        u, w = u[0], w[0]
        c0 = samples.points[idx].mean(axis=0)
        p2 = np.c_[(samples.points[idx] - c0) @ u, (samples.points[idx] - c0) @ w]
        a, lo, hi = _min_rect_frame(p2)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        q = p2 @ rot - lo
        W, H = hi - lo
        if W < H:  # rows along the long side
            q, W, H, swap = q[:, ::-1], H, W, True
        else:
            swap = False
        rng = np.random.default_rng(seed)
        sub = q if len(q) <= 800 else q[np.sort(rng.choice(len(q), 800, replace=False))]
        cfgs = []
        for nr in range(max(1, math.ceil(H / (1.9 * R))), math.ceil(H / (1.2 * R)) + 2):
            for nc in range(max(1, math.ceil(W / (1.95 * R))), math.ceil(W / (1.3 * R)) + 2):
                cfgs.append((nr * nc + (nr // 2), nr, nc))
        found = None
        for _, nr, nc in sorted(cfgs):
            for e in EDGE_OFFSETS * R:
                for f in EDGE_OFFSETS * R:
                    C = _staggered(W, H, nr, nc, e, f)
                    d, _ = cKDTree(C).query(sub)
                    if (d <= R).mean() >= goal:
                        d, _ = cKDTree(C).query(q)
                        if (d <= R).mean() >= goal:
                            found = C
                            break
                if found is not None:
                    break
            if found is not None:
                break
        if found is None:
            continue
        C = found[:, ::-1] if swap else found
        C2 = (C + lo) @ rot.T
        P = c0 + C2[:, :1] * u + C2[:, 1:] * w + (off.mean() - c0 @ n) * n
        pos.append(P + camera.focus_mm * n)
        dirs.append(np.tile(-n, (len(P), 1)))
        _, near = cKDTree(samples.points[idx]).query(P)
        src.append(idx[near])
        flat[idx] = True
    if not pos:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), flat
    return np.vstack(pos), np.vstack(dirs), np.concatenate(src), flat


def _targeted(samples: Samples, camera: CameraModel, miss: np.ndarray, tree: cKDTree, params: CoverParams):
    """Candidates aimed at clumps of uncovered samples (their centroid and mean normal), plus tilts."""
    R = camera.usable_radius_mm
    sel = miss[greedy_independent(samples.points[miss], 0.3 * R, samples.normals[miss])]
    is_miss = np.zeros(len(samples), bool)
    is_miss[miss] = True
    # Each clump: the missed samples within 0.8 R of its seed whose normals are within ~45 deg.
    pairs = cKDTree(samples.points[sel]).sparse_distance_matrix(tree, 0.8 * R, output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    ok = is_miss[j] & (np.einsum("ij,ij->i", samples.normals[j], samples.normals[sel[i]]) > 0.7)
    i, j = i[ok], j[ok]
    cnt = np.bincount(i, minlength=len(sel))
    cen = np.stack([np.bincount(i, samples.points[j, c], minlength=len(sel)) for c in range(3)], axis=1) / cnt[:, None]
    v = np.stack([np.bincount(i, samples.normals[j, c], minlength=len(sel)) for c in range(3)], axis=1)
    nrm = v / np.linalg.norm(v, axis=1, keepdims=True)
    tp, td, ts = _tilted(cen, nrm, (0.0, params.tilts_deg[0]), params.n_azimuth // 2, camera.focus_mm)
    pos = np.vstack([cen + camera.focus_mm * nrm, tp])
    dirs = np.vstack([-nrm, td])
    return pos, dirs, np.concatenate([sel, sel[ts]])


def swap_improve(pool: sp.csr_matrix, rows: list[int], target: np.ndarray, max_iter: int = 200) -> list[int]:
    """Local search for a fixed view count: swap the view with the fewest unique samples
    for the candidate that adds the most, while that covers more (max-coverage)."""
    c = pool[:, np.flatnonzero(target)].tocsr()
    sel = list(rows)
    count = np.asarray(c[sel].sum(axis=0)).ravel().astype(np.int64) if sel else np.zeros(c.shape[1], np.int64)
    for _ in range(max_iter):
        if not sel:
            break
        uniq = np.array([int((count[c.indices[c.indptr[j] : c.indptr[j + 1]]] == 1).sum()) for j in sel])
        swapped = False
        for w in np.argsort(uniq, kind="stable"):
            j_out = sel[w]
            cols = c.indices[c.indptr[j_out] : c.indptr[j_out + 1]]
            count[cols] -= 1
            gain = c @ (count == 0).astype(np.int64)
            gain[sel] = -1
            j_in = int(np.argmax(gain))
            if gain[j_in] > uniq[w]:
                sel[w] = j_in
                count[c.indices[c.indptr[j_in] : c.indptr[j_in + 1]]] += 1
                swapped = True
                break
            count[cols] += 1
        if not swapped:
            break
    return sel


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
    full, fcov = plan_cover(samples, camera, scene, seed=seed, params=replace(params, max_views=None),
                            max_incidence_deg=pb.max_incidence_deg, tree=tree, labels=lab, surface=pb.surface, reach=pb.reach)
    lp, ld, ls = allowed(*lattice_views(samples, camera, n, seed=seed, iters=params.lloyd_iters, subset=target, tree=tree))
    # One more start: the thesis's K-means clustering with k = n (swaps can only improve on it).
    kv, _ = plan_thesis(samples, camera, scene, seed=seed, k=n)
    if pb.reach is not None:
        ok = pb.admit.mask(kv.positions, kv.directions)
        kv = ViewSet(kv.positions[ok], kv.directions[ok], kv.patch[ok])
    _, kn = tree.query(kv.positions + camera.focus_mm * kv.directions)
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
        picks = [prefix, list(range(nf, nf + nl)), list(range(nf + nl, nf + nl + nk)), greedy_cover(C, coverable, max_views=n)]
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
        rows = swap_improve(C, extend(rows), coverable)
        hit = np.asarray(C[rows].sum(axis=0)).ravel() > 0 if rows else np.zeros(C.shape[1], bool)
        scored.append((int((hit & target).sum()), -len(rows), rows))
    rows = np.asarray(max(scored, key=lambda t: (t[0], t[1]))[2], dtype=np.int64)
    views = ViewSet(P[rows], D[rows], L[rows], n_candidates=C.shape[0], n_rejected=pb.admit.rejected,
                    n_unreachable=pb.admit.unreachable, seen=pb.coverable | ~target,
                    pool_positions=P, pool_directions=D)
    return views, C[rows]


def _prune(cov: sp.csr_matrix, rows: list[int], target: np.ndarray, need: int) -> list[int]:
    """Drop chosen rows, smallest first, while coverage of ``target`` stays >= need."""
    c = cov[rows][:, np.flatnonzero(target)].tocsr()
    count = np.asarray(c.sum(axis=0)).ravel().astype(np.int64)
    covered = int((count > 0).sum())
    sizes = np.diff(c.indptr)
    # Counts only fall as rows are dropped, so a row's loss only grows: rows that would lose
    # more than the initial slack can never be dropped, and need no visit.
    lost0 = np.bincount(np.repeat(np.arange(len(rows)), sizes), count[c.indices] == 1, minlength=len(rows))
    slack = covered - need
    drop = set()
    for i in np.lexsort((np.arange(len(rows)), sizes)):
        if lost0[i] > slack:
            continue
        cols = c.indices[c.indptr[i] : c.indptr[i + 1]]
        lost = int((count[cols] == 1).sum())
        if covered - lost >= need:
            count[cols] -= 1
            covered -= lost
            drop.add(i)
    return [r for i, r in enumerate(rows) if i not in drop]


#: Seed offset of the check sets drawn during planning (the final check in verify.py uses another).
CHECK_SEED = 104729


def _exact(samples, camera, scene, params, max_incidence_deg, seed, P, D, S, C, greedy_all, target, coverable, surface, samples_tree,
           admit, raws=(), lattice_at=None, smooth=False):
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
    """
    a = samples.area_per_sample_mm2
    cols = np.flatnonzero(coverable)
    # Every lattice's greedy completion starts: the smallest on the planning samples need not stay
    # the smallest after the dense check.
    greedy_all = sorted((np.asarray(r, np.int64) for r in greedy_all), key=len)
    greedy_rows = greedy_all[0]
    need = min(params.target_coverage * float(target.sum()), float(len(cols))) * a - 1e-6
    starts = [(r, "greedy") for r in greedy_all]
    within = len(cols) <= params.ilp_max_samples and len(greedy_rows) <= params.ilp_max_views
    exact_ok = params.selection == "ilp" and params.time_limit_s > 0
    dens = params.exact_check_density if exact_ok and within and params.check_density > 0 else params.check_density
    lpb = float("nan")
    pooled_frac = -1  # the pooled LP's fractional candidates; -1: not solved
    bands: list = []
    # Interior point on smooth closed parts, whatever their size: a 400 mm x 120 mm capsule's pooled
    # LP (1,891 merged samples) took 3.6 s by dual simplex and 1.0 s by interior point.
    lp_simplex = False if smooth else None

    def edge_band():
        """The inspectable edge-band samples (None: no sharp edge or rim), drawn once."""
        if not bands:
            b = _edge_band(scene.mesh, samples, params, seed, surface, dens)
            bands.append(b.subset(scene.inspectable(b.points)) if b is not None and len(b) else None)
        return bands[0]
    if params.selection == "ilp" and (len(cols) > params.ilp_max_samples or len(greedy_rows) > params.ilp_max_views):
        starts = [(r, f"greedy ({len(cols)} samples, {len(r)} views: above the exact solve's limits of "
                      f"{params.ilp_max_samples}, {params.ilp_max_views})") for r in greedy_all]
        if params.lp_bound:
            lpb = lp_bound(C[:, cols], np.full(len(cols), a), need, time_limit_s=params.time_limit_s, simplex=lp_simplex)
    elif params.selection == "ilp":
        Cm, wm, needm, upper = C[:, cols], np.full(len(cols), a), need, len(greedy_rows)
        band = edge_band()
        if band is not None:
            cb = coverage_matrix(band, P, D, camera, scene, max_incidence_deg=max_incidence_deg)
            ok = np.asarray(cb.sum(axis=0)).ravel() > 0
            # Dense samples where footprints end join the planning samples, each with its own (smaller) area.
            Cm = sp.hstack([Cm, cb[:, np.flatnonzero(ok)]]).tocsr()
            wm = np.r_[wm, np.full(int(ok.sum()), band.area_per_sample_mm2)]
            g = params.target_coverage + params.ilp_margin
            needm = min(g * float(target.sum()) * a + g * len(band) * band.area_per_sample_mm2, float(wm.sum())) - 1e-6
            upper = None
        if params.exact_sets:
            # The exact solve comes after the dense check, over all sample sets at once (below); here
            # only the pooled LP bound, for the report.
            sel = None
            lpb, pooled_frac = lp_bound(Cm, wm, needm, time_limit_s=params.time_limit_s, fractional=True, simplex=lp_simplex)
        else:
            sel = select_ilp(Cm, wm, needm, upper=upper, node_limit=params.node_limit,
                             max_fractional=params.ilp_max_fractional, time_limit_s=params.time_limit_s)
        if sel is not None:
            lpb = sel.lp_bound
            if sel.rows is None:
                starts = [(r, f"greedy (ilp {sel.status})") for r in greedy_all]
            else:
                starts.append((sel.rows, f"ilp ({sel.status})"))
    if params.check_density <= 0:
        rows, how = min(starts, key=lambda t: len(t[0]))
        return rows, how, (lpb, float("nan")), P, D, S, C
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
    ck = _RowCache(lambda r: coverage_matrix(chk, P[r], D[r], camera, scene, max_incidence_deg=max_incidence_deg, tree=chk_tree),
                   len(chk))
    if raws and not within and params.check_z > 0:
        def probe(k):
            nonlocal P, D, S, C
            p, d, s_ = lattice_at(k)
            rows = len(P) + np.arange(len(p))
            P, D, S = np.vstack([P, p]), np.vstack([D, d]), np.concatenate([S, s_])
            C = sp.vstack([C, coverage_matrix(samples, p, d, camera, scene, max_incidence_deg=max_incidence_deg, tree=samples_tree)]).tocsr()
            return rows

        starts += _as_is(raws, probe if lattice_at is not None else None, lambda r: int(ck.hit(r).sum()),
                         lambda r: int((np.asarray(C[r][:, cols].sum(axis=0)).ravel() > 0).sum()),
                         len(chk), fresh_count(n_plan), int(math.ceil(need / a)), params)
    # Smallest first (the exact plan first among equals): completion only adds views (pruning after
    # it rarely drops one), so a start no smaller than the best completed plan cannot win.
    starts.sort(key=lambda t: (len(t[0]), not t[1].startswith("ilp")))
    for rows, how in starts:
        if best is not None and len(rows) >= len(best[0]):
            break
        hit = ck.hit(rows)
        if hit.sum() < goal0 and not how.startswith(AS_IS):
            miss = np.flatnonzero(~hit)
            ms = chk.subset(miss)
            cm = coverage_matrix(ms, P, D, camera, scene, max_incidence_deg=max_incidence_deg)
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
                    P, D = np.vstack([P, tp]), np.vstack([D, td])
                    _, near = samples_tree.query(ms.points[u][ts[ok]])
                    S = np.concatenate([S, near])
                    C = sp.vstack([C, coverage_matrix(samples, tp, td, camera, scene, max_incidence_deg=max_incidence_deg, tree=samples_tree)]).tocsr()
                    cm = sp.vstack([cm, coverage_matrix(ms, tp, td, camera, scene, max_incidence_deg=max_incidence_deg)]).tocsr()
                    reach = np.asarray(cm.sum(axis=0)).ravel() > 0
            goal = min(goal0, int(hit.sum() + reach.sum()))
            add = greedy_cover(cm, reach, need=goal - int(hit.sum()))
            if add:
                rows = np.concatenate([rows, np.asarray(add, np.int64)])
                both = sp.hstack([C[rows][:, cols], ck.rows(rows)]).tocsr()
                keep = _prune2(both, len(cols), int(math.ceil(need / a)), goal)
                how += f" + {len(add)} for the dense check - {len(rows) - len(keep)} pruned"
                rows = rows[keep]
        if best is None or len(rows) < len(best[0]) or (len(rows) == len(best[0]) and how.startswith("ilp")):
            best = (rows, how)
    rows, how = best
    small = len(cols) <= params.ilp_max_samples and len(rows) <= params.ilp_max_views
    lg = params.target_coverage + params.lns_margin
    if params.band not in ("pooled", "own"):
        raise ValueError(f"CoverParams.band: {params.band!r}; expected 'pooled' or 'own'")
    # What a plan is held to: the covering problem (planning and edge-band samples pooled by
    # area, at the target: lp_bound's model) and the dense check samples at target + margin. Choosing
    # views against one finite sample set overfits it; the check's own constraint on independent
    # samples (8x on small parts, where the exact solve fits hardest) keeps the fresh verification
    # above the target. (``band="own"``: the band also on its own at target + margin, as before.)
    lns = params.lns_windows > 0 and exact_ok and (params.lns_large or len(rows) <= params.ilp_max_views)
    # Smooth parts (spheres) have LPs so fractional that HiGHS finds no integer plan in useful time;
    # the pooled LP's count tells before the larger LP over all three sets is solved.
    tractable = 0 <= pooled_frac <= min(params.exact_max_fractional, params.exact_max_fractional_per_view * lpb)
    solve_whole = exact_ok and small and params.exact_sets  # the whole-plan solve is wanted (if tractable)
    whole = (solve_whole and tractable) or (exact_ok and params.lp_bound)
    if solve_whole and pooled_frac >= 0 and not tractable:
        how += f"; whole-plan solve skipped: {pooled_frac} fractional views in the LP of {lpb:.1f}"
    if not (lns or whole):
        return rows, how, (lpb, float("nan")), P, D, S, C
    C1 = C[:, cols].tocsr()
    # (row source, need, weight per column): weights in units of the set's own sample area (1 per
    # sample; band samples pooled into another set weigh their area relative to that set's).
    sets = [(_Rows(lambda r: C1[r], C1.shape[1]), int(math.ceil(need / a)), np.ones(len(cols))), (ck, goal0, np.ones(len(chk)))]
    band = edge_band()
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
        lpc, x = lp_groups(M, grp, wts, np.array(needs, float), time_limit_s=params.time_limit_s,
                           simplex=True if tractable else lp_simplex)
        frac = -1 if x is None else int(((x > 1e-6) & (x < 1 - 1e-6)).sum())
        if solve_whole and tractable and 0 <= frac <= params.exact_max_fractional:
            # Restricted to the LP's support and the views of every start: the full pool made HiGHS
            # take 10-60 s on a disc; the LP's support holds the views an optimum is made of.
            keep = np.unique(np.concatenate([np.flatnonzero(x > 1e-6), rows] + [r for r, _ in starts]))
            got = select_window(M[keep], grp, wts, np.array(needs, float), upper=len(rows) - 1,
                                node_limit=params.node_limit, time_limit_s=params.time_limit_s,
                                min_reliable=params.exact_min_reliable)
            if got is not None and len(got) < len(rows):
                how += f"; exact over the planning, check and edge-band samples at once: {len(rows)} -> {len(got)} views"
                rows = keep[got]
                # The search after it found no further view on any evidence mesh (and cost 1-8 s there).
                lns = False
    if lns:
        sets[1] = (ck, int(math.ceil(lg * len(chk))), sets[1][2])
        rows, dropped, nw = _lns(rows, P, D, sets, camera, params)
        if nw:
            how += f"; neighbourhood search: {nw} windows re-solved exactly, -{dropped} views"
    return rows, how, (lpb, lpc), P, D, S, C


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


def _lns(rows, P, D, sets, camera, params):
    """Neighbourhood search with exact sub-problems: fix the views outside a window, re-solve the window.

    Windows are centred on an even spread of the plan's views (dart throwing over their aim points at
    ``lns_radius`` x R, in index order: deterministic); the free views are the plan's views aimed
    within that radius, the candidates every pool view aimed within it + R/2. The sub-problem
    (:func:`select_window`) covers what the fixed views leave uncovered so that every sample set
    in ``sets`` ((row source, need) pairs) keeps ``min(need, covered now)`` covered, with fewer
    views than the window holds. Returns (rows, views dropped, windows solved).
    """
    R = camera.usable_radius_mm
    rows = np.asarray(rows, np.int64)
    aim = P + camera.focus_mm * D
    cnt = [np.asarray(src.rows(rows).sum(axis=0)).ravel().astype(np.int64) for src, _, _ in sets]
    needs = [min(n, float(w[c > 0].sum())) for (_, n, w), c in zip(sets, cnt)]
    W = params.lns_radius * R
    centres = aim[rows][greedy_independent(aim[rows], W)]
    pool_tree = cKDTree(aim)
    dropped, solved = 0, 0
    for c in centres[: params.lns_windows]:
        free = rows[np.linalg.norm(aim[rows] - c, axis=1) <= W]
        if len(free) < 2:
            continue
        cand = np.union1d(np.asarray(sorted(pool_tree.query_ball_point(c, W + 0.5 * R)), np.int64), free)
        fixed, blocks, groups, wts, loc = [], [], [], [], []
        for g, ((src, _, w), cn) in enumerate(zip(sets, cnt)):
            fx = cn - np.asarray(src.rows(free).sum(axis=0)).ravel().astype(np.int64)
            open_ = np.flatnonzero(fx == 0)
            k = src.rows(cand)[:, open_].tocsc()
            live = np.flatnonzero(np.diff(k.indptr) > 0)
            fixed.append(fx)
            blocks.append(k[:, live])
            groups.append(np.full(len(live), g))
            wts.append(w[open_[live]])
            loc.append(needs[g] - float(w[fx > 0].sum()))
        sub = sp.hstack(blocks).tocsr()
        group = np.concatenate(groups)
        got = select_window(sub, group, np.concatenate(wts), np.array(loc, float), upper=len(free) - 1,
                            node_limit=params.node_limit, time_limit_s=params.time_limit_s, lp_first=True,
                            keep=np.searchsorted(cand, free))
        solved += 1
        if got is None or len(got) >= len(free):
            continue
        new = cand[got]
        rows = np.sort(np.r_[np.setdiff1d(rows, free), new])
        cnt = [fx + np.asarray(src.rows(new).sum(axis=0)).ravel().astype(np.int64) for (src, _, _), fx in zip(sets, fixed)]
        dropped += len(free) - len(new)
    return rows, dropped, solved


class _Cat:
    """Two row sources side by side (their columns concatenated): two sample sets pooled in one constraint."""

    def __init__(self, a, b):
        self.a, self.b, self.n = a, b, a.n + b.n

    def rows(self, rows: np.ndarray) -> sp.csr_matrix:
        return sp.hstack([self.a.rows(rows), self.b.rows(rows)]).tocsr()


class _Rows:
    """Rows of a matrix held in memory, with :class:`_RowCache`'s interface."""

    def __init__(self, fn, n: int):
        self.fn, self.n = fn, n

    def rows(self, rows: np.ndarray) -> sp.csr_matrix:
        return self.fn(np.asarray(rows, np.int64))


class _RowCache:
    """Coverage rows of pool views on one sample set, computed on first use (``fn(rows)`` -> csr)."""

    def __init__(self, fn, n: int):
        self.fn, self.n = fn, n
        # Per pool row: the part holding its coverage row (-1: not computed yet) and its index there.
        self.part = np.zeros(0, np.int64)
        self.at = np.zeros(0, np.int64)
        self.parts: list[sp.csr_matrix] = []

    def rows(self, rows: np.ndarray) -> sp.csr_matrix:
        rows = np.asarray(rows, np.int64)
        if not len(rows):
            return sp.csr_matrix((0, self.n), dtype=bool)
        if rows.max() >= len(self.part):
            grow = int(rows.max()) + 1 - len(self.part)
            self.part = np.r_[self.part, np.full(grow, -1, np.int64)]
            self.at = np.r_[self.at, np.zeros(grow, np.int64)]
        new = np.unique(rows[self.part[rows] < 0])
        if len(new):
            self.parts.append(self.fn(new).tocsr())
            self.part[new] = len(self.parts) - 1
            self.at[new] = np.arange(len(new))
        # Gather by part: one fancy index per part, then back to the order asked.
        part, at = self.part[rows], self.at[rows]
        out, pos = [], []
        for b in np.unique(part):
            k = np.flatnonzero(part == b)
            out.append(self.parts[b][at[k]])
            pos.append(k)
        if len(out) == 1:
            return out[0]
        m = sp.vstack(out).tocsr()
        inv = np.empty(len(rows), np.int64)
        inv[np.concatenate(pos)] = np.arange(len(rows))
        return m[inv]

    def hit(self, rows: np.ndarray) -> np.ndarray:
        m = self.rows(rows)
        h = np.zeros(self.n, bool)
        h[m.indices] = True
        return h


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


def _prune2(c: sp.csr_matrix, n1: int, need1: int, need2: int) -> np.ndarray:
    """Rows kept after dropping rows, smallest first, while columns [:n1] keep need1 covered and [n1:] need2."""
    c = c.tocsr()
    count = np.asarray(c.sum(axis=0)).ravel().astype(np.int64)
    cov1, cov2 = int((count[:n1] > 0).sum()), int((count[n1:] > 0).sum())
    sizes = np.diff(c.indptr)
    # Counts only fall as rows are dropped, so a row's losses only grow and the slack only shrinks:
    # a row that loses more than the initial slack in either set is never dropped (no visit needed).
    row = np.repeat(np.arange(c.shape[0]), sizes)
    once = count[c.indices] == 1
    l1_0 = np.bincount(row, once & (c.indices < n1), minlength=c.shape[0])
    l2_0 = np.bincount(row, once & (c.indices >= n1), minlength=c.shape[0])
    never = (l1_0 > cov1 - need1) | (l2_0 > cov2 - need2)
    drop = np.zeros(c.shape[0], bool)
    for i in np.lexsort((np.arange(c.shape[0]), sizes)):
        if never[i]:
            continue
        cc = c.indices[c.indptr[i] : c.indptr[i + 1]]
        lost = cc[count[cc] == 1]
        l1 = int((lost < n1).sum())
        l2 = len(lost) - l1
        if cov1 - l1 >= need1 and cov2 - l2 >= need2:
            count[cc] -= 1
            cov1, cov2 = cov1 - l1, cov2 - l2
            drop[i] = True
    return np.flatnonzero(~drop)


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
) -> tuple[ViewSet, sp.csr_matrix]:
    """Plan views that cover the inspectable samples.

    Lattice views (CVT) for a few sizes k around the area bound, completed by
    greedy set cover from seed and targeted candidates until
    ``params.target_coverage`` of the coverable samples is reached, then
    pruned; the smallest plan wins.

    ``surface``: (faces,) bool, the faces to inspect (default all). ``reach``: the robot cell;
    then only candidates the UR5e reaches (:func:`reach.check_reach`, the samples as the part's
    collision points) are selected from, so every planned view is reachable. ``progress(stage, fraction)``:
    called as selection and its exact solve start (fraction of this call's typical time, 0..1).

    Returns the chosen views and their coverage matrix (views x samples); ``views.seen``
    marks the samples some candidate covers.
    """
    tree = tree or cKDTree(samples.points)
    lab = labels if labels is not None else patches(samples, angle_deg=params.patch_angle_deg, tree=tree)
    target = scene.inspectable(samples.points)
    if surface is not None:
        target &= surface[samples.faces]
    allowed = _Admit(scene, reach, samples.points)

    def covm(p, d):
        return coverage_matrix(samples, p, d, camera, scene, max_incidence_deg=max_incidence_deg, tree=tree)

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
    if progress is not None:
        progress("selection", 0.1)
    coverable = target & (np.asarray(cov.sum(axis=0)).ravel() > 0)
    need = int(math.ceil(params.target_coverage * target.sum()))
    need = min(need, int(coverable.sum()))
    lb = target.sum() * samples.area_per_sample_mm2 / camera.usable_area_mm2
    best = None
    if params.max_views is not None:
        return _plan_budget(_Problem(samples, camera, scene, seed, params, max_incidence_deg, tree, lab, target, coverable,
                                     pos, dirs, src, cov, allowed, surface, reach))
    tried_rows: list[np.ndarray] = []
    # The candidate pool for the exact selection: the base candidates, then every lattice and
    # targeted set tried below, each at its offset.
    pool = [(pos, dirs, src, cov)]
    n_pool = [len(pos)]

    def add_pool(p, d, s_, c):
        off = n_pool[0]
        pool.append((p, d, s_, c))
        n_pool[0] += len(p)
        return off

    raws: list[tuple[int, np.ndarray]] = []  # (cells, pool rows) of each CVT lattice as it is

    def complete(lp, ld, ls, cells=None):
        """Lattice views completed to the target by greedy fill, then pruned (rows index the pool)."""
        lcov = covm(lp, ld)
        hit = np.asarray(lcov.sum(axis=0)).ravel() > 0
        miss = np.flatnonzero(coverable & ~hit)
        allc = [lcov, cov]
        gidx = [add_pool(lp, ld, ls, lcov) + np.arange(len(lp)), np.arange(len(pos))]
        if cells is not None:
            raws.append((cells, gidx[0]))
        if len(miss):
            tp, td, ts = allowed(*_targeted(samples, camera, miss, tree, params))
            tc = covm(tp, td)
            allc.append(tc)
            gidx.append(add_pool(tp, td, ts, tc) + np.arange(len(tp)))
        C = sp.vstack(allc).tocsr()
        g = np.concatenate(gidx)

        def fill_to(need_):
            fill = greedy_cover(C[len(lp) :], coverable & ~hit, need=max(0, need_ - int((hit & coverable).sum())))
            rows = _prune(C, list(range(len(lp))) + [len(lp) + j for j in fill], coverable, need_)
            return g[np.asarray(rows, dtype=np.int64)]

        out = fill_to(need)
        # The same lattice completed to higher targets: more slack for the dense check to choose from.
        for tg in params.extra_targets if params.check_density > 0 else ():
            tried_rows.append(fill_to(min(int(math.ceil(tg * target.sum())), int(coverable.sum()))))
        return out

    # The whole of a smooth closed genus-0 surface (a sphere's topology, one patch but for a stray
    # sample or two: the feature-space cells do not cross sharp edges, so those act as boundaries): see lattice_views.
    closed = bool(target.all() and np.bincount(lab).max() >= 0.99 * len(lab) and scene.mesh.is_watertight
                  and scene.mesh.euler_number == 2)

    def lattice_at(k, soft=True):
        """The admitted views of a k-cell CVT lattice over the target samples."""
        return allowed(*lattice_views(samples, camera, k, seed=seed, iters=params.lloyd_iters, subset=target, tree=tree,
                                      soft=soft, closed=closed))

    n_target = int(target.sum())

    def soft_ok(k):
        """Enough samples for a k-cell lattice's soft rounds (lattice_views)."""
        return SOFT_MIN_PTS * k <= n_target

    flat = np.zeros(len(samples), bool)
    if lb >= 4:
        # Flat patches: staggered lattices square-on; the rest: a CVT lattice (below).
        fp, fd, fs, flat = planar_lattice_views(samples, camera, lab, target, min(1.0, params.target_coverage + 0.002), seed=seed)
        if len(fp):
            rest = target & ~flat
            lb_rest = rest.sum() * samples.area_per_sample_mm2 / camera.usable_area_mm2
            if lb_rest >= 2:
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
        f = factors.pop(0)
        tried += 1
        k = int(math.ceil(f * lb))
        cand = complete(*lattice_at(k), cells=k)
        tried_rows.append(cand)
        if soft_ok(k) and n_target <= params.ilp_max_samples:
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
    if params.flat_cvt_pool and lb >= 4 and flat[target].mean() >= 0.9 and int(coverable.sum()) <= params.ilp_max_samples:
        # Mostly flat parts within the exact solve's limits: CVT lattices as they are join the pool
        # (not starts): views across faces and edges that the flat-patch lattices do not have.
        for f in params.lattice_factors[: params.flat_cvt_pool]:
            k = int(math.ceil(f * lb))
            for soft in (True, False) if soft_ok(k) else (False,):
                lp_, ld_, ls_ = lattice_at(k, soft=soft)
                add_pool(lp_, ld_, ls_, covm(lp_, ld_))
    if best is None:  # tiny part: plain greedy
        rows = greedy_cover(cov, coverable, need=need)
        best = np.asarray(_prune(cov, rows, coverable, need), dtype=np.int64)
    P = np.vstack([q[0] for q in pool])
    D = np.vstack([q[1] for q in pool])
    S = np.concatenate([q[2] for q in pool])
    C = sp.vstack([q[3] for q in pool]).tocsr()
    rows = np.asarray(best, dtype=np.int64)
    if progress is not None:
        progress("exact selection", 0.3)
    rows, how, lpb, P, D, S, C = _exact(samples, camera, scene, params, max_incidence_deg, seed, P, D, S, C, tried_rows or [rows],
                                        target, coverable, surface, tree, allowed, raws, lattice_at, smooth=closed)
    if allowed.unreachable:
        how += f"; {allowed.unreachable} unreachable candidates left out"
    views = ViewSet(P[rows], D[rows], lab[S[rows]], n_candidates=C.shape[0], n_rejected=allowed.rejected,
                    n_unreachable=allowed.unreachable, selection=how, lp_bound=lpb[0], lp_bound_checked=lpb[1], seen=coverable | ~target,
                    pool_positions=P, pool_directions=D)
    return views, C[rows]


