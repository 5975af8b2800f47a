"""``imgpipe doctor``: check a cell before its first run and say what to fix.

Each check gives :class:`Item` values (``ok`` / ``warn`` / ``fail``, what was
found, what to do). A check whose precondition failed (no camera on USB, no
link to the robot) is left out rather than reported as a second problem.

Devices are reached only through the backends' public methods:

- the camera (:class:`~imgpipe.camera.gphoto2.Gphoto2Camera`): found on USB,
  claimed, the mode dial on M, the lens on MF, the exposure set and read back,
  the capture target and room for shots (host RAM for "Internal RAM", the card's
  available shots for "Memory card"). It sets the exposure, as every run does;
  it never releases the shutter.
- the robot (:class:`~imgpipe.robot.ur.URRobot`): only the RTDE receive
  interface and the dashboard (:meth:`~imgpipe.robot.ur.URRobot.connect_readonly`).
  ur_rtde's control interface is never constructed, since its constructor stops
  any running program and uploads ur_rtde's script; so nothing can move the arm,
  and the TCP is estimated from the actual joints and TCP pose instead of
  ``getTCPOffset`` (a control-interface call).
- the rest: EGL for the twin, the durable-write speed of the workspace's
  disk, and the workspace's layout.

A sim cell runs the checks that make sense for it, each device saying SIMULATED.
"""

from __future__ import annotations

import os
import textwrap
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Sequence

import numpy as np

from imgpipe.config import CameraSettings, Cell, ConfigError, load_workspace_cell, load_workspace_part
from imgpipe.workspace import Workspace

__all__ = ["Item", "OK", "WARN", "FAIL", "run", "workspace_checks", "camera_checks", "robot_checks",
           "twin_check", "disk_check", "tcp_estimate", "pose_distance", "exit_code", "format_items"]

OK, WARN, FAIL = "ok", "warn", "fail"

#: A shot's size at most (RAW + Large Fine JPEG from a 6D Mark II), MB.
SHOT_MB = 55.0
#: Host RAM below which a RAM-target camera fails, MB: libgphoto2 holds each shot in this process
#: while imgpipe saves it (the cache copy and the download buffer), with room for the rest of the run.
RAM_FAIL_MB = 256.0
#: ... and below which it warns, MB (about 20 shots' worth: processing in parallel needs memory too).
RAM_WARN_MB = 1024.0
#: Card space below which a card-target camera warns, in shots at the current image format.
CARD_WARN_SHOTS = 50
#: Durable-write speed below which the disk warns, MB/s: a shot arrives over USB 2.0 at about 25 MB/s,
#: and a slower disk makes saving (temporary file, fsync, rename) hold up the next shot.
DISK_WARN_MB_S = 25.0
#: Bytes written by the disk check, MB (a few, so it takes well under a second on a healthy disk).
DISK_TEST_MB = 8
#: How far the TCP estimated over receive may lie from [motion] tcp_offset and still match, m and rad.
#: The estimate uses the nominal UR5e DH model while the controller's TCP pose uses its calibrated one
#: (a few mm and mrad apart); a camera offset left off the pendant is 5-20 cm.
TCP_TOL_M, TCP_TOL_RAD = 0.010, 0.02
#: The PolyScope version from which the dashboard can tell remote control (ur_rtde dashboard_client.cpp).
REMOTE_QUERY_SINCE = (5, 6)
#: Process names (/proc/<pid>/comm, cut at 15 characters) of gvfs's gphoto2 monitor, which claims cameras.
GVFS_COMM = ("gvfs-gphoto2-vo",)


@dataclass(frozen=True)
class Item:
    """One check's result: ``check`` (e.g. "camera mode"), ``status`` (ok, warn, fail), what was found, what to do."""

    check: str
    status: str
    message: str
    fix: str = ""

    def as_dict(self) -> dict[str, str]:
        return asdict(self)


def exit_code(items: Iterable[Item]) -> int:
    """0 when nothing failed (warnings allowed), 1 when an item failed."""
    return 1 if any(i.status == FAIL for i in items) else 0


# --------------------------------------------------------------------------- the whole cell


