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
