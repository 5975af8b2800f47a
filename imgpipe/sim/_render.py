"""Rasterize the part's mesh as the cell's camera sees it: moderngl on a headless EGL context.

One shot is three steps on the GPU (Mesa's llvmpipe here: no GPU needed):

1. colour pass: the mesh through the pinhole (``K``, ``T_camera_part``) with a depth test;
   per fragment a brushed grain in part coordinates (so it moves with the part), seeded
   defects, and diffuse-tent lighting with a specular lobe toward the tent's bright panel;
2. post pass: thin-lens depth-of-field blur from each pixel's depth, diffraction, signal-
   dependent ISO noise (seeded), clip to 8 bit;
3. read back the BGR image (and, when asked, depth and the defect label mask).

:func:`render_geometry` renders the same pose's exact per-pixel geometry (part-frame
point, normal, depth, defect id) for truth and tests. Conventions: see :mod:`imgpipe.sim._scene`.
"""

from __future__ import annotations

import threading
import types
from dataclasses import dataclass, field
from typing import Optional, Sequence

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter

from imgpipe.errors import ImgpipeError
from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import PANEL_SOFT_DEG
from imgpipe.sim import _shaders
from imgpipe.sim._scene import Defect, SurfaceMesh, camera_centre_in_part, project

__all__ = ["RenderOptions", "Render", "Geometry", "RendererUnavailable", "render", "render_geometry", "silhouette",
           "glare_condition", "visible_defects", "renderer_info", "NEAR_MM", "FAR_MM", "MAX_DEFECTS"]

#: Clip planes, mm along the optical axis. Anything nearer than NEAR_MM is not drawn.
NEAR_MM = 20.0
FAR_MM = 5000.0
#: Defects drawn per render (the caller's list is culled to those near the view first).
MAX_DEFECTS = 32
_KIND = {"scratch": 0, "pit": 1, "dent": 2}
_NOISE_N = 64  # texels per side of the tiling 3-D grain noise


class RendererUnavailable(ImgpipeError, RuntimeError):
    """No OpenGL: moderngl is missing, or no EGL / Mesa context can be made. The message is one line."""

    code = "renderer_unavailable"


