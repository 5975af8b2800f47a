"""Pinhole camera model (planning, the twin's renderer, the simulated camera): field of view, footprint, depth of field.

Units: mm and rad. The camera looks along its optical axis; the *standoff*
is the distance from the camera centre to the surface along that axis and
equals the focus distance.

Footprint: a pinhole camera at object distance ``s`` sees ``sensor * s / f``
(36 mm x 300 / 70 = 154.3 mm, 24 x 300 / 70 = 102.9 mm: the thesis's
154 x 102 mm). The thin-lens magnification ``sensor * (s - f) / f`` would give
118 x 79 mm instead, so the planner uses ``s / f``.

Depth of field: thin-lens formulas with hyperfocal distance
``H = f**2 / (N c) + f``, near limit ``s (H - f) / (H + s - 2 f)`` and far
limit ``s (H - f) / (H - s)``. With f = 70 mm, N = 22, s = 300 mm the
circle of confusion ``c = 0.032 mm`` gives DOF = 19.9 mm (the thesis's
"about 20 mm"; the common full-frame c = 0.030 mm would give 18.6 mm).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

__all__ = ["CameraModel"]


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with a circular usable footprint.

    Parameters
    ----------
    focal_mm : focal length, mm.
    sensor_mm : sensor (width, height), mm.
    f_number : aperture N.
    focus_mm : focus distance = standoff, mm.
    coc_mm : circle of confusion, mm.
    usable_fraction : diameter of the circular usable footprint over the
        footprint's short side (the circular bitmask), 0 < x <= 1.
    image_px : calibration image (width, height), px.
    """

    focal_mm: float = 70.0
    sensor_mm: tuple[float, float] = (36.0, 24.0)
    f_number: float = 22.0
    focus_mm: float = 300.0
    coc_mm: float = 0.032
    usable_fraction: float = 0.95
    image_px: tuple[int, int] = field(default=(6240, 4160))

    def __post_init__(self) -> None:
        if not (self.focal_mm > 0 and self.f_number > 0 and self.coc_mm > 0):
            raise ValueError("camera: focal length, f-number and circle of confusion must be > 0")
        if not self.focus_mm > self.focal_mm:
            raise ValueError(f"camera: focus distance {self.focus_mm} mm must exceed the focal length {self.focal_mm} mm")
        if not 0 < self.usable_fraction <= 1:
            raise ValueError("camera: usable_fraction must be in (0, 1]")
        if self.focus_mm >= self.hyperfocal_mm:
            raise ValueError("camera: focus distance is beyond the hyperfocal distance; the depth of field is unbounded")

    # -- depth of field
    @property
    def hyperfocal_mm(self) -> float:
        return self.focal_mm**2 / (self.f_number * self.coc_mm) + self.focal_mm

    @property
    def near_mm(self) -> float:
        h, f, s = self.hyperfocal_mm, self.focal_mm, self.focus_mm
        return s * (h - f) / (h + s - 2 * f)

    @property
    def far_mm(self) -> float:
        h, f, s = self.hyperfocal_mm, self.focal_mm, self.focus_mm
        return s * (h - f) / (h - s)

    @property
    def dof_mm(self) -> float:
        return self.far_mm - self.near_mm

    # -- field of view and footprint
    @property
    def fov_rad(self) -> tuple[float, float]:
        """Full field of view (horizontal, vertical), rad."""
        return tuple(2 * math.atan(d / (2 * self.focal_mm)) for d in self.sensor_mm)  # type: ignore[return-value]

    @property
    def footprint_mm(self) -> tuple[float, float]:
        """Footprint (width, height) on a plane at the standoff, facing the camera, mm."""
        return tuple(d * self.focus_mm / self.focal_mm for d in self.sensor_mm)  # type: ignore[return-value]

    @property
    def usable_diameter_mm(self) -> float:
        """Diameter of the circular usable footprint at the standoff, mm."""
        return self.usable_fraction * min(self.footprint_mm)

    @property
    def usable_radius_mm(self) -> float:
        return self.usable_diameter_mm / 2

    @property
    def usable_area_mm2(self) -> float:
        return math.pi * self.usable_radius_mm**2

    @property
    def tan_half_angle(self) -> float:
        """Tangent of the usable cone's half-angle (radius / standoff)."""
        return self.usable_radius_mm / self.focus_mm

    def mask_circle_px(self) -> tuple[float, float, float]:
        """The circular mask [cx, cy, r] in calibration-image px (pixel centres at integers)."""
        w, h = self.image_px
        px_per_mm = w / self.footprint_mm[0]
        return ((w - 1) / 2, (h - 1) / 2, round(self.usable_radius_mm * px_per_mm, 1))

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(
            sensor_mm=list(self.sensor_mm),
            image_px=list(self.image_px),
            hyperfocal_mm=self.hyperfocal_mm,
            near_mm=self.near_mm,
            far_mm=self.far_mm,
            dof_mm=self.dof_mm,
            footprint_mm=list(self.footprint_mm),
            usable_diameter_mm=self.usable_diameter_mm,
            fov_deg=[math.degrees(a) for a in self.fov_rad],
        )
        return d
