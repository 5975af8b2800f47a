"""Loading: part.toml and cell.toml from disk into the schema's models.

The TOML is read once, reshaped into the models' fields (file names joined
to their folders, a mask value turned into a MaskSpec, region limits merged
over the part's), validated, and every problem is raised as one
:class:`~imgpipe.errors.ConfigError` line naming the file and the key.
"""

from __future__ import annotations

import difflib
import os
import tomllib
from pathlib import Path
from typing import Any, Optional

from pydantic import TypeAdapter, ValidationError

from imgpipe.config.messages import MASK_EXPECTED, raise_validation, reject_bools, reject_non_finite, show_value, toml_key
from imgpipe.config.schema import EXPECT, PART_KEYS, PART_TABLES, Cell, Limits, Part, PartPose, PartPoseOnly
from imgpipe.core.masks import MaskError, check_geometry
from imgpipe.errors import ConfigError
from imgpipe.imageio import ImageError, image_size
from imgpipe.workspace import Workspace, parse_part_folder, part_folder

__all__ = ["read_toml", "load_part", "load_cell", "read_part_pose", "load_workspace_part", "load_workspace_cell"]


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The parsed TOML file ``path`` (``what`` it is, for messages: "part definition").

    Raises
    ------
    ConfigError : missing, a folder, unreadable, not UTF-8 or not valid TOML.
    """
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



def _mask_spec(value: Any, masks_dir: Path) -> Any:
    """The user's mask value as MaskSpec fields, or None when it is none of the four forms."""
    if isinstance(value, str) and value.strip():
        return {"kind": "image", "path": masks_dir / value}
    if isinstance(value, dict):
        kinds = [k for k in ("rect", "circle", "polygon") if k in value]
        if len(kinds) == 1 and len(value) == 1:
            return {"kind": kinds[0], kinds[0]: value[kinds[0]]}
    return None


def _stays_inside(name: str) -> bool:
    """Whether file name ``name`` (relative to its folder) names a file inside that folder: not absolute, no escaping ``..``."""
    if Path(name).is_absolute():
        return False
    norm = os.path.normpath(name)
    return norm not in (".", "..") and not norm.startswith(".." + os.sep)


def _refuse_escape(path: Path, doc: dict[str, Any], loc: tuple[Any, ...], name: str, folder: Path, what: str) -> None:
    """Refuse file name ``name`` unless it names a file inside ``folder``, also once symbolic links are followed.

    The name itself must not leave the folder (absolute, ``..``), and the path it resolves to must not
    either: a link (the file, or a folder on the way) to somewhere outside would have processing read, and
    the report show, a file the part's folder does not hold. The message names the link's target, never
    the target's bytes.
    """
    shown = f"{folder.parent.name}/{folder.name}/"
    if "\0" in name:
        # No file system takes a NUL in a name; every later open would fail with a traceback ("embedded null byte").
        escaped = show_value(name).replace("\0", "\\u0000")
        raise ConfigError(
            f"{path}: key '{toml_key(loc, doc)}': {escaped} contains a NUL character (\\u0000); expected a plain "
            f"{what} file name inside {shown}: remove the \\u0000"
        )
    if not _stays_inside(name):
        raise ConfigError(
            f"{path}: key '{toml_key(loc, doc)}': {show_value(name)} leaves {shown}; "
            f"expected a {what} file name inside {shown} (no absolute path, no '..')"
        )
    try:
        real, home = (folder / name).resolve(), folder.resolve()
    except (OSError, RuntimeError):  # a symbolic link loop (RuntimeError before Python 3.13)
        raise ConfigError(
            f"{path}: key '{toml_key(loc, doc)}': {show_value(name)} in {shown} is a symbolic link that cannot be "
            f"followed (a loop?); expected a {what} file there, replace the link by the file"
        ) from None
    if home not in real.parents:
        raise ConfigError(
            f"{path}: key '{toml_key(loc, doc)}': {show_value(name)} is a symbolic link (or lies in a linked folder) "
            f"leading out of {shown} to {real}; expected a {what} file inside {shown}: copy it there instead of linking"
        )


