"""A user's own part, planned for the cell it is shot in: `imgpipe plan --part N` in both mounts.

Checked against known geometry: the camera pose each written waypoint gives (through the cell's
mount, the way the twin and the pose warp compute it) is the view the planner chose; each mask is
what a ray cast from the camera (trimesh, independent of the renderer that made the mask) finds
on the part inside the depth band. Parts of our own making, not the shipped vane.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("trimesh")
pytest.importorskip("moderngl")

import trimesh  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from imgpipe import sim  # noqa: E402
from imgpipe.capture.forecast import read_forecast  # noqa: E402
from imgpipe.cli import app  # noqa: E402
from imgpipe.config import ConfigError, cell_geometry, load_cell, load_part  # noqa: E402
from imgpipe.imageio import read_image  # noqa: E402
from imgpipe.plan import CameraModel  # noqa: E402
import shapes  # noqa: E402
from imgpipe.plan import cell as cell_mod  # noqa: E402
from imgpipe.plan.cell import plan_for_cell  # noqa: E402
from imgpipe.plan.coverage import coverage_fraction  # noqa: E402
from imgpipe.workspace import Workspace  # noqa: E402
from imgpipe.plan.masks import mask_depth_band, predicted_glare, view_render_light, view_transform  # noqa: E402

from simcell import arm_cell_toml, gripper_cell_toml  # noqa: E402

runner = CliRunner()
SIZE = (624, 416)

GRIPPER_CELL = gripper_cell_toml(SIZE)

ARM_CELL = arm_cell_toml(SIZE)


def _bracket() -> trimesh.Trimesh:
    """A small L-bracket (90 x 60 x 60 mm, 6 mm walls) standing on z = 0."""
    return shapes.l_bracket(length_mm=90.0, base_mm=60.0, height_mm=60.0, thickness_mm=6.0)


def _shell() -> trimesh.Trimesh:
    """A thin curved shell (:func:`shapes.thin_shell`)."""
    return shapes.thin_shell()


def _workspace(tmp_path, cell_text: str, mesh: trimesh.Trimesh):
    (tmp_path / "cell.toml").write_text(cell_text)
    stl = tmp_path / "part.stl"
    mesh.export(stl)
    return stl


def _camera_in_part(geo, tcp_pose) -> np.ndarray:
    """The camera's frame in the part frame (4x4, mm) of a TCP pose in the cell's layout."""
    T = sim.camera_part_transform(geo.mount, tcp_pose, part_pose_mm=geo.part_pose, camera_pose_mm=geo.camera_pose,
                                  grip_offset_mm=geo.grip_offset)
    return np.linalg.inv(T)


@pytest.mark.parametrize("cell_text, make", [(GRIPPER_CELL, _bracket), (ARM_CELL, _bracket), (GRIPPER_CELL, _shell)],
                         ids=["gripper-bracket", "arm-bracket", "gripper-shell"])
def test_waypoints_show_the_planned_views_in_either_mount(tmp_path, cell_text, make):
    stl = _workspace(tmp_path, cell_text, make())
    geo = cell_geometry(load_cell(tmp_path / "cell.toml"))
    cp = plan_for_cell(stl, geo, seed=0, area_per_sample_mm2=100.0)
    assert len(cp.regions) >= 3 and cp.result.camera.image_px == SIZE
    P, D = cp.result.views.positions, cp.result.views.directions
    for r in cp.regions:
        Tpc = _camera_in_part(geo, r.tcp_pose)
        # The camera stands where the planner put it and looks along the view's axis.
        assert np.linalg.norm(Tpc[:3, 3] - P[r.view]) < 0.05, (r.view, Tpc[:3, 3], P[r.view])
        d = D[r.view] / np.linalg.norm(D[r.view])
        assert float(Tpc[:3, 2] @ d) > math.cos(math.radians(0.01))


@pytest.mark.parametrize("make", [_bracket, _shell], ids=["bracket", "shell"])
def test_gripper_cell_plans_again_the_views_no_grip_pose_shows_the_camera(tmp_path, monkeypatch, make):
    """Grip poses are found after the views are chosen; a view the arm cannot show the fixed camera is banned
    and planned again, so every view is written and the regions cover what the plan covers."""
    stl = _workspace(tmp_path, GRIPPER_CELL, make())
    geo = cell_geometry(load_cell(tmp_path / "cell.toml"))
    res = {}
    for name, rounds in (("once", 0), ("re-planned", cell_mod.REPLANS)):
        monkeypatch.setattr(cell_mod, "REPLANS", rounds)
        res[name] = plan_for_cell(stl, geo, seed=0, area_per_sample_mm2=100.0)
    once, cp = res["once"], res["re-planned"]
    assert len(cp.regions) == cp.result.n_views and cp.unreachable == 0, cp.result.notes
    # The regions' views cover what the whole plan covers, by the planner's own coverage matrix.
    assert cp.coverage == pytest.approx(coverage_fraction(cp.result.cov, cp.result.inspectable), abs=1e-9)
    assert cp.coverage >= 0.99
    if once.unreachable:  # the bracket: 12 of 15 views under the camera in one plan
        assert cp.coverage > once.coverage
        assert any("no grip pose within the arm's reach" in n for n in cp.result.notes)


def _ray_depths(mesh: trimesh.Trimesh, Tpc: np.ndarray, K: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Depth along the optical axis (mm) of the first hit of the ray through each pixel (x, y); inf on a miss."""
    rays_cam = np.c_[(px[:, 0] - K[0, 2]) / K[0, 0], (px[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(px))]
    dirs = rays_cam @ Tpc[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.repeat(Tpc[:3, 3][None], len(px), axis=0)
    loc, ray_idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    depth = np.full(len(px), np.inf)
    depth[ray_idx] = (loc - Tpc[:3, 3]) @ Tpc[:3, 2]
    return depth


@pytest.mark.parametrize("cell_text", [GRIPPER_CELL, ARM_CELL], ids=["gripper", "arm"])
def test_cli_writes_masks_of_the_part_in_focus(tmp_path, cell_text):
    mesh = _bracket()
    stl = _workspace(tmp_path, cell_text, mesh)
    r = runner.invoke(app, ["plan", str(stl), "--part", "5", "-w", str(tmp_path)], terminal_width=200)
    assert r.exit_code in (0, 1), r.output
    assert re.search(r"masks: \d+ region\(s\) masked to the part in focus", r.output), r.output
    part = load_part(tmp_path / "calibration" / "part_5" / "part.toml")
    cell = load_cell(tmp_path / "cell.toml")
    geo = cell_geometry(cell, part_toml=part.source)
    assert part.planned_for is not None and part.planned_for.mount == cell.mount
    cam = CameraModel(image_px=SIZE)
    near, far = mask_depth_band(cam)
    K = sim.intrinsics(cam, SIZE)
    cx, cy, rad = cam.mask_circle_px()
    surface = sim.surface_mesh(mesh)
    rng = np.random.default_rng(0)
    checked = 0
    for reg in part.regions:
        if reg.mask.kind != "image":
            continue
        m = read_image(reg.mask.path, allow_gray=True).image[..., 0] > 0
        assert m.shape == (SIZE[1], SIZE[0]) and m.any()
        ys, xs = np.nonzero(m)
        assert (np.hypot(xs - cx, ys - cy) <= rad + 1.5).all()  # inside the footprint
        # Away from the mask's edge (its silhouette is rendered 4x coarser), a ray decides.
        inner = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 3) > 6
        outer = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3) > 6
        circ = np.hypot(*np.meshgrid(np.arange(SIZE[0]) - cx, np.arange(SIZE[1]) - cy)) < rad - 6
        Tpc = _camera_in_part(geo, reg.tcp_pose)
        # The mask also leaves out the predicted glare (part in focus, but mirroring the panel): not a miss.
        light = view_render_light(geo, reg.tcp_pose, cam)
        if light is not None:
            glare = predicted_glare(surface, view_transform(geo, reg.tcp_pose), cam, light).astype(np.uint8)
            outer &= cv2.distanceTransform(1 - glare, cv2.DIST_L2, 3) > 6
        for sel, want in ((inner, True), (outer & circ, False)):
            yy, xx = np.nonzero(sel)
            if not len(xx):
                continue
            k = rng.choice(len(xx), size=min(200, len(xx)), replace=False)
            depth = _ray_depths(mesh, Tpc, K, np.c_[xx[k], yy[k]].astype(float))
            in_band = (depth >= near) & (depth <= far)
            assert in_band.mean() >= 0.99 if want else in_band.mean() <= 0.01, (reg.id, want, in_band.mean())
        checked += 1
    assert checked >= 1


