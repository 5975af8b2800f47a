"""Surfaces chosen by the user (select / exclude by face index), faces no view can see, part.toml creation."""

import json

import numpy as np
import pytest
import tomllib
from typer.testing import CliRunner

from imgpipe.cli import app
from imgpipe.config import load_part
from imgpipe.plan import Box, CoverParams, MeshError, Plane, plan_views
import shapes
from imgpipe.plan.surface import SelectionError, parse_faces

runner = CliRunner()
FAST = CoverParams(selection="greedy")


@pytest.fixture(scope="module")
def cube():
    return shapes.cube(6 * 200.0**2)  # 200 mm, centred at the origin


def _faces(mesh, axis, sign):
    return np.flatnonzero(sign * mesh.face_normals[:, axis] > 0.99)


def test_select_plans_and_measures_only_the_selected_faces(cube):
    top = _faces(cube, 2, 1)
    res = plan_views(cube, select=top, order=False, params=FAST)
    on_top = np.isin(res.samples.faces, top)
    assert (res.inspectable == on_top).all()
    # Only the 200 x 200 top is to be covered: square-on views from above, about its area bound.
    assert res.lower_bound == pytest.approx(200.0**2 / res.camera.usable_area_mm2, rel=0.05)
    assert np.allclose(res.views.directions, [0, 0, -1], atol=1e-6)
    assert res.n_views <= 2 * res.lower_bound + 2
    assert res.verified >= 0.99 and res.verified_samples >= 3.9 * on_top.sum()
    d = res.to_dict()
    assert d["surface"]["faces"] == len(top) and d["surface"]["area_mm2"] == pytest.approx(200.0**2)


def test_exclude_leaves_faces_out_and_both_combine(cube):
    top, bottom = _faces(cube, 2, 1), _faces(cube, 2, -1)
    res = plan_views(cube, exclude=np.r_[top, bottom], order=False, params=FAST)
    assert not res.inspectable[np.isin(res.samples.faces, np.r_[top, bottom])].any()
    assert res.inspectable[~np.isin(res.samples.faces, np.r_[top, bottom])].all()
    # No view looks straight down or up: those faces need none.
    assert (np.abs(res.views.directions[:, 2]) < 0.99).all()
    with pytest.raises(MeshError, match="no face is left"):
        plan_views(cube, select=top, exclude=top, order=False)
    with pytest.raises(MeshError, match="outside 0..11"):
        plan_views(cube, select=[0, 12], order=False)


def test_parse_faces_accepts_list_and_workbench_object_and_rejects_bad_values():
    assert parse_faces([3, 1, 3], 5).tolist() == [1, 3]
    assert parse_faces({"faces": [4, 0]}, 5).tolist() == [0, 4]
    for bad, msg in (({"face": [1]}, "keys"), ([1.5], "integers"), ([True], "integers"), ("1,2", "list"), ([-1], "outside")):
        with pytest.raises(SelectionError, match=msg):
            parse_faces(bad, 5, "sel.json")


def test_faces_no_view_can_see_are_reported_apart(cube):
    # A wall 10 mm beside the +x face: no camera fits there and it occludes every other view of it.
    table = Plane((0, 0, -100), (0, 0, 1))
    wall = Box((110, -300, -100), (130, 300, 300))
    res = plan_views(cube, table=table, fixtures=(wall,), order=False, params=FAST)
    plus_x = _faces(cube, 0, 1)
    assert sorted(res.unseen_faces.tolist()) == sorted(plus_x.tolist())
    assert not res.inspectable[np.isin(res.samples.faces, plus_x)].any()
    assert res.coverage >= 0.99 and res.verified >= 0.99
    d = res.to_dict()["surface"]["not_inspectable_from_pose"]
    assert d["faces"] == 2 and d["area_mm2"] == pytest.approx(200.0**2)
    kept = plan_views(cube, table=table, fixtures=(wall,), order=False, params=FAST, exclude_unseen=False)
    assert len(kept.unseen_faces) == 0 and kept.coverage < 0.85  # the +x face (1/5 of what is left) is missed


