"""Deterministic synthetic shots of a curved, brushed metal part.

A region's surface is a texture generated once per (part, region, seed,
size, low_texture) at about a third of the 6240 px view resolution (the
camera works at F/22, whose diffraction blur is ~5 px at full resolution, so
finer detail would not be seen anyway), on a canvas larger than the view so a
perturbed shot shows real content at its borders. A view is one
``cv2.warpPerspective`` of that texture.

Frames
------
calibration px : pixel coordinates of the region's calibration image at
    ``size`` (OpenCV convention, pixel centres at integer coordinates).
shot px : pixel coordinates of a production shot; ``H`` maps shot px ->
    calibration px.
texture px : pixels of the cached texture; ``A`` maps calibration px ->
    texture px (scale, brushing-direction rotation, offset).

Everything is seeded (``np.random.default_rng``, ``cv2.setRNGSeed``): the same
arguments give the same pixels.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from imgpipe.config.template import part_toml_header
from imgpipe.imageio import atomic_write_bytes, encode_png, sha256_file
from imgpipe.workspace import Workspace, calibration_name, mask_name

__all__ = [
    "FULL_SIZE",
    "render_view",
    "camera_homography",
    "degrade",
    "random_transform",
    "make_fixture_set",
    "corner_error",
]

#: Canon EOS 6D Mark II full resolution (w, h) px.
FULL_SIZE = (6240, 4160)
#: Texture px across the view width (independent of the render size).
_TEX_VIEW_W = 2080
#: Canvas margin on each side, fraction of the view width.
_MARGIN = 0.12


@dataclass(frozen=True)
class _Texture:
    image: np.ndarray  # (Ht, Wt, 3) uint8 BGR
    A: np.ndarray  # 3x3 calibration px -> texture px


def _pose_matrix(pose: Sequence[float]) -> np.ndarray:
    """UR pose [x, y, z, rx, ry, rz] (m, axis-angle rad) -> 4x4."""
    p = np.asarray(pose, dtype=np.float64).reshape(6)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(p[3:].reshape(3, 1))[0]
    T[:3, 3] = p[:3]
    return T


def camera_homography(
    nominal_tcp: Sequence[float],
    actual_tcp: Sequence[float],
    *,
    size: tuple[int, int] = FULL_SIZE,
    focal_mm: float = 70.0,
    sensor_mm: tuple[float, float] = (36.0, 24.0),
    standoff_m: float = 0.30,
) -> np.ndarray:
    """Homography shot px -> calibration px for a camera that missed its pose.

    The surface is modelled as the plane facing the nominal camera at
    ``standoff_m`` along its optical axis (tool +z). The calibration image was
    taken from ``nominal_tcp``; the shot from ``actual_tcp``.

    Parameters
    ----------
    nominal_tcp, actual_tcp : UR TCP poses [x, y, z, rx, ry, rz] in the robot
        base frame, m and axis-angle rad. The camera frame is the tool frame.
    size : image (w, h) px.
    focal_mm : lens focal length, mm.
    sensor_mm : sensor (w, h), mm.
    standoff_m : distance from the nominal camera to the surface, m.

    Returns
    -------
    H : (3, 3) float64, maps shot px -> calibration px (h33 = 1).
    """
    w, h = size
    fx = focal_mm / sensor_mm[0] * w
    fy = focal_mm / sensor_mm[1] * h
    K = np.array([[fx, 0, (w - 1) / 2], [0, fy, (h - 1) / 2], [0, 0, 1.0]])
    # actual camera frame -> nominal camera frame
    T = np.linalg.inv(_pose_matrix(nominal_tcp)) @ _pose_matrix(actual_tcp)
    R, t = T[:3, :3], T[:3, 3]
    n = np.array([0.0, 0.0, 1.0])  # plane z = standoff in the nominal frame
    d = standoff_m - n @ t
    if d <= 0:
        raise ValueError("actual camera is at or behind the surface plane")
    # X_n = R X_a + t on the plane n.X_n = standoff
    Hn = R + np.outer(t, n @ R) / d
    H = K @ Hn @ np.linalg.inv(K)
    return H / H[2, 2]


def random_transform(
    rng: np.random.Generator,
    size: tuple[int, int],
    *,
    max_rot_deg: float = 3.0,
    max_shift_px: float = 150.0,
    perspective: float = 1e-6,
    max_scale: float = 0.005,
) -> np.ndarray:
    """A random, plausible shot -> calibration homography.

    Parameters
    ----------
    rng : the random generator (seeded by the caller).
    size : image (w, h) px the homography is for.
    max_rot_deg : rotation about the image centre, uniform in +-max, deg.
    max_shift_px : shift per axis, uniform in +-max, px at 6240 px width
        (scaled by ``size[0] / 6240``).
    perspective : perspective coefficients h31, h32 (centred coordinates)
        uniform in +-max, in 1/px at 6240 px width (scaled with size).
        1e-6 moves the corners of a full-size shot by ~10 px.
    max_scale : relative scale change, uniform in +-max.

    Returns
    -------
    H : (3, 3) float64 shot px -> calibration px.
    """
    w, h = size
    k = w / FULL_SIZE[0]
    a = math.radians(rng.uniform(-max_rot_deg, max_rot_deg))
    s = 1.0 + rng.uniform(-max_scale, max_scale)
    tx, ty = rng.uniform(-max_shift_px, max_shift_px, 2) * k
    p1, p2 = rng.uniform(-perspective, perspective, 2) / k
    c = np.array([[1, 0, (w - 1) / 2], [0, 1, (h - 1) / 2], [0, 0, 1.0]])
    S = np.array([[s * math.cos(a), -s * math.sin(a), tx], [s * math.sin(a), s * math.cos(a), ty], [0, 0, 1.0]])
    P = np.array([[1, 0, 0], [0, 1, 0], [p1, p2, 1.0]])
    H = c @ S @ P @ np.linalg.inv(c)
    return H / H[2, 2]


def corner_error(H_est: np.ndarray, H_true: np.ndarray, size: tuple[int, int]) -> float:
    """Mean distance, px, between the image corners mapped by two homographies."""
    w, h = size
    pts = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64).reshape(-1, 1, 2)
    a = cv2.perspectiveTransform(pts, np.asarray(H_est, np.float64))
    b = cv2.perspectiveTransform(pts, np.asarray(H_true, np.float64))
    return float(np.linalg.norm(a - b, axis=2).mean())


# --------------------------------------------------------------------------- texture


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: tuple[float, float]) -> np.ndarray:
    """Value noise, ~N(0, 1): white noise on a coarse grid, cubic-upsampled. ``cell`` = (along x, along y) px."""
    H, W = shape
    gw = max(2, int(math.ceil(W / cell[0])) + 2)
    gh = max(2, int(math.ceil(H / cell[1])) + 2)
    g = rng.standard_normal((gh, gw), dtype=np.float32)
    out = cv2.resize(g, (int(gw * cell[0]), int(gh * cell[1])), interpolation=cv2.INTER_CUBIC)
    return out[:H, :W]


def _dent(L: np.ndarray, cx: float, cy: float, r: float, amp: float, light: float) -> None:
    """Add the shading of a shallow dent (Gaussian depression lit from direction ``light``, rad)."""
    H, W = L.shape
    R = int(3 * r) + 2
    x0, x1 = max(0, int(cx) - R), min(W, int(cx) + R)
    y0, y1 = max(0, int(cy) - R), min(H, int(cy) + R)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    dx, dy = (xx - cx) / r, (yy - cy) / r
    g = np.exp(-0.5 * (dx * dx + dy * dy))
    # slope of -g along the light direction, plus a dark floor
    L[y0:y1, x0:x1] += amp * g * (dx * math.cos(light) + dy * math.sin(light)) - 0.3 * amp * g


def _scratch(rng: np.random.Generator, Wt: int, Ht: int, dmax: float) -> tuple[bool, np.ndarray, int, int]:
    """One scratch's draws (bright layer?, polyline px, layer value, thickness), in a fixed order."""
    x, y = rng.uniform(0, Wt), rng.uniform(0, Ht)
    ang = rng.normal(0, 0.25) if rng.random() < 0.6 else rng.uniform(0, math.pi)
    ln = rng.uniform(40, 700)
    bend = rng.normal(0, 0.05) * ln
    t = np.linspace(0, 1, 24)[:, None]
    p0 = np.array([x, y])
    d = np.array([math.cos(ang), math.sin(ang)])
    nrm = np.array([-d[1], d[0]])
    pts = p0 + t * ln * d + (4 * t * (1 - t)) * bend * nrm
    bright = rng.random() < 0.5
    val = int(255 * rng.uniform(0.08, 0.3) / dmax)
    return bright, pts, val, int(rng.choice([1, 1, 2]))


