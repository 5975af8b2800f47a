"""Part 1's demo on the twin: the manual cell (part_in_gripper) rendering the vane, checked against
the mesh (trimesh's ray caster) and the truth; the calibration pose the pose warp derives."""

import hashlib
import json
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import imgpipe
from imgpipe import sim
from imgpipe.capture import waypoints as wp
from imgpipe.cli import app
from imgpipe.config import edit_toml, load_workspace_cell, load_workspace_part
from imgpipe.core.masks import rasterize
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.imageio import read_image
from imgpipe.geometry.camera import CameraModel
from imgpipe.robot import kinematics as K
from imgpipe.workspace import Workspace

pytest.importorskip("moderngl")
trimesh = pytest.importorskip("trimesh")
try:  # like the browser test without Chromium: skip, saying what to install (scripts/setup.sh does, as root)
    sim.renderer_info()
except sim.RendererUnavailable as _e:
    pytest.skip(str(_e), allow_module_level=True)

from imgpipe import demo  # noqa: E402
from imgpipe.dataset import twin  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SIZE = (624, 416)
VANE = sim.VaneParams(n_chord=64, n_span=32)


def _rays(T, K_, px):
    """Rays (origins, unit directions; part frame, mm) through image px (n, 2) of a view T_camera_part."""
    d_cam = np.c_[(px[:, 0] - K_[0, 2]) / K_[0, 0], (px[:, 1] - K_[1, 2]) / K_[1, 1], np.ones(len(px))]
    d = d_cam @ T[:3, :3]  # camera -> part: R^T d
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.repeat(sim.camera_centre_in_part(T)[None], len(px), axis=0), d


def test_the_shipped_demo_is_the_manual_cell_looking_at_the_vane():
    """Each committed waypoint, placed by the cell's fixed camera and grip, looks at the mesh from the
    planner's standoff, and its mask lies on the part (judged by the ray caster, not the renderer)."""
    ws = Workspace(ROOT)
    cell = load_workspace_cell(ws)
    assert (cell.camera, cell.robot, cell.sim_camera.scene, cell.mount) == ("sim", "sim", "mesh", "part_in_gripper")
    part = load_workspace_part(ws, 1)
    assert part.mesh is not None and part.mesh.name == demo.MESH_NAME
    assert len(part.regions) >= 10 and wp.problems(part) == []
    mesh = trimesh.load(part.mesh)
    K_ = sim.intrinsics(CameraModel(), (6240, 4160))
    rng = np.random.default_rng(0)
    centre_depths = []
    for r in part.regions:
        np.testing.assert_allclose(K.fk(r.waypoint), K.pose_to_matrix(r.tcp_pose), atol=1e-6)
        T = twin.cell_camera_part(sim, cell, part, r.tcp_pose)
        o, d = _rays(T, K_, np.array([[(6240 - 1) / 2, (4160 - 1) / 2]]))
        loc, ray, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
        assert len(loc), f"region {r.id}: the optical axis misses the part"
        centre_depths.append(float(np.linalg.norm(loc[0] - o[0])))
        img = read_image(r.mask.path, allow_gray=True).image if r.mask.kind == "image" else None
        m = rasterize(r.mask, (6240, 4160), image=img)
        ys, xs = np.nonzero(m[::16, ::16])
        pick = rng.choice(len(xs), size=min(200, len(xs)), replace=False)
        px = np.c_[xs[pick] * 16, ys[pick] * 16].astype(float)
        o, d = _rays(T, K_, px)
        hit = mesh.ray.intersects_any(o, d)
        assert hit.mean() >= 0.98, (r.id, hit.mean())  # the edge pixels: the renderer's 4x-coarse silhouette
    depths = np.array(centre_depths)
    # The planner puts the focus (300 mm) on a surface point at the image centre; where another part of
    # the vane is in front of it, the centre ray stops earlier (at most 1.5 depths of field here: a
    # flank of the root block, which the region's mask leaves out with the rest of what is out of focus).
    assert np.median(np.abs(depths - 300.0)) < 0.1 and (np.abs(depths - 300.0) < 35.0).all(), depths
    assert (np.abs(depths - 300.0) > 1.0).sum() <= len(depths) // 4, depths


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    ws = demo.write_workspace(tmp_path_factory.mktemp("demo"), scene="mesh", size=SIZE, regions=[1, 2, 3],
                              vane=VANE, area_per_sample_mm2=200.0)
    # Across parts (the default individual_share: the calibration part and this run's part have their own
    # grain). The demo names its runs (demo-1, demo-calibration), and the names seed the visits, so every
    # run of this test sees the same capture.
    return ws, demo.run_demo(ws, yes=True, reshoot=0)


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_a_new_demo_workspace_and_the_same_seeds_give_the_same_shots_and_statuses(demo_run, tmp_path):
    ws, res = demo_run
    again = demo.write_workspace(tmp_path / "again", scene="mesh", size=SIZE, regions=[1, 2, 3], vane=VANE,
                                 area_per_sample_mm2=200.0)
    res2 = demo.run_demo(again, yes=True, reshoot=0)
    assert res.capture.plan.run == res2.capture.plan.run == "demo-1"
    part, part2 = load_workspace_part(ws, 1), load_workspace_part(again, 1)
    assert [_sha(part.calibration_target(r.id)) for r in part.regions] == \
        [_sha(part2.calibration_target(r.id)) for r in part2.regions]
    shots = sorted(p.name for p in res.capture.run_dir.glob("region_*.jpg"))
    assert shots and shots == sorted(p.name for p in res2.capture.run_dir.glob("region_*.jpg"))
    assert [_sha(res.capture.run_dir / f) for f in shots] == [_sha(res2.capture.run_dir / f) for f in shots]
    rows = [(r.region, r.status, r.reason, r.true_err_p95_px) for r in read_dataset_manifest(ws.dataset_dir(1, "demo-1"))]
    assert rows == [(r.region, r.status, r.reason, r.true_err_p95_px)
                    for r in read_dataset_manifest(again.dataset_dir(1, "demo-1"))]
    # A second demo in the same workspace is the next visit, not a copy of the first.
    assert again.free_run_names(1, "demo-", 2) == ["demo-2", "demo-3"]


