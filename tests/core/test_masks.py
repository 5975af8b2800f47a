import math

import numpy as np
import pytest

from imgpipe.core.masks import MaskError, MaskSpec, bounding_box, mask_from_image, outline, rasterize

SIZE = (400, 300)


def test_rect_exact_pixels_and_bbox():
    m = rasterize(MaskSpec(kind="rect", rect=(10, 20, 30, 40)), SIZE)
    assert m.shape == (300, 400)
    assert m.sum() == 30 * 40
    assert bounding_box(m) == (10, 20, 30, 40)
    assert m[20, 10] and m[59, 39] and not m[60, 39] and not m[59, 40]


def test_rect_clipped_at_the_border():
    m = rasterize(MaskSpec(kind="rect", rect=(380, 290, 50, 50)), SIZE)
    assert bounding_box(m) == (380, 290, 20, 10)


@pytest.mark.parametrize("r", [5, 40, 120])
def test_circle_area_and_bbox(r):
    cx, cy = 200.0, 150.0
    m = rasterize(MaskSpec(kind="circle", circle=(cx, cy, r)), SIZE)
    assert abs(m.sum() - math.pi * r * r) <= 2 * math.pi * r * 0.6 + 4
    x, y, w, h = bounding_box(m)
    assert abs(x - (cx - r)) <= 1 and abs(y - (cy - r)) <= 1
    assert abs(w - (2 * r + 1)) <= 2 and abs(h - (2 * r + 1)) <= 2
    ys, xs = np.nonzero(m)
    assert abs(xs.mean() - cx) < 0.5 and abs(ys.mean() - cy) < 0.5


def test_polygon_area_matches_shoelace():
    pts = ((50, 40), (350, 60), (300, 260), (80, 200))
    m = rasterize(MaskSpec(kind="polygon", polygon=pts), SIZE)
    x, y = np.array(pts, float).T
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    perim = sum(math.dist(pts[i], pts[(i + 1) % 4]) for i in range(4))
    assert abs(m.sum() - area) <= 0.6 * perim
    assert m[150, 200] and not m[10, 10]


def test_mask_image_one_and_three_channels_any_nonblack_keeps():
    img1 = np.zeros((300, 400), np.uint8)
    img1[100:110, 50:70] = 1  # barely non-black still keeps
    img3 = np.zeros((300, 400, 3), np.uint8)
    img3[100:110, 50:70, 2] = 1
    for img in (img1, img3):
        m = rasterize(MaskSpec(kind="image", path="m.png"), SIZE, image=img)
        assert bounding_box(m) == (50, 100, 20, 10)
        assert m.sum() == 200
    assert mask_from_image(img3).dtype == bool


def test_empty_and_outside_masks_are_errors():
    with pytest.raises(MaskError, match="entirely black"):
        rasterize(MaskSpec(kind="image", path="m.png"), SIZE, image=np.zeros((300, 400), np.uint8))
    with pytest.raises(MaskError, match="outside"):
        rasterize(MaskSpec(kind="rect", rect=(500, 10, 20, 20)), SIZE)
    with pytest.raises(MaskError, match="outside"):
        rasterize(MaskSpec(kind="circle", circle=(-100, -100, 20)), SIZE)


def test_mask_image_of_the_wrong_size_is_an_error():
    with pytest.raises(MaskError, match="400x300"):
        rasterize(MaskSpec(kind="image", path="m.png"), SIZE, image=np.ones((30, 40), np.uint8))


def test_outline_follows_the_rect_edge():
    m = rasterize(MaskSpec(kind="rect", rect=(10, 20, 30, 40)), SIZE)
    (c,) = outline(m)
    assert c[:, 0].min() == 10 and c[:, 0].max() == 39 and c[:, 1].min() == 20 and c[:, 1].max() == 59


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"kind": "rect", "rect": (1, 2, 0, 4)}, "w > 0 and h > 0"),
        ({"kind": "circle", "circle": (1, 2, -3)}, "r > 0"),
        ({"kind": "polygon", "polygon": ((0, 0), (1, 1))}, "at least 3"),
        ({"kind": "rect"}, "has no value"),
        ({"kind": "square", "rect": (1, 2, 3, 4)}, "one of image, rect, circle, polygon"),
    ],
)
def test_mask_spec_is_checked_when_built(kw, words):
    # a notebook user building a MaskSpec by hand gets the same checks as part.toml
    with pytest.raises(ValueError, match=words):
        MaskSpec(**kw)


def test_mask_spec_is_a_frozen_hashable_value():
    a = MaskSpec(kind="polygon", polygon=((0, 0), (10, 0), (5, 8)))
    assert a == MaskSpec(kind="polygon", polygon=((0, 0), (10, 0), (5, 8))) and hash(a) == hash(MaskSpec(kind="polygon", polygon=((0, 0), (10, 0), (5, 8))))
    with pytest.raises(AttributeError):
        a.kind = "rect"


@pytest.mark.parametrize("kw", [{"kind": "rect", "rect": (math.nan, 0, 5, 5)}, {"kind": "circle", "circle": (0, 0, math.inf)},
                                {"kind": "polygon", "polygon": ((0, 0), (1e7, 0), (0, 5))}])
def test_mask_geometry_is_finite_and_near_the_image(kw):
    with pytest.raises(ValueError, match=r"finite and within \+-100000 px"):
        MaskSpec(**kw)


def test_check_geometry_agrees_with_rasterize_near_the_border():
    from imgpipe.core.masks import check_geometry

    rng = np.random.default_rng(3)
    w, h = SIZE
    specs = []
    for _ in range(150):
        cx, cy = rng.uniform(-60, w + 60), rng.uniform(-60, h + 60)
        r = rng.uniform(0.3, 40)
        specs.append(MaskSpec(kind="circle", circle=(cx, cy, r)))
        specs.append(MaskSpec(kind="rect", rect=(cx - r, cy - r, rng.uniform(0.2, 50), rng.uniform(0.2, 50))))
        pts = tuple((cx + rng.uniform(-30, 30), cy + rng.uniform(-30, 30)) for _ in range(4))
        specs.append(MaskSpec(kind="polygon", polygon=pts))
    verdicts = {True: 0, False: 0}
    for spec in specs:
        try:
            keeps = bool(rasterize(spec, SIZE).any())
        except MaskError:
            keeps = False
        try:
            check_geometry(spec, SIZE)
            said = True
        except MaskError:
            said = False
        assert said == keeps, spec
        verdicts[keeps] += 1
    assert min(verdicts.values()) > 50  # both verdicts are exercised, near the border


def test_a_mask_image_keeps_every_pixel_with_any_channel_set_whatever_its_type():
    rng = np.random.default_rng(5)
    for dtype in (np.uint8, np.uint16, np.int16, np.float32):
        img = (rng.integers(0, 3, (40, 60, 3)) * (rng.random((40, 60, 3)) < 0.3)).astype(dtype)
        img[0, 0], img[0, 1], img[0, 2] = (0, 0, 1), (1, 0, 0), (0, 0, 0)  # only the last / first channel, none
        got = mask_from_image(img)
        assert got.dtype == bool and got.shape == (40, 60)
        np.testing.assert_array_equal(got, (img != 0).any(axis=2))
        assert got[0, 0] and got[0, 1] and not got[0, 2]
    assert mask_from_image(np.zeros((3, 4, 4), np.uint8)).shape == (3, 4)  # BGRA
    np.testing.assert_array_equal(mask_from_image(np.array([[0, 7], [255, 0]], np.uint8)), [[False, True], [True, False]])
