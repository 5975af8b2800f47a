"""The cell's geometry, resolved once: the mount, the camera's tool offset and the part's pose.

One resolver (:func:`cell_geometry`) for ``imgpipe plan``, the workbench and the twin, so the
precedence of where a pose comes from is written once:

- the part pose (camera_on_arm): a command-line override, else part.toml ``[part.pose]``, else
  cell.toml ``[part_pose]``;
- the tool (tool0 -> camera optical centre, m and rad): an override, else cell.toml
  ``[motion] tcp_offset``. There is no default: a camera-on-arm cell must state it (the schema
  refuses ``mount = "camera_on_arm"`` without it), since a guessed 150 mm tool scales every shot;
- the fixed camera and the grip (part_in_gripper): cell.toml ``[camera_pose]`` and ``[grip_offset]``.

:func:`check_planned_for` refuses a part whose waypoints were planned for another mount or tool
than the cell's (part.toml ``[part.planned_for]``, written by ``imgpipe plan --part``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from imgpipe.config.load import read_part_pose
from imgpipe.config.schema import Cell, LightOptions, MotionOptions, Part, PartPose, PlannedFor
from imgpipe.errors import ConfigError

__all__ = ["Pose", "CellGeometry", "cell_geometry", "check_planned_for", "CANON_IMAGE_PX"]

#: (position mm (3,), rotation vector rad (3,)).
Pose = tuple[tuple[float, float, float], tuple[float, float, float]]

#: The Canon EOS 6D Mark II's full-size JPEG, px.
CANON_IMAGE_PX = (6240, 4160)

#: Two tool offsets or poses closer than these are the same (m or mm, and rad): what part.toml's
#: 6 written digits keep.
_SAME_M, _SAME_MM, _SAME_RAD = 1e-5, 1e-2, 1e-5


def _pose(p: Optional[PartPose]) -> Optional[Pose]:
    return None if p is None else (tuple(p.position_mm), tuple(p.rotvec_rad))


@dataclass(frozen=True)
class CellGeometry:
    """Where the camera and the part are, for one part in one cell.

    ``mount``: "camera_on_arm" | "part_in_gripper" | None (a cell that states none: the camera on
    the arm, as before mounts were named). ``tool``: tool0 -> camera optical centre [x, y, z, rx,
    ry, rz] (m, rad), None when unknown. ``part_pose``: the part in the base frame (camera_on_arm)
    and ``part_pose_from``, where it was read. ``camera_pose``, ``grip_offset``: part_in_gripper's
    fixed camera (its optical frame in the base frame) and the part frame in the TCP frame.
    ``image_px``: the camera's image size (the sim camera's configured size, else the Canon's).
    ``light``: the tent's light (cell.toml ``[light]``).
    """

    mount: Optional[str] = None
    tool: Optional[tuple[float, ...]] = None
    part_pose: Optional[Pose] = None
    part_pose_from: str = ""
    camera_pose: Optional[Pose] = None
    grip_offset: Optional[Pose] = None
    image_px: tuple[int, int] = CANON_IMAGE_PX
    light: LightOptions = LightOptions()
    #: The cell's ``[motion]``: the moveJ speed and acceleration the route's times are planned with.
    motion: MotionOptions = MotionOptions()

    @property
    def gripper(self) -> bool:
        """True in the manual cell: the arm holds the part under the fixed camera."""
        return self.mount == "part_in_gripper"

    def planned_for(self) -> dict:
        """``[part.planned_for]`` as plain TOML values: what the waypoints planned here assume."""
        d: dict = {"mount": self.mount or "camera_on_arm"}
        if self.gripper:
            for k in ("camera_pose", "grip_offset"):
                pos, rot = getattr(self, k)
                d[k] = {"position_mm": [round(float(x), 3) for x in pos], "rotvec_rad": [round(float(x), 6) for x in rot]}
        elif self.tool is not None:
            d["tcp_offset"] = [round(float(x), 6) for x in self.tool]
        return d


def cell_geometry(
    cell: Optional[Cell],
    *,
    part_toml: Optional[Path] = None,
    part_pose: Optional[Pose] = None,
    part_pose_from: str = "--part-pose",
    tool: Optional[tuple[float, ...]] = None,
) -> CellGeometry:
    """Resolve the geometry of one part in ``cell`` (None: no cell.toml, only the overrides count).

    ``part_toml``: the part's part.toml (its ``[part.pose]``, when it exists); ``part_pose``,
    ``tool``: overrides (the command line's ``--part-pose``, ``--tool``), named ``part_pose_from``.

    Raises
    ------
    ConfigError : a part.toml whose ``[part.pose]`` is invalid (one line naming the key).
    """
    pose, src = part_pose, part_pose_from if part_pose is not None else ""
    if pose is None and part_toml is not None and Path(part_toml).is_file():
        pp = read_part_pose(part_toml)
        if pp is not None:
            pose, src = _pose(pp), str(part_toml)
    if pose is None and cell is not None and cell.part_pose is not None:
        pose, src = _pose(cell.part_pose), f"{cell.source or 'cell.toml'} [part_pose]"
    if tool is None and cell is not None and cell.motion.tcp_offset is not None:
        tool = tuple(cell.motion.tcp_offset)
    size = CANON_IMAGE_PX
    if cell is not None and cell.camera == "sim":
        size = (cell.sim_camera.width, cell.sim_camera.height)
    return CellGeometry(
        mount=None if cell is None else cell.mount, tool=None if tool is None else tuple(float(v) for v in tool),
        part_pose=pose, part_pose_from=src,
        camera_pose=None if cell is None else _pose(cell.camera_pose),
        grip_offset=None if cell is None else _pose(cell.grip_offset), image_px=size,
        light=LightOptions() if cell is None else cell.light, motion=MotionOptions() if cell is None else cell.motion)


def _close(a, b, tol_t: float, n_t: int) -> bool:
    return all(abs(float(x) - float(y)) <= (tol_t if i < n_t else _SAME_RAD) for i, (x, y) in enumerate(zip(a, b)))


def _pose_close(a: Optional[PartPose], b: Optional[Pose]) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return _close((*a.position_mm, *a.rotvec_rad), (*b[0], *b[1]), _SAME_MM, 3)


def check_planned_for(part: Part, cell: Cell) -> None:
    """Refuse, in one line, a part whose waypoints were planned for another mount or tool than ``cell``'s.

    Parts without ``[part.planned_for]`` (waypoints taught by hand) pass: the operator taught them in this cell.

    Raises
    ------
    ConfigError : naming part.toml's key, what differs, and what to do.
    """
    pf: Optional[PlannedFor] = part.planned_for
    if pf is None:
        return
    geo = cell_geometry(cell)
    mount = geo.mount or "camera_on_arm"
    fix = (f"re-plan the part for this cell (imgpipe plan MESH --part {part.id} --force) "
           "or restore the cell.toml it was planned for")
    key = f"{part.source}: key 'part.planned_for"
    if pf.mount != mount:
        raise ConfigError(f"{key}.mount': the waypoints were planned for mount {pf.mount!r}, "
                          f"but cell.toml has mount {mount!r}; {fix}")
    if mount == "camera_on_arm" and pf.tcp_offset is not None and geo.tool is not None:
        if not _close(pf.tcp_offset, geo.tool, _SAME_M, 3):
            raise ConfigError(f"{key}.tcp_offset': the waypoints were planned with tool {list(pf.tcp_offset)} (m, rad), "
                              f"but cell.toml [motion] tcp_offset is {list(geo.tool)}; {fix}")
    if mount == "part_in_gripper":
        for k in ("camera_pose", "grip_offset"):
            if getattr(pf, k) is not None and not _pose_close(getattr(pf, k), getattr(geo, k)):
                raise ConfigError(f"{key}.{k}': the waypoints were planned with another [{k}] than cell.toml's; {fix}")