def test_part_1s_demo_renders_the_vane_and_measures_itself_against_the_truth(demo_run):
    ws, res = demo_run
    assert res.scene == "mesh" and not res.gt_error_px
    assert sum(res.counts.values()) == 3 and res.counts.get("ok", 0) >= 2, res.counts
    ok = {r.region for r in res.processed.records if r.status.value == "ok"}
    assert ok <= set(res.true_error_px)
    for k in ok:
        mean, p95 = res.true_error_px[k]
        assert 0 < mean <= p95 < 1.0, (k, res.true_error_px[k])
    # The shots did miss their poses (so there was something to register): the truth says by how much.
    part = load_workspace_part(ws, 1)
    run_dir = res.capture.run_dir
    moved = []
    for r in part.regions:
        cal = sim.read_truth(part.calibration_target(r.id))["T_camera_part"]
        shot = sim.read_truth(run_dir / f"region_{r.id:02d}.jpg")["T_camera_part"]
        moved.append(np.linalg.norm(shot[:3, 3] - cal[:3, 3]))
    assert max(moved) > 0.5, moved  # mm


def test_the_demo_command_prints_the_true_error_per_region(demo_run):
    ws, _ = demo_run
    r = CliRunner().invoke(app, ["demo", "--json", "-w", str(ws.root)], env={"COLUMNS": "80"})
    assert r.exit_code in (0, 1), r.output  # 1: a region quarantined after its re-shoots (a verdict, not a crash)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["gt_error_px"] == {} and sorted(out["true_error_px"]) == ["1", "2", "3"]
    run = Path(out["dataset"]) if Path(out["dataset"]).is_absolute() else ws.root / out["dataset"]
    rows = {str(x.region): x for x in read_dataset_manifest(run)}
    for k, (mean, p95) in out["true_error_px"].items():  # what the manifest says, rounded
        assert abs(mean - rows[k].true_err_mean_px) < 1e-3 and abs(p95 - rows[k].true_err_p95_px) < 1e-3
    assert "true registration error" in r.output


