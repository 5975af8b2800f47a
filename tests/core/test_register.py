"""imgpipe.core.register: recovered transforms against ground truth, model choice, rejection, caching."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from imgpipe import synth
from imgpipe.core.register import Limits, Reference, corner_error, decompose, plain_recipe, prepare_reference, register

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "workspace"
TRUTH = json.loads((FIXTURES / "truth.json").read_text())
FSIZE = tuple(TRUTH["size"])
#: fixture limits: the part's own (shift scaled to the 1560 px fixture width)
FLIM = Limits(max_shift_px=150.0)


def _similarity(size, rot_deg, shift, scale=1.0):
    w, h = size
    a = math.radians(rot_deg)
    c = np.array([[1, 0, (w - 1) / 2], [0, 1, (h - 1) / 2], [0, 0, 1.0]])
    S = np.array([[scale * math.cos(a), -scale * math.sin(a), shift[0]],
                  [scale * math.sin(a), scale * math.cos(a), shift[1]], [0, 0, 1.0]])
    return c @ S @ np.linalg.inv(c)


@pytest.fixture(scope="module")
def fixture_refs():
    refs = {}
    for k in range(1, 7):
        img = cv2.imread(str(FIXTURES / f"calibration/part_1/region_{k:02d}.jpg"))
        refs[k] = prepare_reference(img, fine=False)
    return refs


def _shot(name):
    return cv2.imread(str(FIXTURES / "capture/part_1/fixture" / name))


def test_fixture_shots_register_within_tolerance(fixture_refs):
    tol = TRUTH["tolerances"]["corner_error_px"]
    errs = []
    for name, s in sorted(TRUTH["shots"].items()):
        r = register(_shot(name), fixture_refs[s["region"]], limits=FLIM)
        assert r.ok, (name, r.reason)
        e = corner_error(r.matrix, np.array(s["H"]), FSIZE)
        errs.append(e)
        assert e <= tol, (name, e)
        # reported geometry agrees with the truth's
        g = decompose(np.array(s["H"]), FSIZE)
        assert r.rotation_deg == pytest.approx(g["rotation_deg"], abs=0.02)
        assert r.shift_px[0] == pytest.approx(g["shift_x_px"], abs=0.5)
        assert r.inliers >= FLIM.min_inliers and 0 < r.inlier_ratio <= 1 and r.rmse_px < 0.5
        assert np.allclose(json.loads(json.dumps(r.to_dict()))["matrix"], r.matrix)
    print("fixture corner errors px:", [round(e, 3) for e in errs])
    assert np.mean(errs) <= tol / 2


@pytest.mark.parametrize("model", ["similarity", "affine", "homography"])
def test_each_model_recovers_its_own_kind_of_transform(model):
    size = (1560, 1040)
    Hs = _similarity(size, 1.7, (21.0, -13.5), 1.004)
    if model == "affine":
        Hs = Hs @ np.array([[1.004, 0.003, 0], [0, 0.997, 0], [0, 0, 1.0]])
    if model == "homography":
        Hs = synth.random_transform(np.random.default_rng(7), size, perspective=3e-6)
    calib = synth.degrade(synth.render_view(3, 1, size=size), seed=1, noise_sigma=1.5)
    shot = synth.degrade(synth.render_view(3, 1, size=size, H=Hs), seed=2, noise_sigma=2, blur_sigma=0.6,
                         jpeg_quality=90)
    ref = prepare_reference(calib, fine=False)
    r = register(shot, ref, model=model, limits=FLIM)
    assert r.ok and r.model == model, r.reason
    assert corner_error(r.matrix, Hs, size) < 0.3
    if model == "homography":
        # the simpler model cannot represent it: its error is far larger
        rs = register(shot, ref, model="similarity", limits=FLIM)
        assert corner_error(rs.matrix, Hs, size) > 3 * corner_error(r.matrix, Hs, size) + 0.3


def test_auto_keeps_similarity_for_a_pure_similarity_shot():
    size = (1560, 1040)
    Hs = _similarity(size, -2.2, (-30.0, 17.0))
    calib = synth.degrade(synth.render_view(3, 2, size=size), seed=1, noise_sigma=1.5)
    shot = synth.degrade(synth.render_view(3, 2, size=size, H=Hs), seed=3, noise_sigma=2, blur_sigma=0.5)
    r = register(shot, prepare_reference(calib, fine=False), limits=FLIM)
    assert r.ok and r.model == "similarity", (r.model, r.reason)
    assert corner_error(r.matrix, Hs, size) < 0.3


@pytest.mark.slow
def test_full_size_tilt_is_detected_by_auto():
    """6240x4160: a 0.2 deg camera tilt (f = 70 mm) moves the corners ~5 px; auto must use a homography."""
    size = synth.FULL_SIZE
    nominal = [0.4, -0.1, 0.3, math.pi, 0.0, 0.0]
    T = synth._pose_matrix(nominal)
    R = T[:3, :3] @ cv2.Rodrigues(np.array([math.radians(0.2), math.radians(0.1), math.radians(0.6)]))[0]
    actual = list(T[:3, 3] + T[:3, :3] @ [0.0008, -0.0005, 0.0]) + list(cv2.Rodrigues(R)[0].ravel())
    H = synth.camera_homography(nominal, actual)
    assert decompose(H, size)["nonaffine_px"] > 2.0
    calib = synth.degrade(synth.render_view(4, 1, size=size), seed=1, noise_sigma=1.5)
    shot = synth.degrade(synth.render_view(4, 1, size=size, H=H), seed=2, noise_sigma=2.0, blur_sigma=0.8,
                         jpeg_quality=92)
    # production path: both decoded at 1/2 scale (area average == DCT-domain reduction)
    half = lambda x: cv2.resize(x, (size[0] // 2, size[1] // 2), interpolation=cv2.INTER_AREA)
    ref = prepare_reference(half(calib), scale=0.5, full_size=size, fine=False)
    r = register(half(shot), ref, scale=0.5)
    assert r.ok, r.reason
    assert r.model == "homography"
    err = corner_error(r.matrix, H, size)
    assert err <= 1.0, err
    # and at 1/4 scale too
    quarter = cv2.resize(shot, (size[0] // 4, size[1] // 4), interpolation=cv2.INTER_AREA)
    r4 = register(quarter, ref, scale=0.25)
    assert r4.ok and r4.model == "homography" and corner_error(r4.matrix, H, size) <= 1.0


def test_blank_and_saturated_shots_are_rejected(fixture_refs):
    ref = fixture_refs[1]
    blank = np.full((FSIZE[1], FSIZE[0], 3), 128, np.uint8)
    noisy_blank = synth.degrade(blank, seed=1, noise_sigma=1.0, blur_sigma=1.5)
    saturated = cv2.convertScaleAbs(_shot("region_01.jpg"), alpha=6.0)
    for img in (blank, noisy_blank, saturated):
        r = register(img, ref, limits=FLIM)
        assert not r.ok and r.matrix is None
        assert r.reason.startswith("too few features (")


def test_wrong_region_is_rejected(fixture_refs):
    for shot_region, ref_region in ((1, 2), (6, 4)):
        r = register(_shot(f"region_{shot_region:02d}.jpg"), fixture_refs[ref_region], limits=FLIM)
        assert not r.ok, (shot_region, ref_region)
        assert "inlier" in r.reason or "no consistent fit" in r.reason


def test_implausible_rotation_is_rejected_with_values(fixture_refs):
    H = _similarity(FSIZE, 14.0, (5.0, -3.0))
    shot = synth.degrade(synth.render_view(1, 2, size=FSIZE, H=H), seed=9, noise_sigma=2.0)
    lim = Limits(max_shift_px=600.0, max_rotation_deg=10.0)
    r = register(shot, fixture_refs[2], limits=lim)
    assert not r.ok
    assert r.reason.startswith("rotation 14.0 deg exceeds limit 10.0 deg"), r.reason
    # the fit itself is right, only implausible
    assert corner_error(r.matrix, H, FSIZE) < 1.0
    # with a looser limit it passes
    assert register(shot, fixture_refs[2], limits=Limits(max_shift_px=600.0, max_rotation_deg=20.0)).ok


def test_shift_and_scale_limits(fixture_refs):
    s = TRUTH["shots"]["region_04.jpg"]
    shift = math.hypot(*(decompose(np.array(s["H"]), FSIZE)[k] for k in ("shift_x_px", "shift_y_px")))
    r = register(_shot("region_04.jpg"), fixture_refs[4], limits=Limits(max_shift_px=shift / 2))
    assert not r.ok and r.reason.startswith("shift ") and "exceeds limit" in r.reason
    r = register(_shot("region_04.jpg"), fixture_refs[4], limits=Limits(max_shift_px=150, max_nonaffine_px=0.01))
    assert not r.ok and r.reason.startswith("non-affine distortion")


def test_reference_round_trip(fixture_refs):
    ref = fixture_refs[3]
    assert Reference.from_bytes(ref.to_bytes()).kp_fine is None or ref.kp_fine is not None
    ref.fine_features()  # the low-texture retry's features travel too
    data = ref.to_bytes()
    back = Reference.from_bytes(data)
    assert back.full_size == ref.full_size and back.feat_scale == ref.feat_scale
    for k in ("kp", "desc", "refine_image", "patches", "kp_fine", "desc_fine"):
        assert np.array_equal(getattr(back, k), getattr(ref, k)), k
        assert getattr(back, k).dtype == getattr(ref, k).dtype, k
    a = register(_shot("region_03.jpg"), ref, limits=FLIM)
    b = register(_shot("region_03.jpg"), back, limits=FLIM)
    assert np.allclose(a.matrix, b.matrix, atol=1e-9) and a.model == b.model
    with pytest.raises(ValueError):
        Reference.from_bytes(b"not a reference")
    assert b"pickle" not in data[:200]


def test_register_is_deterministic(fixture_refs):
    shot = _shot("region_05.jpg")
    a = register(shot, fixture_refs[5], limits=FLIM)
    ref2 = Reference.from_bytes(fixture_refs[5].to_bytes())  # fresh FLANN index
    b = register(shot, ref2, limits=FLIM)
    assert np.array_equal(a.matrix, b.matrix)


def test_shape_mismatch_is_a_clear_error(fixture_refs):
    with pytest.raises(ValueError, match="should be"):
        register(np.zeros((100, 100, 3), np.uint8), fixture_refs[1], scale=1.0)


def test_low_texture_beats_plain_recipe():
    """Machined-looking surfaces (regular grooves, few defects) at 3120x2080 given at 1/2 scale.

    The second case is blurred and noisy enough that the coarse SIFT stage
    fails and the finer-feature retry has to rescue it.
    """
    size = (3120, 2080)
    half = lambda x: cv2.resize(x, (size[0] // 2, size[1] // 2), interpolation=cv2.INTER_AREA)
    D = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1.0]])
    ours, plain, stages = [], [], []
    for part, region, blur, noise in ((5, 1, 0.6, 2.0), (7, 3, 1.5, 4.0)):
        calib = synth.degrade(synth.render_view(part, region, size=size, low_texture=True), seed=1, noise_sigma=1.5)
        H = synth.random_transform(np.random.default_rng(region), size)
        shot = synth.degrade(synth.render_view(part, region, size=size, H=H, low_texture=True), seed=2,
                             noise_sigma=noise, blur_sigma=blur, gain=0.9, jpeg_quality=90)
        r = register(half(shot), prepare_reference(half(calib), scale=0.5, full_size=size), scale=0.5,
                     limits=Limits(max_shift_px=300))
        ours.append(corner_error(r.matrix, H, size) if r.ok else np.inf)
        stages.append(r.stage)
        Hp, _, _ = plain_recipe(half(shot), half(calib))
        plain.append(corner_error(np.linalg.inv(D) @ Hp @ D, H, size) if Hp is not None else np.inf)
    print("low texture corner error px, ours:", np.round(ours, 3), stages, "plain:", np.round(plain, 3))
    assert max(ours) <= 1.0
    assert np.mean(ours) < np.mean(plain)


def test_fine_retry_rescues_a_shot_the_coarse_stage_cannot_fit(monkeypatch):
    """Cripple the coarse stage (30 shot features): the finer-feature retry, guided
    by the coarse estimate, must still deliver a sub-pixel fit."""
    import imgpipe.core.register as reg

    size = (3120, 2080)
    half = lambda x: cv2.resize(x, (size[0] // 2, size[1] // 2), interpolation=cv2.INTER_AREA)
    calib = synth.degrade(synth.render_view(7, 3, size=size, low_texture=True), seed=1, noise_sigma=1.5)
    H = synth.random_transform(np.random.default_rng(3), size)
    shot = synth.degrade(synth.render_view(7, 3, size=size, H=H, low_texture=True), seed=2,
                         noise_sigma=4.0, blur_sigma=1.5, gain=0.9, jpeg_quality=90)
    ref = prepare_reference(half(calib), scale=0.5, full_size=size)
    monkeypatch.setattr(reg, "_MAX_SHOT_FEATURES", 30)
    r = register(half(shot), ref, scale=0.5, limits=Limits(max_shift_px=300))
    assert r.ok and r.stage == "fine", r.reason
    assert corner_error(r.matrix, H, size) <= 1.0


REAL = ["brick", "grass", "camera", "coffee", "astronaut", "rocket"]


def _real(name):
    import skimage.data

    img = getattr(skimage.data, name)()
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)


def test_real_photographs_at_least_as_well_as_plain_recipe():
    """Photographs nobody here made (scikit-image's bundled data), warped by known homographies."""
    ours_ok = plain_ok = 0
    ours_err, plain_err = [], []
    rng = np.random.default_rng(11)
    for name in REAL:
        img = _real(name)
        h, w = img.shape[:2]
        size = (w, h)
        # the calibration photo, and a shot that moved: photometric change + noise + JPEG
        H = synth.random_transform(rng, size, max_rot_deg=4.0, max_shift_px=600.0, perspective=4e-6)
        shot = cv2.warpPerspective(img, H, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REFLECT)
        shot = synth.degrade(shot, seed=3, gain=0.93, noise_sigma=2.0, blur_sigma=0.5, jpeg_quality=88)
        r = register(shot, prepare_reference(img, fine=False), limits=Limits(max_shift_px=0.2 * w, max_nonaffine_px=0.2 * w,
                                                                 min_inliers=15))
        Hp, _, ni = plain_recipe(shot, img)
        eo = corner_error(r.matrix, H, size) if r.ok else np.inf
        ep = corner_error(Hp, H, size) if Hp is not None and ni >= 15 else np.inf
        ours_ok += eo <= 1.0
        plain_ok += ep <= 1.0
        ours_err.append(eo)
        plain_err.append(ep)
    print("real photos corner error px\n ours ", np.round(ours_err, 3), "\n plain", np.round(plain_err, 3))
    assert ours_ok >= plain_ok
    assert ours_ok >= len(REAL) - 1
    assert np.median(ours_err) <= np.median(plain_err)


def test_limits_are_range_checked_when_built():
    assert Limits(max_shift_px=1e-3).max_shift_px == 1e-3
    with pytest.raises(ValueError, match=r"Limits.max_scale_change must be > 0 and < 1; got 1.0"):
        Limits(max_scale_change=1.0)
    with pytest.raises(ValueError, match=r"Limits.min_inliers must be >= 4 and <= 1000000; got 3"):
        Limits(min_inliers=3)
    with pytest.raises(AttributeError):
        Limits().max_shift_px = 5.0  # frozen: a part's limits cannot change under a running batch


def test_model_names_have_one_home():
    from typing import get_args

    from imgpipe.cli import core as cli_core
    from imgpipe.config import Processing
    from imgpipe.core.register import MODEL_NAMES

    assert MODEL_NAMES == ("auto", "similarity", "affine", "homography")
    assert get_args(Processing.model_fields["model"].annotation) == MODEL_NAMES
    assert tuple(m.value for m in cli_core.Model) == MODEL_NAMES  # --model lists exactly these
    with pytest.raises(ValueError, match="auto, similarity, affine or homography"):
        register(np.zeros((64, 64), np.uint8), None, model="perspective")


def test_auto_model_f_test_matches_scipy():
    """The closed-form F(4, dof) survival function used by the auto model choice equals scipy's."""
    from scipy.special import fdtrc

    from imgpipe.core._register_fit import _f_survival_4

    for dof in (4, 5, 17, 96, 1000, 20000):
        for F in (1e-6, 0.3, 1.0, 2.5, 7.0, 40.0, 400.0):
            assert _f_survival_4(dof, F) == pytest.approx(float(fdtrc(4, dof, F)), rel=1e-9, abs=1e-300)
