"""The text of a new cell.toml and part.toml, commented: what the demo cells and the fixtures write.

:func:`cell_toml_text` is a simulated cell (sim camera and sim robot, the motion settings, the
poses of its mount); :func:`part_toml_header` is a part.toml before its regions ([part], [camera],
[processing]): the demo cells, the fixtures, ``imgpipe part new`` and the workbench
(:func:`imgpipe.ui.parts.new_part`) all write it. Numbers go out with :func:`toml_list` (7 decimals),
strings with :func:`toml_string`; the loaders read both back as written.
"""

from __future__ import annotations

from typing import Optional, Sequence

import tomlkit

from imgpipe.config.schema import CameraSettings, SimRobotOptions

__all__ = ["REPEATABILITY", "toml_list", "toml_string", "cell_toml_text", "part_toml_header"]

_ROBOT = SimRobotOptions()
#: The sim robot's default repeatability (1-sigma in the tool frame), mm and deg.
REPEATABILITY = (_ROBOT.repeatability_mm, _ROBOT.repeatability_deg)


def toml_list(values: Sequence[float]) -> str:
    """A TOML array of floats, each rounded to 7 decimals: ``[0.1, -1.5708, ...]``."""
    return "[" + ", ".join(repr(round(float(v), 7)) for v in values) + "]"


def toml_string(value: str) -> str:
    """A TOML basic string, quoted and escaped: ``"stator vane"``."""
    return tomlkit.string(value).as_string()


def _pose_table(name: str, pose_mm: tuple[Sequence[float], Sequence[float]], comment: str) -> str:
    return (f"\n# {comment}\n[{name}]\nposition_mm = {toml_list(pose_mm[0])}\n"
            f"rotvec_rad = {toml_list(pose_mm[1])}\n")


def cell_toml_text(*, title: str, size: tuple[int, int], seed: int = 0, robot_seed: int = 1, delay_s: float = 0.0,
                   scene: str = "flat", defects: int = 24, mount: Optional[str] = None, repeatability_scale: float = 1.0,
                   tcp_offset: Optional[Sequence[float]] = None,
                   part_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   camera_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   grip_offset_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   light_centre_mm: Optional[Sequence[float]] = None, daemon: bool = True) -> str:
    """The cell.toml of a simulated cell (both demo cells' one template).

    ``title``: the first comment line. ``size``: sim image size, px. ``repeatability_scale``: times
    :data:`REPEATABILITY`. ``tcp_offset``: [motion] tcp_offset (m, rad); the poses: (position mm,
    rotation vector rad) for [part_pose], [camera_pose], [grip_offset] (written when given).
    ``light_centre_mm``: the tent panel's centre, base frame (a [light] table facing straight down
    with the default panel's tilt; default: none, the manual cell's panel).
    """
    mm = [round(v * repeatability_scale, 6) for v in REPEATABILITY[0]]
    deg = [round(v * repeatability_scale, 6) for v in REPEATABILITY[1]]
    mesh = scene == "mesh"
    lines = [
        f"# {title}",
        "# Both backends are announced as SIMULATED on every run. For the real cell set",
        '# camera = "gphoto2", robot = "ur_rtde" and [ur_rtde] host.',
        'camera = "sim"',
        'robot = "sim"',
    ]
    if mount is not None:
        lines.append(f'mount = "{mount}"')
    lines += [
        "",
        "[sim_camera]",
        f"seed = {seed}",
        f"width = {size[0]}",
        f"height = {size[1]}",
    ]
    if mesh:
        lines += ["# The digital twin: the part's mesh rendered at the pose the robot actually reaches.",
                  'scene = "mesh"', f"defects = {defects}"]
    else:
        lines += ['# The flat synthetic texture through the homography a missed pose causes.', 'scene = "flat"']
    lines += [
        "# Per-shot delay, s. A real 6D Mark II takes about 1.5 s per JPEG (exposure, write,",
        "# USB download); 0 keeps the demo fast. The benchmarks set the realistic value.",
        f"delay_s = {delay_s}",
        "jpeg_quality = 92",
        "",
        "[sim_robot]",
        f"seed = {robot_seed}",
        "# Repeatability error, 1-sigma per tool axis: the pose errors the registration has to recover.",
        f"repeatability_mm = {mm}",
        f"repeatability_deg = {deg}",
        "# 0 = moves take no time; 1 = real time.",
        "time_scale = 0.0",
        "",
        "[motion]",
        "# Conservative: a real arm works near people.",
        "speed_rad_s = 0.25",
        "accel_rad_s2 = 0.5",
        "# The sim needs no settling; a real arm needs about 0.5 s.",
        "settle_s = 0.0",
        "# Arrival check: every joint within this of its waypoint, rad.",
        "joint_tol_rad = 0.002",
    ]
    if tcp_offset is not None:
        lines += ["# tool0 -> the camera's optical centre, m and rad.", f"tcp_offset = {toml_list(tcp_offset)}"]
    text = "\n".join(lines) + "\n"
    if part_pose_mm is not None:
        text += _pose_table("part_pose", part_pose_mm, "Where the part stands, base frame.")
    if camera_pose_mm is not None:
        text += _pose_table("camera_pose", camera_pose_mm, "The fixed camera's optical frame (x right, y down, z forward), base frame.")
    if grip_offset_mm is not None:
        text += _pose_table("grip_offset", grip_offset_mm, "Where the gripper holds the part: the part frame in the TCP frame.")
    if light_centre_mm is not None:
        text += ("\n# The tent's bright panel, fixed in the cell (base frame, mm): its mirror image is glare.\n"
                 f'[light]\nkind = "panel"\ncentre_mm = {toml_list(light_centre_mm)}\nnormal = [0.0, -0.45, -0.893]\n'
                 "size_mm = [312.5, 312.5]\n")
    if daemon:
        text += '\n[daemon]\nhost = "127.0.0.1"\nport = 5077\n'
    return text


def part_toml_header(part_id: int, name: str, *, comments: Sequence[str] = (), mesh: Optional[str] = None,
                     pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                     camera: CameraSettings = CameraSettings()) -> list[str]:
    """The lines of a part.toml before its regions: the ``comments`` (each a ``# `` line), [part]
    (id, name, mesh, pose: position mm, rotation vector rad), [camera] (``camera``'s aperture,
    shutterspeed and iso; default F/22, 1/100 s, ISO 5000), [processing] (500x500 outputs, the model
    chosen per region, stretched)."""
    out = [f"# {c}" for c in comments] + ["[part]", f"id = {part_id}", f"name = {toml_string(name)}"]
    if mesh is not None:
        out.append(f"mesh = {toml_string(mesh)}")
    if pose_mm is not None:
        out.append(f"pose = {{ position_mm = {toml_list(pose_mm[0])}, rotvec_rad = {toml_list(pose_mm[1])} }}")
    return out + ["", "[camera]", f"aperture = {toml_string(camera.aperture)}",
                  f"shutterspeed = {toml_string(camera.shutterspeed)}", f"iso = {toml_string(camera.iso)}", "",
                  "[processing]", "output_size = [500, 500]", 'model = "auto"', 'aspect = "stretch"', ""]