def test_the_pose_warp_derives_the_calibration_pose_from_the_robot_and_the_mount(demo_run, tmp_path):
    """The calibration image's T_camera_part comes from its pose record (written when the calibration run installed it)
    and cell.toml;
    the truth (test only) agrees far inside the robot's repeatability (1.5 mm, 0.8 deg 1-sigma)."""
    ws, _ = demo_run
    part = load_workspace_part(ws, 1)
    for r in part.regions:
        T, source = twin.calibration_pose(part, r.id)
        truth = sim.read_truth(part.calibration_target(r.id))["T_camera_part"]
        assert source == "recorded"
        assert np.abs(T[:3, 3] - truth[:3, 3]).max() < 0.01  # mm
        assert np.abs(T[:3, :3] - truth[:3, :3]).max() < 1e-5
    # The record is beside the image: without the calibration runs' journals the pose is the same.
    T1, _ = twin.calibration_pose(part, 1)
    alone = Workspace(tmp_path / "alone")
    shutil.copytree(ws.root, alone.root, ignore=shutil.ignore_patterns("runs", "capture", "dataset"))
    assert twin.calibration_pose(load_workspace_part(alone, 1), 1)[1] == "recorded"
    np.testing.assert_array_equal(twin.calibration_pose(load_workspace_part(alone, 1), 1)[0], T1)
    # It records this image: a record of another image (the image replaced by hand), or of no finite pose, is not used.
    record = alone.part_dir(1) / "region_01.pose.json"
    rec = json.loads(record.read_text())
    assert rec["sha256"] == hashlib.sha256(part.calibration_target(1).read_bytes()).hexdigest() and len(rec["tcp_pose"]) == 6
    for bad in ({**rec, "sha256": "0" * 64}, {**rec, "tcp_pose": [float("nan")] * 6}, {**rec, "tcp_pose": [1e9] * 6}):
        record.write_text(json.dumps(bad))
        assert twin.calibration_pose(load_workspace_part(alone, 1), 1)[1] == "taught"
    # Without records or journals (images made before runs were kept): the taught pose.
    copy = Workspace(tmp_path / "ws")
    shutil.copytree(ws.root, copy.root, ignore=shutil.ignore_patterns("runs", "capture", "dataset", "*.pose.json"))
    p2 = load_workspace_part(copy, 1)
    T, source = twin.calibration_pose(p2, 1)
    assert source == "taught"
    np.testing.assert_allclose(T, sim.read_truth(p2.calibration_target(1))["T_camera_part"], atol=1e-3)
    # A real cell has no truth: the pose warp still has its calibration pose.
    for f in copy.part_dir(1).glob("*.truth.json"):
        f.unlink()
    assert twin.calibration_pose(p2, 1) is not None
    # A cell without a layout gives the pose warp nothing to go on (homography only).
    text = copy.cell_toml.read_text().replace('mount = "part_in_gripper"\n', "").replace('scene = "mesh"', 'scene = "flat"')
    copy.cell_toml.write_text(text)
    assert twin.calibration_pose(p2, 1) is None


def test_the_worker_gets_the_calibration_pose_in_its_task_and_climbs_to_nothing(demo_run, monkeypatch):
    """The parent resolves each region's calibration pose once (cell.toml, the calibration run's journal)
    and the ShotTask carries it: the worker's pose warp runs without a workspace, a cell or a journal."""
    from imgpipe.dataset import regions, shot

    ws, res = demo_run
    part = load_workspace_part(ws, 1)
    tasks = shot.ShotTasks(part, workspace=ws, cache_dir=None)
    region = part.regions[0].id
    task = tasks.task(res.capture.run_dir / f"region_{region:02d}.jpg", region, None)
    T, source = twin.calibration_pose(part, region)
    assert task.calibration_pose is not None and task.calibration_pose[1] == source == "recorded"
    np.testing.assert_array_equal(np.array(task.calibration_pose[0]), T)

    def climbed(*a, **k):
        raise AssertionError("the worker looked for the calibration pose itself")

    monkeypatch.setattr(twin, "calibration_pose", climbed)
    monkeypatch.setattr(twin, "calibration_shot_pose", climbed)
    monkeypatch.setattr(twin, "load_workspace_cell", climbed)
    monkeypatch.setattr(Workspace, "of_part_folder", climbed)
    monkeypatch.setattr(regions, "_worker_regions", {})
    monkeypatch.setattr(twin, "_cache", {})
    record = shot.run_shot(task)
    assert record.true_err_mean_px is not None, record.reason  # the twin ran, from the task's pose