@dataclass(frozen=True)
class RenderOptions:
    """How the twin looks. Grey levels are 8-bit units; directions are unit vectors.

    camera : optics for depth of field (f, N, focus); K gives the pixel pitch (f / fx).
    texture_seed : the design's grain, the same on every part of the design.
    individual_seed, individual_share : the part's own grain (another seed per physical part) and
        its share of each grain octave's variance, 0..1 (0: every part shows the design's grain
        alone, 1: no shared grain). The two are mixed in the same octave frames, so the finish's
        direction, scales and amplitude stay the design's.
    noise_seed : the sensor noise (vary per shot).
    dof : thin-lens depth-of-field blur and diffraction on (off: a pinhole).
    diffraction_sigma_mm : Airy core as a Gaussian on the sensor, mm (0.42 lambda N at F/22).
    noise_read, noise_gain : noise variance = read**2 + gain * signal (grey levels); ISO 5000-like.
    albedo : mean surface grey level under full light.
    grain_amp : amplitudes of the four grain octaves (fine brushed, medium brushed, fine
        blotches, coarse blotches), relative to the albedo.
    grain_dir : brushing direction, part frame.
    diffuse, ambient : shares of light from the camera's side and from all around the tent;
        the rest comes from the bright panel's direction.
    light_dir : direction from the part toward the tent's bright panel, camera frame
        (x right, y down, z forward: the default is up and behind the camera).
    light_half_angle_deg, light_soft_deg : the panel's angular radius and soft edge, deg.
    specular : the lobe's peak, grey levels (> 255: it saturates, which is glare).
    background : the tent walls seen behind the part, grey level (dark).
    tint : RGB gains (steel is slightly blue-grey).
    detail_px : widest internal render, px; a wider image is drawn at an integer fraction
        (6240 px: half) and upsampled bilinearly.
    """

    camera: CameraModel = CameraModel()
    texture_seed: int = 0
    individual_seed: int = 0
    individual_share: float = 0.0
    noise_seed: int = 0
    dof: bool = True
    diffraction_sigma_mm: float = 0.42 * 0.00055 * 22
    noise_read: float = 1.5
    noise_gain: float = 0.03
    albedo: float = 150.0
    grain_amp: tuple[float, float, float, float] = (0.10, 0.10, 0.10, 0.14)
    grain_dir: tuple[float, float, float] = (0.0, 0.0, 1.0)
    diffuse: float = 0.55
    ambient: float = 0.2
    light_dir: tuple[float, float, float] = (0.0, -0.45, -0.893)
    light_half_angle_deg: float = 10.0
    light_soft_deg: float = PANEL_SOFT_DEG
    specular: float = 700.0
    background: float = 14.0
    tint: tuple[float, float, float] = (0.97, 1.0, 1.04)
    detail_px: int = 3120

    def __post_init__(self) -> None:
        nums = (self.diffraction_sigma_mm, self.noise_read, self.noise_gain, self.albedo, *self.grain_amp, *self.grain_dir,
                self.diffuse, self.ambient, *self.light_dir, self.light_half_angle_deg, self.light_soft_deg,
                self.specular, self.background, *self.tint)
        if not all(np.isfinite(nums)):
            raise ValueError("RenderOptions: every value must be finite")
        if min(self.diffraction_sigma_mm, self.noise_read, self.noise_gain, self.albedo, self.specular,
               self.background, self.light_soft_deg, *self.tint) < 0:
            raise ValueError("RenderOptions: sigmas, noise, albedo, specular, background, soft edge and tint must be >= 0")
        if not (0 <= self.diffuse and 0 <= self.ambient and self.diffuse + self.ambient <= 1):
            raise ValueError("RenderOptions: diffuse and ambient are shares >= 0 with diffuse + ambient <= 1")
        if not 0 < self.light_half_angle_deg < 90 or np.linalg.norm(self.light_dir) == 0 or np.linalg.norm(self.grain_dir) == 0:
            raise ValueError("RenderOptions: light_half_angle_deg in (0, 90); light_dir and grain_dir non-zero")
        if not 0.0 <= self.individual_share <= 1.0:
            raise ValueError("RenderOptions: individual_share must be in [0, 1]")
        if self.detail_px < 64:
            raise ValueError("RenderOptions: detail_px must be >= 64")


@dataclass(frozen=True)
class Render:
    """One rendered shot: ``image`` (h, w, 3) uint8 BGR; ``depth`` (h, w) float32 mm along the
    optical axis, 0 where no part (only when asked); ``labels`` (h, w) uint8 defect id per pixel,
    0 = none (only when asked)."""

    image: np.ndarray
    depth: Optional[np.ndarray] = None
    labels: Optional[np.ndarray] = None


@dataclass(frozen=True)
class Geometry:
    """Exact per-pixel geometry of one view (h, w): ``point`` (h, w, 3) part frame mm, ``normal``
    (h, w, 3) part frame unit (interpolated vertex normals), ``depth`` mm along the optical axis
    and ``labels`` (uint8 defect id); 0 where no part (``mask`` is False)."""

    point: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    mask: np.ndarray = field(repr=False)
    #: (h, w) int32 index of the triangle (``surface.faces``) each pixel shows, -1 off the part; only when asked.
    face: Optional[np.ndarray] = field(default=None, repr=False)


# --------------------------------------------------------------------------- GL state, per thread

_local = threading.local()


def _gl():
    st = getattr(_local, "st", None)
    if st is not None:
        return st
    try:
        import moderngl  # optional dependency (the [sim] extra): imported only when rendering
    except ImportError:
        raise RendererUnavailable("sim renderer: moderngl is not installed; pip install 'imgpipe[sim]'") from None
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:
        detail = " ".join(str(e).split())[:120]
        raise RendererUnavailable(
            f"sim renderer: no headless OpenGL (EGL) context ({detail}); install the Debian packages "
            "libegl1 libegl-mesa0 libgl1-mesa-dri (scripts/setup.sh does it as root)"
        ) from None
    st = types.SimpleNamespace(
        mgl=moderngl,
        ctx=ctx,
        shade=ctx.program(vertex_shader=_shaders.VERTEX, fragment_shader=_shaders.SHADE),
        geom=ctx.program(vertex_shader=_shaders.VERTEX, fragment_shader=_shaders.GEOMETRY),
        post=ctx.program(vertex_shader=_shaders.FULLSCREEN, fragment_shader=_shaders.POST),
        noise={},
        targets={},
    )
    st.quad = ctx.vertex_array(st.post, [])
    _local.st = st
    return st


