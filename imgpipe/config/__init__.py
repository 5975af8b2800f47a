"""Typed, validated part and cell definitions.

Everything read from ``part.toml`` and ``cell.toml`` passes through this
module. Errors are :class:`ConfigError` and name the file, the key and what
was expected, in one line.
"""

from __future__ import annotations

import contextlib
import difflib
import math
import tomllib
import types
from pathlib import Path
from typing import Any, Iterator, Literal, Optional, Union, get_args, get_origin

import tomlkit
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from imgpipe.errors import ConfigError
from imgpipe.workspace import Workspace, parse_part_folder, part_folder

__all__ = [
    "ConfigError",
    "CameraSettings",
    "Limits",
    "Processing",
    "QAThresholds",
    "MaskSpec",
    "Region",
    "Part",
    "PartPose",
    "read_part_pose",
    "Cell",
    "load_part",
    "load_cell",
    "edit_toml",
    "UR5E_JOINT_LIMIT_RAD",
]

#: UR5e joint limits, rad: every joint is +-360 deg.
UR5E_JOINT_LIMIT_RAD = 2 * math.pi


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)


# --------------------------------------------------------------------------- part


class CameraSettings(_Model):
    """Exposure applied (and read back) before every capture run.

    Values are the camera's own choice strings, as gphoto2 lists them.
    """

    aperture: str = "22"
    shutterspeed: str = "1/100"
    iso: str = "5000"
    imageformat: Optional[str] = None
    capturetarget: Optional[str] = None

    @field_validator("aperture", "shutterspeed", "iso", "imageformat", "capturetarget", mode="before")
    @classmethod
    def _to_str(cls, v: Any) -> Any:
        # Let users write iso = 5000 as well as "5000".
        return str(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v


class Limits(_Model):
    """Plausibility limits for a registration fit (shot -> calibration image).

    Units: degrees, full-resolution px, relative scale.
    """

    max_rotation_deg: float = Field(10.0, gt=0)
    max_shift_px: float = Field(600.0, gt=0)
    max_scale_change: float = Field(0.10, gt=0, lt=1)
    #: Largest corner displacement, px, between the fit and its best affine approximation.
    max_nonaffine_px: float = Field(80.0, ge=0)
    min_inliers: int = Field(25, ge=4)
    min_inlier_ratio: float = Field(0.20, ge=0, le=1)
    max_rmse_px: float = Field(3.0, gt=0)


class QAThresholds(_Model):
    """Per-shot image-quality thresholds, computed inside the mask."""

    #: Sharpness of the shot over that of its calibration image.
    min_sharpness_ratio: float = Field(0.6, gt=0)
    #: Fraction of masked pixels at or below ``dark_level`` / at or above ``bright_level``.
    max_clipped_dark: float = Field(0.02, ge=0, le=1)
    max_clipped_bright: float = Field(0.01, ge=0, le=1)
    dark_level: int = Field(3, ge=0, le=255)
    bright_level: int = Field(252, ge=0, le=255)
    min_median_luma: float = Field(25.0, ge=0, le=255)
    max_median_luma: float = Field(230.0, ge=0, le=255)
    #: Specular glare: saturated fraction and largest saturated blob (output px).
    max_glare_fraction: float = Field(0.005, ge=0, le=1)
    max_glare_blob_px: int = Field(60, ge=0)


Model = Literal["auto", "similarity", "affine", "homography"]
Aspect = Literal["stretch", "pad"]


class Processing(_Model):
    output_size: tuple[int, int] = (500, 500)
    model: Model = "auto"
    aspect: Aspect = "stretch"
    limits: Limits = Limits()

    @field_validator("output_size")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if min(v) < 8 or max(v) > 8192:
            raise ValueError("expected [width, height] in px, each 8..8192")
        return v


class MaskSpec(_Model):
    """A region's bitmask, in calibration-image pixels.

    Exactly one of ``path`` (a mask image: any non-black pixel keeps),
    ``rect`` ([x, y, w, h]), ``circle`` ([cx, cy, r]) or ``polygon``
    ([[x, y], ...]) is set.
    """

    kind: Literal["image", "rect", "circle", "polygon"]
    path: Optional[Path] = None
    rect: Optional[tuple[float, float, float, float]] = None
    circle: Optional[tuple[float, float, float]] = None
    polygon: Optional[tuple[tuple[float, float], ...]] = None

    @model_validator(mode="after")
    def _check(self) -> "MaskSpec":
        if getattr(self, self.kind if self.kind != "image" else "path") is None:
            raise ValueError(f"mask of kind {self.kind} has no value")
        if self.rect is not None and (self.rect[2] <= 0 or self.rect[3] <= 0):
            raise ValueError("rect = [x, y, w, h] needs w > 0 and h > 0")
        if self.circle is not None and self.circle[2] <= 0:
            raise ValueError("circle = [cx, cy, r] needs r > 0")
        if self.polygon is not None and len(self.polygon) < 3:
            raise ValueError("polygon needs at least 3 [x, y] points")
        return self


class Region(_Model):
    """One subregion of the part: its calibration image, mask and waypoint."""

    id: int = Field(ge=1)
    #: None only in a draft part (``load_part(draft=True)``): "no image yet".
    calibration: Optional[Path] = None
    mask: Optional[MaskSpec] = None
    #: Joint angles q1..q6, rad.
    waypoint: Optional[tuple[float, float, float, float, float, float]] = None
    #: TCP pose [x, y, z, rx, ry, rz] in the robot base frame: m and axis-angle rad (UR convention).
    tcp_pose: Optional[tuple[float, float, float, float, float, float]] = None
    limits: Optional[Limits] = None

    @field_validator("waypoint")
    @classmethod
    def _joint_limits(cls, v: Optional[tuple[float, ...]]) -> Optional[tuple[float, ...]]:
        if v is not None:
            for i, q in enumerate(v):
                if not math.isfinite(q) or abs(q) > UR5E_JOINT_LIMIT_RAD:
                    raise ValueError(f"expected each joint within +-2*pi rad (UR5e limits); joint {i + 1} is {q} rad")
        return v


class PartPose(_Model):
    """Where the part sits in the robot base frame: translation, mm; rotation vector, rad.
    (Also the type of the cell's ``[camera_pose]`` and ``[grip_offset]``.)"""

    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("position_mm")
    @classmethod
    def _position(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(not math.isfinite(x) or abs(x) > 10_000 for x in v):
            raise ValueError("expected [x, y, z] in mm, each finite and within +-10000")
        return v

    @field_validator("rotvec_rad")
    @classmethod
    def _rotvec(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(not math.isfinite(x) for x in v) or math.sqrt(sum(x * x for x in v)) > 2 * math.pi + 1e-9:
            raise ValueError("expected [rx, ry, rz], a rotation vector in rad, finite, angle <= 2 pi")
        return v


class Part(_Model):
    """A part definition: ``calibration/part_<N>/part.toml``."""

    id: int = Field(ge=1)
    name: str = ""
    camera: CameraSettings = CameraSettings()
    processing: Processing = Processing()
    qa: QAThresholds = QAThresholds()
    pose: Optional[PartPose] = None
    #: The part's mesh (STL, PLY or OBJ; mm, part frame), resolved against calibration/part_<N>/.
    mesh: Optional[Path] = None
    #: For `imgpipe plan` and the workbench: JSON face selections to inspect / leave out, relative to
    #: calibration/part_<N>/ (a select file may carry its own "exclude" list).
    select: Optional[str] = None
    exclude: Optional[str] = None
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

    def limits_for(self, region_id: int) -> Limits:
        r = self.region(region_id)
        return r.limits or self.processing.limits


# --------------------------------------------------------------------------- cell


class SimCameraOptions(_Model):
    seed: int = 0
    width: int = Field(6240, ge=64)
    height: int = Field(4160, ge=64)
    #: Per-shot delay, s, like a real body's exposure + write + download.
    delay_s: float = Field(0.0, ge=0)
    jpeg_quality: int = Field(92, ge=50, le=100)
    #: Fault injection for tests: fault name -> list of 0-based shot indices.
    faults: dict[str, list[int]] = Field(default_factory=dict)
    #: What the sim camera draws: "flat" (a synthetic texture through a homography) or "mesh"
    #: (the digital twin: the part's [part] mesh rendered at the robot's actual pose).
    scene: Literal["flat", "mesh"] = "flat"
    #: Seeded defects per part on the mesh scene.
    defects: int = Field(24, ge=0, le=255)


class Gphoto2Options(_Model):
    #: Pick a camera by model name or port ("usb:001,004"); empty = auto-detect.
    model: str = ""
    port: str = ""
    #: Delete the camera's copy (card or RAM) after a verified download.
    delete_after_download: bool = True
    event_timeout_s: float = Field(15.0, gt=0)
    retries: int = Field(5, ge=0)
    backoff_s: float = Field(0.5, ge=0)


class SimRobotOptions(_Model):
    seed: int = 0
    #: Repeatability error, 1-sigma per axis: translation mm, rotation deg.
    repeatability_mm: tuple[float, float, float] = (1.5, 1.5, 0.3)
    repeatability_deg: tuple[float, float, float] = (0.05, 0.05, 0.8)
    #: Scale simulated motion time (0 = instantaneous, 1 = real time).
    time_scale: float = Field(0.0, ge=0)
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
    def _nonneg(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(not math.isfinite(x) or x < 0 for x in v):
            raise ValueError("expected three 1-sigma values >= 0 (x, y, z in the tool frame)")
        return v

    @field_validator("faults")
    @classmethod
    def _fault_names(cls, v: dict[str, list[int]]) -> dict[str, list[int]]:
        known = ("protective_stop", "emergency_stop", "connection_lost", "not_remote")
        for k in v:
            if k not in known:
                raise ValueError(f"unknown fault '{k}'; expected one of {', '.join(known)}")
        return v


class URRtdeOptions(_Model):
    host: str = ""
    frequency_hz: float = Field(500.0, gt=0)
    reconnect_attempts: int = Field(3, ge=0)
    #: Pause, s, before reconnect attempt k (k = 1, 2, ...) is k * reconnect_backoff_s.
    reconnect_backoff_s: float = Field(1.0, ge=0)
    #: Also use the dashboard server (port 29999) to check remote control.
    dashboard: bool = True


class MotionOptions(_Model):
    """Conservative defaults: a real robot is near people."""

    speed_rad_s: float = Field(0.25, gt=0, le=3.14)
    accel_rad_s2: float = Field(0.5, gt=0, le=40)
    settle_s: float = Field(0.5, ge=0)
    joint_tol_rad: float = Field(0.002, gt=0)
    blend_m: float = Field(0.0, ge=0)
    #: Camera TCP in the tool0 (flange) frame, UR pose [x, y, z, rx, ry, rz] (m, rad).
    #: None: the real robot keeps the TCP set on its pendant; the sim uses tool0.
    tcp_offset: Optional[tuple[float, float, float, float, float, float]] = None


class DaemonOptions(_Model):
    host: str = "127.0.0.1"
    port: int = Field(5077, ge=1, le=65535)
    token: Optional[str] = None
    #: Faults still raised by the camera backend (busy, usb, timeout, disconnect) are retried this often per shot.
    retries: int = Field(2, ge=0, le=10)
    #: First pause before such a retry, s (doubles each time).
    backoff_s: float = Field(1.0, ge=0)


class Cell(_Model):
    """The cell definition: ``cell.toml`` at the workspace root."""

    camera: Literal["sim", "gphoto2"]
    robot: Literal["sim", "ur_rtde"]
    sim_camera: SimCameraOptions = SimCameraOptions()
    gphoto2: Gphoto2Options = Gphoto2Options()
    sim_robot: SimRobotOptions = SimRobotOptions()
    ur_rtde: URRtdeOptions = URRtdeOptions()
    motion: MotionOptions = MotionOptions()
    daemon: DaemonOptions = DaemonOptions()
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


# --------------------------------------------------------------------------- loading


def _read_toml(path: Path, what: str) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, expected the {what} (a TOML file)")
    if not path.is_file():
        raise ConfigError(f"{path}: {what} not found; create it, or check --workspace / IMGPIPE_WORKSPACE")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        msg = " ".join(str(e).split())
        raise ConfigError(f"{path}: not valid TOML: {msg}; fix the syntax") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text; save it as UTF-8") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror}); check its permissions") from None


#: Fields filled in by the loader, never written by users.
_INTERNAL = frozenset({"source", "calibration_dir", "masks_dir"})
#: Part fields that live in the [part] table.
_PART_KEYS = ("id", "name", "pose", "mesh", "select", "exclude")
_MASK_EXPECTED = "expected a file name or {rect|circle|polygon = ...}"

#: What a key expects, in words, where the type alone says too little.
_EXPECT: dict[tuple[str, str], str] = {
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


def _show(v: Any, limit: int = 80) -> str:
    """A value as it looks in TOML (true, "text", [1, 2], {a = 1}), shortened to ``limit`` chars."""

    def r(x: Any) -> str:
        if isinstance(x, bool):
            return "true" if x else "false"
        if isinstance(x, str):
            return '"' + x.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
        if isinstance(x, (list, tuple)):
            return "[" + ", ".join(r(y) for y in x) + "]"
        if isinstance(x, dict):
            return "{" + ", ".join(f"{k} = {r(y)}" for k, y in x.items()) + "}"
        return str(x)

    s = r(v)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _is_tag(k: Any) -> bool:
    # pydantic puts validator / union tags into error locations; users never see them.
    return isinstance(k, str) and ("[" in k or k in ("function-after", "function-before", "function-plain", "tagged-union"))


def _loc(loc: tuple[Any, ...], doc: dict[str, Any]) -> str:
    """Render a pydantic error location as the TOML key the user wrote.

    ``("regions", 1, "mask")`` -> ``region[2] (id 3).mask``: [[region]] tables are
    counted from 1 in file order and named by their id. Nested tables join with
    dots (``processing.limits.max_shift_px``); list items are ``key[i]``, counted
    from 1; Part fields read from [part] get their ``part.`` prefix.
    """
    out: list[str] = []
    loc = tuple(k for k in loc if not _is_tag(k))
    if loc and loc[0] in _PART_KEYS and isinstance(doc.get("part"), dict):
        out.append("part")
    i = 0
    while i < len(loc):
        k = loc[i]
        if k == "regions":
            if i + 1 < len(loc) and isinstance(loc[i + 1], int):
                idx = loc[i + 1]
                regs = doc.get("region", [])
                ok = isinstance(regs, list) and 0 <= idx < len(regs) and isinstance(regs[idx], dict)
                out.append(f"region[{idx + 1}] (id {regs[idx].get('id', '?') if ok else '?'})")
                i += 2
                continue
            out.append("region")
        elif isinstance(k, int):
            out[-1:] = [f"{out[-1] if out else ''}[{k + 1}]"]
        elif not (k == "path" and out and out[-1].endswith("mask")):
            out.append(str(k))
        i += 1
    return ".".join(out) or "(top level)"


def _unwrap(tp: Any) -> Any:
    """Optional[X] -> X."""
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _walk(model: Any, loc: tuple[Any, ...]) -> list[tuple[Any, Any, Any, Optional[str]]]:
    """Follow ``loc`` through the model's types: per step (key, type, FieldInfo | None, owner class name).

    Unresolvable steps (an unknown key) get type None.
    """
    steps = []
    tp: Any = model
    for k in loc:
        tp = _unwrap(tp) if tp is not None else None
        origin = get_origin(tp)
        field, owner = None, None
        if isinstance(tp, type) and issubclass(tp, BaseModel) and isinstance(k, str):
            field, owner = tp.model_fields.get(k), tp.__name__
            tp = field.annotation if field is not None else None
        elif isinstance(k, int) and origin in (tuple, list):
            args = get_args(tp)
            if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                tp = args[0]
            else:
                tp = args[k] if k < len(args) else None
        elif origin is dict:
            tp = get_args(tp)[1]
        else:
            tp = None
        steps.append((k, tp, field, owner))
    return steps


def _bounds(field: Any) -> str:
    words = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    parts = []
    for m in getattr(field, "metadata", ()):
        for attr, sym in words.items():
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{sym} {v}")
    return " and ".join(parts)


def _describe(tp: Any, field: Any = None, owner: Optional[str] = None, name: Any = None) -> str:
    """What a value of type ``tp`` looks like in TOML, in words."""
    if owner is not None and (owner, name) in _EXPECT:
        return _EXPECT[(owner, name)]
    tp = _unwrap(tp)
    origin = get_origin(tp)
    if origin is Literal:
        opts = [repr(a) for a in get_args(tp)]
        return opts[0] if len(opts) == 1 else ", ".join(opts[:-1]) + " or " + opts[-1]
    if tp is bool:
        return "true or false"
    if tp in (int, float):
        b = _bounds(field) if field is not None else ""
        return ("an integer" if tp is int else "a number") + (f" {b}" if b else "")
    if tp is str:
        return "a string in quotes"
    if isinstance(tp, type) and issubclass(tp, Path):
        return "a file name in quotes"
    if origin in (tuple, list):
        args = get_args(tp)
        each = _describe(args[0]) if args else "values"
        each = {"a number": "numbers", "an integer": "integers", "a string in quotes": "strings"}.get(each, "items")
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} {each}"
        return f"a list of {each}"
    if origin is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
        return "a table"
    return "a valid value"


def _doc_value(doc: dict[str, Any], loc: tuple[Any, ...]) -> tuple[bool, Any]:
    """The value the user wrote at a model location: (found, value)."""
    cur: Any = doc
    if loc and loc[0] in _PART_KEYS and isinstance(doc.get("part"), dict):
        cur = doc["part"]
    for k in loc:
        k = "region" if k == "regions" else k
        if k == "path" and isinstance(cur, str):  # mask = "file.png"
            continue
        try:
            cur = cur[k]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, cur


def _message(model: Any, err: dict[str, Any], doc: dict[str, Any]) -> tuple[str, str]:
    """One error as (rendered key, what is expected; got what)."""
    loc = tuple(k for k in err["loc"] if not _is_tag(k))
    steps = _walk(model, loc)
    kind = err["type"]
    if kind == "extra_forbidden":
        parent = _walk(model, loc[:-1])[-1][1] if len(loc) > 1 else model
        parent = _unwrap(parent)
        known = [f for f in getattr(parent, "model_fields", {}) if f not in _INTERNAL]
        known = ["region" if f == "regions" else f for f in known]
        near = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
        hint = f"did you mean '{near[0]}'? " if near else ""
        return _loc(loc, doc), f"unknown key; {hint}expected one of {', '.join(known)}"
    # Report list errors at the list's key (the whole value is more telling than one item).
    cut = len(loc)
    while cut > 1 and isinstance(loc[cut - 1], int) and loc[cut - 2] != "regions":
        cut -= 1
    key, tp, field, owner = steps[cut - 1] if cut else (None, model, None, None)
    found, value = _doc_value(doc, loc[:cut]) if cut else (False, None)
    got = f"; got {_show(value)}" if found else ""
    if kind == "missing" and cut == len(loc):
        return _loc(loc[:cut], doc), f"missing; expected {_describe(tp, field, owner, key)}"
    if kind in ("value_error", "assertion_error"):
        return _loc(loc[:cut], doc), f"{err['msg'].removeprefix('Value error, ').removeprefix('Assertion failed, ')}{got}"
    hint = ""
    if kind == "literal_error" and isinstance(value, str):
        opts = [str(a) for a in get_args(_unwrap(tp))]
        near = difflib.get_close_matches(value, opts, n=1, cutoff=0.6)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
    return _loc(loc[:cut], doc), f"expected {_describe(tp, field, owner, key)}{got}{hint}"


def _raise_validation(path: Path, e: ValidationError, doc: dict[str, Any]) -> None:
    model = globals().get(e.title)
    # Unknown keys first: a typo also shows up as a missing key, and the typo is the cause.
    errs = sorted(e.errors(), key=lambda x: x["type"] != "extra_forbidden")
    key, what = _message(model, errs[0], doc)
    # The key a typo was meant to be is also "missing": that is the same mistake.
    meant = []
    for err in errs:
        if err["type"] == "extra_forbidden":
            _, w = _message(model, err, doc)
            if "did you mean '" in w:
                loc = tuple(k for k in err["loc"] if not _is_tag(k))
                meant.append(loc[:-1] + (w.split("did you mean '", 1)[1].split("'", 1)[0],))
    others = []
    for err in errs[1:]:
        if err["type"] == "missing" and tuple(k for k in err["loc"] if not _is_tag(k)) in meant:
            continue
        k = _message(model, err, doc)[0]
        if k != key and k not in others:
            others.append(k)
    more = ""
    if others:
        shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
        more = f" (+{len(others)} more: {shown})"
    raise ConfigError(f"{path}: key '{key}': {what}{more}") from None


def _reject_bools(path: Path, model: Any, data: Any, doc: dict[str, Any]) -> None:
    """pydantic's lax mode reads true/false as 1/0 for numbers; in a TOML file that is a mistake."""

    def visit(tp: Any, value: Any, loc: tuple[Any, ...]) -> None:
        tp = _unwrap(tp)
        origin = get_origin(tp)
        if isinstance(value, bool):
            if tp in (int, float):
                err = {"type": "float_type", "loc": loc, "msg": "", "input": value}
                key, what = _message(model, err, doc)
                raise ConfigError(f"{path}: key '{key}': {what}")
        elif isinstance(tp, type) and issubclass(tp, BaseModel) and isinstance(value, dict):
            for k, v in value.items():
                f = tp.model_fields.get(k)
                if f is not None:
                    visit(f.annotation, v, loc + (k,))
        elif origin in (tuple, list) and isinstance(value, (list, tuple)):
            args = get_args(tp)
            for i, v in enumerate(value):
                if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                    visit(args[0], v, loc + (i,))
                elif i < len(args):
                    visit(args[i], v, loc + (i,))
        elif origin is dict and isinstance(value, dict):
            for k, v in value.items():
                visit(get_args(tp)[1], v, loc + (k,))

    visit(model, data, ())


def _mask_spec(value: Any, masks_dir: Path) -> Any:
    """The user's mask value as MaskSpec fields, or None when it is none of the four forms."""
    if isinstance(value, str) and value.strip():
        return {"kind": "image", "path": masks_dir / value}
    if isinstance(value, dict):
        kinds = [k for k in ("rect", "circle", "polygon") if k in value]
        if len(kinds) == 1 and len(value) == 1:
            return {"kind": kinds[0], kinds[0]: value[kinds[0]]}
    return None


def _valid(model: Any, data: Any) -> bool:
    try:
        model.model_validate(data)
    except ValidationError:
        return False
    return True


def _unknown(path: Path, key: str, known: tuple[str, ...], what: str = "key") -> ConfigError:
    name = key.rsplit(".", 1)[-1]
    near = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f"did you mean '{near[0]}'? " if near else ""
    return ConfigError(f"{path}: key '{key}': unknown {what}; {hint}expected one of {', '.join(known)}")


def load_part(path: Path | str, *, masks_dir: Path | str | None = None, draft: bool = False) -> Part:
    """Read and validate ``part.toml``.

    Parameters
    ----------
    path : path to ``calibration/part_<N>/part.toml``.
    masks_dir : where mask images are; default ``<workspace>/masks/part_<N>/``
        where the workspace is two levels above ``path``.

    A region's ``limits = {...}`` overrides single keys of ``[processing.limits]``;
    the keys it leaves out come from there (not from the defaults).

    ``draft=True`` (the workbench, a part built step by step) also accepts no
    regions yet and regions without ``calibration`` or ``mask`` (None).

    Raises
    ------
    ConfigError : one line, ``<file>: key '<key>': <what is expected>; got <value>``.
    """
    path = Path(path)
    doc = _read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict):
        raise ConfigError(f"{path}: key 'part': missing table [part]; expected [part] with id = <N> and name = \"...\"")
    tables = ("part", "camera", "processing", "qa", "region")
    for k in sorted(doc):
        if k not in tables:
            raise _unknown(path, k, tables, "table")
    for k in sorted(part):
        if k not in _PART_KEYS:
            raise _unknown(path, f"part.{k}", _PART_KEYS)
    pid = part.get("id")
    cal_dir = path.parent
    mdir = Path(masks_dir) if masks_dir is not None else Workspace(cal_dir.parent.parent).masks_dir(pid)
    regions_raw = doc.get("region", [])
    if not isinstance(regions_raw, list) or not (regions_raw or draft):
        raise ConfigError(f"{path}: key 'region': expected one or more [[region]] tables (id, calibration, mask)")
    proc = doc.get("processing")
    part_limits = proc.get("limits") if isinstance(proc, dict) else None
    regions = []
    for idx, r in enumerate(regions_raw):
        if not isinstance(r, dict):
            raise ConfigError(f"{path}: key 'region[{idx + 1}]': expected a [[region]] table; got {_show(r)}")
        r = dict(r)
        cal = r.get("calibration")
        if isinstance(cal, str):
            if not cal.strip():
                key = _loc(("regions", idx, "calibration"), doc)
                raise ConfigError(f"{path}: key '{key}': expected {_EXPECT[('Region', 'calibration')]}; got \"\"")
            r["calibration"] = cal_dir / cal
        if "mask" in r:
            spec = _mask_spec(r["mask"], mdir)
            if spec is None:
                key = _loc(("regions", idx, "mask"), doc)
                raise ConfigError(f"{path}: key '{key}': {_MASK_EXPECTED}; got {_show(r['mask'])}")
            r["mask"] = spec
        if isinstance(r.get("limits"), dict) and isinstance(part_limits, dict) and _valid(Limits, part_limits):
            r["limits"] = {**part_limits, **r["limits"]}  # (invalid part limits are reported there)
        regions.append(r)
    if isinstance(part.get("mesh"), str) and not part["mesh"].strip():
        raise ConfigError(f"{path}: key 'part.mesh': expected {_EXPECT[('Part', 'mesh')]}; got \"\"")
    data = {
        **{k: v for k, v in part.items() if k in _PART_KEYS},
        **({"mesh": cal_dir / part["mesh"]} if isinstance(part.get("mesh"), str) and part["mesh"].strip() else {}),
        **{k: doc[k] for k in ("camera", "processing", "qa") if k in doc},
        "regions": regions,
        "source": path,
        "calibration_dir": cal_dir,
        "masks_dir": mdir,
    }
    _reject_bools(path, Part, data, doc)
    try:
        p = Part.model_validate(data)
    except ValidationError as e:
        _raise_validation(path, e, doc)
    for idx, r in enumerate(() if draft else p.regions):
        for k in ("calibration", "mask"):
            if getattr(r, k) is None:
                raise ConfigError(f"{path}: key '{_loc(('regions', idx, k), doc)}': missing; expected {_EXPECT[('Region', k)]}")
    first: dict[int, int] = {}
    for idx, r in enumerate(p.regions):
        if r.id in first:
            raise ConfigError(
                f"{path}: key '{_loc(('regions', idx, 'id'), doc)}': id {r.id} is already used by "
                f"region[{first[r.id] + 1}]; expected a unique id per [[region]]"
            )
        first[r.id] = idx
    folder = path.parent.name
    folder_id = parse_part_folder(folder)
    if folder_id is not None and folder != part_folder(p.id):
        raise ConfigError(
            f"{path}: key 'part.id': {p.id} does not match the folder {folder}; "
            f"expected id = {folder_id} (or rename the folder to {part_folder(p.id)})"
        )
    return p


class _PartPoseOnly(_Model):
    model_config = ConfigDict(extra="ignore", frozen=True)
    pose: Optional[PartPose] = None
    mesh: Optional[str] = None
    select: Optional[str] = None
    exclude: Optional[str] = None


def read_part_plan_keys(path: Path | str) -> dict[str, Optional[str]]:
    """``[part] mesh / select / exclude`` of a part.toml (file names, as written), validated.

    Like :func:`read_part_pose`, accepts a part.toml without regions. Raises ConfigError.
    """
    path = Path(path)
    doc = _read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict):
        return {"mesh": None, "select": None, "exclude": None}
    data = {k: part[k] for k in ("mesh", "select", "exclude") if k in part}
    _reject_bools(path, _PartPoseOnly, data, doc)
    try:
        m = _PartPoseOnly.model_validate(data)
    except ValidationError as e:
        _raise_validation(path, e, doc)
        raise  # unreachable
    return {"mesh": m.mesh, "select": m.select, "exclude": m.exclude}


def read_part_pose(path: Path | str) -> Optional[PartPose]:
    """``[part.pose]`` of a part.toml, validated; None when it has none.

    Unlike :func:`load_part` this accepts a part.toml without regions yet
    (``imgpipe plan --part N`` is about to write them).

    Raises
    ------
    ConfigError : one line naming the file and the key.
    """
    path = Path(path)
    doc = _read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict) or "pose" not in part:
        return None
    data = {"pose": part["pose"]}
    _reject_bools(path, _PartPoseOnly, data, doc)
    try:
        return _PartPoseOnly.model_validate(data).pose
    except ValidationError as e:
        _raise_validation(path, e, doc)
        raise  # unreachable