def run(
    ws: Workspace,
    *,
    part: Optional[int] = None,
    gp: Any = None,
    rtde: Any = None,
    renderer: Optional[Callable[[], str]] = None,
    proc: Path = Path("/proc"),
    disk_mb: int = DISK_TEST_MB,
    clock: Callable[[], float] = time.perf_counter,
) -> list[Item]:
    """Every check of the workspace ``ws``'s cell, in report order.

    Parameters
    ----------
    part : use this part's ``[camera]`` exposure; None: the default (F/22, 1/100 s, ISO 5000).
    gp, rtde : stand-ins for the ``gphoto2`` module and the ur_rtde classes (tests); None: the real ones.
    renderer : returns the twin's OpenGL renderer (default :func:`imgpipe.sim.renderer_info`).
    proc : the proc filesystem (process names for the gvfs check, ``meminfo`` for free RAM).
    disk_mb : MB written by the disk check.
    clock : seconds, for the disk check's speed.

    Raises
    ------
    ConfigError : the workspace folder does not exist, or ``part`` is not one of its parts or does not load
        (bad input, exit 2).
    """
    if not ws.root.is_dir():
        raise ConfigError(f"{ws.root}: no such folder; pass the workspace with --workspace")
    if part is not None:
        if part not in ws.parts():
            raise ConfigError(f"{ws.part_toml(part)}: no such part; the workspace has parts "
                              f"{', '.join(map(str, ws.parts())) or '(none)'}")
        settings = load_workspace_part(ws, part).camera
    else:
        settings = CameraSettings()
    items, cell = workspace_checks(ws)
    if cell is not None:
        items += camera_checks(cell, ws, settings, gp=gp, proc=proc)
        items += robot_checks(cell, rtde=rtde)
    items.append(twin_check(cell, renderer=renderer))
    items.append(disk_check(ws.root, mb=disk_mb, clock=clock))
    return items


# --------------------------------------------------------------------------- workspace


def workspace_checks(ws: Workspace) -> tuple[list[Item], Optional[Cell]]:
    """cell.toml loads, each part.toml loads, each region's calibration image and image mask exist.

    Returns the items and the cell (None when cell.toml does not load: no device can be checked).
    """
    items: list[Item] = []
    cell: Optional[Cell] = None
    if not ws.cell_toml.is_file():
        items.append(Item("workspace cell", FAIL, f"{ws.cell_toml}: not found",
                          "run in the workspace folder or pass --workspace; a cell.toml names the camera and robot "
                          "(README: Choosing the devices)"))
    else:
        try:
            cell = load_workspace_cell(ws)
            items.append(Item("workspace cell", OK, f"cell.toml loads: camera {cell.camera}, robot {cell.robot}, "
                                                    f"mount {cell.mount or '(none)'}"))
        except ConfigError as e:
            items.append(Item("workspace cell", FAIL, str(e), "fix cell.toml as the message says"))
    parts = ws.parts()
    if not parts:
        items.append(Item("workspace parts", WARN, f"no calibration/part_<N>/part.toml in {ws.root}",
                          "create one with 'imgpipe part new N --name NAME'"))
    for n in parts:
        items += _part_items(ws, n)
    return items, cell


def _part_items(ws: Workspace, n: int) -> list[Item]:
    check = f"workspace part {n}"
    try:
        p = load_workspace_part(ws, n)
    except ConfigError as e:
        return [Item(check, FAIL, str(e), f"fix calibration/part_{n}/part.toml as the message says")]
    unset = [r.id for r in p.regions if not r.ready]
    no_cal = [r.id for r in p.regions if r.calibration is not None and not Path(r.calibration).is_file()]
    no_mask = [r.id for r in p.regions if r.mask is not None and r.mask.kind == "image" and not Path(r.mask.path).is_file()]
    out = []
    if no_mask:
        out.append(Item(check, FAIL, f"mask images missing for region{_ids(no_mask)} (masks/part_{n}/)",
                        "draw them in the workbench ('imgpipe ui'), or give the region a rect, circle or polygon mask in part.toml"))
    if no_cal:
        out.append(Item(check, WARN, f"calibration images missing for region{_ids(no_cal)} "
                                     f"(calibration/part_{n}/); processing needs them",
                        f"shoot them with 'imgpipe calibrate --part {n}'"))
    if unset:
        out.append(Item(check, WARN, f"region{_ids(unset)} not set up yet (calibration or mask key unset)",
                        p.not_ready(unset[0]) or ""))
    if not out:
        out.append(Item(check, OK, f"part.toml loads; {len(p.regions)} region(s), each with its calibration "
                                   "image and mask"))
    return out