def _noise_texture(st, seed: int):
    tex = st.noise.get(seed)
    if tex is None:
        rng = np.random.default_rng([seed, 0x7E87])
        a = gaussian_filter(rng.standard_normal((_NOISE_N,) * 3).astype(np.float32), 1.0, mode="wrap")
        a = (a - a.mean()) / a.std()
        tex = st.ctx.texture3d((_NOISE_N,) * 3, 1, np.ascontiguousarray(a, np.float32).tobytes(), dtype="f4")
        tex.repeat_x = tex.repeat_y = tex.repeat_z = True
        tex.filter = (st.mgl.LINEAR, st.mgl.LINEAR)
        if len(st.noise) > 8:
            st.noise.clear()
        st.noise[seed] = tex
    return tex


def _gauss_texture(st):
    """Sensor-noise tile: N(0, 1) per channel as 128 + 32 g (clipped at 4 sigma). Its odd size
    (1031 x 1021) keeps its repeats off any image structure; each shot reads it at its own offset."""
    tex = getattr(st, "gauss", None)
    if tex is None:
        rng = np.random.default_rng(0x150)
        g = np.clip(np.rint(128 + 32 * rng.standard_normal((1021, 1031, 4))), 0, 255).astype(np.uint8)
        tex = st.ctx.texture((1031, 1021), 4, g.tobytes(), dtype="f1")
        tex.filter = (st.mgl.NEAREST, st.mgl.NEAREST)
        st.gauss = tex
    return tex


def _target(st, kind: str, size: tuple[int, int]):
    key = (kind, size)
    t = st.targets.get(key)
    if t is not None:
        return t
    # One size per kind stays allocated (a full-size set is ~0.5 GB of system memory).
    for k in [k for k in st.targets if k[0] == kind]:
        for obj in st.targets.pop(k).values():
            obj.release()
    ctx = st.ctx
    if kind == "shot":
        col = ctx.texture(size, 4, dtype="f2")
        dep = ctx.depth_texture(size)
        out = ctx.renderbuffer(size, 4, dtype="f1")
        lab = ctx.renderbuffer(size, 1, dtype="f1")
        t = dict(col=col, dep=dep, out=out, lab=lab,
                 scene=ctx.framebuffer(color_attachments=[col], depth_attachment=dep),
                 post=ctx.framebuffer(color_attachments=[out, lab]))
    else:
        a = ctx.renderbuffer(size, 4, dtype="f4")
        b = ctx.renderbuffer(size, 4, dtype="f4")
        c = ctx.renderbuffer(size, 4, dtype="f4")
        d = ctx.depth_renderbuffer(size)
        t = dict(a=a, b=b, c=c, d=d, fbo=ctx.framebuffer(color_attachments=[a, b, c], depth_attachment=d))
    st.targets[key] = t
    return t


def _draw(st, prog, surface: SurfaceMesh, defects: Sequence[Defect] = ()) -> None:
    """Draw the mesh into the bound framebuffer with the depth test (and back faces culled when
    the mesh is closed: llvmpipe shades every fragment that passes the depth test so far).

    Each triangle carries a flag: does a defect reach it? Only flagged fragments run the
    defect loop (it is most of the colour pass's cost otherwise)."""
    ctx, mgl = st.ctx, st.mgl
    F = surface.faces
    mat = surface.vertices if surface.material is None else surface.material
    near = np.zeros(len(F), np.float32)
    if defects:
        tri = mat[F]
        cen = tri.mean(axis=1)
        rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
        for d in defects:
            near[np.linalg.norm(cen - np.asarray(d.centre_mm, np.float32), axis=1) <= rad + 0.5 * d.extent_mm + 0.1] = 1
    data = np.concatenate([surface.vertices[F], mat[F], surface.normals[F], np.repeat(near[:, None, None], 3, 1)], axis=2)
    vbo = ctx.buffer(np.ascontiguousarray(data, np.float32).tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f 3f 1f", "in_pos", "in_mat", "in_nrm", "in_near")])
    try:
        ctx.enable(mgl.DEPTH_TEST)
        if surface.closed:
            # Image rows run top-down in GL's bottom-up window: outward (counter-clockwise) faces
            # arrive clockwise.
            ctx.front_face = "cw"
            ctx.enable(mgl.CULL_FACE)
        vao.render(mgl.TRIANGLES)
    finally:
        vao.release()
        vbo.release()
        ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE)
        ctx.front_face = "ccw"


