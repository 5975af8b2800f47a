"""The exposure a shot was actually taken at, from its EXIF, and checks against the part's.

Reading uses exifread (JPEG and TIFF-based raws such as CR2) over the whole
file, read lazily: a JPEG's EXIF is its APP1 segment at the start, but a CR2's
IFDs may point anywhere in the file (no freely licensed 6D Mark II CR2 was at
hand to show where the body puts them), so no fixed prefix is assumed. Writing a small
EXIF block (for the sim camera and the test stand-in) uses Pillow's EXIF
encoder, spliced into a JPEG that OpenCV encoded.
"""

from __future__ import annotations

import io
from fractions import Fraction
from typing import Mapping, Optional

from imgpipe.config import CameraSettings

__all__ = ["exif_app1", "insert_app1", "read_exposure", "exposure_problems", "shutter_seconds"]

_MAKE, _MODEL, _EXIF_IFD = 0x010F, 0x0110, 0x8769
_EXPOSURE_TIME, _FNUMBER, _ISO, _DATETIME_ORIGINAL = 0x829A, 0x829D, 0x8827, 0x9003


def shutter_seconds(value: str) -> Optional[float]:
    """A Canon shutter-speed choice ("1/100", "0.5", "30", "1/4000") in s; None for "bulb" or junk."""
    v = str(value).strip().rstrip("s").strip()
    try:
        return float(Fraction(v))
    except (ValueError, ZeroDivisionError):
        return None


def exif_app1(
    *, aperture: str, shutterspeed: str, iso: str, model: str = "Canon EOS 6D Mark II", when: Optional[str] = None
) -> bytes:
    """An APP1 (EXIF) JPEG segment recording the exposure, as a body writes it.

    ``aperture`` / ``shutterspeed`` / ``iso`` are camera choice strings
    ("22", "1/100", "5000"). ``when`` is EXIF "YYYY:MM:DD HH:MM:SS".
    """
    from PIL import Image
    from PIL.TiffImagePlugin import IFDRational

    e = Image.Exif()
    e[_MAKE] = "Canon"
    e[_MODEL] = model
    ifd = e.get_ifd(_EXIF_IFD)
    f = Fraction(str(aperture)).limit_denominator(10)
    ifd[_FNUMBER] = IFDRational(f.numerator, f.denominator)
    t = Fraction(str(shutterspeed)).limit_denominator(100000)
    ifd[_EXPOSURE_TIME] = IFDRational(t.numerator, t.denominator)
    ifd[_ISO] = int(iso)
    if when:
        ifd[_DATETIME_ORIGINAL] = when
    payload = e.tobytes()  # starts with b"Exif\0\0"
    return b"\xff\xe1" + (len(payload) + 2).to_bytes(2, "big") + payload


def insert_app1(jpeg: bytes, app1: bytes) -> bytes:
    """Put an APP1 segment right after the JPEG's SOI marker."""
    if jpeg[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG stream")
    return jpeg[:2] + app1 + jpeg[2:]


class _ViewReader(io.RawIOBase):
    """A read-only, seekable file over a buffer, copying only the bytes asked for (exifread seeks to each IFD)."""

    def __init__(self, data: bytes | memoryview):
        self._view = memoryview(data).cast("B")
        self._pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # type: ignore[override]
        n = max(0, min(len(b), len(self._view) - self._pos))
        b[:n] = self._view[self._pos:self._pos + n]
        self._pos += n
        return n

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: len(self._view)}[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def tell(self) -> int:
        return self._pos

    def close(self) -> None:
        self._view.release()
        super().close()


def read_exposure(data: bytes | memoryview) -> dict[str, str]:
    """Exposure recorded in a file's EXIF, as camera-style strings.

    ``data`` is the whole file (JPEG or CR2); only the EXIF block is read
    from it. Returns keys ``aperture`` ("22"), ``shutterspeed`` ("1/100"),
    ``iso`` ("5000"), ``model`` when present; an empty dict when the file has
    no EXIF.
    """
    import exifread

    try:
        with _ViewReader(data) as f:
            tags = exifread.process_file(f, details=False, extract_thumbnail=False)
    except Exception:  # exifread raises assorted errors on odd files
        return {}
    out: dict[str, str] = {}
    fn = tags.get("EXIF FNumber")
    if fn is not None and fn.values:
        v = fn.values[0]
        a = float(v.num) / float(v.den) if getattr(v, "den", 1) else float("nan")
        out["aperture"] = f"{a:.1f}".rstrip("0").rstrip(".")
    et = tags.get("EXIF ExposureTime")
    if et is not None and et.values:
        v = et.values[0]
        num, den = int(v.num), int(v.den)
        if den and num:
            fr = Fraction(num, den)
            out["shutterspeed"] = f"1/{fr.denominator // fr.numerator}" if fr < 1 and fr.numerator == 1 else (
                str(fr.numerator) if fr.denominator == 1 else f"{float(fr):g}")
    iso = tags.get("EXIF ISOSpeedRatings") or tags.get("EXIF PhotographicSensitivity")
    if iso is not None and iso.values:
        out["iso"] = str(int(iso.values[0]))
    model = tags.get("Image Model")
    if model is not None:
        out["model"] = str(model.values).strip()
    return out


def exposure_problems(exif: Mapping[str, str], settings: CameraSettings) -> list[str]:
    """Where the EXIF exposure differs from the part's settings (empty = as ordered).

    Aperture within 0.05 stop-number, shutter within 2 %, ISO exact.
    A missing EXIF value is a problem too: the exposure cannot be proven.
    """
    problems: list[str] = []
    a = exif.get("aperture")
    try:
        ok = a is not None and abs(float(a) - float(settings.aperture)) < 0.05
    except ValueError:
        ok = False
    if not ok:
        problems.append(f"aperture: EXIF says {a!r}, part wants f/{settings.aperture}")
    want_t, got_t = shutter_seconds(settings.shutterspeed), shutter_seconds(exif.get("shutterspeed", ""))
    if want_t is None or got_t is None or abs(got_t - want_t) > 0.02 * want_t:
        problems.append(f"shutterspeed: EXIF says {exif.get('shutterspeed')!r}, part wants {settings.shutterspeed} s")
    if exif.get("iso") != str(settings.iso):
        problems.append(f"iso: EXIF says {exif.get('iso')!r}, part wants ISO {settings.iso}")
    return problems
