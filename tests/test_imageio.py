"""imgpipe.imageio: decoding every input format, rejecting bad files, atomic outputs.

Every fixture is made here from known pixels (no camera files can be fetched):
JPEG/PNG/TIFF through OpenCV/tifffile/Pillow, camera raw as DNG built with
pidng from a known Bayer mosaic.
"""

from __future__ import annotations

import errno
import hashlib
import importlib.util
import io
import os
import pickle
import struct

import cv2
import numpy as np
import pytest
import tifffile

from imgpipe import _atomic, imageio
from imgpipe.imageio import ImageError, OutputError, atomic_write_bytes, image_size, read_image, read_raw, write_png


# --------------------------------------------------------------------------- fixtures


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Smooth random colour texture (JPEG-friendly, no flat areas), BGR uint8."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (h // 16 + 2, w // 16 + 2, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _jpeg(img: np.ndarray, quality: int = 92, params: tuple[int, ...] = ()) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality, *params])
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def odd_img() -> np.ndarray:
    # Odd size: libjpeg's scaled sizes round up (ceil), which must be honoured.
    return _texture(483, 641)


@pytest.fixture(scope="module")
def jpeg_bytes(odd_img: np.ndarray) -> bytes:
    return _jpeg(odd_img)


@pytest.fixture
def jpeg_file(tmp_path, jpeg_bytes):
    p = tmp_path / "region_01.jpg"
    p.write_bytes(jpeg_bytes)
    return p


def _one_line(e: pytest.ExceptionInfo, path) -> str:
    msg = str(e.value)
    assert "\n" not in msg and "\r" not in msg, msg
    assert str(path) in msg, msg
    assert ";" in msg, f"no 'what to do' part: {msg}"
    return msg


