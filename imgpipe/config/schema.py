"""The schema: part.toml and cell.toml as typed, validated models.

Each TOML table is a frozen pydantic model here; the pure core's own option
dataclasses (:class:`~imgpipe.core.options.Limits`,
:class:`~imgpipe.core.options.QAThresholds`, :class:`~imgpipe.core.masks.MaskSpec`)
are used as field types as they are, so ``part.qa`` or ``part.limits_for(k)``
can be handed straight to the core. To add a key, add a field (with its bounds)
to the model of its table, and, where its type says too little, a phrase to
:data:`EXPECT`; loading and the keyed error messages follow from the types.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from imgpipe.core.masks import MaskSpec
from imgpipe.core.options import Aspect, Limits, ModelName, QAThresholds  # not from register/qa/output: they load OpenCV
from imgpipe.workspace import calibration_name

__all__ = [
    "CameraSettings",
    "Limits",
    "Processing",
    "QAThresholds",
    "MaskSpec",
    "Region",
    "Part",
    "PartPose",
    "PartPoseOnly",
    "PlannedFor",
    "Cell",
    "SimCameraOptions",
    "Gphoto2Options",
    "SimRobotOptions",
    "URRtdeOptions",
    "MotionOptions",
    "LightOptions",
    "DaemonOptions",
    "UR5E_JOINT_LIMIT_RAD",
    "SIM_CAMERA_FAULTS",
    "SIM_ROBOT_FAULTS",
    "PART_TABLES",
    "PART_KEYS",
    "INTERNAL_FIELDS",
    "EXPECT",
]

#: UR5e joint limits, rad: every joint is +-360 deg.
UR5E_JOINT_LIMIT_RAD = 2 * math.pi
#: Sane ranges of poses read from files: a translation far beyond the cell is a unit slip (mm for m).
MAX_POSE_M = 10.0
MAX_PART_POSITION_MM = 10_000.0
MAX_ROTATION_RAD = 2 * math.pi


def _pose_in_range(v: Optional[tuple[float, ...]], max_t: float, unit: str) -> Optional[tuple[float, ...]]:
    """A UR pose [x, y, z, rx, ry, rz] (or a 3-vector of translation) with sane components, else ValueError."""
    if v is not None:
        t, r = v[:3], v[3:]
        if not all(abs(x) <= max_t for x in t) or not all(abs(x) <= MAX_ROTATION_RAD for x in r):
            rot = " and rx, ry, rz within +-2*pi rad" if len(v) == 6 else ""
            raise ValueError(f"expected x, y, z within +-{max_t:g} {unit}{rot}")
    return v


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)


# --------------------------------------------------------------------------- part


class CameraSettings(_Model):
    """Exposure applied (and read back) before every capture run.

    Values are the camera's own choice strings, as gphoto2 lists them.
    """

    #: F-number, the camera's own choice string (gphoto2's aperture widget).
    aperture: str = "22"
    #: Exposure time, the camera's own choice string (gphoto2's shutterspeed widget).
    shutterspeed: str = "1/100"
    #: ISO speed, the camera's own choice string.
    iso: str = "5000"
    #: Image format, e.g. "RAW + Large Fine JPEG" (both files are kept); unset: leave the body's.
    imageformat: Optional[str] = None
    #: Where the body stores a shot: "Internal RAM" or "Memory card"; unset: libgphoto2's default, RAM.
    capturetarget: Optional[str] = None

    @field_validator("aperture", "shutterspeed", "iso", "imageformat", "capturetarget", mode="before")
    @classmethod
    def _to_str(cls, v: Any) -> Any:
        # Let users write iso = 5000 as well as "5000".
        return str(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v


class Processing(_Model):
    """``[processing]``: how every region's output is made."""

    #: Size of every output image, [width, height] px.
    output_size: tuple[int, int] = (500, 500)
    #: Transform model registration fits: "auto" picks among similarity, affine and homography.
    model: ModelName = "auto"
    #: How the mask's bounding box fills the output: "stretch" to the whole output, or "pad" (keep the aspect ratio, letterbox with black).
    aspect: Aspect = "stretch"
    #: Plausibility limits of a registration fit (a fit outside them is quarantined).
    limits: Limits = Limits()

    @field_validator("output_size")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if min(v) < 8 or max(v) > 8192:
            raise ValueError("expected [width, height] in px, each 8..8192")
        return v


