"""Issue 30: every simulated run is a new physical part on a new visit. The sim robot's landing
error, the sensor noise, the light and the part's own surface are seeded by the run (and the
visit's attempt); the same run name and seed reproduce the images byte for byte."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from simcell import flat_ws, one_view_twin_ws, twin_renderer

from imgpipe.camera import ShotView
from imgpipe.camera.sim import SimCamera, variation
from imgpipe.capture import engine as cap
from imgpipe.capture.journal import Journal, ShotTakenRecord
from imgpipe.capture.shots import ShotService
from imgpipe.config import CameraSettings, ConfigError, SimCameraOptions, SimRobotOptions, edit_toml, load_cell
from imgpipe.config import load_workspace_cell
from imgpipe.robot import kinematics as kin
from imgpipe.robot.base import VisitAware
from imgpipe.robot.sim import SimRobot

Q = (0.1, -1.4, 1.5, -1.7, -1.5708, 0.2)  # a reachable waypoint, rad


def _deviation(robot: SimRobot) -> np.ndarray:
    """Actual TCP relative to the commanded one, tool frame: (tx, ty, tz) mm, rotation vector deg."""
    D = np.linalg.inv(kin.pose_to_matrix(robot.nominal_tcp())) @ kin.pose_to_matrix(robot.tcp_pose())
    return np.r_[D[:3, 3] * 1000.0, np.degrees(Rotation.from_matrix(D[:3, :3]).as_rotvec())]


def _visit(robot: SimRobot, run: str, region: int = 1, attempt: int = 1) -> np.ndarray:
    robot.begin_visit(1, run, region, attempt)
    robot.move_joints(Q, speed=1.0, accel=1.0)
    return _deviation(robot)


def test_fifty_visits_land_with_the_configured_one_sigma():
    opts = SimRobotOptions(seed=4, repeatability_mm=(1.5, 1.0, 0.3), repeatability_deg=(0.05, 0.1, 0.8))
    robot = SimRobot(opts)
    robot.connect()
    assert isinstance(robot, VisitAware)
    dev = np.array([_visit(robot, f"part{k:02d}") for k in range(50)])
    sigma = np.r_[opts.repeatability_mm, opts.repeatability_deg]
    z = dev / sigma
    # Pooled over the three axes of each kind (150 draws): 20 % is more than 3 standard errors.
    for name, cols in (("translation", slice(0, 3)), ("rotation", slice(3, 6))):
        rms = float(np.sqrt(np.mean(z[:, cols] ** 2)))
        assert 0.8 <= rms <= 1.2, (name, rms)
    # Per axis (50 draws each): the right sigma on the right axis, not one sigma for all.
    per_axis = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((per_axis > 0.6) & (per_axis < 1.4)), per_axis
    # Fifty different landings, not one replayed.
    assert len({tuple(np.round(d, 9)) for d in dev}) == 50


def test_a_visit_replays_by_its_name_and_a_new_run_or_reshoot_lands_elsewhere():
    a = SimRobot(SimRobotOptions(seed=1))
    b = SimRobot(SimRobotOptions(seed=1))
    a.connect(), b.connect()
    first = _visit(a, "good1", region=3)
    _visit(b, "other", region=1)  # another history in b's process before the same visit
    np.testing.assert_array_equal(_visit(b, "good1", region=3), first)
    assert not np.allclose(_visit(a, "good2", region=3), first)  # a new run: a new landing
    assert not np.allclose(_visit(a, "good1", region=3, attempt=2), first)  # a re-shoot is a new visit
    c = SimRobot(SimRobotOptions(seed=2))
    c.connect()
    assert not np.allclose(_visit(c, "good1", region=3), first)  # the configured seed is part of it


# --------------------------------------------------------------------------- the flat scene, end to end

SIZE = (390, 260)


def _flat_ws(root):
    return flat_ws(root, [1, 2], size=SIZE)


def _capture(ws, run, *, reshoot_region=None):
    """Run ``run`` of part 1 through the engine with fresh devices (a new process would have them)."""
    cell = load_workspace_cell(ws)
    robot = SimRobot(cell.sim_robot)
    robot.connect()
    cam = SimCamera(cell.sim_camera)
    cam.open()
    plan = cap.plan_capture(ws, 1, cell=cell, run=run)
    if reshoot_region is not None:
        plan.steps.append(plan.step_for(reshoot_region, 2))
    res = cap.CaptureEngine(plan, robot=robot, shooter=ShotService(cam), options=cap.RunOptions()).run()
    assert res.fault is None, res.fault
    shots = {(r.region, r.attempt): r for r in Journal(plan.run_dir).read(ShotTakenRecord)}
    return plan.run_dir, shots


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_same_run_name_and_seed_reproduce_the_run_and_another_run_differs(tmp_path):
    ws1, ws2 = _flat_ws(tmp_path / "one"), _flat_ws(tmp_path / "two")
    d1, s1 = _capture(ws1, "good1", reshoot_region=1)
    d2, s2 = _capture(ws2, "good1", reshoot_region=1)
    dB, sB = _capture(ws1, "good2")
    for key, rec in s1.items():
        assert _sha(d1 / rec.file) == _sha(d2 / s2[key].file), key  # byte for byte
        assert rec.pose.tcp_pose == s2[key].pose.tcp_pose
    for region in (1, 2):
        a, b = s1[(region, 1)], sB[(region, 1)]
        assert a.pose.nominal_tcp == b.pose.nominal_tcp and a.pose.tcp_pose != b.pose.tcp_pose  # a new visit: another landing
        assert _sha(d1 / a.file) != _sha(dB / b.file)
    # The re-shoot within the run is a new visit: another landing, another exposure.
    r1, r2 = s1[(1, 1)], s1[(1, 2)]
    assert r1.pose.nominal_tcp == r2.pose.nominal_tcp and r1.pose.tcp_pose != r2.pose.tcp_pose


def test_the_flat_scenes_noise_is_new_on_every_visit_of_the_same_pose(tmp_path):
    cam = SimCamera(SimCameraOptions(width=SIZE[0], height=SIZE[1], light_drift=0.0, reflectance_spread=0.0))
    cam.open()
    cam.apply_settings(CameraSettings())

    def shot(run, attempt, stem):
        s = cam.capture(tmp_path, stem, view=ShotView(1, 1, run=run, attempt=attempt))
        return cv2.imread(str(s.primary.path), cv2.IMREAD_GRAYSCALE).astype(float)

    a, b = shot("r", 1, "a"), shot("r", 2, "b")
    d = a - b
    # Only the noise differs (sigma 2 grey levels per shot, JPEG-smoothed): no offset, a spread.
    assert abs(d.mean()) < 0.2 and 1.0 < d.std() < 4.0, (d.mean(), d.std())


# --------------------------------------------------------------------------- light and the part's draws


def test_light_and_reflectance_stay_in_their_documented_ranges_and_vary():
    o = SimCameraOptions(light_drift=0.03, reflectance_spread=0.05)
    v = [variation(o, ShotView(1, 1, run=f"run{k}", attempt=1), 0) for k in range(40)]
    light = np.array([x.light for x in v])
    refl = np.array([x.reflectance for x in v])
    assert np.all(np.abs(light - 1) <= 0.03) and np.all(np.abs(refl - 1) <= 0.05)
    assert light.std() > 0.01 and refl.std() > 0.015  # uniform on +-d: std d / sqrt(3)
    assert len({x.individual_seed for x in v}) == 40 and len({x.noise_seed for x in v}) == 40
    # The calibration part is one part: every calibration run sees it, under its own light.
    c1, c2 = (variation(o, ShotView(1, 1, run=r, attempt=1, specimen="calibration"), 0) for r in ("t1", "t2"))
    assert (c1.individual_seed, c1.reflectance) == (c2.individual_seed, c2.reflectance)
    assert c1.noise_seed != c2.noise_seed and c1.light != c2.light
    assert c1.individual_seed not in {x.individual_seed for x in v}
    # No run: the camera's own seeds, as before (the fixtures' and goldens' path).
    legacy = variation(o, ShotView(1, 2), 5)
    assert (legacy.light, legacy.reflectance, legacy.individual_share) == (1.0, 1.0, 0.0)
    assert legacy.noise_seed == ((0 * 1000003 + 1) * 10007 + 2) * 101 + 5


@pytest.mark.parametrize("key, value", [("individual_share", 1.5), ("individual_share", -0.1),
                                        ("reflectance_spread", 0.9), ("light_drift", -0.01)])
def test_the_variation_keys_are_range_checked_by_name(tmp_path, key, value):
    (tmp_path / "cell.toml").write_text(f'camera = "sim"\nrobot = "sim"\n[sim_camera]\n{key} = {value}\n')
    with pytest.raises(ConfigError) as e:
        load_cell(tmp_path / "cell.toml")
    assert f"sim_camera.{key}" in str(e.value)


# --------------------------------------------------------------------------- the mesh scene (the twin)


@pytest.fixture(scope="module")
def twin():
    return twin_renderer()


W, H = 480, 320
EYE, TARGET = np.array([-40.0, -304.0, 85.0]), np.array([0.0, 0.0, 80.0])  # part frame, mm
PART_POS = [500.0, 0.0, 0.0]


def _mesh_camera(sim, root, **sim_camera):
    ws, tcp = one_view_twin_ws(root, sim, EYE, TARGET, PART_POS, (W, H), **sim_camera)
    cell = load_workspace_cell(ws)
    cam = SimCamera(cell.sim_camera, cell=cell, workspace=ws)
    cam.open()
    cam.apply_settings(CameraSettings())
    return cam, tcp


def _grey(shot):
    return cv2.imread(str(shot.primary.path), cv2.IMREAD_GRAYSCALE).astype(float)


def _shoot(cam, tcp, out, run, attempt=1, specimen=None):
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{run}_{specimen or ''}_a{attempt}"
    return cam.capture(out, stem, view=ShotView(1, 1, tcp, tcp, run=run, attempt=attempt, specimen=specimen))


def _spread(a, b, on):
    return float((a - b)[on].std())


@pytest.mark.parametrize("share", [0.0, 0.5])
def test_two_runs_of_the_same_part_differ_by_noise_and_their_own_texture(twin, tmp_path, share):
    """At one pose, with light, reflectance and form held: a re-shoot differs by the noise alone; another
    run (another physical part) also by its own grain, by as much as the share says."""
    cam, tcp = _mesh_camera(twin, tmp_path, individual_share=share, light_drift=0.0, reflectance_spread=0.0,
                            form_tolerance_mm=0.0)
    a1 = _grey(_shoot(cam, tcp, tmp_path / "run", "partA"))
    a2 = _grey(_shoot(cam, tcp, tmp_path / "run", "partA", attempt=2))
    b1 = _grey(_shoot(cam, tcp, tmp_path / "run", "partB"))
    on = (a1 > 40) & (a2 > 40) & (a1 < 250)  # on the part, below glare
    assert on.mean() > 0.2
    noise = _spread(a1, a2, on)
    part = _spread(a1, b1, on)
    assert noise > 0.5  # the noise differs between visits
    if share == 0:
        assert part < 1.15 * noise, (part, noise)  # identical parts: only the noise differs
    else:
        assert part > 1.5 * noise, (part, noise)  # the individual texture differs


def test_the_same_run_name_and_seed_give_the_same_bytes_on_a_fresh_camera(twin, tmp_path):
    cam, tcp = _mesh_camera(twin, tmp_path / "ws")
    s1 = _shoot(cam, tcp, tmp_path / "a", "good1")
    cam2, _ = _mesh_camera(twin, tmp_path / "ws")
    cam2.capture(tmp_path / "a", "warm", view=ShotView(1, 1, tcp, tcp, run="other", attempt=3))  # another history
    s2 = _shoot(cam2, tcp, tmp_path / "b", "good1")
    assert _sha(s1.primary.path) == _sha(s2.primary.path)
    t1, t2 = (json.loads(twin.truth_path(s.primary.path).read_text()) for s in (s1, s2))
    assert t1 == t2 and t1["visit"]["run"] == "good1" and t1["visit"]["specimen"] == "good1"


def test_the_calibration_part_is_one_part_with_its_own_grain(twin, tmp_path):
    cam, tcp = _mesh_camera(twin, tmp_path, individual_share=0.5, light_drift=0.0, reflectance_spread=0.0)
    c1 = _grey(_shoot(cam, tcp, tmp_path / "c", "20261224T120000Z", specimen="calibration"))
    c2 = _grey(_shoot(cam, tcp, tmp_path / "c", "20261225T120000Z", specimen="calibration"))
    p = _grey(_shoot(cam, tcp, tmp_path / "c", "calibration"))  # a production run that happens to be named so
    g = _grey(_shoot(cam, tcp, tmp_path / "c", "good1"))
    on = (c1 > 40) & (c2 > 40) & (c1 < 250)
    noise = _spread(c1, c2, on)  # two calibrations: the same part, new exposures
    assert _spread(c1, g, on) > 1.5 * noise  # a production part has its own grain
    assert _spread(c1, p, on) < 1.15 * noise  # specimen "calibration": the calibration part itself


def test_the_run_light_scales_the_image(twin, tmp_path):
    cam, tcp = _mesh_camera(twin, tmp_path, individual_share=0.0, light_drift=0.05, reflectance_spread=0.0)
    runs = [f"drift{k}" for k in range(6)]
    shots = {r: _shoot(cam, tcp, tmp_path / "l", r) for r in runs}
    light = {r: json.loads(twin.truth_path(s.primary.path).read_text())["visit"]["light"] for r, s in shots.items()}
    lo, hi = min(runs, key=light.get), max(runs, key=light.get)
    assert light[hi] / light[lo] > 1.02
    a, b = _grey(shots[lo]), _grey(shots[hi])
    on = (a > 40) & (b < 240)
    measured = float(np.median(b[on] / a[on]))
    assert abs(measured - light[hi] / light[lo]) < 0.01, (measured, light[hi] / light[lo])


def test_share_zero_renders_the_designs_grain_exactly(twin):
    """The renderer: at share 0 the part's own seed changes nothing (today's identical parts);
    above 0 it does, and only through the grain."""
    sim = twin
    surf = sim.surface_mesh(sim.make_vane(sim.VaneParams(n_chord=48, n_span=24)))
    K = sim.intrinsics(size=(W, H))
    T = sim.look_at(EYE, TARGET)

    def img(**kw):
        return sim.render(surf, K, T, (W, H), options=sim.RenderOptions(texture_seed=7, noise_read=0.0,
                                                                         noise_gain=0.0, **kw)).image

    base = img()
    np.testing.assert_array_equal(img(individual_seed=123, individual_share=0.0), base)
    a = img(individual_seed=1, individual_share=1.0).astype(float)
    b = img(individual_seed=2, individual_share=1.0).astype(float)
    on = (a > 40) & (a < 250)
    assert np.abs(a - b)[on].mean() > 1.0
    np.testing.assert_array_equal(img(individual_seed=1, individual_share=1.0), a.astype(np.uint8))
    # The grain's statistics are the design's: the same spread of grey levels on the part.
    sd = [float(cv2.Laplacian(x.astype(np.float32), cv2.CV_32F)[on].std()) for x in (base.astype(float), a, b)]
    assert max(sd) / min(sd) < 1.3, sd


def test_the_flat_scenes_parts_share_less_texture_as_the_share_grows():
    """synth.render_view: share 0 is the design's texture whatever the part's seed; above it two
    parts' fine structure correlates less the larger the share; a part's own texture repeats."""
    from imgpipe import synth

    size = (390, 260)

    def fine(seed, share):
        g = cv2.cvtColor(synth.render_view(1, 2, size=size, individual_seed=seed, individual_share=share),
                         cv2.COLOR_BGR2GRAY).astype(np.float32)
        return cv2.Laplacian(cv2.GaussianBlur(g, (0, 0), 1.0), cv2.CV_32F).ravel()

    design = synth.render_view(1, 2, size=size)
    np.testing.assert_array_equal(synth.render_view(1, 2, size=size, individual_seed=5, individual_share=0.0), design)
    np.testing.assert_array_equal(fine(5, 0.4), fine(5, 0.4))
    corr = [float(np.corrcoef(fine(5, s), fine(6, s))[0, 1]) for s in (0.1, 0.4, 1.0)]
    assert corr[0] > corr[1] > corr[2] and corr[0] > 0.7 and corr[2] < 0.2, corr
    with pytest.raises(ValueError):
        synth.render_view(1, 2, size=size, individual_seed=5, individual_share=1.5)