def _ids(ids: Sequence[int]) -> str:
    """" 3" or "s 1-4, 7" (for "region" + this): runs of consecutive ids as ranges."""
    if len(ids) == 1:
        return f" {ids[0]}"
    runs: list[list[int]] = []
    for i in sorted(ids):
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return "s " + ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


# --------------------------------------------------------------------------- camera


def camera_checks(cell: Cell, ws: Workspace, settings: CameraSettings, *, gp: Any = None,
                  proc: Path = Path("/proc")) -> list[Item]:
    """The camera of ``cell``: found, claimed, mode M, lens MF, ``settings`` set and read back, target, room."""
    from imgpipe.camera import CameraError, make_camera

    if cell.camera == "sim":
        return _sim_camera_checks(cell, ws, settings)
    from imgpipe.camera.gphoto2 import MANUAL, MANUAL_FOCUS, RAM_TARGET, list_cameras, load_gphoto2
    from imgpipe.capture import daemon

    up = daemon.running(ws)
    if up:
        return [Item("camera usb", WARN, f"REAL camera not checked: the imgpipe daemon on {up[0]}:{up[1]} owns it "
                                         "(libgphoto2 allows one claimant)",
                     "stop the daemon (SIGTERM / Ctrl-C) and run imgpipe doctor again")]
    try:
        gp = gp or load_gphoto2()
        cams = list_cameras(gp)
    except CameraError as e:
        return [Item("camera usb", FAIL, str(e), "install the camera extra: pip install 'imgpipe[camera]'"
                     if e.code == "not_found" else "check the USB cable and libgphoto2's installation")]
    if not cams:
        return [Item("camera usb", FAIL, "REAL camera: none detected on USB",
                     "check the USB cable, that the camera is on and not asleep (auto power off), then try again")]
    items = [Item("camera usb", OK, "REAL camera: " + "; ".join(f"{m} at {p}" for m, p in cams))]
    cam = make_camera(cell, workspace=ws, gp=gp)
    try:
        try:
            cam.open()
        except CameraError as e:
            items.append(_open_failure(e))
            return items
        gvfs = _gvfs_running(proc)
        if gvfs:
            items.append(Item("camera claim", WARN, f"claimed {cam.model} at {cam.port}, but gvfs's gphoto2 monitor "
                                                    f"runs (pid {gvfs}): it grabs the camera after a replug or USB "
                                                    "reset, and imgpipe's reconnect then fails with -53",
                              "systemctl --user mask --now gvfs-gphoto2-volume-monitor"))
        else:
            items.append(Item("camera claim", OK, f"claimed {cam.model} at {cam.port}"))
        try:
            now = cam.read_settings()
            focus = cam.focus_mode()
        except CameraError as e:
            items.append(Item("camera mode", FAIL, str(e), "check the camera (awake, not in a menu), then try again"))
            return items
        mode = now.get("autoexposuremode")
        if mode == MANUAL:
            items.append(Item("camera mode", OK, "the mode dial is on M"))
        else:
            items.append(Item("camera mode", FAIL, f"the mode dial is on {mode!r}, not M: imgpipe refuses to shoot",
                              "turn the mode dial to M"))
        if focus is None:
            items.append(Item("camera lens", WARN, "the body reports no focus mode: cannot tell AF from MF",
                              "set the lens's focus switch to MF and focus it on the part"))
        elif focus in MANUAL_FOCUS:
            items.append(Item("camera lens", OK, "the lens is on MF"))
        else:
            items.append(Item("camera lens", FAIL, f"the lens is on AF (focus mode {focus!r}): autofocus may not "
                                                   "lock on bare metal, and the shutter then does not release (-1)",
                              "set the lens's focus switch to MF and focus it on the part"))
        want = (f"f/{settings.aperture}, {settings.shutterspeed} s, ISO {settings.iso}"
                + (f", {settings.imageformat}" if settings.imageformat else ""))
        if mode != MANUAL:
            return items  # the body takes no shutter speed or aperture outside M: the mode line says it
        try:
            got = cam.apply_settings(settings)
        except CameraError as e:
            items.append(Item("camera exposure", FAIL, str(e),
                              "list the body's choices with 'imgpipe camera config' and fix [camera] in part.toml "
                              "(or fit the lens the part was calibrated with)"))
            return items
        items.append(Item("camera exposure", OK, f"{want} set and read back"))
        target = got.get("capturetarget", "")
        fmt = got.get("imageformat", "")
        if target == RAM_TARGET:
            items.append(Item("camera target", OK, f"{RAM_TARGET}: each shot ({fmt}) comes straight to this PC"))
            items.append(_host_ram(proc))
        else:
            kept = "deleted there after" if cell.gphoto2.delete_after_download else "kept there after"
            items.append(Item("camera target", OK, f"{target or '(unknown)'}: each shot ({fmt}) is written to the "
                                                   f"card, then downloaded ({kept})"))
            try:
                left = cam.available_shots()
            except CameraError as e:
                left, why = None, str(e)
            else:
                why = "the body does not report available shots"
            if left is None:
                items.append(Item("camera space", WARN, why, "check the card on the camera's display"))
            elif left <= 0:
                items.append(Item("camera space", FAIL, "the card is full, locked or missing (0 shots left)",
                                  "insert an empty, unlocked card, or set capturetarget = \"Internal RAM\" in "
                                  "[camera]"))
            elif left < CARD_WARN_SHOTS:
                items.append(Item("camera space", WARN, f"the card holds {left} more shots at this format",
                                  "free the card, or set capturetarget = \"Internal RAM\" in [camera]"))
            else:
                items.append(Item("camera space", OK, f"the card holds {left} more shots at this format"))
        return items
    finally:
        cam.close()