def load_cell(path: Path | str) -> Cell:
    """Read and validate ``cell.toml``.

    Raises
    ------
    ConfigError : one line, ``<file>: key '<key>': <what is expected>; got <value>``.
    """
    path = Path(path)
    doc = _read_toml(path, "cell definition")
    ur = doc.get("ur_rtde")
    if doc.get("robot") == "ur_rtde" and not (isinstance(ur, dict) and ur.get("host")):
        raise ConfigError(f"{path}: key 'ur_rtde.host': missing; robot = \"ur_rtde\" needs [ur_rtde] host = \"<robot IP>\"")
    sim = doc.get("sim_camera")
    if doc.get("camera") == "sim" and isinstance(sim, dict) and sim.get("scene") == "mesh":
        mount = doc.get("mount")
        if mount is None:
            raise ConfigError(f'{path}: key \'mount\': missing; [sim_camera] scene = "mesh" needs mount = '
                              f'"camera_on_arm" or "part_in_gripper"')
        if mount == "part_in_gripper":
            for k in ("camera_pose", "grip_offset"):
                if k not in doc:
                    raise ConfigError(f"{path}: key '{k}': missing; mount = \"part_in_gripper\" with scene = \"mesh\" "
                                      f"needs [{k}] position_mm = [x, y, z], rotvec_rad = [rx, ry, rz]")
    _reject_bools(path, Cell, doc, doc)
    try:
        return Cell.model_validate({**doc, "source": path})
    except ValidationError as e:
        _raise_validation(path, e, doc)
        raise  # unreachable


