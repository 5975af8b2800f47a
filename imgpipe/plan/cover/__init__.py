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

One private module per stage: ``_patches`` (1), ``_lattice`` (2), ``_candidates`` (3), ``_greedy`` and
``_exact`` (4: greedy completion and pruning; the exact solve and the dense check), ``_search`` (the
neighbourhood search), ``_plan`` (:func:`plan_cover`, which runs them); options in ``_params``.
"""

from imgpipe.plan.cover._candidates import candidates
from imgpipe.plan.cover._greedy import greedy_cover
from imgpipe.plan.cover._lattice import lattice_views, planar_lattice_views
from imgpipe.plan.cover._params import THIN_EDGE_BARS, CoverParams
from imgpipe.plan.cover._patches import patches
from imgpipe.plan.cover._plan import plan_cover
from imgpipe.plan.views import ViewSet

__all__ = ["CoverParams", "THIN_EDGE_BARS", "ViewSet", "patches", "candidates", "greedy_cover", "plan_cover", "lattice_views",
           "planar_lattice_views"]