def _set(prog, name: str, value) -> None:
    if name in prog:  # the GLSL compiler drops unused uniforms
        prog[name].value = value


def _write(prog, name: str, array: np.ndarray) -> None:
    if name in prog:
        prog[name].write(np.ascontiguousarray(array, dtype=np.float32).tobytes())


def _common(prog, K: np.ndarray, T: np.ndarray, size: tuple[int, int], defects: Sequence[Defect]) -> None:
    _write(prog, "T", T.T)  # GLSL matrices are column-major
    _set(prog, "Kp", (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])))
    _set(prog, "size", (float(size[0]), float(size[1])))
    _set(prog, "nf", (NEAR_MM, FAR_MM))
    arr = np.zeros((4, MAX_DEFECTS, 4), np.float32)
    for i, d in enumerate(defects[:MAX_DEFECTS]):
        length = d.size_mm[0]
        arr[0, i] = (*d.centre_mm, _KIND[d.kind])
        arr[1, i] = (*d.normal, 0.5 * d.extent_mm + 0.05)
        arr[2, i] = (*d.axis, length)
        arr[3, i] = (d.size_mm[1] if d.kind == "scratch" else d.size_mm[0], d.depth_mm, d.id, 0.0)
    _set(prog, "n_def", min(len(defects), MAX_DEFECTS))
    for j, name in enumerate(("dc", "dn", "da", "ds")):
        _write(prog, name, arr[j])


def _check_args(K, T, size) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    K = np.asarray(K, float)
    T = np.asarray(T, float)
    if K.shape != (3, 3) or T.shape != (4, 4) or not (np.isfinite(K).all() and np.isfinite(T).all()):
        raise ValueError("render: expected K as a finite 3x3 and T_camera_part as a finite 4x4")
    w, h = int(size[0]), int(size[1])
    if not (8 <= w <= 16384 and 8 <= h <= 16384):
        raise ValueError(f"render: size must be 8..16384 px per side; got {size}")
    return K, T, (w, h)


def visible_defects(defects: Sequence[Defect], K: np.ndarray, T_camera_part: np.ndarray,
                    size: tuple[int, int]) -> list[Defect]:
    """The defects that can show in this view: in front of the camera, projecting into the
    image (with a margin), on a surface facing the camera. At most :data:`MAX_DEFECTS`."""
    if not defects:
        return []
    c = np.array([d.centre_mm for d in defects])
    n = np.array([d.normal for d in defects])
    uv, z = project(c, K, T_camera_part)
    eye = camera_centre_in_part(T_camera_part)
    facing = np.einsum("ij,ij->i", eye - c, n) > 0
    w, h = size
    m = 0.05 * max(w, h)
    ok = (z > NEAR_MM) & facing & (uv[:, 0] > -m) & (uv[:, 0] < w + m) & (uv[:, 1] > -m) & (uv[:, 1] < h + m)
    return [d for d, k in zip(defects, ok) if k][:MAX_DEFECTS]