def _open_failure(e: Any) -> Item:
    if e.code == "claim":
        return Item("camera claim", FAIL, "could not claim the camera (-53): another program holds it, on a "
                                          "desktop usually gvfs's gphoto2 volume monitor",
                    "gio mount -s gphoto2; systemctl --user mask --now gvfs-gphoto2-volume-monitor; close "
                    "Shotwell/digiKam/darktable and other gphoto2 programs, then try again")
    if e.code == "permission":
        return Item("camera claim", FAIL, "this user may not open the camera's USB device (-7 at init)",
                    "install libgphoto2's udev rules (package libgphoto2-6), add this user to group plugdev, "
                    "replug the camera and log in again")
    return Item("camera claim", FAIL, str(e), "check the USB cable and [gphoto2] model/port in cell.toml")


def _gvfs_running(proc: Path) -> Optional[int]:
    """The pid of a running gvfs gphoto2 volume monitor, else None."""
    try:
        entries = list(proc.iterdir())
    except OSError:
        return None
    for d in entries:
        if not d.name.isdigit():
            continue
        try:
            if (d / "comm").read_text().strip() in GVFS_COMM:
                return int(d.name)
        except OSError:
            continue  # the process ended meanwhile
    return None


def _host_ram(proc: Path) -> Item:
    """This PC's available memory against what RAM capture holds per shot (MB)."""
    try:
        fields = dict(line.split(":", 1) for line in (proc / "meminfo").read_text().splitlines() if ":" in line)
        mb = int(fields["MemAvailable"].split()[0]) / 1024.0  # kB
    except (OSError, KeyError, ValueError):
        return Item("camera space", WARN, "cannot read this PC's free memory (/proc/meminfo)",
                    f"make sure a few hundred MB are free: libgphoto2 holds each shot (up to {SHOT_MB:g} MB) here")
    msg = f"{mb:.0f} MB of RAM free on this PC (a shot holds up to {SHOT_MB:g} MB while it is saved)"
    if mb < RAM_FAIL_MB:
        return Item("camera space", FAIL, msg, "close other programs or add memory before a run")
    if mb < RAM_WARN_MB:
        return Item("camera space", WARN, msg, "close other programs: processing alongside a run needs memory too")
    return Item("camera space", OK, msg)


