"""Read shots once, in the format they come in; write outputs atomically.

JPEG is decoded by libjpeg-turbo through simplejpeg, optionally at 1/2, 1/4
or 1/8 scale (DCT-domain downscaling: anti-aliased and much faster than a full
decode), in strict mode: every libjpeg warning ("premature end of data
segment", "bad Huffman code", ...) refuses the file, where OpenCV would return
an image with grey rows. PNG goes through OpenCV, TIFF through tifffile (OpenCV
as fallback). Camera raw files go through rawpy with one fixed development, see
:func:`read_raw`. Every format's size is read from its header before decoding
and checked against :data:`MAX_PIXELS` and, when given, the expected size, so a
decompression bomb is refused before it allocates anything. The atomic, durable writes
(:func:`atomic_write_bytes`, :func:`fsync_dir`, :class:`OutputError`) live in :mod:`imgpipe._atomic`
and are handed on from here.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import simplejpeg

from imgpipe._atomic import FLUSH_BEHIND_BYTES, OutputError, atomic_write_bytes, fsync_dir  # noqa: F401 (re-exported)
from imgpipe.errors import ImgpipeError

__all__ = [
    "ImageError",
    "OutputError",
    "Decoded",
    "RAW_EXTS",
    "MAX_PIXELS",
    "read_image",
    "read_raw",
    "image_size",
    "sha256_file",
    "atomic_write_bytes",
    "fsync_dir",
    "write_png",
    "encode_png",
]

RAW_EXTS = {".cr2", ".cr3", ".nef", ".arw", ".dng", ".raw", ".orf", ".rw2"}
JPEG_EXTS = {".jpg", ".jpeg"}
#: Scales a JPEG decodes at directly (libjpeg DCT scaling).
_REDUCTIONS = (1, 2, 4, 8)
#: Largest image decoded unless a caller allows more, px (w x h): about 4x the
#: 6D Mark II's 26 Mpx, above every current full-frame body; 300 MB as BGR.
MAX_PIXELS = 100_000_000
# Frame headers (SOF0..SOF15 without DHT, JPG, DAC).
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


class ImageError(ImgpipeError, ValueError):
    """A shot, calibration image or mask cannot be used. The message is one line naming the file."""

    code = "bad_image"


@dataclass(frozen=True)
class Decoded:
    """A decoded image.

    ``image`` is BGR uint8, shape (h, w, 3), at ``1/reduction`` of the file's
    full resolution ``full_size`` = (width, height) px: h = ceil(height /
    reduction), w = ceil(width / reduction), as libjpeg's scaled decode gives.
    """

    image: np.ndarray
    full_size: tuple[int, int]
    reduction: int
    was_gray: bool


def _read_bytes(path: Path, limit: int = -1) -> bytes:
    try:
        with open(path, "rb") as f:  # read-only: inputs are never changed
            data = f.read(limit)
    except FileNotFoundError:
        raise ImageError(f"{path}: file not found; check the path (and the run's manifest)") from None
    except IsADirectoryError:
        raise ImageError(f"{path}: is a folder, not an image file; check the path") from None
    except OSError as e:
        raise ImageError(f"{path}: cannot read ({e.strerror}); check the file's permissions and the disk") from None
    return _nonempty(path, data)


def _nonempty(path: Path, data: bytes) -> bytes:
    if not data:
        raise ImageError(f"{path}: empty file (0 bytes); re-shoot or re-copy it")
    return data


@dataclass(frozen=True)
class _JpegInfo:
    size: tuple[int, int]  # (w, h) px from the frame header
    components: int  # 1 = grayscale, 3 = YCbCr, 4 = CMYK/YCCK


def _jpeg_header(data: bytes) -> _JpegInfo | None:
    """Frame header of a JPEG stream: parse marker segments up to the first scan.

    Returns None when there is no well-formed frame header before the first
    scan (corrupt or not a JPEG). Only reads the header segments, so it is
    cheap even for a 10 MB shot.
    """
    n = len(data)
    i = 2
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None  # segments must follow each other exactly
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i + 3 > n:
            return None
        marker = data[i]
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # standalone markers
            i += 1
            continue
        if marker in (0xD8, 0xD9, 0xDA):  # SOI again, EOI or SOS before a frame header
            return None
        seglen = int.from_bytes(data[i + 1 : i + 3], "big")
        if seglen < 2 or i + 1 + seglen > n:
            return None
        if marker in _SOF:
            if seglen < 8:
                return None
            h = int.from_bytes(data[i + 4 : i + 6], "big")
            w = int.from_bytes(data[i + 6 : i + 8], "big")
            nc = data[i + 8]
            if w == 0 or h == 0 or nc not in (1, 3, 4):
                return None
            return _JpegInfo((w, h), nc)
        i += 1 + seglen
    return None


def _jpeg_problem(data: bytes) -> str | None:
    """Check the structure of a whole JPEG stream; None when it is well formed.

    Walks every marker segment and, inside each scan's entropy-coded data,
    every marker: only byte stuffing (FF 00), fill bytes and restart markers
    RST0..7 in sequence may appear before the next segment, and the stream
    must end with EOI. This catches a file cut short (a decoder would fill
    the missing part with grey and only warn) and garbage spliced into the
    middle (stray markers), which libjpeg also only warns about. Bytes after
    EOI (some cameras append data) are allowed. A cut closed with an EOI, or
    corruption that contains no 0xFF byte at all, keeps this structure: the
    strict decode in :func:`_decode_jpeg` refuses those. This check stays for
    its more precise messages ("truncated": re-copy from the camera).
    """
    n = len(data)
    arr = np.frombuffer(data, np.uint8)
    ff: np.ndarray | None = None  # marker positions, found on the first scan
    i = 2
    restart = 0
    after_scan = False
    while True:
        if i >= n:
            return "truncated JPEG (no end-of-image marker)"
        if data[i] != 0xFF:
            return f"corrupt JPEG (no marker at byte {i})"
        while i < n and data[i] == 0xFF:
            i += 1
        if i >= n:
            return "truncated JPEG (no end-of-image marker)"
        marker = data[i]
        i += 1
        if marker == 0xD9:
            return None
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            continue
        if marker == 0x00 or marker == 0xD8:
            return f"corrupt JPEG (unexpected marker 0x{marker:02X} at byte {i - 1})"
        seglen = int.from_bytes(data[i : i + 2], "big")
        if i + 2 > n or seglen < 2 or i + seglen > n:
            if after_scan:  # a marker found inside image data: garbage rather than a cut
                return f"corrupt JPEG (bad segment after image data at byte {i - 2})"
            return "truncated JPEG (cut inside a header)" if seglen >= 2 else f"corrupt JPEG (bad segment length at byte {i})"
        if marker == 0xDD and seglen >= 4:  # DRI: restart interval
            restart = int.from_bytes(data[i + 2 : i + 4], "big")
        i += seglen
        if marker != 0xDA:
            continue
        # Entropy-coded data of one scan: find the marker that ends it.
        if ff is None:
            # Real markers only: 0xFF not followed by a stuffed 0x00 or another fill 0xFF.
            ff = np.flatnonzero(arr[:-1] == 0xFF)
            follow = arr[ff + 1]
            ff = ff[(follow != 0x00) & (follow != 0xFF)]
        k = int(np.searchsorted(ff, i))
        expect_rst = 0
        while True:
            if k >= len(ff):
                return "truncated JPEG (image data ends without an end-of-image marker)"
            j = int(ff[k])
            nxt = data[j + 1]
            if 0xD0 <= nxt <= 0xD7:
                if not restart or nxt != 0xD0 + expect_rst:
                    return f"corrupt JPEG (stray restart marker at byte {j})"
                expect_rst = (expect_rst + 1) % 8
                k += 1
                continue
            if nxt in (0xD9, 0xDA, 0xC4, 0xDB, 0xDD, 0xDC) or 0xE0 <= nxt <= 0xEF or nxt == 0xFE:
                i = j  # EOI, or the next segment of a progressive / multi-scan stream
                after_scan = True
                break
            return f"corrupt JPEG (invalid marker 0x{nxt:02X} inside the image data at byte {j})"


def _decode_jpeg(path: Path, data: bytes, info: _JpegInfo, reduction: int) -> np.ndarray:
    problem = _jpeg_problem(data)
    if problem is not None:
        what = "re-copy it from the camera" if problem.startswith("truncated") else "re-shoot or re-copy it"
        raise ImageError(f"{path}: {problem}; {what}")
    w, h = info.size
    expect = (-(-h // reduction), -(-w // reduction))
    try:
        # strict: libjpeg's warnings raise. The scale is exactly 1/reduction (the
        # smallest TurboJPEG factor >= min_factor whose size is >= min_height/width).
        img = simplejpeg.decode_jpeg(
            data, colorspace="BGR", min_factor=reduction, min_height=expect[0], min_width=expect[1], strict=True
        )
    except ValueError as e:
        raise ImageError(f"{path}: {_libjpeg_reason(e)}; re-copy it from the camera or re-shoot it") from None
    if img.shape[:2] != expect:
        raise ImageError(f"{path}: corrupt JPEG (decoder failed); re-shoot or re-copy it")
    return img


def _cv2_jpeg_flags(reduction: int) -> int:
    """The ``cv2.imdecode`` flags that decode a JPEG as :func:`read_image` does (what the regression goldens were made with).

    EXIF orientation is ignored on purpose: the camera rides on the robot, so its
    orientation sensor says nothing about the part; calibration images and shots
    must stay in the same sensor pixel grid (and match the SOF header size).
    """
    import cv2  # heavy (~0.1 s): only decoding and encoding need OpenCV; `imgpipe plan` imports this module for its writes

    scaled = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
    return scaled[reduction] | cv2.IMREAD_IGNORE_ORIENTATION


def _libjpeg_reason(e: ValueError) -> str:
    msg = " ".join(str(e).split()).rstrip(".")
    low = msg.lower()
    if "premature end of data segment" in low:
        return "corrupt JPEG (image data ends early: cut short and closed, or damaged; libjpeg: premature end of data segment)"
    if low.startswith("corrupt jpeg data: "):
        msg = msg[len("corrupt jpeg data: ") :]
    return f"corrupt JPEG (libjpeg: {msg})"


def read_raw(
    path: Path | str,
    data: bytes | None = None,
    *,
    expect_size: tuple[int, int] | None = None,
    max_pixels: int = MAX_PIXELS,
) -> np.ndarray:
    """Develop a camera raw file (CR2, DNG, ...) to BGR uint8, the same way every time.

    Fixed development, independent of the picture content: AHD demosaic; the
    camera's as-shot white balance, or when the file has none the daylight
    multipliers derived from its colour matrix (never LibRaw's grey-world
    auto white balance, its fallback otherwise); the file's black and white levels,
    with LibRaw's content-dependent maximum adjustment off
    (``adjust_maximum_thr=0``: the default 0.75 rescales by the brightest
    pixel of each picture); no auto-brightening; highlights clipped; sRGB
    primaries; BT.709 tone curve gamma (2.222, 4.5); 8 bit; no rotation
    (sensor pixel grid, like :func:`read_image` for JPEG). Full sensor
    (visible area) resolution.

    Parameters
    ----------
    path : the raw file (named in errors).
    data : its bytes when already read; else the file is read here.
    expect_size, max_pixels : as for :func:`read_image`, checked on LibRaw's
        header parse before the sensor data is unpacked.
    """
    import io

    import rawpy  # heavy optional-format library: imported where raw files are read

    path = Path(path)
    if data is None:
        data = _read_bytes(path)
    try:
        with rawpy.imread(io.BytesIO(data)) as raw:
            s = raw.sizes
            # unpack() allocates the whole sensor: check it as well as the developed size
            _check_size(path, (s.raw_width, s.raw_height), None, max_pixels)
            if s.pixel_aspect == 1.0:
                _check_size(path, (s.width, s.height), expect_size, max_pixels)
            # LibRaw silently falls back to grey-world auto white balance (content
            # dependent) when use_camera_wb is set but the file has no usable as-shot
            # multipliers; ask for the daylight ones explicitly instead.
            has_wb = all(m > 0 for m in raw.camera_whitebalance[:3])
            rgb = raw.postprocess(
                demosaic_algorithm=rawpy.DemosaicAlgorithm.AHD,
                use_camera_wb=has_wb,
                use_auto_wb=False,
                no_auto_bright=True,
                adjust_maximum_thr=0.0,
                bright=1.0,
                highlight_mode=rawpy.HighlightMode.Clip,
                output_bps=8,
                output_color=rawpy.ColorSpace.sRGB,
                gamma=(2.222, 4.5),
                user_flip=0,
            )
    except ImageError:
        raise
    except (rawpy.LibRawError, OSError, ValueError) as e:
        raise ImageError(
            f"{path}: not a readable camera raw file ({type(e).__name__}); re-download it from the camera"
        ) from None
    if expect_size is not None:  # non-square pixels: the developed size is known only now
        _check_size(path, (rgb.shape[1], rgb.shape[0]), expect_size, max_pixels)
    return np.ascontiguousarray(rgb[..., ::-1])


def _check_size(path: Path, size: tuple[int, int], expect_size: tuple[int, int] | None, max_pixels: int) -> None:
    """Refuse a header size over ``max_pixels`` or other than ``expect_size``, before anything is allocated."""
    w, h = size
    if w <= 0 or h <= 0 or w * h > max_pixels:
        raise ImageError(
            f"{path}: header says {w}x{h} px ({w * h / 1e6:.0f} Mpx), over the {max_pixels / 1e6:.0f} Mpx limit "
            "(a damaged file or a decompression bomb); not decoded, re-shoot or re-copy it"
        )
    if expect_size is not None and (w, h) != tuple(expect_size):
        raise ImageError(
            f"{path}: size {w}x{h} px differs from the calibration image {expect_size[0]}x{expect_size[1]} px; "
            "check the camera's image size setting"
        )


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_size(data: bytes) -> tuple[int, int] | None:
    if data[:8] == _PNG_MAGIC and len(data) >= 24 and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    return None


def _is_tiff(data: bytes) -> bool:
    return data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")  # classic and BigTIFF


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    """(w, h) px of the first page, from its IFD (no pixel data read), or None."""
    import io

    import tifffile  # optional-format library: imported where TIFFs are read

    try:
        with tifffile.TiffFile(io.BytesIO(data)) as tf:
            page = tf.pages[0]
            return int(page.imagewidth), int(page.imagelength)
    except Exception:  # tifffile raises many types on bad input
        return None


def _pillow_size(path: Path, data: bytes, max_pixels: int) -> tuple[int, int] | None:
    """(w, h) px of another format (BMP, WebP, ...) from Pillow's header parse (no decode), or None."""
    import io
    import warnings

    from PIL import Image  # imported only for the rare formats it identifies

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as im:
                return im.size
    except Image.DecompressionBombError:  # over Pillow's own limit, far above ours
        raise ImageError(
            f"{path}: header says over {2 * Image.MAX_IMAGE_PIXELS / 1e6:.0f} Mpx, over the {max_pixels / 1e6:.0f} Mpx "
            "limit (a damaged file or a decompression bomb); not decoded, re-shoot or re-copy it"
        ) from None
    except Exception:  # not an image Pillow knows
        return None
    return None