_sizes: dict[tuple[str, int, int], tuple[int, int]] = {}


def _header_size(path: Path) -> Optional[tuple[int, int]]:
    """(width, height) px of an image from its header, or None when it is missing or unreadable (reported where it is used)."""
    try:
        st = path.stat()
    except OSError:
        return None
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _sizes:
        try:
            _sizes[key] = image_size(path)
        except ImageError:
            return None
    return _sizes[key]


def _check_masks_fit(path: Path, part: Part, doc: dict[str, Any]) -> None:
    """Each region's rect, circle or polygon against its calibration image's size, where the image exists:
    it must keep at least one pixel of it (what processing would otherwise find per shot).

    Image masks are data files like the calibration images: their size and
    content are checked where they are read (processing, ``masks preview``).
    """
    for idx, r in enumerate(part.regions):
        if r.mask is None or r.mask.kind == "image" or r.calibration is None:
            continue
        size = _header_size(r.calibration)
        if size is None:
            continue
        try:
            check_geometry(r.mask, size)
        except MaskError:
            raise ConfigError(
                f"{path}: key '{toml_key(('regions', idx, 'mask'), doc)}': the {r.mask.kind} lies outside the "
                f"{size[0]}x{size[1]} px calibration image {r.calibration.name}; expected it to keep pixels inside "
                f"(calibration px, x right, y down, 0..{size[0] - 1} x 0..{size[1] - 1}); "
                f"got {show_value(doc['region'][idx]['mask'])}"
            ) from None


