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

from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import cv2
import numpy as np
import tomlkit

from imgpipe import sim
from imgpipe.config import CellGeometry, ConfigError, Part, edit_toml
from imgpipe.imageio import atomic_write_bytes, encode_png
from imgpipe.plan.mesh import load_mesh
from imgpipe.plan.optics import CameraModel
from imgpipe.workspace import mask_name

__all__ = ["MASK_DEPTH_MARGIN", "mask_depth_band", "region_mask", "RegionMask", "write_region_masks", "MaskReport",
           "view_transform"]

#: How far beyond the depth of field a region's mask reaches, in depths of field (each side): there the
#: blur is at most about twice the circle of confusion, ~11 px at full resolution, 1.4 px of a 500x500
#: output of a 98 mm footprint, well under an 11 px defect. Beyond it the surface has no texture the pose
#: warp can follow (its parallax is then not measured: the shot would be quarantined).
MASK_DEPTH_MARGIN = 1.0
#: A mask keeping less than this share of its footprint circle shows too little of the part to register.
MIN_MASK_SHARE = 0.02


def mask_depth_band(camera: CameraModel) -> tuple[float, float]:
    """(near, far) mm along the optical axis that a region's mask keeps: the depth of field
    widened by :data:`MASK_DEPTH_MARGIN` depths of field on each side."""
    return (camera.near_mm - MASK_DEPTH_MARGIN * camera.dof_mm, camera.far_mm + MASK_DEPTH_MARGIN * camera.dof_mm)


@dataclass(frozen=True)
class RegionMask:
    """A region's mask: ``image`` uint8 0/255 (h, w) in calibration px; ``share`` of the footprint
    circle it keeps (0..1); ``circle`` (cx, cy, r) px, the footprint."""

    image: np.ndarray
    share: float
    circle: tuple[float, float, float]

    @property
    def fills_circle(self) -> bool:
        """True when the part fills the footprint (the mask can be written as the circle itself)."""
        return self.share >= 0.999


def region_mask(surface: Any, T_camera_part: np.ndarray, camera: CameraModel, *, step: int = 4) -> RegionMask:
    """The mask of a view: the footprint circle AND the part's silhouette within :func:`mask_depth_band`.

    Parameters
    ----------
    surface : the part's :class:`imgpipe.sim.SurfaceMesh` (mm, part frame).
    T_camera_part : 4x4, mm: part frame -> OpenCV camera frame (x right, y down, z forward).
    camera : the camera model; its ``image_px`` is the calibration image's size.
    step : the silhouette is rendered ``step`` x coarser and upsampled (``step`` px at full
        resolution is ~0.1 mm: a mask's edge needs no finer).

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
    n_c = max(int(np.count_nonzero(c)), 1)
    return RegionMask(m, float(np.count_nonzero(m)) / n_c, tuple(float(v) for v in circle))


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


@dataclass
class MaskReport:
    """What :func:`write_region_masks` did: regions given an image mask, regions whose part fills the
    circle (``{circle = ...}``), regions that show (almost) none of the part, with their share, and
    a note when the masks could not be rendered here (then every region keeps the circle)."""

    images: list[int] = field(default_factory=list)
    circles: list[int] = field(default_factory=list)
    empty: dict[int, float] = field(default_factory=dict)
    note: str = ""


def write_region_masks(part: Part, geometry: CellGeometry, camera: CameraModel, *,
                       regions: Optional[Sequence[int]] = None, step: int = 4) -> MaskReport:
    """Give each region of ``part`` with a ``tcp_pose`` its mask (:func:`region_mask`) at that pose.

    Masks that differ from the circle go to ``masks/part_<N>/region_<kk>.png`` (atomically) and are
    named in part.toml; the others become ``mask = {circle = [cx, cy, r]}``. A region whose view keeps
    less than :data:`MIN_MASK_SHARE` of its circle shows no part: it is listed in ``empty`` and gets
    the circle (a calibration image of it would be refused). Without the twin's renderer, every
    region gets the circle and ``note`` says what to install.

    ``regions``: only these ids (default every region with a TCP pose). Needs ``part.mesh``.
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
            m = region_mask(surface, view_transform(geometry, r.tcp_pose), camera, step=step)
            if m.share < MIN_MASK_SHARE:
                rep.empty[r.id] = m.share
                specs[r.id] = {"circle": circle}
            elif m.fills_circle:
                rep.circles.append(r.id)
                specs[r.id] = {"circle": circle}
            else:
                part.masks_dir.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(part.masks_dir / mask_name(r.id), encode_png(m.image))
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
    return rep