def test_camera_on_arm_needs_the_tool_offset(tmp_path):
    stl = _workspace(tmp_path, ARM_CELL.replace("[motion]\ntcp_offset = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]\n", ""), _bracket())
    r = runner.invoke(app, ["plan", str(stl), "--part", "5", "-w", str(tmp_path)], terminal_width=300)
    assert r.exit_code == 2
    assert "key 'motion.tcp_offset': missing" in r.output and "tcp_offset = [0.0, 0.0, 0.15" in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "calibration" / "part_5").exists()  # refused before anything was written
    with pytest.raises(ConfigError, match="motion.tcp_offset"):
        load_cell(tmp_path / "cell.toml")


def test_capture_refuses_waypoints_planned_for_another_mount_or_tool(tmp_path):
    stl = _workspace(tmp_path, ARM_CELL, _bracket())
    assert runner.invoke(app, ["plan", str(stl), "--part", "5", "-w", str(tmp_path)]).exit_code in (0, 1)
    # The same cell with another tool: the TCP poses were computed with 150 mm, the robot would use 120 mm.
    (tmp_path / "cell.toml").write_text(ARM_CELL.replace("0.0, 0.0, 0.15,", "0.0, 0.0, 0.12,"))
    for cmd in (["capture", "--part", "5", "--yes"], ["calibrate", "--part", "5", "--yes"]):
        r = runner.invoke(app, cmd + ["-w", str(tmp_path)], terminal_width=400)
        assert r.exit_code == 2, r.output
        assert "key 'part.planned_for.tcp_offset'" in r.output and "0.15" in r.output and "0.12" in r.output, r.output
    assert not (tmp_path / "capture" / "part_5").exists() or not any((tmp_path / "capture" / "part_5").iterdir())
    # Another mount altogether.
    (tmp_path / "cell.toml").write_text(GRIPPER_CELL)
    r = runner.invoke(app, ["capture", "--part", "5", "--yes", "-w", str(tmp_path)], terminal_width=400)
    assert r.exit_code == 2 and "planned for mount 'camera_on_arm'" in r.output and "'part_in_gripper'" in r.output