def _sim_camera_checks(cell: Cell, ws: Workspace, settings: CameraSettings) -> list[Item]:
    from imgpipe.camera import CameraError, make_camera

    cam = make_camera(cell, workspace=ws)
    try:
        try:
            cam.open()
        except CameraError as e:
            return [Item("camera", FAIL, f"SIMULATED camera: {e}", "install the sim extra: pip install 'imgpipe[sim]', "
                                                                 "or set [sim_camera] scene = \"flat\"")]
        items = [Item("camera", OK, f"SIMULATED camera: {cam.describe()}")]
        try:
            cam.apply_settings(settings)
        except CameraError as e:
            items.append(Item("camera exposure", FAIL, f"SIMULATED: {e}", "fix [camera] in part.toml"))
        else:
            items.append(Item("camera exposure", OK, f"SIMULATED: f/{settings.aperture}, {settings.shutterspeed} s, "
                                                     f"ISO {settings.iso} set and read back"))
        return items
    finally:
        cam.close()


# --------------------------------------------------------------------------- robot


def robot_checks(cell: Cell, *, rtde: Any = None) -> list[Item]:
    """The robot of ``cell``, read-only: link, PolyScope, remote control, TCP, safety, program state."""
    from imgpipe.robot import RobotFault, make_robot

    if cell.robot == "sim":
        robot = make_robot(cell)
        try:
            st = robot.state()
            items = [Item("robot", OK, f"SIMULATED robot: {robot.describe()}")]
            items.append(Item("robot safety", OK, "SIMULATED: no stop, in remote control") if st.ok else
                         Item("robot safety", FAIL, f"SIMULATED: {st.message}", "fix [sim_robot] faults in cell.toml"))
            return items
        finally:
            robot.close()
    try:
        robot = make_robot(cell, connect=False, rtde=rtde, notify=lambda _msg: None)
    except RobotFault as e:
        return [Item("robot link", FAIL, str(e), "set [ur_rtde] host = '<robot IP>' in cell.toml")]
    host = robot.host
    try:
        try:
            robot.connect_readonly()
            st = robot.inspect()
        except RobotFault as e:
            return [Item("robot link", FAIL, f"REAL robot at {host}: not reachable over RTDE (port 30004): "
                                             f"{_reason(e)}",
                         f"power on and boot the robot, check that {host} is its IP (pendant: Settings > System > "
                         "Network), ping it, and that no other program holds its RTDE connection")]
        items = [Item("robot link", OK, f"REAL robot at {host}: RTDE receive and dashboard only (read-only: the "
                                        "control interface is never opened, since its constructor stops a running "
                                        "program)")]
        items += _polyscope_items(robot, st)
        items.append(_tcp_item(cell, st))
        items.append(_safety_item(st))
        items.append(_program_item(st))
        return items
    finally:
        robot.close()


def _reason(e: Exception) -> str:
    """The library's own words inside a backend message "... (<reason>). Check ..."."""
    text = str(e)
    start, end = text.find("("), text.find(")")
    return text[start + 1:end] if 0 <= start < end else text


def _polyscope_items(robot: Any, st: dict[str, Any]) -> list[Item]:
    if not robot.options.dashboard:
        return [Item("robot polyscope", WARN, "[ur_rtde] dashboard = false: PolyScope version and remote control "
                                              "are not read",
                     "set [ur_rtde] dashboard = true (port 29999) so that imgpipe can check remote control")]
    if not st["dashboard"]:
        return [Item("robot polyscope", WARN, "the dashboard server (port 29999) did not answer: PolyScope version "
                                              "and remote control unknown",
                     "open port 29999 to the robot (firewall), or check the pendant's network settings")]
    ver = st["polyscope"]
    parsed = tuple(int(v) for v in ver.split(".")[:2]) if ver else None
    items = [Item("robot polyscope", OK, f"PolyScope {ver}") if ver else
             Item("robot polyscope", WARN, "the dashboard did not report the PolyScope version",
                  "read it on the pendant (Settings > System > About)")]
    remote = st["remote_control"]
    if remote is True:
        items.append(Item("robot remote", OK, "the pendant is in Remote Control"))
    elif remote is False:
        items.append(Item("robot remote", FAIL, "the pendant is in Local control: ur_rtde cannot take the robot",
                          "on the pendant switch to Remote Control (Settings > System > Remote Control must be "
                          "enabled)"))
    elif parsed is not None and parsed < REMOTE_QUERY_SINCE:
        items.append(Item("robot remote", WARN, f"PolyScope {ver} cannot report remote control (from 5.6 on): "
                                                "unknown, not off",
                          "check that the pendant shows Remote Control (top right) before a run; PolyScope 5.6+ "
                          "lets imgpipe check it"))
    else:
        items.append(Item("robot remote", WARN, "remote control unknown", "check the pendant shows Remote Control"))
    return items