def _png_is_gray(data: bytes) -> bool:
    # IHDR colour type: 0 gray, 4 gray + alpha (OpenCV returns the latter as BGRA).
    return data[:8] == _PNG_MAGIC and len(data) > 25 and data[25] in (0, 4)


def _not_an_image(path: Path, data: bytes) -> ImageError:
    """What the file looks like, without its bytes: they end up in manifest.csv and report.html, and a file
    that is not an image may be anything (a password file behind a link, a token)."""
    head = data[:512]
    if head.lstrip()[:1] == b"<":
        kind = "markup, such as HTML or XML"
    elif head and all(32 <= b < 127 or b in b"\t\r\n" for b in head.decode("utf-8", "replace").encode("ascii", "replace")):
        kind = "text"
    else:
        kind = "data of no image format"
    return ImageError(
        f"{path}: not an image ({kind}); expected JPEG, PNG, TIFF or camera raw, check what wrote this file"
    )


def _other_size(path: Path, data: bytes, max_pixels: int) -> tuple[int, int]:
    """Header size (w, h) px of a PNG, TIFF, BMP, ...; ImageError when there is none."""
    if data[:8] == _PNG_MAGIC:
        size = _png_size(data)
        if size is None:
            raise ImageError(f"{path}: corrupt or truncated PNG (no image header); re-export or re-copy it")
        return size
    if _is_tiff(data):
        size = _tiff_size(data)
        if size is None:
            raise ImageError(f"{path}: corrupt or unsupported TIFF (unreadable header); re-export it as 8- or 16-bit RGB")
        return size
    size = _pillow_size(path, data, max_pixels)
    if size is None:
        raise _not_an_image(path, data)
    return size