def test_calibration_refuses_an_image_that_shows_no_part(tmp_path):
    stl = _workspace(tmp_path, GRIPPER_CELL, _bracket())
    assert runner.invoke(app, ["plan", str(stl), "--part", "5", "-w", str(tmp_path)]).exit_code in (0, 1)
    toml = tmp_path / "calibration" / "part_5" / "part.toml"
    text = toml.read_text()
    # Region 2's TCP pose taught 0.6 m off (the sim renders the calibration view from it): no part in view.
    blocks = text.split("[[region]]")
    m = re.search(r"tcp_pose = \[([^\]]+)\]", blocks[2])
    v = [float(x) for x in m.group(1).split(",")]
    v[0] += 0.6
    blocks[2] = blocks[2].replace(m.group(0), "tcp_pose = [" + ", ".join(f"{x:.6f}" for x in v) + "]")
    toml.write_text("[[region]]".join(blocks).replace("planned_for =", "# planned_for ="))
    r = runner.invoke(app, ["calibrate", "--part", "5", "--yes", "-w", str(tmp_path)], terminal_width=400)
    assert r.exit_code == 2, r.output
    refused = [ln for ln in r.output.splitlines() if ln.startswith("refused")]
    assert len(refused) == 1 and refused[0].startswith("refused region 2:") and "shows no part: black" in refused[0]
    part = load_part(toml)
    assert not part.region(2).calibration.is_file()  # not installed
    assert all(part.region(k.id).calibration.is_file() for k in part.regions if k.id != 2)