class Region(_Model):
    """One subregion of the part: its calibration image, mask and waypoint.

    ``calibration`` and ``mask`` are None while the region is being set up (a
    part built step by step, e.g. in the workbench): such a region loads, is
    not :attr:`ready`, and commands that need the image or the mask say so
    per region (:meth:`Part.not_ready`).
    """

    #: The region number, unique in the part (the kk of region_<kk>).
    id: int = Field(ge=1)
    #: The region's calibration image, relative to calibration/part_<N>/ (None while the part is being set up).
    calibration: Optional[Path] = None
    #: The region's mask: an image in masks/part_<N>/ or a rect, circle or polygon in calibration px.
    mask: Optional[MaskSpec] = None
    #: Joint angles q1..q6, rad.
    waypoint: Optional[tuple[float, float, float, float, float, float]] = None
    #: TCP pose [x, y, z, rx, ry, rz] in the robot base frame: m and axis-angle rad (UR convention).
    tcp_pose: Optional[tuple[float, float, float, float, float, float]] = None
    #: This region's own registration limits, replacing [processing.limits] for it.
    limits: Optional[Limits] = None
    #: The fixture set-up the region is shot in: the number of its [[part.setup]] (1-based; None: the part's one pose).
    setup: Optional[int] = Field(default=None, ge=1)

    @field_validator("waypoint")
    @classmethod
    def _joint_limits(cls, v: Optional[tuple[float, ...]]) -> Optional[tuple[float, ...]]:
        if v is not None:
            for i, q in enumerate(v):
                if not math.isfinite(q) or abs(q) > UR5E_JOINT_LIMIT_RAD:
                    raise ValueError(f"expected each joint within +-2*pi rad (UR5e limits); joint {i + 1} is {q} rad")
        return v

    @field_validator("tcp_pose")
    @classmethod
    def _tcp_range(cls, v: Optional[tuple[float, ...]]) -> Optional[tuple[float, ...]]:
        return _pose_in_range(v, MAX_POSE_M, "m")

    @property
    def missing(self) -> tuple[str, ...]:
        """The keys a processing-ready region has and this one lacks yet: ``calibration``, ``mask``."""
        return tuple(k for k in ("calibration", "mask") if getattr(self, k) is None)

    @property
    def ready(self) -> bool:
        """True when the region has both a calibration image and a mask (it can be processed)."""
        return not self.missing


