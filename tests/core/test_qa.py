"""Image QA metrics against shots with known blur, exposure and glare (imgpipe.synth makes them on purpose)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from imgpipe.dataset.records import Status
from imgpipe import synth
from imgpipe.core import qa
from imgpipe.core.qa import QAThresholds
from imgpipe.config import load_part
from imgpipe.config import load_workspace_part

SIZE = (640, 480)


@pytest.fixture(scope="module")
def clean():
    """Calibration-like view of a region and an elliptical mask covering most of it."""
    img = synth.render_view(1, 3, size=SIZE, seed=4)
    mask = np.zeros(img.shape[:2], np.uint8)
    cv2.ellipse(mask, (SIZE[0] // 2, SIZE[1] // 2), (280, 200), 10, 0, 360, 1, -1)
    return img, mask.astype(bool)


@pytest.fixture(scope="module")
def reference(clean):
    img, mask = clean
    cal = synth.degrade(img, seed=1, noise_sigma=1.0)
    return qa.sharpness(cal, mask)


def test_keys_and_self_ratio(clean):
    img, mask = clean
    m = qa.measure(img, mask, reference_sharpness=qa.sharpness(img, mask))
    assert tuple(m) == qa.METRICS
    assert m["sharpness_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert qa.judge(m, QAThresholds()) == []


def test_blur_lowers_sharpness_ratio_and_is_flagged(clean, reference):
    img, mask = clean
    ratios = []
    for sigma in (0.0, 0.6, 1.2, 2.5):
        shot = synth.degrade(img, seed=2, noise_sigma=1.0, blur_sigma=sigma)
        ratios.append(qa.measure(shot, mask, reference_sharpness=reference)["sharpness_ratio"])
    # Same noise level as the reference and no blur: the ratio is about 1.
    assert ratios[0] == pytest.approx(1.0, abs=0.1)
    assert all(a > b for a, b in zip(ratios, ratios[1:])), ratios
    assert ratios[-1] < 0.3
    t = QAThresholds()
    sharp = qa.judge({"sharpness_ratio": ratios[0]}, t)
    blurred = qa.judge({"sharpness_ratio": ratios[-1]}, t)
    assert sharp == []
    assert len(blurred) == 1 and blurred[0].startswith("blurred")


def test_sharpness_does_not_mistake_exposure_for_blur(clean, reference):
    img, mask = clean
    base = qa.measure(synth.degrade(img, seed=3), mask, reference_sharpness=reference)
    dim = qa.measure(synth.degrade(img, seed=3, gain=0.6), mask, reference_sharpness=reference)
    # A 0.6 gain scales the Laplacian by 0.6 and its variance by 0.36; normalised, it stays.
    assert dim["sharpness_ratio"] == pytest.approx(base["sharpness_ratio"], rel=0.05)
    assert dim["luma_p50"] == pytest.approx(0.6 * base["luma_p50"], abs=1.5)
    assert dim["luma_p99"] == pytest.approx(0.6 * base["luma_p99"], abs=1.5)


def test_mask_edge_is_not_detail():
    img = np.zeros((200, 300, 3), np.uint8)
    mask = np.zeros((200, 300), bool)
    mask[40:160, 50:250] = True
    img[mask] = 128  # flat inside, black outside: a strong step along the mask border
    assert qa.sharpness(img, mask) == 0.0
    assert qa.tenengrad(img, mask) == 0.0


def test_exposure_percentiles_and_clipping_exact():
    # Luma ramp 0..199 over 200 columns, every row the same: percentiles are known.
    ramp = np.tile(np.arange(200, dtype=np.uint8), (50, 1))
    img = cv2.merge([ramp] * 3)
    mask = np.ones(ramp.shape, bool)
    t = QAThresholds(dark_level=9, bright_level=190)
    m = qa.measure(img, mask, reference_sharpness=None, thresholds=t)
    assert m["luma_p1"] == pytest.approx(np.percentile(np.arange(200), 1))
    assert m["luma_p50"] == pytest.approx(99.5)
    assert m["luma_p99"] == pytest.approx(np.percentile(np.arange(200), 99))
    assert m["clipped_dark"] == pytest.approx(10 / 200)  # levels 0..9
    assert m["clipped_bright"] == pytest.approx(10 / 200)  # levels 190..199
    assert m["glare_fraction"] == pytest.approx(10 / 200)  # grey = white in every channel here
    assert m["glare_blob_px"] == 10 * 50
    assert math.isnan(m["sharpness_ratio"])
    lenient = dict(max_glare_fraction=0.06, max_glare_blob_px=500, dark_level=9, bright_level=190)
    reasons = qa.judge(m, QAThresholds(max_clipped_dark=0.04, max_clipped_bright=0.06, **lenient))
    assert [r.split(":")[0] for r in reasons] == ["clipped shadows"]


def test_under_and_over_exposure_flagged(clean, reference):
    img, mask = clean
    t = QAThresholds()
    under = qa.measure(synth.degrade(img, seed=5, gain=0.12, noise_sigma=1.0), mask, reference_sharpness=reference)
    over = qa.measure(synth.degrade(img, seed=5, gain=2.2, noise_sigma=1.0), mask, reference_sharpness=reference)
    ok = qa.measure(synth.degrade(img, seed=5, noise_sigma=1.0), mask, reference_sharpness=reference)
    assert under["luma_p50"] < t.min_median_luma
    assert over["luma_p50"] > t.max_median_luma and over["clipped_bright"] > 0.5
    assert any(r.startswith("underexposed") for r in qa.judge(under, t))
    reasons_over = qa.judge(over, t)
    assert any(r.startswith("overexposed") for r in reasons_over)
    assert any(r.startswith("clipped highlights") for r in reasons_over)
    assert qa.judge(ok, t) == []


def test_glare_blobs_known_areas():
    img = np.full((120, 160, 3), 100, np.uint8)
    mask = np.zeros((120, 160), bool)
    mask[10:110, 10:150] = True
    img[20:30, 20:30] = 255  # 100 px blob
    img[60:65, 100:105] = 255  # 25 px blob
    img[60:65, 120:125] = (255, 255, 200)  # bright but not white in every channel: not glare
    img[0:8, 0:8] = 255  # outside the mask
    m = qa.measure(img, mask, reference_sharpness=None)
    assert m["glare_blob_px"] == 100
    assert m["glare_fraction"] == pytest.approx(125 / mask.sum())
    t = QAThresholds(max_glare_blob_px=99, max_glare_fraction=0.5)
    assert [r.split(":")[0] for r in qa.judge(m, t)] == ["glare spot"]
    assert qa.judge(m, QAThresholds(max_glare_blob_px=100, max_glare_fraction=0.5, max_clipped_bright=0.5)) == []


def test_synthetic_glare_is_flagged(clean, reference):
    img, mask = clean
    t = QAThresholds()
    with_glare = qa.measure(synth.degrade(img, seed=11, glare=2, noise_sigma=1.0), mask, reference_sharpness=reference)
    without = qa.measure(synth.degrade(img, seed=11, noise_sigma=1.0), mask, reference_sharpness=reference)
    assert without["glare_fraction"] == 0 and without["glare_blob_px"] == 0
    assert with_glare["glare_blob_px"] > t.max_glare_blob_px
    reasons = qa.judge(with_glare, t)
    assert any(r.startswith("glare spot") for r in reasons)
    # Glare is a local defect: it does not make the region look blurred.
    assert not any(r.startswith("blurred") for r in reasons)


def test_judge_reads_manifest_strings_and_skips_missing():
    t = QAThresholds()
    row = {"sharpness_ratio": "0.31", "luma_p50": "", "glare_fraction": "nan", "glare_blob_px": "61"}
    reasons = qa.judge(row, t)
    assert [r.split(":")[0] for r in reasons] == ["blurred", "glare spot"]


def test_per_part_thresholds_override(tmp_path):
    cal = tmp_path / "calibration" / "part_7"
    cal.mkdir(parents=True)
    (cal / "part.toml").write_text(
        '[part]\nid = 7\n\n[qa]\nmin_sharpness_ratio = 0.25\nmax_glare_blob_px = 500\n\n'
        '[[region]]\nid = 1\ncalibration = "region_01.jpg"\nmask = { rect = [0, 0, 10, 10] }\n'
    )
    part = load_part(cal / "part.toml")
    metrics = {"sharpness_ratio": 0.4, "glare_blob_px": 300}
    assert len(qa.judge(metrics, QAThresholds())) == 2
    assert qa.judge(metrics, part.qa) == []
    assert part.qa.max_clipped_dark == QAThresholds().max_clipped_dark  # the rest keep their defaults


def test_bad_masks_raise():
    img = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="shape"):
        qa.measure(img, np.ones((9, 10), bool), reference_sharpness=None)
    with pytest.raises(ValueError, match="empty"):
        qa.measure(img, np.zeros((10, 10), bool), reference_sharpness=None)


# --------------------------------------------------------------------------- through the pipeline


@pytest.fixture(scope="module")
def fixture_ws(tmp_path_factory):
    root = tmp_path_factory.mktemp("qa_ws")
    truth = synth.make_fixture_set(root, size=(780, 520), seed=0)
    return root, truth


def test_pipeline_flags_known_defects_and_strict_quarantines(fixture_ws, tmp_path):
    """Shots of region 1 made on purpose: sharp, defocused, with glare, dark; processed by imgpipe.dataset.process."""
    from imgpipe.dataset import process
    from imgpipe.workspace import Workspace

    root, truth = fixture_ws
    toml = root / "calibration" / "part_1" / "part.toml"
    text = toml.read_text()
    # per-part override: this part wants a brighter median than the default 25
    toml.write_text(text.replace("[processing]", "[qa]\nmin_median_luma = 60.0\n\n[processing]", 1))
    try:
        part = load_workspace_part(Workspace(root), 1)
    finally:
        toml.write_text(text)
    H = np.asarray(truth["shots"]["region_01.jpg"]["H"])
    view = synth.render_view(1, 1, size=(780, 520), H=H, seed=0)
    cases = {
        "sharp": dict(noise_sigma=2.0),
        "defocused": dict(noise_sigma=2.0, blur_sigma=1.5),
        "glare": dict(noise_sigma=2.0, glare=2),
        "dark": dict(noise_sigma=1.0, gain=0.4),
    }
    rows = {}
    for name, kw in cases.items():
        p = tmp_path / f"{name}.jpg"
        cv2.imwrite(str(p), synth.degrade(view, seed=7, jpeg_quality=92, **kw))
        rows[name] = process.process_shot(p, part, 1, out_path=tmp_path / f"{name}.png")
    kinds = {n: {r.split(":")[0] for r in rec.reason.split("; ") if r} for n, rec in rows.items()}
    assert rows["sharp"].status == Status.OK and kinds["sharp"] == set()
    assert rows["defocused"].status == Status.FLAGGED and "blurred" in kinds["defocused"]
    assert rows["glare"].status == Status.FLAGGED and {"glare", "glare spot"} <= kinds["glare"]
    assert "blurred" not in kinds["glare"]
    assert rows["dark"].status == Status.FLAGGED and kinds["dark"] == {"underexposed"}
    for name, rec in rows.items():
        # the metrics are in the record, and a flagged shot is still written
        assert rec.qa["luma_p50"] > 0 and (tmp_path / f"{name}.png").is_file()
    assert rows["defocused"].qa["sharpness_ratio"] < 0.3 < rows["sharp"].qa["sharpness_ratio"]
    # --strict: the same defocused shot is quarantined and not written
    strict = process.process_shot(tmp_path / "defocused.jpg", part, 1, out_path=tmp_path / "strict.png", strict=True)
    assert strict.status == Status.QUARANTINED and "blurred" in strict.reason
    assert not (tmp_path / "strict.png").exists()


def test_thresholds_are_range_checked_when_built():
    assert QAThresholds(dark_level=0, max_clipped_dark=1.0).dark_level == 0
    with pytest.raises(ValueError, match=r"QAThresholds.max_clipped_dark must be >= 0 and <= 1; got 1.5"):
        QAThresholds(max_clipped_dark=1.5)
    with pytest.raises(ValueError, match=r"QAThresholds.bright_level must be >= 0 and <= 255"):
        QAThresholds(bright_level=300)
    with pytest.raises(ValueError, match="min_sharpness_ratio"):
        QAThresholds(min_sharpness_ratio=math.nan)  # NaN is inside no range