def _decode_other(
    path: Path, data: bytes, ext: str, expect_size: tuple[int, int] | None, max_pixels: int
) -> tuple[np.ndarray, bool]:
    """PNG, TIFF, BMP, ... at full size: (BGR or gray uint8 image, was_gray)."""
    import cv2  # heavy (~0.1 s): only decoding and encoding need OpenCV; `imgpipe plan` imports this module for its writes

    size = _other_size(path, data, max_pixels)
    _check_size(path, size, expect_size, max_pixels)
    img = None
    gray_hint = False
    is_tiff = _is_tiff(data)
    if is_tiff:
        img, gray_hint = _read_tiff(data)
    if img is None:
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            img = None
        gray_hint = _png_is_gray(data)
    if img is None:
        if data[:8] == _PNG_MAGIC:
            raise ImageError(f"{path}: corrupt or truncated PNG; re-export or re-copy it")
        if is_tiff:
            raise ImageError(f"{path}: corrupt or unsupported TIFF; re-export it as 8- or 16-bit RGB")
        raise _not_an_image(path, data)
    if (img.shape[1], img.shape[0]) != size:
        raise ImageError(
            f"{path}: decoded size {img.shape[1]}x{img.shape[0]} px differs from its header's {size[0]}x{size[1]} px; "
            "re-export or re-copy it"
        )
    gray = gray_hint or img.ndim == 2 or img.shape[2] == 1
    img = _to_bgr8(img, path)
    if gray and img.ndim == 3:
        img = img[..., 0]
    return img, gray


