"""Large parts against the LP bound (issue 29 item 1): a flat part past the whole-plan solve's reach."""

from __future__ import annotations

import shapes

from imgpipe.plan import plan_mesh


def test_a_large_flat_part_is_within_ten_percent_of_the_lp_bound():
    # A 2 mm disc of 6.0e5 mm^2: its whole-plan LP has ~700 fractional views, too many for the branch and
    # bound; main's neighbourhood search left it at 140 views, 1.154 x its lp_bound of 121.3.
    res = plan_mesh(shapes.by_name("disc2_large"), order=False)
    assert "whole-plan solve skipped" in res.views.selection and "neighbourhood search" in res.views.selection
    assert res.n_views <= 1.10 * res.views.lp_bound, (res.n_views, res.views.lp_bound)
    assert res.verified >= 0.995 and res.verified_samples >= 20_000


def test_above_the_exact_limits_the_lp_bound_pools_the_edge_band_as_within_them(monkeypatch):
    # lp_bound's model (docs: planning and edge-band samples pooled by area, at the target) also where the
    # exact solve is skipped as too large; main solved the planning samples alone there (a 1.28e6 mm^2
    # 2 mm disc: 232.6 views against 238.2), under-counting the area where footprints end.
    import numpy as np

    from imgpipe.plan import CoverParams
    from imgpipe.plan.cover import _exact

    seen = []
    real = _exact.lp_bound

    def spy(cov, weights, need, **kw):
        r = real(cov, weights, need, **kw)
        seen.append((np.unique(np.round(weights, 6)), r if not kw.get("fractional") else r[0]))
        return r

    monkeypatch.setattr(_exact, "lp_bound", spy)
    mesh = shapes.disc(2.0, radius_mm=120.0, sections=64)
    res = plan_mesh(mesh, order=False, params=CoverParams(lp_bound=True, ilp_max_samples=500))
    assert "above the exact solve's limits" in res.views.selection
    (weights, bound), = seen
    # Two sample areas: the planning samples' (~100 mm^2) and the denser band's.
    a = res.samples.area_per_sample_mm2
    assert len(weights) == 2 and abs(weights.max() - a) < 1e-5 and weights.min() < 0.5 * a
    assert res.views.lp_bound == bound and res.n_views >= bound
