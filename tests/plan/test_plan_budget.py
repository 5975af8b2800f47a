"""The whole plan's time bound (issue 29 item 2): stages cut short, the best plan so far verified and returned.

No wall-clock asserts: a clock that jumps past the bound as a named stage starts says deterministically where the
bound is hit (benchmarks/bench_plan.py measures the real figure).
"""

from __future__ import annotations

import json
import math

import pytest
import shapes
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.plan import ReachConfig, plan_mesh
from imgpipe.plan.budget import Budget

runner = CliRunner()

TOOL = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)  # tool0 -> camera (m, rad)


class _Jump:
    """A clock at 0 s until :meth:`hit`, then far past any bound."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def hit(self) -> None:
        self.t = 1e9


def _bound_hit_at(stage: str, limit_s: float = 10.0):
    """A budget whose clock jumps past ``limit_s`` as the planner's ``stage`` starts, and the progress callback that does it."""
    clock = _Jump()
    budget = Budget(limit_s, clock=clock)
    return budget, (lambda s, f: clock.hit() if s == stage else None)


def test_budget_shares_and_solver_limit_on_a_fake_clock():
    now = [100.0]
    b = Budget(10.0, clock=lambda: now[0])
    assert not b.over() and b.left() == 10.0 and b.solver_limit(30.0, share=0.6) == 6.0 and b.solver_limit(2.0) == 2.0
    now[0] = 107.0
    assert b.over(0.6) and not b.over() and b.left() == 3.0 and b.solver_limit(30.0, share=0.6) == 1e-3
    assert b.report() is None  # nothing cut yet: a plan within the bound carries no record of it
    assert b.stop("selection", "more CVT lattice sizes", 0.6) and not b.stop("ordering", "x", 1.0)
    assert b.report() == {"limit_s": 10.0, "cut_short": [{"stage": "selection", "what": "more CVT lattice sizes"}]}
    unbounded = Budget(None)
    assert not unbounded.over() and unbounded.left() == math.inf and unbounded.report() is None
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="time limit"):
            Budget(bad)


def test_bound_hit_at_the_exact_selection_returns_the_greedy_plan_verified():
    mesh = shapes.by_name("lbracket", 0.5)
    budget, progress = _bound_hit_at("exact selection")
    res = plan_mesh(mesh, order=False, time_limit_s=budget, progress=progress)
    free = plan_mesh(mesh, order=False)
    assert "exact over the planning" in free.views.selection  # unbounded, the whole-plan solve runs ...
    assert res.views.selection.startswith("greedy") and "exact" not in res.views.selection  # ... cut short, not
    stages = {c["stage"] for c in res.time_limit["cut_short"]}
    assert stages == {"exact selection"}, res.time_limit
    # The plan returned is verified on its own fresh samples, as any plan, and is no better than the full one.
    assert res.verified_samples >= 20_000 and res.verified >= 0.99
    assert res.n_views >= free.n_views
    d = json.loads(res.to_json())
    assert d["time_limit"]["limit_s"] == 10.0 and d["time_limit"]["cut_short"][0]["stage"] == "exact selection"
    assert any(n.startswith("time limit 10 s reached: cut short exact selection") for n in d["notes"])


def test_bound_hit_as_selection_starts_leaves_the_lattices_out_and_still_verifies():
    mesh = shapes.by_name("vane")
    budget, progress = _bound_hit_at("selection")
    res = plan_mesh(mesh, order=False, time_limit_s=budget, progress=progress)
    cut = res.time_limit["cut_short"]
    assert {"stage": "selection", "what": "CVT lattices"} in cut
    assert {"stage": "exact selection", "what": "the exact solves (greedy plans only)"} in cut
    assert res.coverage >= 0.995 and res.verified_samples >= 20_000 and res.verified >= 0.99


def test_bound_hit_at_ordering_keeps_the_tsp_order_and_checks_its_moves():
    mesh = shapes.by_name("disc6", 0.5)
    reach = ReachConfig(part_position_mm=(500.0, 0.0, 100.0), part_rotvec_rad=(0.0, 0.0, 0.0), tool=TOOL)
    budget, progress = _bound_hit_at("ordering")
    res = plan_mesh(mesh, reach=reach, time_limit_s=budget, progress=progress)
    assert res.time_limit["cut_short"] == [{"stage": "ordering", "what": "IK branches and rolls not chosen with the order"}]
    ok = [i for i, r in enumerate(res.reach) if r.reachable]
    assert sorted(res.order.order.tolist()) == ok and "gtsp" not in res.order.route
    assert res.moves is not None and len(res.moves) == len(ok) + 1  # home -> views -> home, collision-checked


def test_a_bound_that_does_not_bind_changes_nothing():
    mesh = shapes.by_name("lbracket", 0.5)
    assert plan_mesh(mesh, order=False, time_limit_s=1000.0).to_json() == plan_mesh(mesh, order=False).to_json()


def test_cli_time_limit_bounds_the_whole_plan_and_says_what_was_cut(disc_stl, tmp_path):
    out = tmp_path / "p.json"
    r = runner.invoke(app, ["plan", str(disc_stl), "--time-limit", "0.001", "--json", str(out), "-w", str(tmp_path)],
                      terminal_width=80)
    assert r.exit_code in (0, 1), r.output
    d = json.loads(out.read_text())
    stages = [c["stage"] for c in d["time_limit"]["cut_short"]]
    assert d["time_limit"]["limit_s"] == 0.001 and "candidate visibility" in stages and "exact selection" in stages
    assert d["views"] >= 1 and d["verified_samples"] >= 20_000
    assert "time limit 0.001 s reached" in " ".join(r.output.split())


def test_workbench_plan_options_take_the_same_bound():
    pytest.importorskip("fastapi")
    from imgpipe.plan.choices import TIME_LIMIT_S
    from imgpipe.ui.parts import UIError
    from imgpipe.ui.planjob import PlanOptions

    assert PlanOptions.parse({}).time_limit_s == TIME_LIMIT_S
    assert PlanOptions.parse({"time_limit_s": 5}).time_limit_s == 5.0
    for bad in (0, -1, True, "5", 1e9):
        with pytest.raises(UIError, match="time_limit_s"):
            PlanOptions.parse({"time_limit_s": bad})