@contextlib.contextmanager
def edit_toml(path: Path | str) -> Iterator[tomlkit.TOMLDocument]:
    """Edit a TOML file in place, keeping its comments and layout.

    The file is rewritten atomically (temporary file, fsync, rename, same
    permissions) only when the block exits without an exception and changed
    something; otherwise it is left untouched.

    Raises
    ------
    ConfigError : the file is missing, unreadable or not valid TOML.
    """
    from imgpipe.imageio import atomic_write_bytes

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found; nothing to edit, create it first") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text; save it as UTF-8") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror}); check its permissions") from None
    try:
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.ParseError as e:
        raise ConfigError(f"{path}: not valid TOML: {' '.join(str(e).split())}; fix the syntax") from None
    yield doc
    new = tomlkit.dumps(doc)
    if new != text:
        atomic_write_bytes(path, new.encode("utf-8"))


def load_workspace_part(ws: Workspace, part: int) -> Part:
    """Part ``part`` of workspace ``ws``: its ``calibration/part_<N>/part.toml`` with masks from ``masks/part_<N>/``."""
    return load_part(ws.part_toml(part), masks_dir=ws.masks_dir(part))


def load_workspace_cell(ws: Workspace) -> Cell:
    """The cell definition of workspace ``ws`` (its ``cell.toml``)."""
    return load_cell(ws.cell_toml)