def test_part_of_a_face_no_view_can_see_is_set_apart_by_area(cube):
    # The wall now stands beside the +x face's y > 0 half only. Each of that face's two triangles
    # is seen in part, so no face is left out; the hidden half is set apart by area instead.
    table = Plane((0, 0, -100), (0, 0, 1))
    wall = Box((110, 0, -100), (130, 300, 300))
    res = plan_views(cube, table=table, fixtures=(wall,), order=False, params=FAST)
    assert len(res.unseen_faces) == 0
    # Hidden: y > ~10 mm (a view 44 deg off the normal reaches that far under the wall's edge,
    # 10 mm out): 18,100 mm^2 on 200k fresh samples. The plan's ~800 fresh samples there: +-10 %.
    assert 16_300 <= res.unseen_within_mm2 <= 19_900
    assert res.verified >= 0.99 and res.coverage >= 0.99
    d = res.to_dict()["surface"]["not_inspectable_from_pose"]
    assert d["within_other_faces_mm2"] == pytest.approx(res.unseen_within_mm2, abs=1e-3)
    # Counted as misses, the hidden half is ~19,000 of the 200,000 mm^2 above the table.
    kept = plan_views(cube, table=table, fixtures=(wall,), order=False, params=FAST, exclude_unseen=False)
    assert kept.unseen_within_mm2 == 0 and 0.85 < kept.verified < 0.93


def test_cli_select_file_forms_and_bad_file(disc_stl, tmp_path):
    import trimesh

    m = trimesh.load(disc_stl)
    top = np.flatnonzero(m.face_normals[:, 2] > 0.99).tolist()
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(top))
    b.write_text(json.dumps({"faces": top, "name": "top"}))
    outs = []
    for sel in (a, b):
        out = tmp_path / f"{sel.stem}.out.json"
        r = runner.invoke(app, ["plan", str(disc_stl), "--select", str(sel), "--json-out", str(out), "-w", str(tmp_path)])
        assert r.exit_code == 0, r.output
        outs.append(out.read_bytes())
        assert json.loads(out.read_text())["surface"]["faces"] == len(top)
    assert outs[0] == outs[1]
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2,")
    r = runner.invoke(app, ["plan", str(disc_stl), "--select", str(bad), "-w", str(tmp_path)])
    assert r.exit_code == 2 and "bad.json" in r.output and "JSON" in r.output


def test_cli_creates_part_toml_with_the_mesh_and_reads_its_select_key(disc_stl, tmp_path):
    args = ["plan", str(disc_stl), "--part", "4", "--part-pose", "400,0,200,0,0,0", "--tool", "0,0,0.15,0,0,0", "-w", str(tmp_path)]
    r = runner.invoke(app, args)
    assert r.exit_code in (0, 1), r.output
    toml = tmp_path / "calibration" / "part_4" / "part.toml"
    copy = toml.parent / disc_stl.name
    assert copy.read_bytes() == disc_stl.read_bytes()
    doc = tomllib.loads(toml.read_text())
    assert doc["part"]["mesh"] == disc_stl.name and doc["part"]["id"] == 4
    assert toml.read_text().startswith("# part 4: created by `imgpipe plan`")
    assert load_part(toml).mesh == copy
    # A selection named in part.toml is used (relative to its folder), unless --select is given.
    import trimesh

    top = np.flatnonzero(trimesh.load(disc_stl).face_normals[:, 2] > 0.99).tolist()
    (toml.parent / "sel.json").write_text(json.dumps({"faces": top}))
    toml.write_text(toml.read_text().replace('mesh = "', 'select = "sel.json"\nmesh = "'))
    out = tmp_path / "p.json"
    r = runner.invoke(app, args + ["--force", "--json-out", str(out)])
    assert r.exit_code in (0, 1), r.output
    assert json.loads(out.read_text())["surface"]["faces"] == len(top)
    assert "# part 4" in toml.read_text() and 'select = "sel.json"' in toml.read_text()


def test_workbench_selection_file_carries_its_exclusions(tmp_path):
    """The workbench saves {"faces": [...], "exclude": [...]} as one file named by [part] select."""
    from imgpipe.plan.surface import read_selection

    p = tmp_path / "selection.json"
    p.write_text(json.dumps({"faces": [0, 1, 2, 3], "exclude": [2]}))
    sel, exc = read_selection(p, 10)
    assert sel.tolist() == [0, 1, 2, 3] and exc.tolist() == [2]
    p.write_text(json.dumps({"faces": [], "exclude": [5, 6]}))  # nothing chosen: every face but the excluded
    sel, exc = read_selection(p, 10)
    assert sel is None and exc.tolist() == [5, 6]
    p.write_text(json.dumps([4, 5]))
    sel, exc = read_selection(p, 10)
    assert sel.tolist() == [4, 5] and exc is None