def _valid(tp: Any, data: Any) -> bool:
    try:
        TypeAdapter(tp).validate_python(data)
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

    A region's ``limits = {...}`` overrides single keys of ``[processing.limits]``;
    the keys it leaves out come from there (not from the defaults).

    Where a region's calibration image exists, a rect, circle or polygon mask is
    checked against the image's size (read from its header): it must keep at
    least one pixel of it. Regions may lack
    ``calibration`` and ``mask`` (a part being set up): see :meth:`Part.not_ready`.
    File names must stay inside the part's calibration and masks folders.
    ``draft=True`` (the workbench, a part built step by step) also accepts no regions yet.

    Parameters
    ----------
    path : path to ``calibration/part_<N>/part.toml``.
    masks_dir : where mask images are; default ``<workspace>/masks/part_<N>/``
        where the workspace is two levels above ``path``.
    draft : accept a part with no regions yet.

    Raises
    ------
    ConfigError : one line, ``<file>: key '<key>': <what is expected>; got <value>``.
    """
    path = Path(path)
    doc = read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict):
        raise ConfigError(f"{path}: key 'part': missing table [part]; expected [part] with id = <N> and name = \"...\"")
    tables = ("part", *PART_TABLES, "region")
    for k in sorted(doc):
        if k not in tables:
            raise _unknown(path, k, tables, "table")
    for k in sorted(part):
        if k not in PART_KEYS:
            raise _unknown(path, f"part.{k}", PART_KEYS)
    reject_non_finite(path, doc)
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
            raise ConfigError(f"{path}: key 'region[{idx + 1}]': expected a [[region]] table; got {show_value(r)}")
        r = dict(r)
        cal = r.get("calibration")
        if isinstance(cal, str):
            if not cal.strip():
                key = toml_key(("regions", idx, "calibration"), doc)
                raise ConfigError(f"{path}: key '{key}': expected {EXPECT[('Region', 'calibration')]}; got \"\"")
            _refuse_escape(path, doc, ("regions", idx, "calibration"), cal, cal_dir, "calibration image")
            r["calibration"] = cal_dir / cal
        if "mask" in r:
            if isinstance(r["mask"], str) and r["mask"].strip():
                _refuse_escape(path, doc, ("regions", idx, "mask"), r["mask"], mdir, "mask image")
            spec = _mask_spec(r["mask"], mdir)
            if spec is None:
                key = toml_key(("regions", idx, "mask"), doc)
                raise ConfigError(f"{path}: key '{key}': {MASK_EXPECTED}; got {show_value(r['mask'])}")
            r["mask"] = spec
        if isinstance(r.get("limits"), dict) and isinstance(part_limits, dict) and _valid(Limits, part_limits):
            r["limits"] = {**part_limits, **r["limits"]}  # (invalid part limits are reported there)
        regions.append(r)
    mesh = part.get("mesh")
    if isinstance(mesh, str):
        if not mesh.strip():
            raise ConfigError(f"{path}: key 'part.mesh': expected {EXPECT[('Part', 'mesh')]}; got \"\"")
        _refuse_escape(path, doc, ("mesh",), mesh, cal_dir, "mesh")
    for key in ("select", "exclude"):
        if isinstance(part.get(key), str):
            _refuse_escape(path, doc, (key,), part[key], cal_dir, "selection file")
    data = {
        **{k: v for k, v in part.items() if k in PART_KEYS},
        **({"mesh": cal_dir / mesh} if isinstance(mesh, str) else {}),
        **{k: doc[k] for k in PART_TABLES if k in doc},
        "regions": regions,
        "source": path,
        "calibration_dir": cal_dir,
        "masks_dir": mdir,
    }
    reject_bools(path, Part, data, doc)
    try:
        p = Part.model_validate(data)
    except ValidationError as e:
        raise_validation(path, e, doc, Part)
    first: dict[int, int] = {}
    for idx, r in enumerate(p.regions):
        if r.id in first:
            raise ConfigError(
                f"{path}: key '{toml_key(('regions', idx, 'id'), doc)}': id {r.id} is already used by "
                f"region[{first[r.id] + 1}]; expected a unique id per [[region]]"
            )
        first[r.id] = idx
        if r.setup is not None and r.setup > len(p.setup):
            raise ConfigError(
                f"{path}: key '{toml_key(('regions', idx, 'setup'), doc)}': set-up {r.setup} is not one of the "
                f"{len(p.setup)} [[part.setup]] table(s); expected 1..{len(p.setup)} (or plan again with --setups)"
            )
    folder = path.parent.name
    folder_id = parse_part_folder(folder)
    if folder_id is not None and folder != part_folder(p.id):
        raise ConfigError(
            f"{path}: key 'part.id': {p.id} does not match the folder {folder}; "
            f"expected id = {folder_id} (or rename the folder to {part_folder(p.id)})"
        )
    _check_masks_fit(path, p, doc)
    return p


def read_part_plan_keys(path: Path | str) -> dict[str, Optional[str]]:
    """``[part] mesh / select / exclude`` of a part.toml (file names, as written), validated.

    Like :func:`read_part_pose`, accepts a part.toml without regions. Raises ConfigError.
    """
    path = Path(path)
    doc = read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict):
        return {"mesh": None, "select": None, "exclude": None}
    data = {k: part[k] for k in ("mesh", "select", "exclude") if k in part}
    for k, v in data.items():
        if isinstance(v, str) and v.strip():
            _refuse_escape(path, doc, (k,), v, path.parent, "mesh" if k == "mesh" else "selection file")
    reject_bools(path, PartPoseOnly, data, doc)
    try:
        m = PartPoseOnly.model_validate(data)
    except ValidationError as e:
        raise_validation(path, e, doc, PartPoseOnly)
    return {"mesh": m.mesh, "select": m.select, "exclude": m.exclude}


def read_part_setups(path: Path | str) -> tuple[PartPose, ...]:
    """``[[part.setup]]`` of a part.toml (fixture set-ups, base frame), validated; () when it has none.
    Like :func:`read_part_pose`, accepts a part.toml without regions. Raises ConfigError."""
    path = Path(path)
    doc = read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict) or "setup" not in part:
        return ()
    reject_non_finite(path, {"part": {"setup": part["setup"]}})
    data = {"setup": part["setup"]}
    reject_bools(path, PartPoseOnly, data, doc)
    try:
        return PartPoseOnly.model_validate(data).setup
    except ValidationError as e:
        raise_validation(path, e, doc, PartPoseOnly)


def read_part_pose(path: Path | str) -> Optional[PartPose]:
    """``[part.pose]`` of a part.toml, validated; None when it has none.

    Unlike :func:`load_part` this accepts a part.toml without regions yet
    (``imgpipe plan --part N`` is about to write them).

    Raises
    ------
    ConfigError : one line naming the file and the key.
    """
    path = Path(path)
    doc = read_toml(path, "part definition")
    part = doc.get("part")
    if not isinstance(part, dict) or "pose" not in part:
        return None
    reject_non_finite(path, {"part": {"pose": part["pose"]}})
    data = {"pose": part["pose"]}
    reject_bools(path, PartPoseOnly, data, doc)
    try:
        return PartPoseOnly.model_validate(data).pose
    except ValidationError as e:
        raise_validation(path, e, doc, PartPoseOnly)


def load_cell(path: Path | str) -> Cell:
    """Read and validate ``cell.toml``.

    Raises
    ------
    ConfigError : one line, ``<file>: key '<key>': <what is expected>; got <value>``.
    """
    path = Path(path)
    doc = read_toml(path, "cell definition")
    reject_non_finite(path, doc)
    ur = doc.get("ur_rtde")
    if doc.get("robot") == "ur_rtde" and not (isinstance(ur, dict) and ur.get("host")):
        raise ConfigError(f"{path}: key 'ur_rtde.host': missing; robot = \"ur_rtde\" needs [ur_rtde] host = \"<robot IP>\"")
    sim = doc.get("sim_camera")
    mount = doc.get("mount")
    if doc.get("camera") == "sim" and isinstance(sim, dict) and sim.get("scene") == "mesh" and mount is None:
        raise ConfigError(f'{path}: key \'mount\': missing; [sim_camera] scene = "mesh" needs mount = '
                          f'"camera_on_arm" or "part_in_gripper"')
    # One source for the cell's geometry: plan, the workbench, the robot and the twin all read these.
    if mount == "part_in_gripper":
        for k in ("camera_pose", "grip_offset"):
            if k not in doc:
                raise ConfigError(f"{path}: key '{k}': missing; mount = \"part_in_gripper\" needs [{k}] "
                                  f"position_mm = [x, y, z], rotvec_rad = [rx, ry, rz] (the fixed camera's optical frame "
                                  f"in the base frame; the part frame in the TCP frame)")
    motion = doc.get("motion")
    if mount == "camera_on_arm" and not (isinstance(motion, dict) and "tcp_offset" in motion):
        raise ConfigError(f"{path}: key 'motion.tcp_offset': missing; mount = \"camera_on_arm\" needs the camera's optical "
                          "centre in the tool0 frame, [x, y, z, rx, ry, rz] in m and rad, e.g. tcp_offset = "
                          "[0.0, 0.0, 0.15, 0.0, 0.0, 0.0] for a camera 150 mm beyond the flange; measure it on your cell")
    reject_bools(path, Cell, doc, doc)
    try:
        return Cell.model_validate({**doc, "source": path})
    except ValidationError as e:
        raise_validation(path, e, doc, Cell)




def load_workspace_part(ws: Workspace, part: int) -> Part:
    """Part ``part`` of workspace ``ws``: its ``calibration/part_<N>/part.toml`` with masks from ``masks/part_<N>/``."""
    return load_part(ws.part_toml(part), masks_dir=ws.masks_dir(part))


def load_workspace_cell(ws: Workspace) -> Cell:
    """The cell definition of workspace ``ws`` (its ``cell.toml``)."""
    return load_cell(ws.cell_toml)