def tcp_estimate(q: Sequence[float], tcp_pose: Sequence[float]) -> np.ndarray:
    """The controller's active TCP offset (tool0 -> TCP, UR pose m and rad) from the actual joints ``q`` (rad)
    and the actual TCP pose (m, rad), through the nominal UR5e kinematics."""
    from imgpipe.robot import kinematics as K

    return K.matrix_to_pose(np.linalg.inv(K.fk(q)) @ K.pose_to_matrix(tcp_pose))


def pose_distance(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """(translation m, rotation rad) between two UR poses."""
    from imgpipe.robot import kinematics as K

    from scipy.spatial.transform import Rotation

    Ta, Tb = K.pose_to_matrix(a), K.pose_to_matrix(b)
    d = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    # the relative rotation's angle from its rotation vector: arccos of the trace loses precision near 0
    return d, float(Rotation.from_matrix(Ta[:3, :3].T @ Tb[:3, :3]).magnitude())


def _tcp_item(cell: Cell, st: dict[str, Any]) -> Item:
    est = tcp_estimate(st["q"], st["tcp_pose"])
    shown = [round(float(v), 4) for v in est]
    want = cell.motion.tcp_offset
    if want is None:
        return Item("robot tcp", OK, f"no [motion] tcp_offset: imgpipe keeps the pendant's TCP, now about {shown} "
                                     "(m, rad)")
    d, a = pose_distance(est, want)
    if d <= TCP_TOL_M and a <= TCP_TOL_RAD:
        return Item("robot tcp", OK, f"the controller's TCP matches [motion] tcp_offset ({d * 1000:.1f} mm, "
                                     f"{np.degrees(a):.2f} deg apart; estimated over receive, not getTCPOffset)")
    return Item("robot tcp", FAIL, f"the controller's TCP is about {shown}, [motion] tcp_offset is "
                                   f"{[round(float(v), 4) for v in want]} (m, rad): {d * 1000:.0f} mm and "
                                   f"{np.degrees(a):.1f} deg apart",
                "set the pendant's TCP (Installation > General > TCP) to [motion] tcp_offset, or fix tcp_offset in "
                "cell.toml: every ur_rtde script upload starts from the pendant's TCP")


#: kind of the backend's safety diagnosis -> (what, what to do); {safety} / {robot}: the mode names.
_SAFETY = {
    "emergency_stop": ("emergency stop (safety {safety})",
                       "release the e-stop button, then power on and release the brakes on the pendant"),
    "protective_stop": ("protective stop (safety {safety}): the robot stopped itself (collision, force or joint "
                        "limit)", "check the cell is clear, then unlock the protective stop on the pendant"),
    "safeguard_stop": ("safeguard stop (safety {safety}): a safety input stopped the robot",
                       "clear and reset the safety input (door, light curtain, enabling device)"),
    "safety_fault": ("the safety system is in {safety}",
                     "read the pendant's log, fix the cause, then restart safety on the pendant"),
    "power_off": ("the arm is not running (robot mode {robot})",
                  "power it on and release the brakes on the pendant (Initialize the robot)"),
}


def _safety_item(st: dict[str, Any]) -> Item:
    f = st["fault"]
    names = {"safety": st["safety_mode"], "robot": st["robot_mode"]}
    if f is None:
        return Item("robot safety", OK, f"safety {st['safety_mode']}, robot {st['robot_mode']}")
    what, fix = _SAFETY.get(f[0], (f[1], "see the pendant"))
    return Item("robot safety", FAIL, what.format(**names), fix)


def _program_item(st: dict[str, Any]) -> Item:
    reply = st["program_state"]
    if st["runtime_state"] in (2, 3, 4, 5):  # RTDE runtime_state: playing, pausing, paused, resuming
        name = f" ({reply})" if reply else ""
        return Item("robot program", WARN, f"a program is running or paused{name}: imgpipe capture stops it when "
                                           "it connects (ur_rtde's control interface)",
                    "stop it on the pendant first if it must not be cut short")
    return Item("robot program", OK, f"no program running{f' ({reply})' if reply else ''}; imgpipe capture uploads "
                                     "ur_rtde's control script when it connects")


# --------------------------------------------------------------------------- the rest


def twin_check(cell: Optional[Cell], *, renderer: Optional[Callable[[], str]] = None) -> Item:
    """EGL for the digital twin: fails when the cell's sim camera renders the mesh, else warns when missing."""
    if renderer is None:
        from imgpipe.sim import renderer_info as renderer
    from imgpipe.sim import RendererUnavailable

    try:
        info = renderer()
    except RendererUnavailable as e:
        needed = cell is not None and cell.camera == "sim" and cell.sim_camera.scene == "mesh"
        return Item("twin egl", FAIL if needed else WARN,
                    f"{e}" + ("" if needed else " (only the twin needs it: imgpipe demo, the sim camera's mesh scene)"),
                    "pip install 'imgpipe[sim]' and an EGL driver (Debian/Ubuntu: libegl1 libgl1-mesa-dri)")
    return Item("twin egl", OK, f"EGL renderer: {info}")


def disk_check(folder: Path, *, mb: int = DISK_TEST_MB, clock: Callable[[], float] = time.perf_counter) -> Item:
    """Durable-write speed of ``folder``'s disk: write ``mb`` MB in 1 MiB blocks, fsync, remove; MB/s."""
    folder = Path(folder)
    path = folder / f".imgpipe-doctor-{os.getpid()}.tmp"
    block = os.urandom(1 << 20)  # random: a compressing or deduplicating filesystem would flatter zeros
    try:
        t0 = clock()
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            for _ in range(mb):
                os.write(fd, block)
            os.fsync(fd)
        finally:
            os.close(fd)
        dt = max(clock() - t0, 1e-9)
    except OSError as e:
        return Item("disk write", FAIL, f"cannot write to {folder}: {e.strerror or e}",
                    "free space on the disk or fix the folder's permissions")
    finally:
        try:
            path.unlink()
        except OSError:
            pass
    speed = mb * (1 << 20) / 1e6 / dt
    msg = f"{speed:.0f} MB/s durable writes (write + fsync, {mb} MiB) in {folder}"
    if speed < DISK_WARN_MB_S:
        return Item("disk write", WARN, msg + f": slower than a shot arrives over USB (~{DISK_WARN_MB_S:g} MB/s)",
                    "put the workspace on a local SSD (not a network share or SD card)")
    return Item("disk write", OK, msg)


# --------------------------------------------------------------------------- output


#: Width of the status column and the most the check column takes, characters.
_STATUS_W = 6
_CHECK_W = 19


def format_items(items: Sequence[Item], width: int = 80) -> list[tuple[str, str]]:
    """Lines for a terminal ``width`` characters wide: [(status, line)], the status only on an item's first line.

    Each item is its status, its check and its message, wrapped under the message's column, then
    ``fix: ...`` under the same column when there is something to do.
    """
    check_w = min(max((len(i.check) for i in items), default=0) + 2, _CHECK_W)
    indent = " " * (_STATUS_W + check_w)
    text_w = max(width - len(indent), 20)
    out: list[tuple[str, str]] = []
    for i in items:
        head = f"{i.status.upper():<{_STATUS_W}}{i.check:<{check_w - 1}} "
        if len(i.check) >= check_w - 1:  # a long check name gets its own line
            out.append((i.status, head.rstrip()))
            head = indent
        lines = textwrap.wrap(i.message, text_w) or [""]
        if i.fix and i.status != OK:
            lines += textwrap.wrap("fix: " + i.fix, text_w, subsequent_indent="     ")
        out.append((i.status, head + lines[0]))
        out += [("", indent + line) for line in lines[1:]]
    return out