class PartPose(_Model):
    """Where the part sits in the robot base frame: translation, mm; rotation vector, rad.
    (Also the type of the cell's ``[camera_pose]`` and ``[grip_offset]``.)"""

    #: Translation, mm.
    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Rotation vector (axis times angle), rad.
    rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("position_mm")
    @classmethod
    def _position_range(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _pose_in_range(v, MAX_PART_POSITION_MM, "mm")

    @field_validator("rotvec_rad")
    @classmethod
    def _rotation_range(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(abs(x) <= MAX_ROTATION_RAD for x in v):
            raise ValueError("expected rx, ry, rz within +-2*pi rad")
        return v


class PlannedFor(_Model):
    """``[part.planned_for]``: the cell geometry a part's waypoints were planned for (written by
    ``imgpipe plan --part``). Capture refuses the part in a cell of another mount or tool
    (:func:`imgpipe.config.geometry.check_planned_for`)."""

    #: The cell layout the waypoints were planned for (see cell.toml mount).
    mount: Literal["camera_on_arm", "part_in_gripper"]
    #: camera_on_arm: the tool0 -> camera offset the TCP poses include, [x, y, z, rx, ry, rz] (m, rad).
    tcp_offset: Optional[tuple[float, float, float, float, float, float]] = None
    #: part_in_gripper: the fixed camera (base frame) and the grip (part frame in the TCP frame).
    camera_pose: Optional[PartPose] = None
    #: part_in_gripper: the grip the waypoints were planned with (part frame in the TCP frame).
    grip_offset: Optional[PartPose] = None

    @field_validator("tcp_offset")
    @classmethod
    def _offset_range(cls, v: Optional[tuple[float, ...]]) -> Optional[tuple[float, ...]]:
        return _pose_in_range(v, 2.0, "m")


class Part(_Model):
    """A part definition: ``calibration/part_<N>/part.toml``."""

    #: The part number: the N of calibration/part_<N>/.
    id: int = Field(ge=1)
    #: The part's name, for people (reports, the workbench).
    name: str = ""
    #: Exposure applied and read back before every capture run.
    camera: CameraSettings = CameraSettings()
    #: How every region's output is made.
    processing: Processing = Processing()
    #: Image-QA thresholds, judged inside the mask.
    qa: QAThresholds = QAThresholds()
    #: Where the part sits in the robot base frame (camera_on_arm); wins over cell.toml [part_pose].
    pose: Optional[PartPose] = None
    #: Fixture set-ups, one [[part.setup]] table each: the part turned over and fixed again, where it then
    #: sits in the robot base frame (`imgpipe plan --setups` chooses among them, or writes the ones it chose).
    setup: tuple[PartPose, ...] = ()
    #: The part's mesh (STL, PLY or OBJ; mm, part frame), resolved against calibration/part_<N>/.
    mesh: Optional[Path] = None
    #: For `imgpipe plan` and the workbench: JSON face selections to inspect / leave out, relative to
    #: calibration/part_<N>/ (a select file may carry its own "exclude" list).
    select: Optional[str] = None
    #: JSON face selection to leave out of planning (see select).
    exclude: Optional[str] = None
    #: The cell geometry the waypoints were planned for (None: taught by hand, or planned before it was recorded).
    planned_for: Optional[PlannedFor] = None
    #: The part's subregions, one [[region]] table each.
    regions: tuple[Region, ...] = ()
    #: The part.toml this was read from.
    source: Path
    #: calibration/part_<N>/ and masks/part_<N>/.
    calibration_dir: Path
    masks_dir: Path

    def region(self, region_id: int) -> Region:
        for r in self.regions:
            if r.id == region_id:
                return r
        raise KeyError(region_id)

    def pose_for(self, region_id: int) -> Optional[PartPose]:
        """Where the part sits when region ``region_id`` is shot: its set-up's [[part.setup]] pose, else
        [part.pose] (also for an unknown region); None when neither is set (cell.toml [part_pose] applies)."""
        for r in self.regions:
            if r.id == region_id and r.setup is not None and r.setup <= len(self.setup):
                return self.setup[r.setup - 1]
        return self.pose

    def limits_for(self, region_id: int) -> Limits:
        r = self.region(region_id)
        return r.limits or self.processing.limits

    def ready_regions(self) -> tuple[Region, ...]:
        """The regions with both a calibration image and a mask, in file order (see :attr:`Region.ready`)."""
        return tuple(r for r in self.regions if r.ready)

    def not_ready(self, region_id: int) -> Optional[str]:
        """Why region ``region_id`` cannot be processed yet, as one line naming the file and the key; None if it can.

        For example ``calibration/part_1/part.toml: key 'region[2] (id 3).mask': not set yet; draw the
        region's mask (imgpipe ui) or set mask = "<file>.png" | {rect|circle|polygon = ...}``.
        """
        r = self.region(region_id)
        if r.ready:
            return None
        idx = self.regions.index(r)
        what = r.missing[0]
        todo = _TODO[what].format(folder=f"{self.calibration_dir.parent.name}/{self.calibration_dir.name}/")
        more = f" (and {r.missing[1]})" if len(r.missing) > 1 else ""
        return f"{self.source}: key 'region[{idx + 1}] (id {r.id}).{what}': not set yet{more}; {todo}"

    def calibration_target(self, region_id: int) -> Path:
        """Where region ``region_id``'s calibration image is, or is to be written: its ``calibration``,
        else the workspace's default name (``region_<kk>.jpg``) in the part's calibration folder."""
        r = self.region(region_id)
        return r.calibration if r.calibration is not None else self.calibration_dir / calibration_name(region_id)


#: What to do about a region key that is not set yet.
_TODO = {
    "calibration": 'name the region\'s calibration image (calibration = "<file>.jpg" in {folder})',
    "mask": 'draw the region\'s mask (imgpipe ui) or set mask = "<file>.png" | {{rect|circle|polygon = ...}}',
}


# --------------------------------------------------------------------------- cell


#: The faults the sim camera can inject (imgpipe.camera.sim), by name: the one list, checked here.
SIM_CAMERA_FAULTS = ("busy", "usb_reset", "timeout", "disconnect", "claim", "wrong_exposure")
#: The faults the sim robot can inject (imgpipe.robot.sim).
SIM_ROBOT_FAULTS = ("protective_stop", "emergency_stop", "connection_lost", "not_remote")


def _check_faults(v: dict[str, list[int]], known: tuple[str, ...], what: str) -> dict[str, list[int]]:
    for k, idx in v.items():
        if k not in known:
            raise ValueError(f"unknown fault '{k}'; expected one of {', '.join(known)}")
        if any(i < 0 for i in idx):
            raise ValueError(f"fault '{k}': expected 0-based {what} indices >= 0")
    return v


class SimCameraOptions(_Model):
    #: Seed of the sim camera's noise and synthetic texture.
    seed: int = 0
    #: Image size, px: up to twice the real sensor's (6240x4160), as the sim allocates it per shot.
    width: int = Field(6240, ge=64, le=12480)
    #: Image height, px: up to twice the real sensor's.
    height: int = Field(4160, ge=64, le=8320)
    #: Per-shot delay, s, like a real body's exposure + write + download.
    delay_s: float = Field(0.0, ge=0, le=60)
    #: JPEG quality of the sim camera's shots.
    jpeg_quality: int = Field(92, ge=50, le=100)
    #: Fault injection for tests: fault name (:data:`SIM_CAMERA_FAULTS`) -> list of 0-based shot indices.
    faults: dict[str, list[int]] = Field(default_factory=dict)

    #: What the sim camera draws: "flat" (a synthetic texture through a homography) or "mesh"
    #: (the digital twin: the part's [part] mesh rendered at the robot's actual pose).
    scene: Literal["flat", "mesh"] = "flat"
    #: Seeded defects per part on the mesh scene.
    defects: int = Field(24, ge=0, le=255)
    #: Each run is a new physical part of one design (imgpipe.camera.sim): the share of the surface
    #: texture's variance that is the part's own (fine grain, tool marks), seeded per run; the rest is
    #: the design's, the same on every part. 0: one grain on every part; 1: no shared texture. 0.1:
    #: SIFT from a part to the calibration part holds there with margin (as across parts in the
    #: thesis's cell), and so does the pose warp's patch correlation (docs: the twin).
    individual_share: float = Field(0.1, ge=0, le=1)
    #: Part-to-part reflectance spread: each part's albedo is x(1 + u * spread), u uniform in [-1, 1].
    reflectance_spread: float = Field(0.05, ge=0, le=0.5)
    #: Run-to-run light / exposure drift: the panel's brightness is x(1 + u * light_drift) per run.
    light_drift: float = Field(0.03, ge=0, le=0.5)
    #: Part-to-part form tolerance, mm (mesh scene): each physical part's surface is the design's moved
    #: along its normal by a smooth seeded field within +-form_tolerance_mm (imgpipe.sim.Form; the
    #: calibration part has its own). 0: every part has the design's exact form.
    form_tolerance_mm: float = Field(0.05, ge=0, le=1)

    @field_validator("faults")
    @classmethod
    def _fault_names(cls, v: dict[str, list[int]]) -> dict[str, list[int]]:
        return _check_faults(v, SIM_CAMERA_FAULTS, "shot")


class Gphoto2Options(_Model):
    #: Pick a camera by model name or port ("usb:001,004"); empty = auto-detect.
    model: str = ""
    #: USB port of the camera, e.g. "usb:001,004"; empty = auto-detect (after a USB reset the body is found again by model).
    port: str = ""
    #: Delete the camera's copy (card or RAM) after a verified download.
    delete_after_download: bool = True
    #: No new-file event within this many seconds is a "timeout" error, never a hang.
    event_timeout_s: float = Field(15.0, gt=0, le=600)
    #: Retries of busy (-110) and transient USB errors per shot.
    retries: int = Field(5, ge=0, le=100)
    #: First pause before such a retry, s (exponential backoff).
    backoff_s: float = Field(0.5, ge=0, le=60)


class LightOptions(_Model):
    """``[light]``: the tent's bright panel, whose mirror image is glare (the twin renders it; the
    planner's masks leave it out). ``kind = "panel"``: an area light fixed in the robot base frame,
    centre ``centre_mm``, facing ``normal`` (toward the part), ``size_mm`` [w, h]. ``kind =
    "on_tool"``: a light riding with the camera (a ring light), toward ``direction`` in the camera's
    optical frame (x right, y down, z forward) with angular radius ``half_angle_deg``.

    The default is the manual cell's tent: a 312.5 mm panel 1 m from the fixed camera's focus point,
    up and toward +y, seen at 10 deg angular radius, the light the twin has always shown there."""

    #: "panel": an area light fixed in the robot base frame; "on_tool": a light riding with the camera (a ring light).
    kind: Literal["panel", "on_tool"] = "panel"
    #: panel: its centre, mm, robot base frame.
    centre_mm: tuple[float, float, float] = (-450.0, 320.1, 1243.0)
    #: panel: the direction it faces (toward the part), base frame; need not be a unit vector.
    normal: tuple[float, float, float] = (0.0, -0.45, -0.893)
    #: panel: [w, h], mm, each > 0 and <= 10000.
    size_mm: tuple[float, float] = (312.5, 312.5)
    #: on_tool: the light's direction in the camera's optical frame (x right, y down, z forward).
    direction: tuple[float, float, float] = (0.0, -0.45, -0.893)
    #: on_tool: the light's angular radius, deg.
    half_angle_deg: float = Field(10.0, gt=0, lt=90)

    @field_validator("centre_mm")
    @classmethod
    def _centre_range(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _pose_in_range(v, MAX_PART_POSITION_MM, "mm")

    @field_validator("normal", "direction")
    @classmethod
    def _unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not math.hypot(*v) > 0:
            raise ValueError("expected a non-zero direction [x, y, z]")
        return v

    @field_validator("size_mm")
    @classmethod
    def _size(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0 < x <= 10_000 for x in v):
            raise ValueError("expected [w, h] in mm, each > 0 and <= 10000")
        return v


class SimRobotOptions(_Model):
    #: Seed of the sim robot's repeatability error.
    seed: int = 0
    #: Repeatability error, 1-sigma per axis: translation mm, rotation deg.
    repeatability_mm: tuple[float, float, float] = (1.5, 1.5, 0.3)
    #: Repeatability error, 1-sigma per tool axis, rotation deg (the line above: translation mm).
    repeatability_deg: tuple[float, float, float] = (0.05, 0.05, 0.8)
    #: Scale simulated motion time (0 = instantaneous, 1 = real time).
    time_scale: float = Field(0.0, ge=0, le=100)
    #: Fault injection: fault name -> 0-based move indices (protective_stop, emergency_stop,
    #: connection_lost, not_remote).
    faults: dict[str, list[int]] = Field(default_factory=dict)
    #: Where the repeatability error lives. "gripper": the joints arrive exactly (a real UR repeats
    #: to 0.03 mm) and the part slips in the gripper / stage, so only tcp_pose() (camera relative
    #: to the part) carries the error. "arm": joints() = IK of the perturbed pose.
    error_source: Literal["gripper", "arm"] = "gripper"
    #: Joint angles, rad, the simulated arm starts at.
    start_joints: tuple[float, float, float, float, float, float] = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)

    @field_validator("repeatability_mm", "repeatability_deg")
    @classmethod
    def _nonneg(cls, v: tuple[float, float, float], info: Any) -> tuple[float, float, float]:
        top = 50.0 if info.field_name == "repeatability_mm" else 10.0  # mm / deg: beyond that it is not slop
        if any(not math.isfinite(x) or x < 0 or x > top for x in v):
            raise ValueError(f"expected three 1-sigma values >= 0 and <= {top:g} (x, y, z in the tool frame)")
        return v

    @field_validator("start_joints")
    @classmethod
    def _start_joint_limits(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(abs(q) <= UR5E_JOINT_LIMIT_RAD for q in v):
            raise ValueError("expected each joint within +-2*pi rad (UR5e limits)")
        return v

    @field_validator("faults")
    @classmethod
    def _fault_names(cls, v: dict[str, list[int]]) -> dict[str, list[int]]:
        return _check_faults(v, SIM_ROBOT_FAULTS, "move")


class URRtdeOptions(_Model):
    #: The robot controller's IP address or host name (required with robot = "ur_rtde").
    host: str = ""
    #: RTDE update rate; a UR e-Series controller runs at most 500 Hz.
    frequency_hz: float = Field(500.0, gt=0, le=500)
    #: Reconnect attempts of receive, control and dashboard after a lost link.
    reconnect_attempts: int = Field(3, ge=0, le=100)
    #: Pause, s, before reconnect attempt k (k = 1, 2, ...) is k * reconnect_backoff_s.
    reconnect_backoff_s: float = Field(1.0, ge=0, le=60)
    #: Also use the dashboard server (port 29999) to check remote control.
    dashboard: bool = True


class MotionOptions(_Model):
    """Conservative defaults: a real robot is near people."""

    #: Joint speed of moves, rad/s (at most max_speed_rad_s).
    speed_rad_s: float = Field(0.25, gt=0, le=3.14)
    #: Joint acceleration of moves, rad/s^2 (at most max_accel_rad_s2).
    accel_rad_s2: float = Field(0.5, gt=0, le=40)
    #: Pause after a move before the shot, s (a real arm needs about 0.5 s).
    settle_s: float = Field(0.5, ge=0, le=60)
    #: Arrival check: every joint within this of its waypoint, rad.
    joint_tol_rad: float = Field(0.002, gt=0, le=0.5)
    #: Blend radius between moves, m (0: stop at each waypoint).
    blend_m: float = Field(0.0, ge=0, le=1)
    #: Camera TCP in the tool0 (flange) frame, UR pose [x, y, z, rx, ry, rz] (m, rad).
    #: None: the real robot keeps the TCP set on its pendant; the sim uses tool0.
    tcp_offset: Optional[tuple[float, float, float, float, float, float]] = None
    #: Hard caps a real arm never exceeds (an inspection cell's, below the UR hardware's
    #: 3.14 rad/s, 40 rad/s^2, 1 m/s, 5 m/s^2). Raise them only deliberately, here in cell.toml.
    max_speed_rad_s: float = Field(1.05, gt=0, le=3.14)
    #: Cap on the joint acceleration, rad/s^2.
    max_accel_rad_s2: float = Field(1.4, gt=0, le=40)
    #: Cap on the TCP speed, m/s.
    max_speed_m_s: float = Field(0.25, gt=0, le=1.0)
    #: Cap on the TCP acceleration, m/s^2.
    max_accel_m_s2: float = Field(1.2, gt=0, le=5.0)
    #: Largest change of any joint in one move, rad: a wrist flip wraps the camera cable,
    #: and a waypoint written in degrees (5 meant as 5 deg) would turn 5 rad.
    max_joint_step_rad: float = Field(math.pi, gt=0, le=2 * math.pi)

    @field_validator("tcp_offset")
    @classmethod
    def _offset_range(cls, v: Optional[tuple[float, ...]]) -> Optional[tuple[float, ...]]:
        return _pose_in_range(v, 2.0, "m")  # a camera on the flange: well within 2 m of it

    @model_validator(mode="after")
    def _under_caps(self) -> "MotionOptions":
        for key, cap, unit in (("speed_rad_s", "max_speed_rad_s", "rad/s"), ("accel_rad_s2", "max_accel_rad_s2", "rad/s^2")):
            if getattr(self, key) > getattr(self, cap):
                raise ValueError(
                    f"{key} = {getattr(self, key):g} {unit} is above the cell's cap {cap} = {getattr(self, cap):g} {unit}; "
                    f"lower {key}, or raise the cap deliberately with [motion] {cap} in cell.toml"
                )
        return self


class DaemonOptions(_Model):
    #: Address the capture daemon listens on; anything but loopback must also be given as --host and needs a token.
    host: str = "127.0.0.1"
    #: TCP port of the capture daemon.
    port: int = Field(5077, ge=1, le=65535)
    #: Shared token a client sends first (required off loopback; also --token or $IMGPIPE_DAEMON_TOKEN).
    token: Optional[str] = None
    #: Faults still raised by the camera backend (busy, usb, timeout, disconnect) are retried this often per shot.
    retries: int = Field(2, ge=0, le=10)
    #: First pause before such a retry, s (doubles each time).
    backoff_s: float = Field(1.0, ge=0, le=60)


class Cell(_Model):
    """The cell definition: ``cell.toml`` at the workspace root."""

    #: Camera backend: "sim" (simulated, announced in yellow) or "gphoto2" (the real camera on USB).
    camera: Literal["sim", "gphoto2"]
    #: Robot backend: "sim" (a simulated UR5e) or "ur_rtde" (the real UR robot).
    robot: Literal["sim", "ur_rtde"]
    #: Options of the simulated camera (camera = "sim").
    sim_camera: SimCameraOptions = SimCameraOptions()
    #: Options of the real camera backend (camera = "gphoto2").
    gphoto2: Gphoto2Options = Gphoto2Options()
    #: Options of the simulated robot (robot = "sim").
    sim_robot: SimRobotOptions = SimRobotOptions()
    #: Options of the real UR backend (robot = "ur_rtde").
    ur_rtde: URRtdeOptions = URRtdeOptions()
    #: How the arm moves: speeds, settling, arrival check and hard caps.
    motion: MotionOptions = MotionOptions()
    #: The capture daemon (imgpipe daemon).
    daemon: DaemonOptions = DaemonOptions()
    #: The tent's light: the twin renders it, the planner's masks leave out its glare.
    light: LightOptions = LightOptions()
    #: Where the cell's fixture puts a part, robot base frame (``imgpipe plan``'s reachability);
    #: a part's own ``[part.pose]`` in part.toml wins.
    part_pose: Optional[PartPose] = None
    #: Cell layout: "camera_on_arm" (automated cell: camera at the TCP, part at the part pose) or
    #: "part_in_gripper" (manual cell: camera fixed at [camera_pose], part at the TCP and [grip_offset]).
    mount: Optional[Literal["camera_on_arm", "part_in_gripper"]] = None
    #: part_in_gripper: the fixed camera's optical frame (OpenCV: z forward) in the robot base frame.
    camera_pose: Optional[PartPose] = None
    #: part_in_gripper: the part frame in the TCP frame (where the gripper holds the part).
    grip_offset: Optional[PartPose] = None
    source: Optional[Path] = None

    @model_validator(mode="after")
    def _host(self) -> "Cell":
        if self.robot == "ur_rtde" and not self.ur_rtde.host:
            raise ValueError("robot = 'ur_rtde' needs [ur_rtde] host = '<robot IP>'")
        return self



# --------------------------------------------------------------------------- how part.toml maps onto Part

#: Top-level tables of part.toml besides [part] and [[region]]; each fills the Part field of its name.
PART_TABLES = ("camera", "processing", "qa")
#: Fields the loader fills in, never written by users.
INTERNAL_FIELDS = frozenset({"source", "calibration_dir", "masks_dir"})
#: Part fields written in the [part] table: every field that is not a table, the regions or internal.
PART_KEYS = tuple(f for f in Part.model_fields if f not in PART_TABLES and f != "regions" and f not in INTERNAL_FIELDS)


class PartPoseOnly(_Model):
    """Just ``[part.pose]`` of a part.toml (see :func:`imgpipe.config.read_part_pose`)."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    pose: Optional[PartPose] = None
    setup: tuple[PartPose, ...] = ()
    mesh: Optional[str] = None
    select: Optional[str] = None
    exclude: Optional[str] = None


#: What a key expects, in words, where the type alone says too little: (model class name, field) -> phrase.
EXPECT: dict[tuple[str, str], str] = {
    ("Part", "id"): "the part number, an integer >= 1 (the N of calibration/part_<N>/)",
    ("Part", "name"): "a name in quotes",
    ("Region", "id"): "the region number, an integer >= 1, unique in the part",
    ("Region", "calibration"): "the calibration image file name in quotes, relative to calibration/part_<N>/",
    ("Region", "mask"): "a mask image file name in quotes (in masks/part_<N>/) or {rect|circle|polygon = ...}",
    ("Region", "waypoint"): "6 joint angles [q1, q2, q3, q4, q5, q6] in rad",
    ("Region", "tcp_pose"): "[x, y, z, rx, ry, rz]: m and axis-angle rad, robot base frame",
    ("Region", "limits"): "a table of registration limits like [processing.limits], e.g. {max_shift_px = 800}",
    ("MaskSpec", "rect"): "[x, y, w, h] in calibration-image px, w > 0 and h > 0",
    ("MaskSpec", "circle"): "[cx, cy, r] in calibration-image px, r > 0",
    ("MaskSpec", "polygon"): "[[x, y], ...] with at least 3 points, calibration-image px",
    ("CameraSettings", "aperture"): 'the camera\'s own choice in quotes, e.g. aperture = "22"',
    ("CameraSettings", "shutterspeed"): 'the camera\'s own choice in quotes, e.g. shutterspeed = "1/100"',
    ("CameraSettings", "iso"): 'the camera\'s own choice in quotes, e.g. iso = "5000"',
    ("Processing", "output_size"): "[width, height] in px, each 8..8192",
    ("PartPose", "position_mm"): "[x, y, z] in mm, robot base frame",
    ("PartPose", "rotvec_rad"): "[rx, ry, rz], a rotation vector in rad",
    ("Part", "mesh"): "the part's mesh file name in quotes (STL, PLY or OBJ, mm), relative to calibration/part_<N>/",
    ("Cell", "mount"): '"camera_on_arm" (camera at the TCP, part at the part pose) or "part_in_gripper" '
                       "(camera at [camera_pose], part at the TCP and [grip_offset])",
}