def render(
    surface: SurfaceMesh,
    K: np.ndarray,
    T_camera_part: np.ndarray,
    size: tuple[int, int],
    *,
    defects: Sequence[Defect] = (),
    options: RenderOptions = RenderOptions(),
    depth: bool = False,
    labels: bool = False,
) -> Render:
    """Render one shot of ``surface`` seen by a pinhole camera.

    Parameters
    ----------
    surface : the part (:func:`imgpipe.sim.surface_mesh`), part frame mm.
    K : (3, 3) intrinsics, px, at ``size``.
    T_camera_part : (4, 4) part frame -> OpenCV camera frame, mm.
    size : (w, h) px.
    defects : the part's defects (part frame); those out of view are skipped.
    options : appearance, optics and noise (:class:`RenderOptions`).
    depth, labels : also return per-pixel depth (mm along the optical axis, 0 = background)
        and the defect label mask (uint8 id, 0 = none).

    Returns
    -------
    Render : ``image`` (h, w, 3) uint8 BGR, and ``depth`` / ``labels`` when asked.

    Raises
    ------
    RendererUnavailable : no moderngl or no EGL context (one line: what to install).
    """
    K, T, size = _check_args(K, T_camera_part, size)
    w, h = size
    o = options
    # Above detail_px the scene is drawn at an integer fraction and upsampled: F/22 diffraction
    # (Airy core ~5 px at 6240 px) leaves little above half the full-size Nyquist frequency, and
    # interpolation correlates the noise over ~2 px, as a Bayer demosaic does.
    f = max(1, -(-w // o.detail_px))
    wi, hi = -(-w // f), -(-h // f)
    Ki = np.array(K, float)
    Ki[0, 0], Ki[1, 1] = K[0, 0] * wi / w, K[1, 1] * hi / h
    Ki[0, 2], Ki[1, 2] = (K[0, 2] + 0.5) * wi / w - 0.5, (K[1, 2] + 0.5) * hi / h - 0.5
    st = _gl()
    ctx, mgl, prog = st.ctx, st.mgl, st.shade
    tg = _target(st, "shot", (wi, hi))
    shown = visible_defects(defects, K, T, size)

    _common(prog, Ki, T, (wi, hi), shown)
    _write(prog, "R", T[:3, :3].T)
    L = np.asarray(o.light_dir, float)
    L /= np.linalg.norm(L)
    _set(prog, "Ldir", tuple(map(float, L)))
    half, soft = np.radians(o.light_half_angle_deg), np.radians(o.light_soft_deg)
    _set(prog, "Lcos", (float(np.cos(half)), float(np.cos(half + soft))))
    _set(prog, "mat", (o.albedo, o.diffuse, o.ambient, o.specular))
    _set(prog, "tint", tuple(map(float, o.tint)))
    _grain_uniforms(prog, o)
    shared = _noise_texture(st, o.texture_seed)
    shared.use(location=1)
    _set(prog, "noise3", 1)
    # At share 0 the part's own grain is never sampled: bind the design's, make none.
    (_noise_texture(st, o.individual_seed) if o.individual_share > 0 else shared).use(location=4)
    _set(prog, "noise3i", 4)

    tg["scene"].use()
    tg["scene"].clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
    _draw(st, prog, surface, shown)

    col, dep = tg["col"], tg["dep"]
    if o.dof:
        col.build_mipmaps()
        col.filter = (mgl.LINEAR_MIPMAP_LINEAR, mgl.LINEAR)
    dep.compare_func = ""
    dep.filter = (mgl.NEAREST, mgl.NEAREST)
    col.use(location=0)
    dep.use(location=2)
    post = st.post
    _set(post, "col", 0)
    _set(post, "dep", 2)
    _set(post, "size", (float(wi), float(hi)))
    _set(post, "nf", (NEAR_MM, FAR_MM))
    cam = o.camera
    fl, N, s = cam.focal_mm, cam.f_number, cam.focus_mm
    fx = float(Ki[0, 0])
    _set(post, "dof", (fx * fl / (N * (s - fl)), s, o.diffraction_sigma_mm * fx / fl, 1.0 if o.dof else 0.0))
    _set(post, "bg", tuple(o.background * t for t in o.tint))
    _gauss_texture(st).use(location=3)
    _set(post, "gauss", 3)
    nrng = np.random.default_rng([o.noise_seed, 0x5E])
    _set(post, "noff", (int(nrng.integers(0, 1031)), int(nrng.integers(0, 1021))))
    gain = 1.0 / _interp_noise_gain(f) ** 2  # interpolation averages noise down; keep the per-pixel sigma
    _set(post, "noise", (o.noise_read**2 * gain, o.noise_gain * gain))
    tg["post"].use()
    st.quad.render(mgl.TRIANGLES, vertices=3)

    img = np.frombuffer(tg["post"].read(components=3, attachment=0), np.uint8).reshape(hi, wi, 3)
    out_lab = out_dep = None
    if labels:
        out_lab = np.frombuffer(tg["post"].read(components=1, attachment=1), np.uint8).reshape(hi, wi)
    if depth:
        d = np.frombuffer(tg["scene"].read(components=1, attachment=-1, dtype="f4"), np.float32).reshape(hi, wi)
        zn = d.astype(np.float64) * 2 - 1
        z = 2 * NEAR_MM * FAR_MM / (FAR_MM + NEAR_MM - zn * (FAR_MM - NEAR_MM))
        out_dep = np.where(d < 1.0, z, 0.0).astype(np.float32)
    if f > 1:
        img = _upsample(img, (w, h), f, cv2.INTER_LINEAR)
        out_lab = None if out_lab is None else _upsample(out_lab, (w, h), f, cv2.INTER_NEAREST)
        out_dep = None if out_dep is None else _upsample(out_dep, (w, h), f, cv2.INTER_NEAREST)
    return Render(image=img, depth=out_dep, labels=out_lab)


def _interp_noise_gain(f: int) -> float:
    """Std of pixel noise after bilinear upsampling by ``f`` over the std before (1 for f = 1)."""
    a = ((np.arange(f) + 0.5) / f - 0.5) % 1.0
    per_axis = float(np.mean((1 - a) ** 2 + a**2))
    return per_axis  # two axes: variance x per_axis**2, std x per_axis


def _upsample(a: np.ndarray, size: tuple[int, int], f: int, interp: int) -> np.ndarray:
    w, h = size
    if a.shape[1] * f == w and a.shape[0] * f == h:
        return cv2.resize(a, (w, h), interpolation=interp)
    # Exact pixel-centre mapping when the size is not a multiple of f: dst px -> src px.
    sx, sy = a.shape[1] / w, a.shape[0] / h
    M = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5]])
    return cv2.warpAffine(a, M, (w, h), flags=interp | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def _grain_uniforms(prog, o: RenderOptions) -> None:
    """Per octave: a seeded rotation about the brushing axis, the stretch (mm per texel along /
    across the brushing) and a seeded offset, folded into one matrix part mm -> texture coords."""
    g = np.asarray(o.grain_dir, float)
    g /= np.linalg.norm(g)
    b1 = np.cross(g, [1.0, 0.0, 0.0] if abs(g[0]) < 0.9 else [0.0, 1.0, 0.0])
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(g, b1)
    base = np.stack([g, b1, b2])
    rng = np.random.default_rng([o.texture_seed, 0x6A1])
    mm_per_texel = [(1.2, 0.05, 0.05), (4.0, 0.2, 0.2), (0.8, 0.8, 0.8), (4.0, 4.0, 4.0)]
    mats, offs = [], []
    for k, scale in enumerate(mm_per_texel):
        a = rng.uniform(-0.15, 0.15) if k < 2 else rng.uniform(0, np.pi)  # brushing wanders a little
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) if k < 2 else _random_rotation(rng)
        M = np.diag(1.0 / (np.asarray(scale) * _NOISE_N)) @ rot @ base
        mats.append(M.T)  # column-major upload
        offs.append(rng.uniform(0, 1, 3))
    _write(prog, "G", np.array(mats))
    _write(prog, "goff", np.array(offs))
    _write(prog, "goffi", np.random.default_rng([o.individual_seed, 0x6A2]).uniform(0, 1, (4, 3)))
    _set(prog, "gamp", tuple(map(float, o.grain_amp)))
    s = float(o.individual_share)
    _set(prog, "gmix", (float(np.sqrt(1.0 - s)), float(np.sqrt(s))))


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def render_geometry(
    surface: SurfaceMesh,
    K: np.ndarray,
    T_camera_part: np.ndarray,
    size: tuple[int, int],
    *,
    defects: Sequence[Defect] = (),
    faces: bool = False,
) -> Geometry:
    """Exact per-pixel geometry of the view :func:`render` draws (same pose, same rasterization).
    ``faces``: also return the triangle each pixel shows (``Geometry.face``).

    Returns
    -------
    Geometry : part-frame point (mm) and normal, depth along the optical axis (mm), defect ids
        (uint8), and the part's silhouette ``mask``; all (h, w[, 3]), zeros off the part. On a
        part with its own form (:func:`imgpipe.sim.vary_form`) the point is the design's (the
        material point the pixel shows) and the depth the part's actual surface's.
    """
    K, T, size = _check_args(K, T_camera_part, size)
    w, h = size
    st = _gl()
    ctx, mgl, prog = st.ctx, st.mgl, st.geom
    tg = _target(st, "geom", size)
    shown = visible_defects(defects, K, T, size)
    _common(prog, K, T, size, shown)
    tg["fbo"].use()
    tg["fbo"].clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
    _draw(st, prog, surface, shown)
    a = np.frombuffer(tg["fbo"].read(components=4, attachment=0, dtype="f4"), np.float32).reshape(h, w, 4)
    b = np.frombuffer(tg["fbo"].read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)
    mask = a[..., 3] > 0
    face = None
    if faces:
        c = np.frombuffer(tg["fbo"].read(components=4, attachment=2, dtype="f4"), np.float32).reshape(h, w, 4)
        face = np.where(mask, np.rint(c[..., 0]).astype(np.int32) - 1, -1)
    return Geometry(point=a[..., :3].copy(), normal=b[..., :3].copy(), depth=a[..., 3].copy(),
                    labels=np.rint(b[..., 3]).astype(np.uint8), mask=mask, face=face)