def test_masks_leave_out_the_glare_the_twin_renders(tmp_path):
    """Rendered at each region's pose with the cell's light, the masked pixels hold no glare, while
    the part in focus inside the footprint does (on the demo vane's flat faces, the camera on the
    arm under a panel fixed in the cell, light-blind views): the masks removed it."""
    from imgpipe.plan.masks import region_mask, view_render_light, view_transform
    from imgpipe.sim import make_vane

    stl = _workspace(tmp_path, ARM_CELL, make_vane())
    geo = cell_geometry(load_cell(tmp_path / "cell.toml"))
    # Light-blind views, which show glare (the light-aware plan picks views that show almost none: 4 clipped
    # px against 50 and more), so that the masks have glare to leave out.
    cp = plan_for_cell(stl, geo, seed=0, area_per_sample_mm2=100.0, light_aware=False)
    cam = CameraModel(image_px=SIZE)
    surface = sim.surface_mesh(trimesh.load(stl))
    K = sim.intrinsics(cam, SIZE)
    before = after = 0
    for r in cp.regions:
        T = view_transform(geo, r.tcp_pose)
        light = view_render_light(geo, r.tcp_pose, cam)
        assert light is not None
        shot = sim.render(surface, K, T, SIZE, options=replace(light, noise_seed=1, dof=False)).image
        clipped = shot.max(axis=2) >= 252
        plain = region_mask(surface, T, cam).image > 0
        masked = region_mask(surface, T, cam, light=light).image > 0
        assert not (masked & ~plain).any()  # the glare cut only removes
        before += int((clipped & plain).sum())
        after += int((clipped & masked).sum())
    assert before > 50  # there is glare to remove on this part in this light
    assert after <= 0.02 * before, (before, after)
    # The light-aware plan's views show far less of it, masks or no masks: they were chosen for glare-free surface.
    aware = plan_for_cell(stl, geo, seed=0, area_per_sample_mm2=100.0)
    shown = 0
    for r in aware.regions:
        T = view_transform(geo, r.tcp_pose)
        light = view_render_light(geo, r.tcp_pose, cam)
        shot = sim.render(surface, K, T, SIZE, options=replace(light, noise_seed=1, dof=False)).image
        shown += int(((shot.max(axis=2) >= 252) & (region_mask(surface, T, cam).image > 0)).sum())
    assert shown < 0.25 * before, (shown, before)


@pytest.mark.slow
def test_rehearsal_predicts_each_region_before_the_robot_moves(tmp_path):
    """The twin rehearses the part's capture in a scratch workspace: a region taught off the part is
    predicted to fail (its calibration image shows no part), the others come out with their status
    and true error, and nothing of the cell's own workspace is written outside the scratch folder but the
    forecast beside part.toml, which the workbench reads."""
    stl = _workspace(tmp_path, GRIPPER_CELL, _bracket())
    assert runner.invoke(app, ["plan", str(stl), "--part", "5", "-w", str(tmp_path)]).exit_code in (0, 1)
    toml = tmp_path / "calibration" / "part_5" / "part.toml"
    text = toml.read_text()
    blocks = text.split("[[region]]")
    m = re.search(r"tcp_pose = \[([^\]]+)\]", blocks[1])
    v = [float(x) for x in m.group(1).split(",")]
    v[0] += 0.6
    blocks[1] = blocks[1].replace(m.group(0), "tcp_pose = [" + ", ".join(f"{x:.6f}" for x in v) + "]")
    toml.write_text("[[region]]".join(blocks))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    r = runner.invoke(app, ["rehearse", "--part", "5", "--runs", "1", "--json", "-w", str(tmp_path)])
    assert r.exit_code == 1, r.output
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    got = {d["region"]: d for d in doc["regions"]}
    assert got[1]["status"] == "quarantined" and "shows no part" in got[1]["reason"]
    others = [d for k, d in got.items() if k != 1]
    assert len(others) == len(load_part(toml).regions) - 1
    assert all(len(d["statuses"]) == 1 for d in others)
    # Whatever it predicts ok, it measured against the twin's truth, and well.
    assert all(d["true_p95_px"][0] is not None and d["true_p95_px"][0] <= 1.5 for d in others if d["status"] == "ok")
    assert all(d["reason"] for d in others if d["status"] != "ok")  # a failure says why
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    new = [p for p in after if p not in before]
    outside = [p for p in new if p.parts[:3] != (".imgpipe-cache", "rehearsal", "part_5")]
    assert len(new) > 1 and outside == [Path("calibration/part_5/rehearsal.json")], outside
    assert toml.read_text() == "[[region]]".join(blocks)  # part.toml itself is left as it was
    side, stale, problem = read_forecast(Workspace(tmp_path), 5)
    assert (stale, problem) == (False, "") and side[1]["status"] == "quarantined"
    assert {k: d["status"] for k, d in side.items()} == {d["region"]: d["status"] for d in doc["regions"]}