def _read_tiff(data: bytes) -> tuple[np.ndarray | None, bool]:
    """Decode a TIFF with tifffile: (BGR or gray array, was_gray), or (None, False) when it cannot.

    tifffile goes first because OpenCV 5.1 silently mis-decodes 16-bit
    planar (PlanarConfiguration = 2) RGB TIFFs; OpenCV remains the fallback
    for compressions tifffile needs the optional imagecodecs package for
    (LZW, JPEG, ...) and for palette images.
    """
    import io

    import tifffile  # optional-format library: imported where TIFFs are read

    try:
        with tifffile.TiffFile(io.BytesIO(data)) as tf:
            page = tf.pages[0]
            arr = page.asarray()
            photometric = page.photometric
            planar = page.planarconfig
            samples = page.samplesperpixel
    except Exception:  # tifffile raises many types on bad or unsupported input
        return None, False
    if arr.ndim == 3 and planar == tifffile.PLANARCONFIG.SEPARATE and arr.shape[0] == samples != arr.shape[-1]:
        arr = np.moveaxis(arr, 0, -1)  # older tifffile returns separate planes first
    if photometric == tifffile.PHOTOMETRIC.MINISWHITE:
        arr = (np.iinfo(arr.dtype).max - arr) if arr.dtype.kind in "ui" else 1.0 - arr
    elif photometric not in (tifffile.PHOTOMETRIC.MINISBLACK, tifffile.PHOTOMETRIC.RGB):
        return None, False
    if arr.ndim == 2:
        return arr, True
    if arr.ndim != 3 or arr.shape[2] not in (1, 2, 3, 4):
        return None, False
    if arr.shape[2] <= 2:  # gray (+ alpha)
        return np.ascontiguousarray(arr[..., 0]), True
    return np.ascontiguousarray(arr[..., 2::-1]), False  # RGB(A) -> BGR, alpha dropped