def _ceil(a: int, b: int) -> int:
    return -(-a // b)


# --------------------------------------------------------------------------- JPEG


@pytest.mark.parametrize("reduction", [1, 2, 4, 8])
def test_jpeg_reduced_decode_sizes_and_content(jpeg_file, odd_img, reduction):
    d = read_image(jpeg_file, reduction=reduction)
    h, w = odd_img.shape[:2]
    assert d.full_size == (w, h)  # from the frame header, whatever the reduction
    assert d.reduction == reduction and not d.was_gray
    assert d.image.dtype == np.uint8
    assert d.image.shape == (_ceil(h, reduction), _ceil(w, reduction), 3)
    # Content: the DCT-scaled decode is close to an area-average of the original pixels.
    hh, ww = h // reduction, w // reduction
    ref = odd_img[: hh * reduction, : ww * reduction].reshape(hh, reduction, ww, reduction, 3).mean(axis=(1, 3))
    err = np.abs(d.image[:hh, :ww].astype(float) - ref)[1:-1, 1:-1].mean()
    assert err < 3.0, err


def _with_exif_orientation(data: bytes, orientation: int) -> bytes:
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 1)
    tiff += struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack("<I", 0)
    app1 = b"Exif\x00\x00" + tiff
    return data[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + data[2:]


@pytest.mark.parametrize("reduction", [1, 2])
def test_jpeg_exif_orientation_is_ignored(tmp_path, reduction):
    # The camera rides on the robot: pixels stay in the sensor grid, matching the SOF size.
    img = np.zeros((64, 96, 3), np.uint8)
    img[:, :48] = (255, 0, 0)  # left half blue
    p = tmp_path / "rotated.jpg"
    p.write_bytes(_with_exif_orientation(_jpeg(img), 6))
    assert cv2.imread(str(p)).shape[:2] == (96, 64)  # OpenCV's default would rotate it
    d = read_image(p, reduction=reduction)
    assert d.full_size == (96, 64)
    assert d.image.shape == (64 // reduction, 96 // reduction, 3)
    assert d.image[:, : 40 // reduction, 0].mean() > 200 and d.image[:, -40 // reduction :, 0].mean() < 50


@pytest.mark.parametrize(
    "params",
    [(cv2.IMWRITE_JPEG_PROGRESSIVE, 1), (cv2.IMWRITE_JPEG_RST_INTERVAL, 3), (cv2.IMWRITE_JPEG_PROGRESSIVE, 1, cv2.IMWRITE_JPEG_RST_INTERVAL, 2)],
    ids=["progressive", "restart-markers", "progressive+restart"],
)
def test_valid_jpeg_variants_decode_like_opencv(tmp_path, odd_img, params):
    p = tmp_path / "v.jpg"
    p.write_bytes(_jpeg(odd_img, params=params))
    d = read_image(p)
    assert np.array_equal(d.image, cv2.imread(str(p), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION))


def test_jpeg_with_bytes_after_end_marker_is_accepted(tmp_path, jpeg_bytes, odd_img):
    p = tmp_path / "trailer.jpg"
    p.write_bytes(jpeg_bytes + b"camera trailer data \x00\x01")
    d = read_image(p)
    assert d.full_size == (odd_img.shape[1], odd_img.shape[0])
    assert np.abs(d.image.astype(int) - odd_img.astype(int)).mean() < 3


def test_gray_jpeg_flagged_or_accepted(tmp_path, odd_img):
    gray = cv2.cvtColor(odd_img, cv2.COLOR_BGR2GRAY)
    p = tmp_path / "gray.jpg"
    p.write_bytes(_jpeg(gray))
    with pytest.raises(ImageError) as e:
        read_image(p)
    assert "grayscale" in _one_line(e, p)
    d = read_image(p, allow_gray=True, reduction=2)
    assert d.was_gray and d.image.shape == (_ceil(483, 2), _ceil(641, 2), 3)
    assert np.array_equal(d.image[..., 0], d.image[..., 2])


# --------------------------------------------------------------------------- PNG / TIFF


@pytest.mark.parametrize("depth", [8, 16])
@pytest.mark.parametrize("channels", [1, 3, 4])
def test_png_depths_and_channels(tmp_path, depth, channels):
    rng = np.random.default_rng(channels * 100 + depth)
    dtype = np.uint8 if depth == 8 else np.uint16
    shape = (37, 53) if channels == 1 else (37, 53, channels)
    arr = rng.integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype)
    p = tmp_path / f"m{depth}_{channels}.png"
    assert cv2.imwrite(str(p), arr)
    expect8 = (arr >> 8).astype(np.uint8) if depth == 16 else arr
    if channels == 1:
        with pytest.raises(ImageError) as e:
            read_image(p)
        assert "grayscale" in _one_line(e, p)
        d = read_image(p, allow_gray=True)
        assert d.was_gray
        assert all(np.array_equal(d.image[..., c], expect8) for c in range(3))
    else:
        d = read_image(p)
        assert not d.was_gray
        assert np.array_equal(d.image, expect8[..., :3])  # alpha dropped, BGR kept
    assert d.full_size == (53, 37) and d.image.shape == (37, 53, 3)


def test_png_gray_with_alpha_is_gray(tmp_path):
    from PIL import Image

    la = np.dstack([np.arange(40 * 30, dtype=np.uint32).reshape(30, 40) % 256, np.full((30, 40), 255)]).astype(np.uint8)
    p = tmp_path / "la.png"
    Image.fromarray(la, "LA").save(p)
    with pytest.raises(ImageError, match="grayscale"):
        read_image(p)
    d = read_image(p, allow_gray=True)
    assert d.was_gray and np.array_equal(d.image[..., 1], la[..., 0])


@pytest.mark.parametrize("reduction", [2, 4, 8])
def test_png_reduction_is_area_average(tmp_path, reduction):
    img = _texture(64, 96, seed=3)
    p = tmp_path / "r.png"
    cv2.imwrite(str(p), img)
    d = read_image(p, reduction=reduction)
    block = img.reshape(64 // reduction, reduction, 96 // reduction, reduction, 3).mean(axis=(1, 3))
    assert d.full_size == (96, 64)
    assert np.abs(d.image.astype(float) - block).max() <= 1.0
    # Odd sizes round up like libjpeg does, so JPEG and PNG agree on shapes.
    cv2.imwrite(str(p), img[:61, :93])
    assert read_image(p, reduction=reduction).image.shape == (_ceil(61, reduction), _ceil(93, reduction), 3)


def _tiff_bytes(rgb: np.ndarray, **kw) -> bytes:
    bio = io.BytesIO()
    if kw.get("planarconfig") == "separate":
        rgb = np.ascontiguousarray(np.moveaxis(rgb, -1, 0))  # tifffile wants planes first
    tifffile.imwrite(bio, rgb, **kw)
    return bio.getvalue()


@pytest.mark.parametrize(
    "kw",
    [
        dict(photometric="rgb"),
        dict(photometric="rgb", compression="zlib"),
        dict(photometric="rgb", planarconfig="separate"),
        dict(photometric="rgb", tile=(16, 16)),
        dict(photometric="rgb", compression="lzma"),
    ],
    ids=["plain", "deflate", "planar", "tiled", "lzma"],
)
def test_tiff_via_tifffile(tmp_path, kw):
    bgr = _texture(48, 64, seed=5)
    p = tmp_path / "t.tif"
    p.write_bytes(_tiff_bytes(np.ascontiguousarray(bgr[..., ::-1]), **kw))
    d = read_image(p)
    assert d.full_size == (64, 48) and not d.was_gray
    assert np.array_equal(d.image, bgr)


def test_tiff_lzw_falls_back_to_opencv(tmp_path):
    # OpenCV writes LZW TIFFs, which tifffile cannot decode without imagecodecs.
    bgr = _texture(48, 64, seed=6)
    p = tmp_path / "lzw.tiff"
    assert cv2.imwrite(str(p), bgr)
    with tifffile.TiffFile(p) as tf:
        assert tf.pages[0].compression == tifffile.COMPRESSION.LZW
    assert imageio._read_tiff(p.read_bytes())[0] is None or importlib.util.find_spec("imagecodecs")
    assert np.array_equal(read_image(p).image, bgr)


def test_tiff_16bit_planar_is_decoded_correctly(tmp_path):
    # OpenCV 5.1 silently mis-decodes this one, hence tifffile first.
    rgb16 = np.random.default_rng(1).integers(0, 65536, (20, 30, 3), dtype=np.uint16)
    p = tmp_path / "t16.tiff"
    p.write_bytes(_tiff_bytes(rgb16, photometric="rgb", planarconfig="separate"))
    assert np.array_equal(read_image(p).image, (rgb16[..., ::-1] >> 8).astype(np.uint8))


def test_tiff_16bit_gray(tmp_path):
    rgb16 = np.random.default_rng(2).integers(0, 65536, (20, 30, 3), dtype=np.uint16)
    g = tmp_path / "g.tif"
    g.write_bytes(_tiff_bytes(rgb16[..., 0], photometric="minisblack"))
    with pytest.raises(ImageError, match="grayscale"):
        read_image(g)
    assert np.array_equal(read_image(g, allow_gray=True).image[..., 1], (rgb16[..., 0] >> 8).astype(np.uint8))


# --------------------------------------------------------------------------- RAW (DNG built with pidng)

_XYZ_TO_SRGB = np.array(
    [[3.2404542, -1.5371385, -0.4985314], [-0.9692660, 1.8760108, 0.0415560], [0.0556434, -0.2040259, 1.0572252]]
)
#: Linear scene colours (R, G, B), 0..1, one 16-px-wide patch each.
_PATCHES = np.array([[0.8, 0.2, 0.1], [0.1, 0.6, 0.2], [0.15, 0.25, 0.7], [0.5, 0.5, 0.5], [0.9, 0.9, 0.2], [0.05, 0.05, 0.05]])
_PW = 16


def _bt709(x: np.ndarray) -> np.ndarray:
    """The BT.709 tone curve read_raw documents (gamma 2.222, toe slope 4.5), 0..1 -> 0..255."""
    x = np.asarray(x, float)
    return 255.0 * np.where(x < 0.018, 4.5 * x, 1.099 * x ** (1 / 2.222) - 0.099)


def _dng(path, lin: np.ndarray, *, pattern: str = "RGGB", bpp: int = 16, black: int = 0, neutral=(1.0, 1.0, 1.0)) -> None:
    """Write a DNG whose sensor saw linear colours ``lin`` (h, w, 3 RGB) through a camera with native
    response ``neutral`` to white. The colour matrix makes camera RGB = linear sRGB, so a correct
    development gives _bt709(lin)."""
    from pidng.core import RAW2DNG, DNGTags, Tag
    from pidng.defs import CalibrationIlluminant, CFAPattern, DNGVersion, Orientation, PhotometricInterpretation

    cfa = getattr(CFAPattern, pattern)
    h, w = lin.shape[:2]
    white = (1 << bpp) - 1
    cam = lin * np.asarray(neutral if neutral is not None else (1.0, 1.0, 1.0))
    mosaic = np.zeros((h, w))
    for dy in range(2):
        for dx in range(2):
            mosaic[dy::2, dx::2] = cam[dy::2, dx::2, cfa[2 * dy + dx]]
    raw = np.round(black + mosaic * (white - black)).astype(np.uint16)
    t = DNGTags()
    t.set(Tag.ImageWidth, w)
    t.set(Tag.ImageLength, h)
    t.set(Tag.TileWidth, w)
    t.set(Tag.TileLength, h)
    t.set(Tag.Orientation, Orientation.Horizontal)
    t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    t.set(Tag.SamplesPerPixel, 1)
    t.set(Tag.BitsPerSample, bpp)
    t.set(Tag.CFARepeatPatternDim, [2, 2])
    t.set(Tag.CFAPattern, cfa)
    t.set(Tag.BlackLevel, black)
    t.set(Tag.WhiteLevel, white)
    t.set(Tag.ColorMatrix1, [[int(round(v * 10000)), 10000] for v in _XYZ_TO_SRGB.ravel()])
    t.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    if neutral is not None:
        t.set(Tag.AsShotNeutral, [[int(round(v * 1000)), 1000] for v in neutral])
    t.set(Tag.Make, "imgpipe")
    t.set(Tag.Model, "synthetic")
    t.set(Tag.DNGVersion, DNGVersion.V1_4)
    t.set(Tag.DNGBackwardVersion, DNGVersion.V1_2)
    conv = RAW2DNG()
    conv.options(t, path="")
    path.write_bytes(bytes(conv.convert(raw)))


def _patch_scene(patches: np.ndarray = _PATCHES, h: int = 32) -> np.ndarray:
    return np.repeat(patches, _PW, axis=0)[None].repeat(h, 0)


def _patch_means(bgr: np.ndarray, n: int) -> np.ndarray:
    """Mean RGB of the centre of each patch (away from demosaic edge effects)."""
    return np.array([bgr[8:-8, i * _PW + 4 : (i + 1) * _PW - 4, ::-1].reshape(-1, 3).mean(0) for i in range(n)])


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
@pytest.mark.parametrize("bpp, black", [(16, 0), (12, 256)])
def test_dng_develops_to_known_colours(tmp_path, pattern, bpp, black):
    p = tmp_path / f"{pattern}_{bpp}.dng"
    _dng(p, _patch_scene(), pattern=pattern, bpp=bpp, black=black)
    bgr = read_raw(p)
    assert bgr.shape == (32, _PW * len(_PATCHES), 3) and bgr.dtype == np.uint8
    err = np.abs(_patch_means(bgr, len(_PATCHES)) - _bt709(_PATCHES))
    assert err.max() < 2.0, err  # 8-bit rounding + 12-bit quantisation


def test_dng_development_is_fixed(tmp_path):
    # Same result on every read, and via read_image.
    p = tmp_path / "a.dng"
    _dng(p, _patch_scene())
    a, b = read_raw(p), read_raw(p)
    assert np.array_equal(a, b)
    d = read_image(p)
    assert np.array_equal(d.image, a) and d.full_size == (a.shape[1], a.shape[0]) and not d.was_gray
    # Independent of the picture content: LibRaw's default adjust_maximum_thr=0.75 would
    # rescale by the brightest pixel, so a grey patch would develop differently with and
    # without a bright neighbour.
    dim = _PATCHES.copy()
    dim[4] = [0.3, 0.3, 0.1]
    q = tmp_path / "dim.dng"
    _dng(q, _patch_scene(dim))
    grey_bright = _patch_means(a, 6)[3]
    grey_dim = _patch_means(read_raw(q), 6)[3]
    assert np.abs(grey_bright - grey_dim).max() < 0.5
    assert np.abs(grey_bright - _bt709(0.5)).max() < 1.0


def test_dng_uses_as_shot_white_balance(tmp_path):
    tint = (0.5, 1.0, 0.8)  # the camera's response to white under this light
    p = tmp_path / "tint.dng"
    _dng(p, _patch_scene(), neutral=tint)
    err = np.abs(_patch_means(read_raw(p), 6) - _bt709(_PATCHES))
    assert err.max() < 2.0, err
    # Without as-shot multipliers the daylight ones (here 1:1:1 from the colour matrix) are
    # used, so the tint stays; LibRaw's own fallback, grey-world auto WB, would make the
    # development depend on the picture (grey here would come out (180, 180, 216)).
    q = tmp_path / "nowb.dng"
    _dng(q, _patch_scene() * np.array(tint), neutral=None)
    means = _patch_means(read_raw(q), 6)
    assert np.abs(means - _bt709(_PATCHES * np.array(tint))).max() < 2.0, means


def test_dng_reduction(tmp_path):
    p = tmp_path / "r.dng"
    _dng(p, _patch_scene(h=40))
    full = read_raw(p)
    d = read_image(p, reduction=4)
    assert d.full_size == (96, 40) and d.image.shape == (10, 24, 3)
    assert np.array_equal(d.image, cv2.resize(full, (24, 10), interpolation=cv2.INTER_AREA))
    assert image_size(p) == (96, 40)


# --------------------------------------------------------------------------- bad input


def _corrupt_middle(data: bytes, n: int, seed: int = 0) -> bytes:
    b = bytearray(data)
    m = len(b) // 2
    b[m : m + n] = np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()
    return bytes(b)


_BAD = {
    "zero-byte.jpg": (lambda j: b"", "empty file"),
    "zero-byte.png": (lambda j: b"", "empty file"),
    "zero-byte.dng": (lambda j: b"", "empty file"),
    "cut60.jpg": (lambda j: j[: len(j) * 6 // 10], "truncated JPEG"),
    "cut95.jpg": (lambda j: j[: len(j) * 95 // 100], "truncated JPEG"),
    "cut-in-header.jpg": (lambda j: j[:300], "JPEG"),
    "zero-padded.jpg": (lambda j: j[: len(j) * 6 // 10] + b"\x00" * (len(j) * 4 // 10), "truncated JPEG"),
    "garbage2000.jpg": (lambda j: _corrupt_middle(j, 2000), "corrupt JPEG"),
    "garbage300.jpg": (lambda j: _corrupt_middle(j, 300, seed=4), "corrupt JPEG"),
    "bad-header.jpg": (lambda j: j[:4] + b"\x00" * 36 + j[40:], "corrupt JPEG"),
    "text.jpg": (lambda j: b"this is not a picture\n", "not an image"),
    "html.png": (lambda j: b"<html>404 Not Found</html>", "not an image"),
    "cut.png": (lambda j: cv2.imencode(".png", _texture(40, 40))[1].tobytes()[:300], "PNG"),
    "text.dng": (lambda j: b"not raw data at all" * 10, "not a readable camera raw"),
    "cut.tif": (lambda j: _tiff_bytes(_texture(40, 40), photometric="rgb")[:200], "TIFF"),
    "cut90.png": (lambda j: (lambda b: b[: len(b) * 9 // 10])(cv2.imencode(".png", _texture(60, 80))[1].tobytes()), "truncated PNG"),
    "cut90.tif": (lambda j: (lambda b: b[: len(b) * 9 // 10])(_tiff_bytes(_texture(60, 80), photometric="rgb")), "TIFF"),
}


@pytest.mark.parametrize("name", sorted(_BAD))
def test_bad_files_give_one_line_error(tmp_path, jpeg_bytes, name):
    make, words = _BAD[name]
    p = tmp_path / name
    p.write_bytes(make(jpeg_bytes))
    with pytest.raises(ImageError) as e:
        read_image(p, reduction=2)
    assert words in _one_line(e, p)


# A cut inside the image data closed with an end-of-image marker keeps the marker
# structure intact; only the decoder sees that rows are missing (libjpeg warns
# "premature end of data segment" and OpenCV returns the image with grey rows).
@pytest.mark.parametrize("cut", [50, 80, 90, 95, 97])
@pytest.mark.parametrize("reduction", [1, 2, 8])
def test_jpeg_cut_short_and_closed_with_an_end_marker_is_refused(tmp_path, jpeg_bytes, cut, reduction):
    p = tmp_path / f"cut{cut}-eoi.jpg"
    p.write_bytes(jpeg_bytes[: len(jpeg_bytes) * cut // 100] + b"\xff\xd9")
    with pytest.raises(ImageError) as e:
        read_image(p, reduction=reduction)
    msg = _one_line(e, p)
    assert "corrupt JPEG" in msg and "ends early" in msg, msg


@pytest.mark.parametrize(
    "params",
    [(cv2.IMWRITE_JPEG_PROGRESSIVE, 1), (cv2.IMWRITE_JPEG_RST_INTERVAL, 3)],
    ids=["progressive", "restart-markers"],
)
def test_jpeg_variants_cut_short_and_closed_are_refused(tmp_path, odd_img, params):
    data = _jpeg(odd_img, params=params)
    p = tmp_path / "cut.jpg"
    p.write_bytes(data[: len(data) * 9 // 10] + b"\xff\xd9")
    with pytest.raises(ImageError) as e:
        read_image(p, reduction=2)
    assert "corrupt JPEG" in _one_line(e, p)


@pytest.mark.parametrize("n, seed", [(300, 1), (2000, 2)])
def test_jpeg_garbage_without_any_ff_byte_is_refused(tmp_path, jpeg_bytes, n, seed):
    # No 0xFF byte: no stray marker for the structure check to find; the entropy decoder must see it.
    b = bytearray(jpeg_bytes)
    m = len(b) // 2
    b[m : m + n] = np.random.default_rng(seed).integers(0, 255, n, dtype=np.uint8).tobytes()
    assert 0xFF not in b[m : m + n]
    p = tmp_path / "garbage.jpg"
    p.write_bytes(bytes(b))
    with pytest.raises(ImageError) as e:
        read_image(p, reduction=2)
    assert "corrupt JPEG (libjpeg:" in _one_line(e, p)


@pytest.mark.parametrize("reduction", [1, 2, 4, 8])
@pytest.mark.parametrize(
    "kind", ["420", "444", "progressive", "restart", "gray"]
)
def test_jpeg_decode_is_pixel_identical_to_opencv(tmp_path, odd_img, kind, reduction):
    # The regression goldens were made through cv2.imdecode: the decoder must give the same pixels.
    img = cv2.cvtColor(odd_img, cv2.COLOR_BGR2GRAY) if kind == "gray" else odd_img
    params = {
        "420": (),
        "444": (cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444),
        "progressive": (cv2.IMWRITE_JPEG_PROGRESSIVE, 1),
        "restart": (cv2.IMWRITE_JPEG_RST_INTERVAL, 2),
        "gray": (),
    }[kind]
    data = _jpeg(img, params=params)
    p = tmp_path / "v.jpg"
    p.write_bytes(data)
    d = read_image(p, reduction=reduction, allow_gray=True)
    ref = cv2.imdecode(np.frombuffer(data, np.uint8), imageio._cv2_jpeg_flags(reduction))
    assert d.image.shape == ref.shape and np.array_equal(d.image, ref)


def _with_sof_size(data: bytes, w: int, h: int) -> bytes:
    i = data.index(b"\xff\xc0")  # OpenCV writes baseline SOF0
    return data[: i + 5] + struct.pack(">HH", h, w) + data[i + 9 :]


def _png_claiming(w: int, h: int) -> bytes:
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    rows = zlib.compress(b"\x00" * (1 + 3 * w) * 4, 9)  # a few rows: a tiny file
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IDAT", rows)


def _tiff_claiming(w: int, h: int) -> bytes:
    data = bytearray(_tiff_bytes(_texture(16, 16), photometric="rgb"))
    with tifffile.TiffFile(io.BytesIO(bytes(data))) as tf:
        tags = tf.pages[0].tags
        spots = [(tags["ImageWidth"], w), (tags["ImageLength"], h)]
        for tag, v in spots:
            fmt = "<H" if tag.dtype == 3 else "<I"
            data[tag.valueoffset : tag.valueoffset + struct.calcsize(fmt)] = struct.pack(fmt, v)
    return bytes(data)


def _peak_bytes(fn) -> int:
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
    except ImageError:
        pass
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak


@pytest.mark.parametrize(
    "name, make",
    [
        ("bomb60k.jpg", lambda j: _with_sof_size(j, 60000, 60000)),  # 689 bytes claimed 3.6 Gpx in the issue
        ("bomb120m.jpg", lambda j: _with_sof_size(j, 12000, 10000)),
        ("bomb.png", lambda j: _png_claiming(12000, 10000)),
        ("bomb.tif", lambda j: _tiff_claiming(12000, 10000)),
    ],
)
def test_oversized_headers_are_refused_before_decoding(tmp_path, jpeg_bytes, name, make):
    p = tmp_path / name
    p.write_bytes(make(jpeg_bytes))
    assert p.stat().st_size < 1_000_000
    with pytest.raises(ImageError) as e:
        read_image(p, reduction=8)
    msg = _one_line(e, p)
    assert "Mpx limit" in msg and "decompression bomb" in msg, msg
    with pytest.raises(ImageError, match="Mpx limit"):
        image_size(p)  # callers size masks from it: refused there too
    # Refused from the header: nothing near the claimed size is allocated.
    assert _peak_bytes(lambda: read_image(p, reduction=8)) < 20_000_000


def test_max_pixels_and_expect_size(tmp_path, jpeg_file, jpeg_bytes):
    w, h = 641, 483
    assert read_image(jpeg_file, expect_size=(w, h), max_pixels=w * h).full_size == (w, h)
    with pytest.raises(ImageError) as e:
        read_image(jpeg_file, max_pixels=w * h - 1)
    assert "Mpx limit" in _one_line(e, jpeg_file)
    with pytest.raises(ImageError) as e:
        read_image(jpeg_file, reduction=2, expect_size=(6240, 4160))
    msg = _one_line(e, jpeg_file)
    assert "641x483 px differs from the calibration image 6240x4160 px" in msg, msg
    png = tmp_path / "a.png"
    cv2.imwrite(str(png), _texture(30, 40))
    assert read_image(png, expect_size=(40, 30)).full_size == (40, 30)
    with pytest.raises(ImageError, match="differs from the calibration image 41x30"):
        read_image(png, expect_size=(41, 30))
    tif = tmp_path / "a.tif"
    tif.write_bytes(_tiff_bytes(_texture(30, 40), photometric="rgb"))
    with pytest.raises(ImageError, match="differs from the calibration image"):
        read_image(tif, expect_size=(30, 40))
    with pytest.raises(ImageError, match="Mpx limit"):
        image_size(tif, max_pixels=100)


def test_raw_size_is_checked_on_the_header(tmp_path):
    p = tmp_path / "a.dng"
    _dng(p, _patch_scene())
    w, h = _PW * len(_PATCHES), 32
    assert read_image(p, expect_size=(w, h)).full_size == (w, h)
    with pytest.raises(ImageError) as e:
        read_image(p, max_pixels=w * h - 1)
    assert "Mpx limit" in _one_line(e, p)
    with pytest.raises(ImageError) as e:
        read_image(p, expect_size=(w + 2, h))
    assert "differs from the calibration image" in _one_line(e, p)
    with pytest.raises(ImageError, match="Mpx limit"):
        image_size(p, max_pixels=100)


def test_truncated_dng(tmp_path):
    p = tmp_path / "cut.dng"
    _dng(p, _patch_scene())
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])
    with pytest.raises(ImageError) as e:
        read_image(p)
    assert "raw" in _one_line(e, p)


def test_folder_and_missing_file(tmp_path):
    d = tmp_path / "region_01.jpg"
    d.mkdir()
    with pytest.raises(ImageError) as e:
        read_image(d)
    assert "folder" in _one_line(e, d)
    m = tmp_path / "nope.jpg"
    with pytest.raises(ImageError) as e:
        read_image(m)
    assert "not found" in _one_line(e, m)
    with pytest.raises(ImageError, match="not found"):
        image_size(m)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads chmod-000 files")
def test_unreadable_file(jpeg_file):
    jpeg_file.chmod(0)
    try:
        with pytest.raises(ImageError) as e:
            read_image(jpeg_file)
        assert "permission" in _one_line(e, jpeg_file).lower()
    finally:
        jpeg_file.chmod(0o644)


def test_image_size_from_headers(tmp_path, jpeg_file):
    assert image_size(jpeg_file) == (641, 483)
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), np.zeros((17, 29, 3), np.uint8))
    assert image_size(p) == (29, 17)
    with pytest.raises(ImageError, match="corrupt JPEG"):
        bad = tmp_path / "bad.jpg"
        bad.write_bytes(b"\xff\xd8\xff\xe0\x00\x00garbage")
        image_size(bad)


def test_inputs_are_never_modified(tmp_path, jpeg_bytes):
    files = {"a.jpg": jpeg_bytes, "cut.jpg": jpeg_bytes[:5000]}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    cv2.imwrite(str(tmp_path / "b.png"), _texture(20, 20))
    (tmp_path / "c.tif").write_bytes(_tiff_bytes(_texture(20, 20), photometric="rgb", planarconfig="separate"))
    _dng(tmp_path / "d.dng", _patch_scene())
    paths = sorted(tmp_path.iterdir())
    old = 1_000_000_000_000_000_000  # a fixed mtime in the past, ns
    for p in paths:
        os.utime(p, ns=(old, old))
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns, p.stat().st_mode) for p in paths}
    for p in paths:
        for r in (1, 2):
            try:
                read_image(p, reduction=r)
            except ImageError:
                pass
        try:
            image_size(p)
        except ImageError:
            pass
    after = {p: (p.read_bytes(), p.stat().st_mtime_ns, p.stat().st_mode) for p in paths}
    assert after == before
    assert sorted(tmp_path.iterdir()) == paths  # no side files either


# --------------------------------------------------------------------------- outputs


def test_atomic_write_replaces_and_keeps_mode(tmp_path):
    p = tmp_path / "sub" / "out.bin"
    atomic_write_bytes(p, b"first")
    assert p.read_bytes() == b"first"
    assert p.stat().st_mode & 0o777 == 0o666 & ~_atomic._UMASK  # not mkstemp's 0o600
    p.chmod(0o640)
    atomic_write_bytes(p, b"second", fsync=False)
    assert p.read_bytes() == b"second" and p.stat().st_mode & 0o777 == 0o640
    assert os.listdir(p.parent) == ["out.bin"]
    secret = tmp_path / "token"
    atomic_write_bytes(secret, b"s3cret", mode=0o600)
    assert secret.stat().st_mode & 0o777 == 0o600


def _fail_writes_to_temp(monkeypatch, exc: BaseException, after_bytes: int = 0):
    """Make os.write on imgpipe temp files write ``after_bytes`` and then raise ``exc``."""
    real = os.write
    state = {"written": 0}

    def fake(fd, data):
        target = os.readlink(f"/proc/self/fd/{fd}")
        if not target.endswith(".tmp"):
            return real(fd, data)
        room = after_bytes - state["written"]
        if room <= 0:
            raise exc
        n = real(fd, bytes(data[:room]))
        state["written"] += n
        return n

    monkeypatch.setattr(os, "write", fake)


def test_disk_full_mid_write_leaves_old_file(tmp_path, monkeypatch):
    p = tmp_path / "region_01.png"
    p.write_bytes(b"old contents")
    _fail_writes_to_temp(monkeypatch, OSError(errno.ENOSPC, "No space left on device"), after_bytes=100)
    with pytest.raises(OutputError) as e:
        atomic_write_bytes(p, b"x" * 10_000)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and "disk full" in msg
    assert e.value.errno == errno.ENOSPC and isinstance(e.value, OSError)
    assert p.read_bytes() == b"old contents"
    assert os.listdir(tmp_path) == ["region_01.png"]  # temp file removed
    # write_png reports the same way.
    with pytest.raises(OutputError, match="disk full"):
        write_png(tmp_path / "new.png", np.zeros((8, 8, 3), np.uint8))
    assert os.listdir(tmp_path) == ["region_01.png"]


def test_large_file_flushed_behind_is_intact_and_a_failure_mid_write_leaves_the_old_file(tmp_path, monkeypatch):
    from imgpipe.imageio import FLUSH_BEHIND_BYTES

    data = np.random.default_rng(3).integers(0, 256, FLUSH_BEHIND_BYTES + 123_457, dtype=np.uint8).tobytes()
    import threading

    import imgpipe._atomic as io_mod  # the writer's own module, whose _write_all it calls

    synced = threading.Event()
    real_sync, real_write = os.fdatasync, io_mod._write_all
    monkeypatch.setattr(os, "fdatasync", lambda fd: (real_sync(fd), synced.set())[0])
    chunks = []

    def write(fd, chunk):
        # Before its last chunk the writer waits for the flusher: on a fast disk the whole
        # file can be copied before that thread first runs, and then no sync would be seen.
        if len(chunks) == len(data) // (1 << 20):
            chunks.append(synced.wait(10))
        else:
            chunks.append(None)
        real_write(fd, chunk)

    monkeypatch.setattr(io_mod, "_write_all", write)
    p = tmp_path / "region_01.cr2"
    atomic_write_bytes(p, data)
    assert p.read_bytes() == data and chunks[-1] is True  # flushed while writing, not only at the end
    monkeypatch.setattr(io_mod, "_write_all", real_write)
    _fail_writes_to_temp(monkeypatch, OSError(errno.ENOSPC, "No space left on device"), after_bytes=3 << 20)
    with pytest.raises(OutputError, match="disk full"):
        atomic_write_bytes(p, data[::-1])
    assert p.read_bytes() == data and os.listdir(tmp_path) == ["region_01.cr2"]


def test_interrupted_write_leaves_old_file(tmp_path, monkeypatch):
    p = tmp_path / "manifest.csv"
    p.write_bytes(b"old")
    _fail_writes_to_temp(monkeypatch, KeyboardInterrupt(), after_bytes=3)
    with pytest.raises(KeyboardInterrupt):  # not turned into an OutputError
        atomic_write_bytes(p, b"new contents")
    assert p.read_bytes() == b"old" and os.listdir(tmp_path) == ["manifest.csv"]


def test_failed_rename_leaves_old_file(tmp_path, monkeypatch):
    p = tmp_path / "a.json"
    p.write_bytes(b"{}")

    def boom(src, dst):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OutputError) as e:
        atomic_write_bytes(p, b'{"a": 1}')
    assert str(p) in str(e.value) and "Input/output error" in str(e.value)
    assert p.read_bytes() == b"{}" and os.listdir(tmp_path) == ["a.json"]


def test_unwritable_output_folder(tmp_path, monkeypatch):
    # A file where the folder should be.
    (tmp_path / "dataset").write_text("oops")
    target = tmp_path / "dataset" / "part_1" / "region_01.png"
    with pytest.raises(OutputError) as e:
        write_png(target, np.zeros((8, 8, 3), np.uint8))
    assert str(target) in str(e.value) and "not a folder" in str(e.value)
    # A folder we may not write into (simulated: tests run as root).
    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(_atomic.tempfile, "mkstemp", denied)
    out = tmp_path / "ro" / "x.png"
    with pytest.raises(OutputError) as e:
        atomic_write_bytes(out, b"data")
    assert str(out) in str(e.value) and "not writable" in str(e.value) and e.value.errno == errno.EACCES


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into a chmod-555 folder")
def test_readonly_folder_real(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="not writable"):
            atomic_write_bytes(ro / "x.bin", b"1")
    finally:
        ro.chmod(0o755)


def test_output_error_pickles():
    e = pickle.loads(pickle.dumps(OutputError("/x/y.png: disk full; free space", errno.ENOSPC)))
    assert isinstance(e, OutputError) and str(e) == "/x/y.png: disk full; free space" and e.errno == errno.ENOSPC
    assert "OutputError" in imageio.__all__


def test_write_png_roundtrip_and_sha(tmp_path):
    img = _texture(30, 40, seed=9)
    p = tmp_path / "o.png"
    write_png(p, img)
    assert np.array_equal(read_image(p).image, img)
    assert imageio.sha256_file(p) == hashlib.sha256(p.read_bytes()).hexdigest()