def _pit(rng: np.random.Generator, Wt: int, Ht: int, dmax: float) -> tuple[tuple[int, int], float, int]:
    x, y = rng.uniform(0, Wt), rng.uniform(0, Ht)
    rad = rng.uniform(0.8, 3.5)
    return (int(x * 16), int(y * 16)), rad, int(255 * rng.uniform(0.15, 0.4) / dmax)


def _dent_draw(rng: np.random.Generator, Wt: int, Ht: int) -> tuple[float, ...]:
    return (rng.uniform(0, Wt), rng.uniform(0, Ht), rng.uniform(15, 70), rng.uniform(0.05, 0.14),
            rng.uniform(0, 2 * math.pi))


@functools.lru_cache(maxsize=8)
def _curvature_shade(rng: np.random.Generator, Ht: int, Wt: int) -> np.ndarray:
    """Curvature shading (the form: shared by every part): a cylinder's axis along or across the
    brushing, as a 1-D profile with a bright band, broadcastable over the (Ht, Wt) canvas."""
    along = rng.random() < 0.5
    n = Ht if along else Wt
    v = np.arange(n, dtype=np.float32)
    v0 = rng.uniform(0.2, 0.8) * n
    Rc = rng.uniform(0.6, 1.5) * n
    shade = 0.72 + 0.28 * np.cos((v - v0) / Rc * 1.5)
    vs = rng.uniform(0.1, 0.9) * n
    ws = rng.uniform(0.05, 0.15) * n
    band = 0.25 * np.exp(-(((v - vs) / ws) ** 2))
    shade = (shade + band).astype(np.float32)
    return shade[:, None] if along else shade[None, :]


