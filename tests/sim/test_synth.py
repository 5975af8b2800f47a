"""imgpipe.synth: determinism, geometry of the generated views and homographies, fixture set."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from imgpipe import synth
from imgpipe.config import load_workspace_part, load_workspace_cell

SMALL = (780, 520)
FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "workspace"


def test_render_is_deterministic_and_distinct_per_region():
    a = synth.render_view(1, 1, size=SMALL, seed=0)
    b = synth.render_view(1, 1, size=SMALL, seed=0)
    assert a.shape == (SMALL[1], SMALL[0], 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    other_region = synth.render_view(1, 2, size=SMALL, seed=0)
    other_seed = synth.render_view(1, 1, size=SMALL, seed=1)
    other_part = synth.render_view(2, 1, size=SMALL, seed=0)
    for o in (other_region, other_seed, other_part):
        # independent surfaces: correlation of the detail near zero
        hp = lambda x: cv2.GaussianBlur(x, (0, 0), 1).astype(float) - cv2.GaussianBlur(x, (0, 0), 8)
        ga, go = hp(cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)), hp(cv2.cvtColor(o, cv2.COLOR_BGR2GRAY))
        assert abs(np.corrcoef(ga.ravel(), go.ravel())[0, 1]) < 0.1


def test_render_with_H_is_the_warped_calibration_view():
    # a shot rendered with H equals the calibration view sampled at H @ p (away from the border)
    size = SMALL
    H = np.array([[1.0, 0.0, 12.3], [0.0, 1.0, -7.6], [0.0, 0.0, 1.0]])
    calib = synth.render_view(1, 3, size=size)
    shot = synth.render_view(1, 3, size=size, H=H)
    expect = cv2.warpPerspective(calib, H, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    inner = (slice(40, -40), slice(40, -40))
    diff = np.abs(shot[inner].astype(float) - expect[inner]).mean()
    assert diff < 2.0, diff
    # and it is not trivially equal to the unshifted view
    assert np.abs(shot[inner].astype(float) - calib[inner]).mean() > 4 * diff


def test_perturbed_view_has_real_content_at_borders():
    size = SMALL
    H = synth.random_transform(np.random.default_rng(3), size, max_rot_deg=3, max_shift_px=150)
    shot = synth.render_view(1, 1, size=size, H=H)
    # no constant fill at the borders: the canvas is larger than the view
    for edge in (shot[:3], shot[-3:], shot[:, :3], shot[:, -3:]):
        assert edge.std() > 2.0


def test_render_same_surface_at_any_size():
    big = synth.render_view(1, 4, size=(1560, 1040))
    small = synth.render_view(1, 4, size=SMALL)
    down = cv2.resize(big, SMALL, interpolation=cv2.INTER_AREA)
    assert np.abs(down.astype(float) - small).mean() < 3.0


def test_low_texture_has_fewer_features():
    sift = cv2.SIFT_create()
    n = [len(sift.detect(cv2.cvtColor(synth.render_view(1, 5, size=SMALL, low_texture=lt), cv2.COLOR_BGR2GRAY)))
         for lt in (False, True)]
    assert n[1] < 0.5 * n[0], n


def test_degrade_deterministic_and_effects():
    img = synth.render_view(1, 1, size=SMALL)
    a = synth.degrade(img, seed=4, gain=1.1, noise_sigma=3, blur_sigma=1.0, jpeg_quality=85, glare=2)
    b = synth.degrade(img, seed=4, gain=1.1, noise_sigma=3, blur_sigma=1.0, jpeg_quality=85, glare=2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, synth.degrade(img, seed=5, gain=1.1, noise_sigma=3, blur_sigma=1.0, jpeg_quality=85, glare=2))
    # gain scales the mean
    g = synth.degrade(img, seed=0, gain=1.2)
    assert g.mean() == pytest.approx(min(1.2 * img.mean(), 255), rel=0.03)
    # noise: residual std close to sigma
    n = synth.degrade(img, seed=0, noise_sigma=4.0).astype(float) - img
    assert n.std() == pytest.approx(4.0, rel=0.1)
    # glare saturates some pixels, none without it
    assert (synth.degrade(img, seed=0, glare=3) == 255).all(axis=2).mean() > 0.001
    assert (img == 255).all(axis=2).mean() < 0.0001
    # blur lowers the high-frequency energy
    lap = lambda x: cv2.Laplacian(cv2.cvtColor(x, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var()
    assert lap(synth.degrade(img, seed=0, blur_sigma=1.5)) < 0.5 * lap(img)


def test_random_transform_bounds_and_scaling():
    rng = np.random.default_rng(0)
    for size in ((6240, 4160), (1560, 1040)):
        k = size[0] / 6240
        for _ in range(20):
            H = synth.random_transform(rng, size, max_rot_deg=3.0, max_shift_px=150.0, perspective=1e-6)
            c = np.array([[(size[0] - 1) / 2, (size[1] - 1) / 2]])
            shift = cv2.perspectiveTransform(c.reshape(-1, 1, 2), H).reshape(2) - c[0]
            assert np.abs(shift).max() <= 150 * k * 1.05 + 1e-6
            rot = math.degrees(math.atan2(H[1, 0] - H[0, 1], H[0, 0] + H[1, 1]))
            assert abs(rot) <= 3.0 + 0.05


def test_camera_homography_geometry():
    size = (6240, 4160)
    fx = 70.0 / 36.0 * size[0]
    nominal = [0.4, -0.1, 0.3, math.pi, 0.0, 0.0]
    assert np.allclose(synth.camera_homography(nominal, nominal), np.eye(3), atol=1e-12)
    # camera moved 1 mm along its own x axis: scene content shifts by fx * dx / standoff in x
    T = synth._pose_matrix(nominal)
    moved = T.copy()
    moved[:3, 3] += T[:3, :3] @ [0.001, 0, 0]
    rvec = cv2.Rodrigues(moved[:3, :3])[0].ravel()
    H = synth.camera_homography(nominal, list(moved[:3, 3]) + list(rvec), standoff_m=0.30)
    assert H[0, 2] == pytest.approx(fx * 0.001 / 0.30, rel=1e-6)
    assert abs(H[1, 2]) < 1e-6 and np.allclose(H[:2, :2], np.eye(2), atol=1e-9)
    # 0.2 deg tilt about the tool x axis: pure rotation -> K R K^-1, plane-independent, corners move a few px
    a = math.radians(0.2)
    Rx = cv2.Rodrigues(np.array([a, 0, 0]))[0]
    tilted = T.copy()
    tilted[:3, :3] = T[:3, :3] @ Rx
    rv = cv2.Rodrigues(tilted[:3, :3])[0].ravel()
    H = synth.camera_homography(nominal, list(T[:3, 3]) + list(rv))
    K = np.array([[fx, 0, (size[0] - 1) / 2], [0, 70.0 / 24.0 * size[1], (size[1] - 1) / 2], [0, 0, 1]])
    Hk = K @ Rx @ np.linalg.inv(K)
    assert np.allclose(H, Hk / Hk[2, 2], rtol=1e-9, atol=1e-9)
    # after removing the best similarity, the perspective part at the corners is a few px
    from imgpipe.core.register import decompose

    assert 1.0 < decompose(H, size)["nonaffine_px"] < 10.0


def test_committed_fixture_set_matches_its_truth():
    truth = json.loads((FIXTURES / "truth.json").read_text())
    size = tuple(truth["size"])
    assert size == (1560, 1040)
    total = sum(p.stat().st_size for p in FIXTURES.rglob("*") if p.is_file())
    assert total < 3_000_000
    from imgpipe.workspace import Workspace

    ws = Workspace(FIXTURES)
    part = load_workspace_part(ws, 1)
    assert load_workspace_cell(ws).camera == "sim"
    kinds = {r.mask.kind for r in part.regions}
    assert kinds == {"rect", "circle", "polygon", "image"}
    masks = [cv2.imread(str(r.mask.path), cv2.IMREAD_UNCHANGED) for r in part.regions if r.mask.kind == "image"]
    assert sorted(m.ndim for m in masks) == [2, 3]
    manifest = json.loads((FIXTURES / "capture/part_1/fixture/manifest.json").read_text())
    assert [s["file"] for s in manifest["shots"]] == sorted(truth["shots"])
    for name, s in truth["shots"].items():
        shot = cv2.imread(str(FIXTURES / "capture/part_1/fixture" / name))
        H = np.array(s["H"])
        clean = synth.render_view(1, s["region"], size=size, H=H, low_texture=s["low_texture"])
        # the shot is its truth-H render plus photometric changes; the same view without H is not
        inner = (slice(20, -20), slice(20, -20))
        blur = lambda x: cv2.GaussianBlur(x, (0, 0), 2).astype(float)
        d_true = np.abs(blur(shot)[inner] / blur(shot).mean() - blur(clean)[inner] / blur(clean).mean()).mean()
        unwarped = synth.render_view(1, s["region"], size=size, low_texture=s["low_texture"])
        d_id = np.abs(blur(shot)[inner] / blur(shot).mean() - blur(unwarped)[inner] / blur(unwarped).mean()).mean()
        assert d_true < 0.5 * d_id, (name, d_true, d_id)


def test_make_fixture_set_is_deterministic(tmp_path):
    a = synth.make_fixture_set(tmp_path / "a", size=(390, 260), seed=3)
    b = synth.make_fixture_set(tmp_path / "b", size=(390, 260), seed=3)
    assert a == b
    for p in (tmp_path / "a").rglob("*"):
        if p.is_file():
            assert p.read_bytes() == (tmp_path / "b" / p.relative_to(tmp_path / "a")).read_bytes(), p
