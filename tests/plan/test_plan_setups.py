"""Plans over several fixture set-ups (issue 29 item 3): the union covers what no single pose can."""

import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

import shapes
from imgpipe.cli import app
from imgpipe.config import CellGeometry, ConfigError, load_part, read_part_setups
from imgpipe.plan import plan_mesh
from imgpipe.plan.cell import plan_setups_for_cell
from imgpipe.plan.cover import THIN_EDGE_BARS, CoverParams
from imgpipe.plan.coverage import Plane
from imgpipe.plan.regions import PlannedRegion, write_part_regions
from imgpipe.plan.setups import Setup, table_plane
from imgpipe.plan.verify import SEED_OFFSET, fresh_count, uniform_samples

runner = CliRunner()


def _box():
    return trimesh.creation.box(extents=(200.0, 160.0, 100.0))


def test_a_box_bottom_face_is_covered_only_by_a_second_setup():
    m = _box()
    one = plan_setups_for_cell(m, CellGeometry(), 1, check_reach=False).setups
    two = plan_setups_for_cell(m, CellGeometry(), 2, check_reach=False).setups
    # Brute force: the planning samples off the bottom face (z > -50 + contact) are what set-up 1 can inspect.
    pts = one.setups[0].result.samples.points
    assert one.setups[0].new_share == pytest.approx(float((pts[:, 2] > -50.0 + 0.5).mean()), abs=1e-12)
    # The fresh samples of the whole surface: the bottom's share is what one set-up must miss.
    fresh = uniform_samples(m, fresh_count(len(pts)), seed=SEED_OFFSET)
    off = float((fresh.points[:, 2] > -50.0 + 0.5).mean())
    assert one.verified <= off + 1e-12
    assert one.verified >= off - 0.005
    assert abs(off - (1 - 200 * 160 / m.area)) < 0.01
    assert len(two.setups) == 2 and two.verified >= 0.995
    # The second set-up rests the box on another face, so its bottom is free.
    down = two.setups[1].setup.rotation.T @ np.array([0.0, 0.0, -1.0])
    assert down[2] > -0.5
    assert two.setups[1].new_share == pytest.approx(1.0)


def test_a_rooted_vane_needs_two_setups_and_one_is_todays_plan():
    m = shapes.rooted_vane()
    one = plan_setups_for_cell(m, CellGeometry(), 1, check_reach=False).setups
    # With one set-up, the plan of today with the table under the root block, and a cell's thin-edge check:
    # byte for byte.
    cell_bars = CoverParams(min_support_share=THIN_EDGE_BARS[0], min_support_minor_mm=THIN_EDGE_BARS[1])
    today = plan_mesh(m, table=Plane((-80.0, -60.0, -30.0), (0.0, 0.0, 1.0)), params=cell_bars)
    assert one.setups[0].result.to_json() == today.to_json()
    assert 0.55 < one.verified < 0.65  # the plate's underside and the root's bottom face the table
    two = plan_setups_for_cell(m, CellGeometry(), 2, check_reach=False).setups
    assert two.verified >= 0.995
    assert two.setups[0].result.to_json() == today.to_json()


def test_setups_plan_is_deterministic_byte_for_byte():
    m = shapes.rooted_vane()
    docs = [json.dumps(plan_setups_for_cell(m, CellGeometry(), 2, check_reach=False).setups.to_dict(), sort_keys=True)
            for _ in range(2)]
    assert docs[0] == docs[1]


def test_table_plane_is_under_the_turned_part():
    m = _box()
    t = table_plane(m, Setup((np.pi, 0.0, 0.0)))  # upside down: the top face (z = +50) rests on the table
    assert np.allclose(t.normal, (0, 0, -1), atol=1e-9) and t.point[2] == pytest.approx(50.0)


def test_setups_refused_in_a_gripper_cell_and_with_a_table():
    g = CellGeometry(mount="part_in_gripper", camera_pose=((0, 0, 500), (0, 0, 0)), grip_offset=((0, 0, 0), (0, 0, 0)))
    with pytest.raises(ConfigError, match="part_in_gripper"):
        plan_setups_for_cell(_box(), g, 2)
    with pytest.raises(ConfigError, match="--table"):
        plan_setups_for_cell(_box(), CellGeometry(), 2, table=Plane((0, 0, -50), (0, 0, 1)))


def test_regions_and_setups_round_trip_through_part_toml(tmp_path):
    toml = tmp_path / "calibration" / "part_3" / "part.toml"
    poses = [((400.0, 0.0, 50.0), (0.0, 0.0, 0.0)), ((410.0, 5.0, 60.0), (3.141593, 0.0, 0.0))]
    regs = [PlannedRegion(0, 0.0, (0.1,) * 6, (0.4, 0.0, 0.4, 3.14, 0.0, 0.0), setup=1),
            PlannedRegion(4, 0.0, (0.2,) * 6, (0.4, 0.0, 0.5, 3.14, 0.0, 0.0), setup=2)]
    write_part_regions(regs, toml, 3, circle=(100.0, 100.0, 50.0), setups=poses)
    p = load_part(toml)
    assert [r.setup for r in p.regions] == [1, 2]
    assert [(s.position_mm, s.rotvec_rad) for s in p.setup] == poses
    assert [(s.position_mm, s.rotvec_rad) for s in read_part_setups(toml)] == poses
    # A region naming a set-up that is not there: one line naming the key.
    text = toml.read_text().replace("setup = 2", "setup = 3")
    toml.write_text(text)
    with pytest.raises(ConfigError, match=r"region\[2\].*setup.*not one of the 2"):
        load_part(toml)


def test_cli_setups_prints_the_union_and_writes_json(tmp_path):
    stl = tmp_path / "box.stl"
    _box().export(stl)
    out = tmp_path / "plan.json"
    r = runner.invoke(app, ["plan", str(stl), "--setups", "2", "--json-out", str(out), "-w", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "union of 2 set-up(s)" in " ".join(r.output.split())
    d = json.loads(out.read_text())
    assert len(d["setups"]) == 2 and d["union"]["verified_coverage"] >= 0.995
    assert d["setups"][0]["source"] == "pose" and d["setups"][1]["source"].startswith("stable")