def test_grip_poses_dodge_glare_by_their_roll(tmp_path):
    """In the manual cell the panel is fixed in the camera's frame, so turning the part about the
    optical axis moves its mirror image: with the light, each view takes the reachable roll that
    mirrors the panel on the fewest of its samples (never more than the light-blind first roll)."""
    from imgpipe.geometry.light import camera_in_base, view_light
    from imgpipe.plan.gripper import glare_samples, grip_poses
    from imgpipe.sim import make_vane

    stl = _workspace(tmp_path, GRIPPER_CELL, make_vane())
    geo = cell_geometry(load_cell(tmp_path / "cell.toml"))
    blind = plan_for_cell(stl, geo, seed=0, area_per_sample_mm2=100.0, check_reach=False).result
    light = view_light(geo.light, camera_in_base(geo.mount, (), camera_pose_mm=geo.camera_pose), blind.camera.focus_mm)
    a, _ = grip_poses(blind, camera_pose_mm=geo.camera_pose, grip_offset_mm=geo.grip_offset)
    b, _ = grip_poses(blind, camera_pose_mm=geo.camera_pose, grip_offset_mm=geo.grip_offset, light=light)
    ga = {p.view: int(glare_samples(blind, p.view, p.roll_rad, *light).sum()) for p in a}
    gb = {p.view: int(glare_samples(blind, p.view, p.roll_rad, *light).sum()) for p in b}
    assert set(gb) >= set(ga)  # still every reachable view
    assert all(gb[v] <= ga[v] for v in ga)
    assert sum(gb.values()) < 0.5 * sum(ga.values()), (ga, gb)


def test_a_mesh_whose_origin_leaves_half_of_it_to_the_gripper_is_warned_about(tmp_path):
    """The gripper's side is what lies below the part frame's x-y plane: a box centred on its origin
    gives half its surface to the gripper (warned), the same box standing on its origin a sixth."""
    (tmp_path / "cell.toml").write_text(GRIPPER_CELL)
    geo = cell_geometry(load_cell(tmp_path / "cell.toml"))
    box = trimesh.creation.box(extents=(60.0, 40.0, 30.0))
    centred = plan_for_cell(box, geo, check_reach=False, seed=0, area_per_sample_mm2=20.0)
    warned = [n for n in centred.result.notes if n.startswith("warning:") and "gripper's side" in n]
    assert len(warned) == 1 and re.search(r"\b(4[5-9]|5[0-5])%", warned[0]), centred.result.notes
    box.apply_translation((0.0, 0.0, 15.0))
    standing = plan_for_cell(box, geo, check_reach=False, seed=0, area_per_sample_mm2=20.0)
    assert not [n for n in standing.result.notes if "gripper's side" in n], standing.result.notes
    # and the plan leaves out what the note says: the bottom face only (60x40 of 10,800 mm^2 = 22 %)
    held = 1.0 - standing.result.inspectable.mean()
    assert 0.18 < held < 0.27, held