def glare_condition(geometry: Geometry, T_camera_part: np.ndarray, options: RenderOptions = RenderOptions()) -> np.ndarray:
    """Where the family-of-angles criterion says a pixel mirrors the tent's bright panel.

    The mirror direction ``r = reflect(-v, n)`` (v: toward the camera, n: surface normal,
    camera frame) lies within ``light_half_angle_deg`` of ``light_dir``. Returns (h, w) bool,
    False off the part. This is the condition the colour pass saturates on.
    """
    T = np.asarray(T_camera_part, float)
    R, t = T[:3, :3], T[:3, 3]
    p = geometry.point @ R.T + t
    n = geometry.normal @ R.T
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    v = -p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-12)
    flip = np.einsum("...i,...i->...", n, v) < 0
    n[flip] *= -1
    r = 2 * np.einsum("...i,...i->...", n, v)[..., None] * n - v
    L = np.asarray(options.light_dir, float)
    L /= np.linalg.norm(L)
    return (r @ L >= np.cos(np.radians(options.light_half_angle_deg))) & geometry.mask


def renderer_info() -> str:
    """The OpenGL renderer in use (e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"); makes the context.

    Raises
    ------
    RendererUnavailable : no moderngl or no EGL context (one line: what to install).
    """
    st = _gl()
    return f"{st.ctx.info['GL_RENDERER']}, OpenGL {st.ctx.version_code}"