def _texture(part: int, region: int, seed: int, size: tuple[int, int], low_texture: bool,
             individual_seed: int | None = None, individual_share: float = 0.0) -> _Texture:
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(part), int(region), 0x5EED])
    # The physical part's own draws (another stream): its grain, marks and blemishes. The design's
    # stream (rng) is drawn in the same order whatever the share, so the shared component is the
    # same on every part; at share 0 the part's stream is never drawn (the design's texture alone).
    irng = None
    if individual_seed is not None and individual_share > 0:
        irng = np.random.default_rng([int(individual_seed) & 0xFFFFFFFF, int(part), int(region), 0x1D1])
    share = float(individual_share) if irng is not None else 0.0
    wa, wb = math.sqrt(1.0 - share), math.sqrt(share)  # keep each field's variance

    def field(shape: tuple[int, int], cell: tuple[float, float]) -> np.ndarray:
        f = _smooth_noise(rng, shape, cell)
        if irng is None:
            return f
        return wa * f + wb * _smooth_noise(irng, shape, cell)

    def kept(shared: bool) -> bool:
        """A blemish of the design's stream stays with probability 1 - share, one of the part's own
        is added with probability share: as many blemishes on every part, fewer in common."""
        if irng is None:
            return shared
        return (irng.random() >= share) if shared else (irng.random() < share)

    w, h = size
    r_gen = _TEX_VIEW_W / w  # texture px per calibration px at generation
    theta = math.radians(rng.uniform(-20, 20) + (90 if rng.random() < 0.3 else 0))  # brushing direction
    # canvas: view plus margins, rotated into the brushing frame; its size (and so every random
    # draw) depends only on the aspect ratio, so all render sizes show the same surface
    hw = (0.5 + _MARGIN) * _TEX_VIEW_W
    hh = (0.5 * h / w + _MARGIN) * _TEX_VIEW_W
    Rm = np.array([[math.cos(theta), math.sin(theta)], [-math.sin(theta), math.cos(theta)]])
    Wt = int(math.ceil(2 * (abs(math.cos(theta)) * hw + abs(math.sin(theta)) * hh))) + 4
    Ht = int(math.ceil(2 * (abs(math.sin(theta)) * hw + abs(math.cos(theta)) * hh))) + 4
    A = np.eye(3)
    A[:2, :2] = Rm * r_gen
    A[:2, 2] = [(Wt - 1) / 2, (Ht - 1) / 2]
    A = A @ np.array([[1, 0, -(w - 1) / 2], [0, 1, -(h - 1) / 2], [0, 0, 1.0]])

    lt = low_texture
    # -- brushing: streaks long along x (brush frame), fine across y
    L = np.full((Ht, Wt), 0.0, np.float32)
    for cell_x, cell_y, amp in ((400.0, 2.0, 0.035), (90.0, 1.5, 0.03), (25.0, 1.0, 0.015)):
        L += amp * (1.6 if lt else 1.0) * field((Ht, Wt), (cell_x, cell_y))
    # isotropic grain (rolled/blasted micro-structure): what SIFT mostly sees
    grain = 0.004 if lt else 0.015
    L += grain * field((Ht, Wt), (3.0, 3.0))
    L += (0.006 if lt else 0.025) * field((Ht, Wt), (12.0, 12.0))
    if lt:
        # machining marks: a regular groove pattern across the feed direction (repeated features);
        # the feed (period) is the design's process, the marks' wear the part's own
        period = rng.uniform(7.0, 12.0)
        yy = np.arange(Ht, dtype=np.float32)
        groove = 0.03 * np.sin(2 * np.pi * yy / period) + 0.012 * np.sin(4 * np.pi * yy / period + 1.0)
        L += groove[:, None] * (1.0 + 0.3 * field((Ht, Wt), (300.0, 60.0)))

    S = _curvature_shade(rng, Ht, Wt)

    # -- discolouration: low-frequency tint, a few stains
    blot = field((Ht, Wt), (350.0, 350.0))
    base = rng.uniform(0.45, 0.6)
    Lb = (base + L) * S

    # -- defects drawn anti-aliased into 8-bit bright/dark layers (LINE_AA needs 8-bit)
    Dp = np.zeros((Ht, Wt), np.uint8)
    Dn = np.zeros((Ht, Wt), np.uint8)
    dmax = 0.4  # luminance of a 255 layer value

    def scratches(r: np.random.Generator, shared: bool) -> None:
        for _ in range(int(r.integers(2, 5) if lt else r.integers(15, 40))):
            bright, pts, val, thick = _scratch(r, Wt, Ht, dmax)
            if kept(shared):
                cv2.polylines(Dp if bright else Dn, [np.round(pts * 16).astype(np.int32)], False, val, thick,
                              cv2.LINE_AA, 4)

    def pits(r: np.random.Generator, shared: bool) -> None:
        for _ in range(int(r.integers(6, 16) if lt else r.integers(150, 400))):
            c, rad, val = _pit(r, Wt, Ht, dmax)
            if kept(shared):
                cv2.circle(Dp, c, int((rad + 1.2) * 16), int(255 * 0.06 / dmax), -1, cv2.LINE_AA, 4)
                cv2.circle(Dn, c, int(rad * 16), val, -1, cv2.LINE_AA, 4)

    scratches(rng, True)
    if irng is not None:
        scratches(irng, False)
    pits(rng, True)
    if irng is not None:
        pits(irng, False)
    Lb += (Dp.astype(np.float32) - Dn.astype(np.float32)) * (dmax / 255.0)
    dents = [(_dent_draw(rng, Wt, Ht), True) for _ in range(int(rng.integers(2, 6)))]
    if irng is not None:
        dents += [(_dent_draw(irng, Wt, Ht), False) for _ in range(int(irng.integers(2, 6)))]
    for args, shared in dents:
        if kept(shared):
            _dent(Lb, *args)

    # -- colour: steel grey with a slight per-part hue, heat-tint/oxide blotches
    prng = np.random.default_rng([int(part), 0xC010])
    tint = np.array([1.0, 0.98, 0.95]) + prng.uniform(-0.03, 0.03, 3)  # B, G, R
    stain = np.clip(blot - 0.8, 0, None) * rng.uniform(0.15, 0.35)
    stain_rgb = np.array([-0.35, -0.1, 0.15])  # towards bronze
    np.maximum(Lb, 0.0, out=Lb)
    # per-channel cv2 ops: much faster than strided numpy writes into (H, W, 3)
    chans = [cv2.convertScaleAbs(Lb * (float(tint[ch]) + float(stain_rgb[ch]) * stain), alpha=255.0) for ch in range(3)]
    tex = cv2.merge(chans)
    if r_gen > 1.0:  # small renders: anti-aliased downsampling to 1 texture px per view px
        f = 1.0 / r_gen
        tex = cv2.resize(tex, (max(8, round(Wt * f)), max(8, round(Ht * f))), interpolation=cv2.INTER_AREA)
        sx, sy = tex.shape[1] / Wt, tex.shape[0] / Ht
        A = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]]) @ A
    tex.setflags(write=False)
    return _Texture(tex, A)


