"""The planner's region masks follow the plan: a shorter re-plan leaves no mask of a region it dropped."""

from __future__ import annotations

import pytest

pytest.importorskip("trimesh")
pytest.importorskip("moderngl")

import shapes  # noqa: E402
from simcell import gripper_cell_toml  # noqa: E402

from imgpipe.config import cell_geometry, load_cell, load_part  # noqa: E402
from imgpipe.plan.cell import plan_for_cell, write_cell_plan  # noqa: E402
from imgpipe.workspace import Workspace, mask_name  # noqa: E402

SIZE = (624, 416)


def test_a_shorter_replan_deletes_the_masks_of_the_regions_it_dropped(tmp_path):
    (tmp_path / "cell.toml").write_text(gripper_cell_toml(SIZE))
    stl = tmp_path / "part.stl"
    shapes.l_bracket(length_mm=90.0, base_mm=60.0, height_mm=60.0, thickness_mm=6.0).export(stl)
    ws = Workspace(tmp_path)
    toml = ws.part_toml(3)
    geo = cell_geometry(load_cell(tmp_path / "cell.toml"))
    cp = plan_for_cell(stl, geo, seed=0)
    write_cell_plan(cp, toml, 3, mesh_file=stl)
    part = load_part(toml)
    imaged = [r.id for r in part.regions if r.mask.kind == "image"]
    assert len(imaged) >= 3
    own = ws.masks_dir(3) / "my_mask.png"  # a user's own file: not the planner's to delete
    own.write_bytes((ws.masks_dir(3) / mask_name(imaged[0])).read_bytes())
    keep = imaged[0]
    cp.regions = cp.regions[:keep]  # the re-plan keeps regions 1..keep
    info = write_cell_plan(cp, toml, 3, force=True)
    part = load_part(toml)
    assert [r.id for r in part.regions] == list(range(1, keep + 1))
    left = sorted(p.name for p in ws.masks_dir(3).iterdir())
    named = sorted(r.mask.path.name for r in part.regions if r.mask.kind == "image")
    assert left == sorted(named + ["my_mask.png"])
    assert sorted(info["masks"].removed) == sorted(mask_name(k) for k in imaged if k > keep)
