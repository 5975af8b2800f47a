"""Region masks that hold only what can be inspected: the footprint AND the part inside the depth band.

A planned view's footprint circle (:meth:`imgpipe.plan.CameraModel.mask_circle_px`) also holds
the tent's walls around a thin part and surface far out of focus. Neither is inspection surface:
the walls fail the exposure check and carry no texture to register, and a surface far out of
focus has no texture the pose warp can follow. So a region's mask is the circle AND the part's
silhouette in its view, within the depth of field widened by :data:`MASK_DEPTH_MARGIN` depths of
field each side (rendered from the mesh by the twin's renderer, :func:`imgpipe.sim.silhouette`).

:func:`region_mask` is the pure function (a mesh, a pose, a camera -> the mask);
:func:`write_region_masks` gives every region of a part with a TCP pose its mask, from the
cell's geometry: ``imgpipe plan --part N`` calls it for the views it writes, and the demos do
through that command's library function. Planned and taught waypoints are treated alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Optional, Sequence

import cv2
import numpy as np
import tomlkit

from imgpipe import sim
from imgpipe.config import CellGeometry, ConfigError, Part, edit_toml
from imgpipe.imageio import atomic_write_bytes, encode_png
from imgpipe.geometry.mesh import load_mesh
from imgpipe.geometry.camera import CameraModel
from imgpipe.geometry.light import GLARE_MARGIN_DEG
from imgpipe.plan.coverage import MASK_DEPTH_MARGIN, mask_depth_band
from imgpipe.workspace import mask_name, parse_shot_name

__all__ = ["MASK_DEPTH_MARGIN", "mask_depth_band", "predicted_glare", "region_mask", "RegionMask", "write_region_masks", "MaskReport",
           "view_transform", "view_render_light"]

#: A mask keeping less than this share of its footprint circle shows too little of the part to register.
MIN_MASK_SHARE = 0.02
#: Predicted glare is widened by :data:`~imgpipe.geometry.light.GLARE_MARGIN_DEG` (on the panel's angular
#: radius and soft edge) and dilated by this share of the image width (the blur of an out-of-focus highlight, and the
#: coarser grid the prediction is made on).
GLARE_DILATE = 0.006


@dataclass(frozen=True)
class RegionMask:
    """A region's mask: ``image`` uint8 0/255 (h, w) in calibration px; ``share`` of the footprint
    circle it keeps (0..1); ``glare`` the share of the part in focus inside the circle left out as
    predicted glare (0..1); ``circle`` (cx, cy, r) px, the footprint."""

    image: np.ndarray
    share: float
    circle: tuple[float, float, float]
    glare: float = 0.0

    @property
    def fills_circle(self) -> bool:
        """True when the part fills the footprint (the mask can be written as the circle itself)."""
        return self.share >= 0.999


def predicted_glare(surface: Any, T_camera_part: np.ndarray, camera: CameraModel, light: "sim.RenderOptions", *,
                    step: int = 8, margin_deg: float = GLARE_MARGIN_DEG) -> np.ndarray:
    """Where a view mirrors the tent's bright panel (bool (h, w), calibration px): the twin's
    family-of-angles condition (:func:`imgpipe.sim.glare_condition`) with the panel's radius and
    soft edge widened by ``margin_deg``, on a grid ``step`` x coarser, dilated by
    :data:`GLARE_DILATE` of the width. ``light``: the render options whose light the cell shows.
    The grid is twice as coarse as a mask's silhouette: the dilation (37 px at full size) is wider
    than its cells, and the prediction then costs a quarter."""
    w, h = camera.image_px
    gw, gh = -(-w // step), -(-h // step)
    K = sim.intrinsics(camera, (gw, gh))
    g = sim.render_geometry(surface, K, T_camera_part, (gw, gh))
    wide = replace(light, light_half_angle_deg=min(light.light_half_angle_deg + light.light_soft_deg + margin_deg, 89.0))
    glare = sim.glare_condition(g, T_camera_part, wide).astype(np.uint8)
    r = max(1, int(round(GLARE_DILATE * gw)))
    glare = cv2.dilate(glare, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return cv2.resize(glare, (w, h), interpolation=cv2.INTER_NEAREST) > 0


def region_mask(surface: Any, T_camera_part: np.ndarray, camera: CameraModel, *, step: int = 4,
                light: Optional["sim.RenderOptions"] = None) -> RegionMask:
    """The mask of a view: the footprint circle AND the part's silhouette within :func:`mask_depth_band`,
    minus the predicted glare (:func:`predicted_glare`) when ``light`` is given.

    Parameters
    ----------
    surface : the part's :class:`imgpipe.sim.SurfaceMesh` (mm, part frame).
    T_camera_part : 4x4, mm: part frame -> OpenCV camera frame (x right, y down, z forward).
    camera : the camera model; its ``image_px`` is the calibration image's size.
    step : the silhouette is rendered ``step`` x coarser and upsampled (``step`` px at full
        resolution is ~0.1 mm: a mask's edge needs no finer).
    light : the twin's render options carrying the cell's light (None: no glare removed).

    Raises
    ------
    imgpipe.sim.RendererUnavailable : no OpenGL here (one line).
    """
    w, h = camera.image_px
    circle = camera.mask_circle_px()
    c = np.zeros((h, w), np.uint8)
    cv2.circle(c, (int(round(circle[0])), int(round(circle[1]))), int(round(circle[2])), 255, -1)
    band = sim.silhouette(surface, sim.intrinsics(camera, (w, h)), T_camera_part, (w, h), step=step,
                          depth_mm=mask_depth_band(camera))
    m = np.where(band, c, 0).astype(np.uint8)
    n_band = int(np.count_nonzero(m))
    glare = 0.0
    if light is not None and n_band:
        m[predicted_glare(surface, T_camera_part, camera, light)] = 0
        glare = 1.0 - np.count_nonzero(m) / n_band
    n_c = max(int(np.count_nonzero(c)), 1)
    return RegionMask(m, float(np.count_nonzero(m)) / n_c, tuple(float(v) for v in circle), float(glare))


def view_transform(geometry: CellGeometry, tcp_pose: Sequence[float]) -> np.ndarray:
    """``T_camera_part`` (4x4, mm) of a TCP pose (m, rad, base frame) in the cell's layout.

    Raises
    ------
    ConfigError : the geometry lacks the mount's poses (camera_on_arm: the part pose).
    """
    try:
        return sim.camera_part_transform(geometry.mount or "camera_on_arm", tcp_pose, part_pose_mm=geometry.part_pose,
                                         camera_pose_mm=geometry.camera_pose, grip_offset_mm=geometry.grip_offset)
    except ValueError as e:
        raise ConfigError(f"region masks: {e}; set it in part.toml or cell.toml") from None


def view_render_light(geometry: CellGeometry, tcp_pose: Sequence[float], camera: CameraModel) -> Optional["sim.RenderOptions"]:
    """The twin's render options carrying the cell's light as the view at ``tcp_pose`` (m, rad, base
    frame) sees it (:func:`imgpipe.sim.view_light`); None when the panel faces away from it."""
    T_base_camera = sim.camera_in_base(geometry.mount or "camera_on_arm", tcp_pose, camera_pose_mm=geometry.camera_pose)
    seen = sim.view_light(geometry.light, T_base_camera, camera.focus_mm)
    if seen is None:
        return None
    return sim.RenderOptions(camera=camera, light_dir=seen[0], light_half_angle_deg=seen[1])


@dataclass
class MaskReport:
    """What :func:`write_region_masks` did: regions given an image mask, regions whose part fills the
    circle (``{circle = ...}``), regions that show (almost) none of the part, with their share, and
    a note when the masks could not be rendered here (then every region keeps the circle)."""

    images: list[int] = field(default_factory=list)
    circles: list[int] = field(default_factory=list)
    empty: dict[int, float] = field(default_factory=dict)
    #: region -> share of its part in focus left out as predicted glare.
    glare: dict[int, float] = field(default_factory=dict)
    #: region -> indices (into the ``samples`` given) of the points that land inside its mask.
    inside: dict[int, np.ndarray] = field(default_factory=dict)
    note: str = ""
    #: Mask images deleted as no region names them any more (a shorter re-plan's dropped regions).
    removed: list[str] = field(default_factory=list)


def _inside(mask: np.ndarray, points_mm: np.ndarray, T_camera_part: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Indices of the part-frame points (n, 3) mm whose projection lands on a mask pixel."""
    p = points_mm @ T_camera_part[:3, :3].T + T_camera_part[:3, 3]
    front = p[:, 2] > 0
    uv = np.full((len(p), 2), -1, np.int64)
    uv[front] = np.rint((p[front, :2] / p[front, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]).astype(np.int64)
    h, w = mask.shape
    ok = front & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    idx = np.flatnonzero(ok)
    return idx[mask[uv[idx, 1], uv[idx, 0]] > 0]


def write_region_masks(part: Part, geometry: CellGeometry, camera: CameraModel, *,
                       regions: Optional[Sequence[int]] = None, step: int = 4, glare: bool = True,
                       samples: Optional[dict[int, np.ndarray]] = None) -> MaskReport:
    """Give each region of ``part`` with a ``tcp_pose`` its mask (:func:`region_mask`) at that pose.

    Masks that differ from the circle go to ``masks/part_<N>/region_<kk>.png`` (atomically) and are
    named in part.toml; the others become ``mask = {circle = [cx, cy, r]}``. A region whose view keeps
    less than :data:`MIN_MASK_SHARE` of its circle shows no part: it is listed in ``empty`` and gets
    the circle (a calibration image of it would be refused). Without the twin's renderer, every
    region gets the circle and ``note`` says what to install.

    ``regions``: only these ids (default every region with a TCP pose). ``glare``: leave out the
    glare the cell's light is predicted to cause (the twin's light model). ``samples``: region id ->
    surface points (n, 3) mm, part frame, that its view sees (the planner's coverage); the report's
    ``inside`` then says which of them land inside the region's mask. Needs ``part.mesh``.
    """
    rep = MaskReport()
    if part.mesh is None:
        raise ConfigError(f"{part.source}: key 'part.mesh': not set; region masks are rendered from the part's mesh")
    wanted = [r for r in part.regions if r.tcp_pose is not None and (regions is None or r.id in set(regions))]
    circle = [round(float(v), 1) for v in camera.mask_circle_px()]
    specs: dict[int, Any] = {}
    try:
        surface = sim.surface_mesh(load_mesh(part.mesh).mesh)
        for r in wanted:
            T = view_transform(geometry, r.tcp_pose)
            m = region_mask(surface, T, camera, step=step, light=view_render_light(geometry, r.tcp_pose, camera) if glare else None)
            rep.glare[r.id] = round(m.glare, 4)
            if samples is not None and r.id in samples:
                rep.inside[r.id] = _inside(m.image, np.asarray(samples[r.id], float), T, sim.intrinsics(camera, camera.image_px))
            if m.share < MIN_MASK_SHARE:
                rep.empty[r.id] = m.share
                specs[r.id] = {"circle": circle}
            elif m.fills_circle:
                rep.circles.append(r.id)
                specs[r.id] = {"circle": circle}
            else:
                part.masks_dir.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(part.masks_dir / mask_name(r.id), encode_png(m.image, bilevel=True))
                rep.images.append(r.id)
                specs[r.id] = mask_name(r.id)
    except sim.RendererUnavailable as e:
        rep.note = (f"region masks are the footprint circles: the part's silhouette needs the twin's renderer ({e}); "
                    "pip install 'imgpipe[sim]' and re-plan to mask out the tent around the part")
        specs = {r.id: {"circle": circle} for r in wanted}
    if specs:
        with edit_toml(part.source) as doc:
            for t in doc.get("region", []):
                spec = specs.get(int(t["id"]))
                if isinstance(spec, str):
                    t["mask"] = spec
                elif spec is not None:
                    it = tomlkit.inline_table()
                    it["circle"] = spec["circle"]
                    t["mask"] = it
    rep.removed = _remove_stale_masks(part, specs)
    return rep


def _remove_stale_masks(part: Part, specs: dict[int, Any]) -> list[str]:
    """Delete the planner's mask images (``region_<kk>.png``) in the part's masks folder that no region names
    any more: those of regions a shorter re-plan dropped, and of regions whose mask became the circle. Other
    files (a user's own masks) are left alone. Returns the names deleted."""
    d = part.masks_dir
    if not d.is_dir():
        return []
    named = set()
    for r in part.regions:
        spec = specs.get(r.id)
        if isinstance(spec, str):
            named.add(spec)
        elif spec is None and r.mask is not None and getattr(r.mask, "path", None) is not None:
            named.add(Path(r.mask.path).name)
    gone = []
    for f in sorted(d.glob("region_*.png")):
        k = parse_shot_name(f.name)
        if k is None or f.name != mask_name(k[0]) or f.name in named:
            continue
        f.unlink()
        gone.append(f.name)
    return gone
