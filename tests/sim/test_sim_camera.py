"""The sim camera's mesh scene: both cell layouts placed from cell.toml at the robot's actual pose, truth beside
every image, per-run defects, determinism, and one-line errors instead of a fallback to the flat scene."""

import hashlib
import json

import cv2
import numpy as np
import pytest

from imgpipe import sim
from imgpipe.camera import CameraError, ShotView, make_camera
from imgpipe.camera.exif import exposure_problems
from imgpipe.camera.sim import SimCamera
from imgpipe.config import CameraSettings, ConfigError, load_cell, load_workspace_cell
from imgpipe.robot import kinematics as kin
from imgpipe.workspace import Workspace

pytest.importorskip("moderngl")
try:  # like the browser test without Chromium: skip, saying what to install (scripts/setup.sh does, as root)
    sim.renderer_info()
except sim.RendererUnavailable as _e:
    pytest.skip(str(_e), allow_module_level=True)

W, H = 624, 416
PART_POS = np.array([500.0, 0.0, 0.0])  # mm, base frame
EYE = np.array([-40.0, -304.0, 85.0])  # part frame, mm: 300 mm off the pressure side
TARGET = np.array([0.0, 0.0, 80.0])


@pytest.fixture(scope="module")
def vane_stl(tmp_path_factory):
    p = tmp_path_factory.mktemp("vane") / "vane.stl"
    p.write_bytes(sim.make_vane(sim.VaneParams(n_chord=48, n_span=24)).export(file_type="stl"))
    return p


def _T(pos_mm, rotvec=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rotvec, float))[0]
    T[:3, 3] = pos_mm
    return T


def _tcp(T_base_cam):
    """UR pose (m, rad) of a 4x4 in mm."""
    M = T_base_cam.copy()
    M[:3, 3] /= 1000.0
    return [float(x) for x in kin.matrix_to_pose(M)]


def _nominal_tcp_camera_on_arm():
    return _tcp(_T(PART_POS) @ np.linalg.inv(sim.look_at(EYE, TARGET)))


def _workspace(tmp_path, vane_stl, *, cell_extra="", part_extra="pose = { position_mm = [500.0, 0.0, 0.0] }",
               mesh='mesh = "vane.stl"', mount='mount = "camera_on_arm"', tcp=None, waypoint=None):
    root = tmp_path / "ws"
    (root / "calibration" / "part_1").mkdir(parents=True)
    (root / "calibration" / "part_1" / "vane.stl").write_bytes(vane_stl.read_bytes())
    tcp = tcp or _nominal_tcp_camera_on_arm()
    (root / "calibration" / "part_1" / "part.toml").write_text(
        f'[part]\nid = 1\nname = "vane"\n{mesh}\n{part_extra}\n\n[[region]]\nid = 1\ncalibration = "region_01.jpg"\n'
        f"mask = {{ rect = [0, 0, {W}, {H}] }}\ntcp_pose = {json.dumps(tcp)}\n"
        + (f"waypoint = {json.dumps(waypoint)}\n" if waypoint is not None else "")
    )
    (root / "cell.toml").write_text(
        f'camera = "sim"\nrobot = "sim"\n{mount}\n{cell_extra}\n'
        + ('[motion]\ntcp_offset = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n' if "camera_on_arm" in mount else "")
        + f'[sim_camera]\nscene = "mesh"\nwidth = {W}\nheight = {H}\n'
        f"defects = 60\n"
    )
    ws = Workspace(root)
    return ws, load_workspace_cell(ws)


def _camera(ws, cell):
    cam = make_camera(cell, workspace=ws)
    cam.open()
    cam.apply_settings(CameraSettings())
    return cam