def silhouette(surface: SurfaceMesh, K: np.ndarray, T_camera_part: np.ndarray, size: tuple[int, int], *,
               step: int = 4, depth_mm: Optional[tuple[float, float]] = None) -> np.ndarray:
    """The part's silhouette (bool (h, w), True on the part) in the view ``K`` (px, at ``size``),
    ``T_camera_part`` (mm): :func:`render_geometry` on a grid ``step`` x coarser, upsampled
    (a region mask's edge needs no finer: ``step`` px at full resolution is ~0.1 mm).
    ``depth_mm``: (near, far) along the optical axis, mm: only the surface in that band, e.g. the
    depth of field (a surface far out of focus has no texture to register or inspect)."""
    w, h = size
    gw, gh = -(-w // step), -(-h // step)
    Kg = np.array(K, float)
    Kg[0, 0], Kg[1, 1] = K[0, 0] * gw / w, K[1, 1] * gh / h
    Kg[0, 2], Kg[1, 2] = (K[0, 2] + 0.5) * gw / w - 0.5, (K[1, 2] + 0.5) * gh / h - 0.5
    g = render_geometry(surface, Kg, T_camera_part, (gw, gh))
    on = g.mask
    if depth_mm is not None:
        on = on & (g.depth >= depth_mm[0]) & (g.depth <= depth_mm[1])
    m = on.astype(np.uint8)
    return cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR) > 0