def _to_bgr8(img: np.ndarray, path: Path) -> np.ndarray:
    import cv2  # heavy (~0.1 s): only decoding and encoding need OpenCV; `imgpipe plan` imports this module for its writes

    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        img = np.clip(np.nan_to_num(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImageError(f"{path}: unsupported pixel type {img.dtype}; expected 8- or 16-bit (or float 0..1)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    return img


def read_image(
    path: Path | str,
    *,
    reduction: int = 1,
    allow_gray: bool = False,
    data: bytes | None = None,
    expect_size: tuple[int, int] | None = None,
    max_pixels: int = MAX_PIXELS,
) -> Decoded:
    """Decode an image file once.

    Parameters
    ----------
    path : JPEG, PNG, TIFF or camera raw file. JPEG is recognised by its
        content, raw by its extension (:data:`RAW_EXTS`). Opened read-only.
    reduction : 1, 2, 4 or 8. JPEG decodes at that scale directly (libjpeg
        DCT scaling); other formats decode at full size and are area-averaged
        down. Either way the result is (ceil(h / reduction), ceil(w / reduction)).
    allow_gray : accept a single-channel image (returned as 3 equal channels).
        When False a grayscale image is an :class:`ImageError`.
    data : the file's bytes, when the caller has read them already (to hash
        exactly what is decoded); ``path`` still names it and its extension.
    expect_size : (width, height) px the image must have at full resolution,
        e.g. its region's calibration image's. Checked on the file's header,
        before decoding.
    max_pixels : refuse a header claiming more than this many pixels (w x h)
        before decoding: a damaged file or a decompression bomb (a 700-byte
        JPEG can claim 60000x60000 px). Default :data:`MAX_PIXELS`.

    Returns
    -------
    Decoded : BGR uint8 image in the sensor pixel grid (EXIF orientation is
        ignored), full-resolution size (w, h) px, reduction, was_gray.

    Raises
    ------
    ImageError : missing, a folder, unreadable, zero-byte, truncated, corrupt
        (any libjpeg warning, e.g. image data cut short and closed with an
        end-of-image marker), not an image, too large or not ``expect_size``,
        or grayscale (unless ``allow_gray``). One line naming the file and
        what to do.
    """
    import cv2  # heavy (~0.1 s): only decoding and encoding need OpenCV; `imgpipe plan` imports this module for its writes

    path = Path(path)
    if reduction not in _REDUCTIONS:
        raise ValueError("reduction must be 1, 2, 4 or 8")
    data = _read_bytes(path) if data is None else _nonempty(path, data)
    ext = path.suffix.lower()
    if ext in RAW_EXTS and data[:3] != b"\xff\xd8\xff":
        img, gray, red = read_raw(path, data, expect_size=expect_size, max_pixels=max_pixels), False, 1
        full = (img.shape[1], img.shape[0])
    elif data[:3] == b"\xff\xd8\xff":
        info = _jpeg_header(data)
        if info is None:
            raise ImageError(f"{path}: corrupt JPEG (no valid frame header); re-shoot or re-copy it")
        _check_size(path, info.size, expect_size, max_pixels)
        img, full, gray = _decode_jpeg(path, data, info, reduction), info.size, info.components == 1
        red = reduction
    else:
        img, gray = _decode_other(path, data, ext, expect_size, max_pixels)
        full, red = (img.shape[1], img.shape[0]), 1
    if gray and not allow_gray:
        raise ImageError(
            f"{path}: grayscale image, expected colour; check the camera's picture style / image format"
        )
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if red != reduction:
        size = (-(-full[0] // reduction), -(-full[1] // reduction))
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    return Decoded(image=img, full_size=full, reduction=reduction, was_gray=gray)


_HEAD_BYTES = 1 << 20


def image_size(path: Path | str, *, max_pixels: int = MAX_PIXELS) -> tuple[int, int]:
    """Full-resolution (width, height) px, from the header where the format allows (JPEG, PNG, TIFF, raw).

    Raises :class:`ImageError` when the header claims more than ``max_pixels``
    (a caller would otherwise allocate masks of that size), as :func:`read_image` does.
    """
    path = Path(path)
    data = _read_bytes(path, _HEAD_BYTES)  # the header is at the start: a 25 MB shot need not be read for it
    whole = len(data) < _HEAD_BYTES
    ext = path.suffix.lower()
    size = None
    if data[:3] == b"\xff\xd8\xff" and ext not in RAW_EXTS:
        info = _jpeg_header(data)
        if info is None and not whole:  # the frame header can lie past long APP segments
            info = _jpeg_header(_read_bytes(path))
        if info is None:
            raise ImageError(f"{path}: corrupt JPEG (no valid frame header); re-shoot or re-copy it")
        size = info.size
    elif ext in RAW_EXTS:
        size = _raw_size(data if whole else _read_bytes(path))
    elif data[:8] == _PNG_MAGIC or _is_tiff(data):
        if _is_tiff(data) and not whole:  # a TIFF's directory may sit at the end of the file
            data, whole = _read_bytes(path), True
        size = _other_size(path, data, max_pixels)
    if size is not None:
        _check_size(path, size, None, max_pixels)
        return size
    return read_image(path, allow_gray=True, data=data if whole else _read_bytes(path), max_pixels=max_pixels).full_size


def _raw_size(data: bytes) -> tuple[int, int] | None:
    """(w, h) read_raw will produce, from LibRaw's header parse (no demosaic), or None."""
    import io

    import rawpy  # heavy optional-format library: imported where raw files are read

    try:
        with rawpy.imread(io.BytesIO(data)) as raw:
            s = raw.sizes
            # Non-square pixels get stretched by the development; let it tell the size then.
            return (s.width, s.height) if s.pixel_aspect == 1.0 and s.width and s.height else None
    except (rawpy.LibRawError, OSError, ValueError):
        return None


def sha256_file(path: Path | str, *, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


def encode_png(image: np.ndarray, *, compression: int = 1, bilevel: bool = False) -> bytes:
    """PNG bytes of ``image``. ``bilevel``: a 1-bit PNG of a 0/255 mask (every non-zero px white): a tenth of the
    time and a quarter of the bytes of an 8-bit one; decoders (OpenCV, browsers) read it back as 0/255."""
    import cv2  # heavy (~0.1 s): only decoding and encoding need OpenCV; `imgpipe plan` imports this module for its writes

    params = [cv2.IMWRITE_PNG_COMPRESSION, compression] + ([cv2.IMWRITE_PNG_BILEVEL, 1] if bilevel else [])
    ok, buf = cv2.imencode(".png", image, params)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def write_png(path: Path | str, image: np.ndarray, *, compression: int = 1, fsync: bool = True) -> None:
    """Atomically write a PNG (low compression: fast, still lossless).

    Raises
    ------
    OutputError : see :func:`atomic_write_bytes`.
    """
    atomic_write_bytes(path, encode_png(image, compression=compression), fsync=fsync)