def _silhouette(path):
    img = cv2.imdecode(np.fromfile(str(path), np.uint8), cv2.IMREAD_GRAYSCALE)
    return img > 40


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_camera_on_arm_renders_the_part_from_the_actual_pose(tmp_path, vane_stl):
    ws, cell = _workspace(tmp_path, vane_stl)
    cam = _camera(ws, cell)
    assert "mesh scene (camera_on_arm)" in cam.describe()
    nominal = _nominal_tcp_camera_on_arm()
    miss = _T([3.0, -2.0, 1.0], [0.0, 0.0, 0.02])  # a repeatability miss in the tool frame, exaggerated
    actual = _scaled(nominal, miss)
    run = tmp_path / "run1"
    run.mkdir()
    shot = cam.capture(run, "region_01", view=ShotView(1, 1, nominal, actual))
    truth = sim.read_truth(shot.primary.path)
    assert shot.exif["sim_truth"] == "region_01.truth.json" and not exposure_problems(shot.exif, CameraSettings())
    T_expected = np.linalg.inv(_mm(actual)) @ _T(PART_POS)
    np.testing.assert_allclose(truth["T_camera_part"], T_expected, atol=1e-9)
    np.testing.assert_allclose(truth["K"], sim.intrinsics(size=(W, H)), atol=1e-9)
    assert truth["pose"]["from"] == "robot" and truth["size"] == [W, H]
    # The image is the part seen from the actual pose, not the nominal one.
    surf = sim.surface_mesh(sim.make_vane(sim.VaneParams(n_chord=48, n_span=24)))
    K = truth["K"]
    at_actual = sim.render_geometry(surf, K, truth["T_camera_part"], (W, H)).mask
    at_nominal = sim.render_geometry(surf, K, sim.look_at(EYE, TARGET), (W, H)).mask
    seen = _silhouette(shot.primary.path)
    assert _iou(seen, at_actual) > 0.97
    assert _iou(seen, at_nominal) < _iou(seen, at_actual) - 0.02


def _mm(tcp):
    T = kin.pose_to_matrix(tcp)
    T[:3, 3] *= 1000.0
    return T


def _scaled(nominal, miss_mm):
    return _tcp(_mm(nominal) @ miss_mm)


def test_part_in_gripper_places_the_part_at_the_tcp(tmp_path, vane_stl):
    # The fixed camera and a grip offset chosen so the view is the camera_on_arm one: the same truth.
    grip = _T([0.0, 0.0, 120.0], [0.0, 0.3, 0.0])  # TCP -> part
    T_base_cam = _T([100.0, 200.0, 900.0], [np.pi, 0.0, 0.0])
    T_base_part = T_base_cam @ sim.look_at(EYE, TARGET)
    tcp = _tcp(T_base_part @ np.linalg.inv(grip))
    rv = lambda T: [float(x) for x in cv2.Rodrigues(T[:3, :3])[0][:, 0]]  # noqa: E731
    pos = lambda T: json.dumps([float(x) for x in T[:3, 3]])  # noqa: E731
    extra = (f"[camera_pose]\nposition_mm = {pos(T_base_cam)}\nrotvec_rad = {rv(T_base_cam)}\n"
             f"[grip_offset]\nposition_mm = {pos(grip)}\nrotvec_rad = {rv(grip)}\n")
    ws, cell = _workspace(tmp_path, vane_stl, mount='mount = "part_in_gripper"', cell_extra=extra, part_extra="", tcp=tcp)
    cam = _camera(ws, cell)
    shot = cam.capture(tmp_path, "region_01", view=ShotView(1, 1, tcp, tcp))
    truth = sim.read_truth(shot.primary.path)
    np.testing.assert_allclose(truth["T_camera_part"], sim.look_at(EYE, TARGET), atol=1e-6)
    # A slip of the part in the gripper (the actual TCP) moves the part in front of the fixed camera.
    actual = _scaled(tcp, _T([2.0, 0.0, 0.0]))
    truth2 = sim.read_truth(cam.capture(tmp_path, "region_02", view=ShotView(1, 1, tcp, actual)).primary.path)
    moved = np.linalg.inv(truth["T_camera_part"]) @ truth2["T_camera_part"]
    np.testing.assert_allclose(np.linalg.norm(truth2["T_camera_part"][:3, 3] - truth["T_camera_part"][:3, 3]), 2.0, atol=1e-6)
    assert not np.allclose(moved, np.eye(4))