def render_view(
    part: int,
    region: int,
    *,
    size: tuple[int, int] = FULL_SIZE,
    H: np.ndarray | None = None,
    seed: int = 0,
    low_texture: bool = False,
    individual_seed: int | None = None,
    individual_share: float = 0.0,
) -> np.ndarray:
    """Render a region of the synthetic part as a shot sees it.

    Parameters
    ----------
    part, region : which surface; every (part, region, seed) is a different one.
    size : output (w, h) px; the calibration image has the same size.
    H : (3, 3) shot px -> calibration px; None renders the calibration view.
    seed : surface seed.
    low_texture : a machined/rolled-looking surface: few defects, weak grain,
        strong repetitive brushing (hard for plain SIFT matching).
    individual_seed, individual_share : one physical part of the design: its own seed, and the
        share (0..1) of the brushing, grain and stain fields' variance that is its own; its
        scratches, pits and dents are its own with that probability. The brushing direction, the
        form's shading and the base grey are the design's. None / 0: the design's texture alone.

    Returns
    -------
    (h, w, 3) uint8 BGR, noise-free (see :func:`degrade`).
    """
    size = (int(size[0]), int(size[1]))
    if not 0.0 <= individual_share <= 1.0:
        raise ValueError(f"individual_share must be in [0, 1]; got {individual_share}")
    own = (None, 0.0) if individual_seed is None or individual_share == 0 else (int(individual_seed), float(individual_share))
    tex = _texture(int(part), int(region), int(seed), size, bool(low_texture), *own)
    M = tex.A if H is None else tex.A @ np.asarray(H, np.float64)
    return cv2.warpPerspective(tex.image, M, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REFLECT)