def test_a_mesh_part_without_the_twin_extras_is_announced_not_silent(monkeypatch):
    monkeypatch.setattr(twin, "_warned", set())
    monkeypatch.delattr(imgpipe, "sim")
    monkeypatch.setitem(sys.modules, "imgpipe.sim", None)  # importing it raises ImportError, as without moderngl
    with pytest.warns(RuntimeWarning, match=r"homography only .*pip install 'imgpipe\[sim\]'"):
        assert twin._sim() is None
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        assert twin._sim() is None
    assert not got  # once per process, not once per shot


def _copied_run(ws, name):
    """The demo's capture run copied under another name (its shot list renamed too), to process again."""
    src = ws.capture_dir(1) / "demo-1"
    dst = ws.capture_dir(1) / name
    shutil.copytree(src, dst)
    man = json.loads((dst / "manifest.json").read_text())
    man["run"] = name
    (dst / "manifest.json").write_text(json.dumps(man))
    return dst


def test_an_unreadable_truth_sidecar_is_said_once_per_run_not_left_silent(demo_run, monkeypatch):
    from imgpipe.dataset.process import process_run

    ws, res = demo_run
    assert res.processed.warnings == []  # readable truths: nothing to say (capture --process, live)
    run = _copied_run(ws, "bad-truth")
    for f in sorted(run.glob("region_*.truth.json")):
        f.write_text("{not json")
    monkeypatch.setattr(twin, "_cache", {})
    res = process_run(run, workspace=ws, workers=1, report=False)
    measured = [r for r in res.records if r.registration is not None and r.registration.matrix is not None]
    assert len(measured) >= 2, [(r.file, r.reason) for r in res.records]
    assert all(r.true_err_mean_px is None and r.true_err_p95_px is None for r in res.records)
    assert len(res.warnings) == 1, res.warnings  # once per run, not once per shot
    w = res.warnings[0]
    assert "true error not measured" in w and "truth.json: not a readable truth file" in w and "\n" not in w
    assert f"(and {len(measured) - 1} more shot" in w
    # the CLI says it in one line, above the table
    r = CliRunner().invoke(app, ["process", str(run), "-w", str(ws.root), "--workers", "1", "--force"],
                           env={"COLUMNS": "80"})
    assert r.exit_code in (0, 1), r.output
    assert sum(line.startswith("warning: ") and "true error not measured" in line
               for line in r.output.splitlines()) == 1, r.output


def test_an_unreadable_calibration_truth_keeps_the_pose_warp_and_says_why_the_true_error_is_empty(demo_run, monkeypatch):
    from imgpipe.dataset.process import process_run

    ws, _ = demo_run
    part = load_workspace_part(ws, 1)
    region = part.regions[0].id
    cal_truth = sim.truth_path(part.calibration_target(region))
    saved = cal_truth.read_bytes()
    run = _copied_run(ws, "bad-cal-truth")
    try:
        cal_truth.write_text("[]")
        monkeypatch.setattr(twin, "_cache", {})
        built = []
        real = twin._build
        monkeypatch.setattr(twin, "_build", lambda *a, **k: built.append(real(*a, **k)) or built[-1])
        res = process_run(run, workspace=ws, workers=1, report=False)
    finally:
        cal_truth.write_bytes(saved)
    rec = next(r for r in res.records if r.region == region)
    tw = next(t for t in built if t is not None and t.truth_problem)
    assert tw.err_T is None and "calibration image's truth" in tw.truth_problem  # the pose warp still has its region
    assert rec.registration.matrix is not None and rec.true_err_mean_px is None, rec.reason
    assert len(res.warnings) == 1 and "calibration image's truth" in res.warnings[0], res.warnings
    others = [r for r in res.records if r.region != region and r.status.written]
    assert others and all(r.true_err_mean_px is not None for r in others)  # the other regions are measured