def test_calibration_shot_uses_the_taught_pose_and_has_no_defects(tmp_path, vane_stl):
    ws, cell = _workspace(tmp_path, vane_stl)
    cam = _camera(ws, cell)
    truth = sim.read_truth(cam.capture(tmp_path, "region_01", view=ShotView(1, 1)).primary.path)
    assert truth["pose"]["from"] == "region tcp_pose" and truth["defects"] == []
    np.testing.assert_allclose(truth["T_camera_part"], sim.look_at(EYE, TARGET), atol=1e-6)


def test_defects_per_run_and_determinism(tmp_path, vane_stl):
    ws, cell = _workspace(tmp_path, vane_stl)
    nominal = _nominal_tcp_camera_on_arm()

    def shoot(run, stem="region_01"):
        cam = _camera(ws, cell)
        d = tmp_path / run
        d.mkdir(exist_ok=True)
        shot = cam.capture(d, stem, view=ShotView(1, 1, nominal, nominal))
        t = sim.truth_path(shot.primary.path)
        return hashlib.sha256(shot.primary.path.read_bytes()).hexdigest(), json.loads(t.read_text())

    a1, t1 = shoot("runA")
    a2, t2 = shoot("runA")
    b, tb = shoot("runB")
    assert a1 == a2 and t1 == t2  # same seed, same run: same bytes
    assert t1["defects"] and any(d["visible_px"] > 0 for d in t1["defects"])
    assert a1 != b and [d["centre_mm"] for d in t1["defects"]] != [d["centre_mm"] for d in tb["defects"]]


def test_flat_stays_the_default(tmp_path):
    (tmp_path / "cell.toml").write_text('camera = "sim"\nrobot = "sim"\n')
    cell = load_cell(tmp_path / "cell.toml")
    assert cell.sim_camera.scene == "flat" and cell.mount is None
    assert "flat scene" in make_camera(cell).describe()


@pytest.mark.parametrize("case, expect", [
    ("no_mesh_key", "key 'part.mesh': missing"),
    ("mesh_missing", "mesh file not found"),
    ("no_pose", "key 'part.pose': missing, and cell.toml has no [part_pose]"),
    ("inside", "is inside the part"),
])
def test_scene_errors_are_one_line(tmp_path, vane_stl, case, expect):
    kw = {}
    tcp = None
    if case == "no_mesh_key":
        kw["mesh"] = ""
    elif case == "mesh_missing":
        kw["mesh"] = 'mesh = "nothere.stl"'
    elif case == "no_pose":
        kw["part_extra"] = ""
    elif case == "inside":
        tcp = _tcp(_T(PART_POS) @ np.linalg.inv(sim.look_at([0.0, 0.0, 10.0], [0.0, 0.0, 80.0])))  # in the root block
    ws, cell = _workspace(tmp_path, vane_stl, tcp=tcp, **kw)
    cam = _camera(ws, cell)
    with pytest.raises(CameraError) as e:
        cam.capture(tmp_path, "region_01", view=ShotView(1, 1))
    assert e.value.code == "scene" and expect in str(e.value) and "\n" not in str(e.value)
    assert not list(tmp_path.glob("region_01*"))  # nothing written, no flat fallback


def test_missing_renderer_is_a_one_line_error_at_open(tmp_path, vane_stl, monkeypatch):
    ws, cell = _workspace(tmp_path, vane_stl)

    def unavailable():
        raise sim.RendererUnavailable("sim renderer: no headless OpenGL (EGL) context (x); install the Debian "
                                      "packages libegl1 libegl-mesa0 libgl1-mesa-dri")

    monkeypatch.setattr(sim, "renderer_info", unavailable)
    cam = make_camera(cell, workspace=ws)
    with pytest.raises(CameraError, match="libegl1 libegl-mesa0 libgl1-mesa-dri") as e:
        cam.open()
    assert e.value.code == "scene"
    with pytest.raises(CameraError, match="needs the cell's mount"):
        SimCamera(cell.sim_camera).open()  # a mesh scene without its cell


