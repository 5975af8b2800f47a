"""The cover method's options (:class:`CoverParams`)."""

from __future__ import annotations

from dataclasses import dataclass


#: The thin-edge bars a cell's plan uses (``min_support_share``, ``min_support_minor_mm`` mm). Measured on the
#: demo vane's manual cell (robot seed 1, true error from the twin): the quarantined views (true p95 2.5-27 px;
#: leading edge, tip) had 0.011-0.100 and 0.0-5.2 mm; every view that registered ok had >= 0.116 and >= 6.5 mm.
THIN_EDGE_BARS: tuple[float, float] = (0.105, 5.8)


@dataclass(frozen=True)
class CoverParams:
    #: Seed spacing over the usable footprint radius.
    seed_spacing: float = 0.5
    #: Tilts (deg) of extra candidates at edges and uncovered samples.
    tilts_deg: tuple[float, ...] = (20.0, 40.0)
    n_azimuth: int = 8
    #: Thin-edge views are refused: candidates whose footprint holds less textured surface than this share of it,
    #: or spread less than ``min_support_minor_mm`` across its narrowest direction
    #: (:func:`imgpipe.plan.coverage.footprint_support`): too little texture to register, or a strip that does not
    #: pin the pose warp down. On a part too small to fill that share of any footprint the share's bar is half
    #: its mean projected share (area / 4 over the footprint's area). 0 (the geometric planner's default): no
    #: check; planning for a cell (:func:`imgpipe.plan.cell.plan_for_cell`) sets :data:`THIN_EDGE_BARS`.
    min_support_share: float = 0.0
    min_support_minor_mm: float = 0.0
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
    #: On parts that are not smooth closed surfaces and whose plan the whole-plan solve cannot take (above
    #: the exact solve's limits, or its LP too fractional: large flat and thin parts), the search runs
    #: whatever the plan's size, with windows of ``lns_radius_wide`` x R in up to ``lns_passes_wide`` passes
    #: (while a pass still drops a view). A 2 mm disc of 6.0e5 mm^2: 140 -> 133 views (1.154 -> 1.096 x
    #: lp_bound); with 2 R windows 140, 3 R 135; LP rounding with greedy repair gave 166-171 from its
    #: 783-fractional LP (thresholds 0.5, 0.35, 0.2, support only), worse than the greedy start's 143.
    lns_wide: bool = True
    lns_radius_wide: float = 4.0
    lns_passes_wide: int = 2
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
