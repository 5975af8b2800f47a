"""Calibration run (install, backups, resume) and the mask preview."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from imgpipe.capture import calibrate as cal
from imgpipe import preview
from imgpipe.camera.sim import SimCamera
from imgpipe.imageio import read_image, sha256_file
from imgpipe.robot.sim import SimRobot
from imgpipe.config import load_workspace_part, load_workspace_cell

from simcell import SIZE, tiny_ws  # noqa: E402


def devices(ws, robot_faults=None):
    cell = load_workspace_cell(ws)
    robot = SimRobot(cell.sim_robot.model_copy(update={"faults": robot_faults or {}}))
    robot.connect()
    cam = SimCamera(cell.sim_camera)
    cam.open()
    return cell, robot, cam


def test_calibration_installs_the_nominal_views_and_records_them(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = devices(ws)
    res = cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    assert res.installed == [1, 2, 3] and res.backup_dir is None and not res.fault
    part = load_workspace_part(ws, 1)
    run_dir = ws.part_dir(1) / "runs" / res.run.plan.run
    recs = [r for r in (run_dir / "journal.jsonl").read_text().splitlines()]
    shots = [json.loads(r) for r in recs if '"event":"shot"' in r]
    assert [s["region"] for s in shots] == [1, 2, 3]
    for r, s in zip(part.regions, shots):
        assert r.calibration.is_file() and r.calibration.name == f"region_{r.id:02d}.jpg"
        assert sha256_file(r.calibration) == s["sha256"]
        # The calibration image is the region's own frame: the sim rendered it with H = identity.
        np.testing.assert_allclose(json.loads(s["exif"]["sim_H"]), np.eye(3))
        assert s["joints"] is not None and s["tcp_pose"] is not None
    assert not list(ws.part_dir(1).glob(".incoming-*"))
    assert cal.missing_calibration(ws, 1) == []
    assert cal.plan_calibration(ws, 1, cell=cell, only_missing=True) is None


def test_recalibration_keeps_the_previous_set_as_a_dated_backup(tmp_path):
    ws = tiny_ws(tmp_path, 2)
    cell, robot, cam = devices(ws)
    cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    old = {p.name: sha256_file(p) for p in ws.part_dir(1).glob("region_*.jpg")}
    # Make the old set distinguishable from the new one.
    cam2 = SimCamera(cell.sim_camera.model_copy(update={"seed": 7}))
    cam2.open()
    res = cal.run_calibration(ws, 1, robot=robot, camera=cam2, cell=cell)
    assert res.backup_dir is not None and res.backup_dir.name.startswith("backup-")
    backed = {p.name: sha256_file(p) for p in res.backup_dir.glob("region_*.jpg")}
    assert backed == old
    new = {p.name: sha256_file(p) for p in ws.part_dir(1).glob("region_*.jpg")}
    assert set(new) == set(old) and all(new[k] != old[k] for k in new)


def test_only_missing_shoots_just_those(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = devices(ws)
    cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    keep = sha256_file(ws.part_dir(1) / "region_01.jpg")
    (ws.part_dir(1) / "region_02.jpg").unlink()
    plan = cal.plan_calibration(ws, 1, cell=cell, only_missing=True)
    assert plan.regions == [2]
    res = cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell, plan=plan)
    assert res.installed == [2] and res.backup_dir is None
    assert sha256_file(ws.part_dir(1) / "region_01.jpg") == keep


def test_a_fault_leaves_the_existing_set_untouched_and_the_next_run_resumes(tmp_path):
    ws = tiny_ws(tmp_path, 3)
    cell, robot, cam = devices(ws)
    cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    old = {p.name: sha256_file(p) for p in ws.part_dir(1).glob("region_*.jpg")}
    cell, robot, cam = devices(ws, robot_faults={"protective_stop": [1]})
    cam = SimCamera(cell.sim_camera.model_copy(update={"seed": 3}))
    cam.open()
    res = cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    assert res.fault["kind"] == "protective_stop" and res.missing == [2, 3] and res.installed == []
    assert {p.name: sha256_file(p) for p in ws.part_dir(1).glob("region_*.jpg")} == old
    staging = list(ws.part_dir(1).glob(".incoming-*"))
    assert len(staging) == 1 and (staging[0] / "region_01.jpg").is_file()
    # Next call: resumes the staging folder, shoots regions 2 and 3 only, installs all three.
    cell, robot, _ = devices(ws)
    plan = cal.plan_calibration(ws, 1, cell=cell)
    assert plan.regions == [2, 3] and plan.done == [1]
    res = cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell, plan=plan)
    assert res.installed == [1, 2, 3] and sorted(n for n in res.backed_up if n.endswith('.jpg')) == sorted(old)
    # each replaced image's pose record goes with it, and the new ones record the new images
    assert sorted(n for n in res.backed_up if n.endswith('.pose.json')) == sorted(n.replace('.jpg', '.pose.json') for n in old)
    assert all((ws.part_dir(1) / n.replace('.jpg', '.pose.json')).is_file() for n in old)
    assert not list(ws.part_dir(1).glob(".incoming-*"))


def test_masks_preview_outlines_each_mask(tmp_path):
    ws = tiny_ws(tmp_path, 4)  # rect, circle, polygon, image
    cell, robot, cam = devices(ws)
    cal.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell)
    # Region 4's mask image gets the wrong size: reported, the others still previewed.
    bad = ws.masks_dir(1) / "region_04.png"
    cv2.imwrite(str(bad), np.full((10, 10), 255, np.uint8))
    rows = preview.preview_masks(ws, 1)
    assert [r.kind for r in rows] == ["rect", "circle", "polygon", "image"]
    assert rows[3].problem and "mask image is 10x10 px" in rows[3].problem and rows[3].output is None
    r1 = rows[0]
    x, y, w, h = (int(v) for v in load_workspace_part(ws, 1).region(1).mask.rect)
    assert r1.bbox == (x, y, w, h) and r1.coverage == pytest.approx(w * h / (SIZE[0] * SIZE[1]))
    img = read_image(r1.output).image
    src = read_image(ws.part_dir(1) / "region_01.jpg").image
    green = (img[..., 1].astype(int) - img[..., 0] > 120) & (img[..., 1].astype(int) - img[..., 2] > 120)
    ys, xs = np.nonzero(green)
    # The outline runs along the rectangle's edges (JPEG: within a pixel or two).
    assert abs(xs.min() - x) <= 2 and abs(xs.max() - (x + w - 1)) <= 2 and abs(ys.min() - y) <= 2
    # Outside the mask the image is dimmed, inside it is the calibration image.
    assert img[2:y - 3, 2:x - 3].mean() < 0.6 * src[2:y - 3, 2:x - 3].mean()
    inner = (slice(y + 5, y + h - 5), slice(x + 5, x + w - 5))
    assert abs(float(img[inner].mean()) - float(src[inner].mean())) < 3