def test_cell_keys_are_checked(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text('camera = "sim"\nrobot = "sim"\n[sim_camera]\nscene = "mesh"\n')
    with pytest.raises(ConfigError, match="key 'mount': missing"):
        load_cell(p)
    p.write_text('camera = "sim"\nrobot = "sim"\nmount = "part_in_gripper"\n[camera_pose]\n[sim_camera]\nscene = "mesh"\n')
    with pytest.raises(ConfigError, match="key 'grip_offset': missing"):
        load_cell(p)
    p.write_text('camera = "sim"\nrobot = "sim"\nmount = "camera_on_arm"\n[part_pose]\nposition_mm = [0, 0, nan]\n')
    with pytest.raises(ConfigError, match="key 'part_pose.position_mm': expected"):
        load_cell(p)
    p.write_text('camera = "sim"\nrobot = "sim"\nmount = "camera_on_ram"\n')
    with pytest.raises(ConfigError, match="did you mean 'camera_on_arm'"):
        load_cell(p)


def test_calibration_run_installs_the_truth_beside_the_image(tmp_path, vane_stl):
    from imgpipe.capture import calibrate
    from imgpipe.robot.sim import SimRobot

    tcp = _nominal_tcp_camera_on_arm()
    q = kin.ik_nearest(kin.pose_to_matrix(tcp), [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
    assert q is not None
    ws, cell = _workspace(tmp_path, vane_stl, waypoint=[float(x) for x in q])
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    cam = make_camera(cell, workspace=ws)
    cam.open()
    res = calibrate.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell, yes=True)
    assert res.installed == [1]
    img = ws.part_dir(1) / "region_01.jpg"
    truth = sim.read_truth(img)
    assert truth["image"] == "region_01.jpg" and truth["pose"]["from"] == "region tcp_pose"
    np.testing.assert_allclose(truth["T_camera_part"], sim.look_at(EYE, TARGET), atol=1e-6)
    assert not list((ws.part_dir(1) / "runs").rglob("*.truth.json"))  # moved, not copied
    # A second calibration backs the old image up together with its truth and its pose record.
    res2 = calibrate.run_calibration(ws, 1, robot=robot, camera=cam, cell=cell, yes=True)
    assert sorted(res2.backed_up) == ["region_01.jpg", "region_01.pose.json", "region_01.truth.json"]
    assert sim.read_truth(img)["T_camera_part"].shape == (4, 4)


def test_capture_run_renders_every_shot_at_the_robots_actual_pose(tmp_path, vane_stl):
    from imgpipe.capture import engine as capture
    from imgpipe.capture.journal import Journal
    from imgpipe.capture.shots import ShotService
    from imgpipe.robot.sim import SimRobot

    tcp = _nominal_tcp_camera_on_arm()
    q = kin.ik_nearest(kin.pose_to_matrix(tcp), [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
    ws, cell = _workspace(tmp_path, vane_stl, waypoint=[float(x) for x in q])
    robot = SimRobot(cell.sim_robot)  # the default repeatability error: 1.5 mm, 0.8 deg
    robot.connect()
    cam = make_camera(cell, workspace=ws)
    cam.open()
    plan = capture.plan_capture(ws, 1, cell=cell, run="r1")
    res = capture.CaptureEngine(plan, robot=robot, shooter=ShotService(cam), options=capture.RunOptions(yes=True)).run()
    assert not res.fault
    shots = Journal(plan.run_dir).records("shot")
    assert len(shots) == 1
    for rec in shots:
        truth = sim.read_truth(plan.run_dir / rec["file"])
        np.testing.assert_allclose(truth["pose"]["tcp"], rec["tcp_pose"], atol=1e-12)
        np.testing.assert_allclose(truth["T_camera_part"], np.linalg.inv(_mm(rec["tcp_pose"])) @ _T(PART_POS), atol=1e-9)
        off = np.linalg.norm(truth["T_camera_part"][:3, 3] - sim.look_at(EYE, TARGET)[:3, 3])
        assert 0.05 < off < 15.0  # the repeatability error moved the scene
