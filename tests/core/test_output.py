"""The composed warp against the plain reference path and known geometry."""

import cv2
import numpy as np
import pytest

from imgpipe.core.masks import MaskSpec, rasterize
from imgpipe.core.output import choose_reduction, output_geometry, reference_output, render_output, scale_matrix

# Stated tolerance of the composed path against the plain path (grey levels, 0..255),
# on a texture with pixel-level noise, the hardest case for resampling.
MAE_TOL = 2.0
P99_TOL = 8


def _texture(w, h, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.add(img, rng.integers(0, 40, (h, w, 3), dtype=np.uint8))


def _similarity(deg, tx, ty, s=1.0, px=0.0):
    a = np.deg2rad(deg)
    return np.array([[s * np.cos(a), -s * np.sin(a), tx], [s * np.sin(a), s * np.cos(a), ty], [px, 0, 1.0]])


def _reduce(img, r):
    return img if r == 1 else cv2.resize(img, (img.shape[1] // r, img.shape[0] // r), interpolation=cv2.INTER_AREA)


MASKS = {
    "rect": MaskSpec(kind="rect", rect=(200, 150, 1100, 700)),
    "circle": MaskSpec(kind="circle", circle=(780, 520, 420)),
    "polygon": MaskSpec(kind="polygon", polygon=((150, 120), (1300, 200), (1100, 900), (300, 800))),
}


@pytest.fixture(scope="module")
def scene():
    return _texture(1560, 1040)


@pytest.mark.parametrize("kind", sorted(MASKS))
@pytest.mark.parametrize("aspect", ["stretch", "pad"])
def test_composed_output_agrees_with_plain_path(scene, kind, aspect):
    mask = rasterize(MASKS[kind], (1560, 1040))
    M = _similarity(2.5, 40, -25, px=2e-6)
    ref = reference_output(scene, M, mask, size=(500, 500), aspect=aspect)
    geom = output_geometry(mask, size=(500, 500), aspect=aspect)
    for r in sorted({1, choose_reduction(geom)}):
        out = render_output(_reduce(scene, r), M, geom, reduction=r)
        d = np.abs(out.astype(int) - ref.astype(int))
        assert out.shape == (500, 500, 3)
        assert d.mean() <= MAE_TOL, (kind, aspect, r, d.mean())
        assert np.percentile(d, 99) <= P99_TOL


@pytest.mark.slow
def test_full_size_composed_output_agrees_with_plain_path():
    w, h = 6240, 4160
    img = _texture(w, h, seed=3)
    mask = rasterize(MaskSpec(kind="circle", circle=(3100, 2050, 1500)), (w, h))
    M = _similarity(-2.0, 130, 90, s=1.003)
    ref = reference_output(img, M, mask)
    geom = output_geometry(mask)
    r = choose_reduction(geom)
    assert r == 4  # 3001 px into 500 px: a quarter-size decode still samples finer than the output
    out = render_output(_reduce(img, r), M, geom, reduction=r)
    d = np.abs(out.astype(int) - ref.astype(int))
    assert d.mean() <= MAE_TOL and np.percentile(d, 99) <= P99_TOL


def test_known_point_lands_where_the_geometry_says():
    """A dot at a known calibration position, seen through a known transform,
    must appear at the predicted output pixel."""
    w, h = 1560, 1040
    cal = np.zeros((h, w), np.uint8)
    cx, cy = 900.0, 400.0
    cv2.circle(cal, (int(cx * 16), int(cy * 16)), 6 * 16, 255, -1, lineType=cv2.LINE_AA, shift=4)
    M = _similarity(3.0, -60, 45)  # shot -> calibration
    shot = cv2.warpPerspective(cal, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    mask = rasterize(MaskSpec(kind="rect", rect=(400, 100, 1000, 800)), (w, h))
    geom = output_geometry(mask, size=(500, 400))
    out = render_output(shot, M, geom).astype(float)
    ys, xs = np.mgrid[: out.shape[0], : out.shape[1]]
    got = np.array([(xs * out).sum(), (ys * out).sum()]) / out.sum()
    T = np.linalg.inv(geom.output_to_calibration())
    want = (T @ [cx, cy, 1])[:2]
    assert np.allclose(got, want, atol=0.15), (got, want)


def test_background_outside_the_mask_is_black(scene):
    mask = rasterize(MASKS["circle"], (1560, 1040))
    geom = output_geometry(mask)
    out = render_output(scene, np.eye(3), geom)
    assert out[0, 0].max() == 0 and out[-1, -1].max() == 0  # corners of a circle's bbox
    assert out[250, 250].max() > 0


def test_pad_keeps_aspect_and_letterboxes():
    mask = rasterize(MaskSpec(kind="rect", rect=(0, 0, 1000, 500)), (1560, 1040))
    geom = output_geometry(mask, size=(500, 500), aspect="pad")
    assert geom.content == (0, 125, 500, 250)
    out = render_output(np.full((1040, 1560, 3), 200, np.uint8), np.eye(3), geom)
    assert out[:124].max() == 0 and out[376:].max() == 0
    assert out[126:374].min() >= 199


def test_output_corners_map_to_the_bbox_edges():
    mask = rasterize(MaskSpec(kind="rect", rect=(100, 50, 200, 100)), (400, 300))
    geom = output_geometry(mask, size=(50, 40))
    T = geom.output_to_calibration()
    tl = T @ [-0.5, -0.5, 1]
    br = T @ [49.5, 39.5, 1]
    assert np.allclose(tl[:2], [99.5, 49.5]) and np.allclose(br[:2], [299.5, 149.5])


def test_scale_matrix_maps_pixel_centres():
    S = scale_matrix(4)
    # full-res pixels 0..3 average into reduced pixel 0, centred at full-res 1.5
    assert np.allclose(S @ [1.5, 1.5, 1], [0, 0, 1])


def test_choose_reduction():
    small = output_geometry(rasterize(MaskSpec(kind="rect", rect=(0, 0, 600, 600)), (6240, 4160)))
    big = output_geometry(rasterize(MaskSpec(kind="rect", rect=(0, 0, 4000, 4000)), (6240, 4160)))
    assert choose_reduction(small) == 1
    assert choose_reduction(big) == 4
    assert choose_reduction(big, max_reduction=8) == 8