def degrade(
    image: np.ndarray,
    *,
    seed: int,
    gain: float = 1.0,
    noise_sigma: float = 0.0,
    blur_sigma: float = 0.0,
    jpeg_quality: int | None = None,
    glare: int = 0,
) -> np.ndarray:
    """Photometric changes of a real shot, applied in the physical order.

    Parameters
    ----------
    image : (h, w, 3) or (h, w) uint8.
    seed : seed for glare placement and noise.
    gain : exposure gain (multiplies intensities, saturating).
    noise_sigma : sensor noise standard deviation, 8-bit levels (same on all
        channels: demosaicked noise is strongly correlated).
    blur_sigma : Gaussian defocus blur sigma, px.
    jpeg_quality : re-encode as JPEG at this quality (1..100), None = no.
    glare : number of specular glare blobs (saturating, elongated).

    Returns
    -------
    A new uint8 image of the same shape.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError("degrade expects a uint8 image")
    h, w = img.shape[:2]
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x61A5E])
    out = img.copy()
    if glare > 0:
        f = 8
        gw, gh = max(2, w // f), max(2, h // f)
        G = np.zeros((gh, gw), np.float32)
        yy, xx = np.mgrid[0:gh, 0:gw].astype(np.float32)
        for _ in range(int(glare)):
            cx, cy = rng.uniform(0.1, 0.9) * gw, rng.uniform(0.1, 0.9) * gh
            a = rng.uniform(0, math.pi)
            sl, ss = rng.uniform(0.02, 0.08) * gw, rng.uniform(0.004, 0.015) * gw
            u = (xx - cx) * math.cos(a) + (yy - cy) * math.sin(a)
            v = -(xx - cx) * math.sin(a) + (yy - cy) * math.cos(a)
            G += rng.uniform(250, 450) * np.exp(-0.5 * ((u / sl) ** 2 + (v / ss) ** 2))
        G = cv2.resize(cv2.convertScaleAbs(G), (w, h), interpolation=cv2.INTER_LINEAR)
        if out.ndim == 3:
            G = cv2.merge([G] * out.shape[2])
        out = cv2.add(out, G)
    if blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), float(blur_sigma))
    if gain != 1.0:
        out = cv2.convertScaleAbs(out, alpha=float(gain))
    if noise_sigma > 0:
        n = np.empty((h, w), np.int16)
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        cv2.randn(n, 0, float(noise_sigma))
        if out.ndim == 3:
            n = cv2.merge([n] * out.shape[2])
        out = cv2.add(out, n, dtype=cv2.CV_8U)
    if jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return out


# --------------------------------------------------------------------------- fixture workspace

_FIXTURE_PART = 1
_FIXTURE_REGIONS = 6


def _jpeg_bytes(img: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def make_fixture_set(out_dir: Path, *, size: tuple[int, int] = (1560, 1040), seed: int = 0) -> dict:
    """Write a small, complete fixture workspace (deterministic in ``size`` and ``seed``).

    Layout: ``cell.toml`` (sim camera and robot); ``calibration/part_1/part.toml``
    with 6 regions whose masks cover every kind (rect, circle, polygon, a
    1-channel and a 3-channel PNG under ``masks/part_1/``);
    ``calibration/part_1/region_XX.jpg``; perturbed shots
    ``capture/part_1/fixture/region_XX.jpg`` (+-3 deg, +-150 px at 6240 scale,
    slight perspective, gain, noise, blur, JPEG) with ``manifest.json``; and
    ``truth.json`` {"size", "shots": {file: {"region", "H" (shot -> calibration
    px)}}, "tolerances"}.

    Returns the truth dict.
    """

    out = Path(out_dir)
    w, h = size
    part = _FIXTURE_PART
    ws = Workspace(out)
    cal, masks = ws.part_dir(part), ws.masks_dir(part)
    run = ws.run(part, "fixture")
    run_dir = run.capture_dir
    atomic_write_bytes(out / "cell.toml", b'camera = "sim"\nrobot = "sim"\n\n[sim_camera]\nseed = 0\n', fsync=False)

    # masks: one of each kind, in calibration px
    mask_toml: dict[int, str] = {
        1: f"{{ rect = [{w * 0.1:.0f}, {h * 0.12:.0f}, {w * 0.8:.0f}, {h * 0.75:.0f}] }}",
        2: f"{{ circle = [{w * 0.5:.0f}, {h * 0.5:.0f}, {h * 0.42:.0f}] }}",
        3: "{ polygon = [" + ", ".join(f"[{x * w:.0f}, {y * h:.0f}]" for x, y in
                                       ((0.15, 0.2), (0.8, 0.1), (0.9, 0.7), (0.5, 0.9), (0.1, 0.75))) + "] }",
        4: f'"{mask_name(4)}"',
        5: f'"{mask_name(5)}"',
        6: f"{{ rect = [{w * 0.25:.0f}, {h * 0.25:.0f}, {w * 0.5:.0f}, {h * 0.5:.0f}] }}",
    }
    m4 = np.zeros((h, w), np.uint8)
    cv2.ellipse(m4, (w // 2, h // 2), (int(w * 0.4), int(h * 0.35)), 15, 0, 360, 255, -1)
    cv2.circle(m4, (w // 2, h // 2), int(h * 0.08), 0, -1)  # a hole (e.g. a bore)
    m5 = np.zeros((h, w, 3), np.uint8)
    cv2.fillPoly(m5, [np.array([[w * 0.2, h * 0.1], [w * 0.85, h * 0.2], [w * 0.75, h * 0.9], [w * 0.1, h * 0.8]], np.int32)],
                 (255, 255, 255))
    atomic_write_bytes(masks / mask_name(4), encode_png(m4, compression=9), fsync=False)
    atomic_write_bytes(masks / mask_name(5), encode_png(m5, compression=9), fsync=False)

    lines = part_toml_header(part, "synthetic curved bracket", comments=[
        "Fixture part: generated by fixtures/make_fixtures.py (imgpipe.synth.make_fixture_set)."])
    lines += ["[processing.limits]", "max_rotation_deg = 10.0", f"max_shift_px = {600 * w / FULL_SIZE[0]:.1f}", ""]
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xF1C5])
    shots = {}
    manifest_shots = []
    for k in range(1, _FIXTURE_REGIONS + 1):
        lines += ["[[region]]", f"id = {k}", f'calibration = "{calibration_name(k)}"', f"mask = {mask_toml[k]}", ""]
        low = k == 6  # one machined-looking region
        calib = render_view(part, k, size=size, seed=seed, low_texture=low)
        calib = degrade(calib, seed=seed * 1000 + k, noise_sigma=1.5)
        atomic_write_bytes(cal / calibration_name(k), _jpeg_bytes(calib, 82), fsync=False)
        H = random_transform(rng, size, max_rot_deg=3.0, max_shift_px=150.0, perspective=1e-6)
        shot = render_view(part, k, size=size, H=H, seed=seed, low_texture=low)
        shot = degrade(shot, seed=seed * 1000 + 100 + k, gain=float(rng.uniform(0.9, 1.1)), noise_sigma=2.0,
                       blur_sigma=float(rng.uniform(0.3, 0.7)), glare=1 if k == 2 else 0)
        name = run.shot_path(k).name
        atomic_write_bytes(run_dir / name, _jpeg_bytes(shot, 80), fsync=False)
        shots[name] = {"region": k, "H": [[float(v) for v in row] for row in H], "low_texture": low}
        manifest_shots.append({"region": k, "file": name, "sha256": sha256_file(run_dir / name), "attempt": 1})
    atomic_write_bytes(cal / "part.toml", ("\n".join(lines)).encode(), fsync=False)
    manifest = {"part": part, "run": "fixture", "shots": manifest_shots}
    atomic_write_bytes(run.run_manifest_path, (json.dumps(manifest, indent=2) + "\n").encode(), fsync=False)
    truth = {"size": [w, h], "part": part, "run": "fixture", "shots": shots,
             "tolerances": {"corner_error_px": 1.0, "min_psnr_db": 40.0, "min_ssim": 0.98, "qa_rel_tol": 0.05}}
    atomic_write_bytes(out / "truth.json", (json.dumps(truth, indent=2) + "\n").encode(), fsync=False)
    for p in out.rglob("*"):  # mkstemp makes 0600 files; fixtures are shared read-only data
        if p.is_file():
            p.chmod(0o644)
    return truth
