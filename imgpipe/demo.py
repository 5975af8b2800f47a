"""The demo cell: a simulated UR5e and camera, and part 1, a stator-vane-like part with 23 regions.

:func:`write_workspace` writes the shipped demo workspace (``cell.toml``,
``calibration/part_1/part.toml`` with waypoints and TCP poses,
``masks/part_1/*.png``); the repository root holds its output. Tests call it
with a small image size and fewer regions.

:func:`run_demo` is ``imgpipe demo``: calibrate where needed, capture part 1
with processing, and return where everything is plus a summary, including
how well registration recovered the simulator's known pose errors.

Geometry: the vane's surface is a cylinder patch of radius 250 mm (axis
along base y) centred at ``PART_CENTRE_M`` in the robot base frame. Each
region's camera pose looks along the surface normal from 300 mm (the sim
camera's standoff), camera x along base y; the joint angles come from the
UR5e inverse kinematics, nearest the previous waypoint (serpentine order).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import cv2
import numpy as np

from imgpipe import synth
from imgpipe.capture import calibrate
from imgpipe.capture import engine as capture
from imgpipe.capture.devices import devices
from imgpipe.capture.journal import Journal, select_shots
from imgpipe.config import ConfigError, load_workspace_cell
from imgpipe.dataset import live as live_processing
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.imageio import atomic_write_bytes, image_size
from imgpipe.robot import kinematics as K
from imgpipe.workspace import Workspace, calibration_name, mask_name

__all__ = ["PART_CENTRE_M", "demo_waypoints", "write_workspace", "DemoResult", "run_demo", "ground_truth_errors"]

FULL_SIZE = (6240, 4160)
PART_CENTRE_M = (-0.50, -0.13, 0.05)
_RADIUS_M = 0.25
_STANDOFF_M = 0.30
_HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
N_REGIONS = 23


def demo_waypoints() -> list[tuple[np.ndarray, np.ndarray]]:
    """The 23 (joint angles rad (6,), TCP pose (6,) m/rad) of the demo part, in region order."""
    c = np.asarray(PART_CENTRE_M)
    spans = np.linspace(-0.10, 0.10, 5)
    tilts = np.linspace(-0.45, 0.45, 5)
    grid = []
    for i, y in enumerate(spans):
        grid += [(y, t) for t in (tilts if i % 2 == 0 else tilts[::-1])]
    grid = grid[1:-1]  # 25 - 2 corners = 23 regions
    out = []
    prev = np.asarray(_HOME_Q)
    for y, t in grid:
        n = np.array([math.sin(t), 0.0, math.cos(t)])
        p = c + np.array([_RADIUS_M * math.sin(t), y, _RADIUS_M * (math.cos(t) - 1.0)])
        z = -n
        x = np.array([0.0, 1.0, 0.0])
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        T[:3, 3] = p + _STANDOFF_M * n
        q = K.ik_nearest(T, prev)
        if q is None:  # the numbers are fixed: this is a bug in the geometry above
            raise RuntimeError(f"demo waypoint at span {y} m, tilt {t} rad is out of reach")
        out.append((q, K.matrix_to_pose(K.fk(q))))
        prev = q
    return out


def _mask_for(region: int, size: tuple[int, int]) -> tuple[str, Any]:
    """The demo mask of a region: (kind, value) in calibration px for an image of ``size``."""
    w, h = size
    k = (region - 1) % 4
    if k == 0:
        return "rect", [round(0.06 * w + 0.004 * w * region), round(0.08 * h), round(0.80 * w), round(0.78 * h)]
    if k == 1:
        return "circle", [round(0.5 * w + 0.01 * w * (region % 3)), round(0.5 * h), round(0.44 * h)]
    if k == 2:
        # A vane edge crossing the frame: everything on one side of a slanted line, corners cut.
        pts = [(0.05, 0.10), (0.70, 0.05), (0.95, 0.40), (0.85, 0.92), (0.20, 0.95), (0.04, 0.60)]
        return "polygon", [[round(x * w), round(y * h)] for x, y in pts]
    return "image", mask_name(region)


def _mask_image(region: int, size: tuple[int, int]) -> np.ndarray:
    """An ellipse of surface with a bolt hole out of it: uint8 0/255 (h, w)."""
    w, h = size
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (w // 2, h // 2), (int(0.45 * w), int(0.42 * h)), 5.0 * region, 0, 360, 255, -1)
    cv2.circle(m, (int(0.68 * w), int(0.35 * h)), int(0.07 * h), 0, -1)
    return m


def _fmt(values: Sequence[float], digits: int = 7) -> str:
    return "[" + ", ".join(repr(round(float(v), digits)) for v in values) + "]"


def write_workspace(
    root: Path | str,
    *,
    size: tuple[int, int] = FULL_SIZE,
    regions: Optional[Sequence[int]] = None,
    delay_s: float = 0.0,
    seed: int = 0,
    robot_seed: int = 1,
    overwrite: bool = False,
) -> Workspace:
    """Write the demo workspace into ``root``.

    Parameters
    ----------
    size : sim camera (and calibration image) size, px; masks are laid out for it.
    regions : which of the 23 regions to include (default all).
    delay_s : the sim camera's per-shot delay, s.
    overwrite : replace an existing cell.toml / part.toml (masks are always rewritten).

    Returns
    -------
    The workspace.
    """
    root = Path(root)
    ws = Workspace(root)
    ids = list(regions) if regions is not None else list(range(1, N_REGIONS + 1))
    wps = demo_waypoints()
    for d in (ws.calibration, ws.masks, ws.capture, ws.part_dir(1), ws.masks_dir(1)):
        d.mkdir(parents=True, exist_ok=True)
    cell = f"""# The demo cell: a simulated UR5e holding a simulated Canon EOS 6D Mark II.
# Both backends are announced as SIMULATED on every run. For the real cell set
# camera = "gphoto2", robot = "ur_rtde" and [ur_rtde] host.
camera = "sim"
robot = "sim"

[sim_camera]
seed = {seed}
width = {size[0]}
height = {size[1]}
# Per-shot delay, s. A real 6D Mark II takes about 1.5 s per JPEG (exposure, write,
# USB download); 0 keeps the demo fast. The benchmarks set the realistic value.
delay_s = {delay_s}
jpeg_quality = 92

[sim_robot]
seed = {robot_seed}
# Repeatability error, 1-sigma per tool axis: the part's pose errors the
# registration has to recover.
repeatability_mm = [1.5, 1.5, 0.3]
repeatability_deg = [0.05, 0.05, 0.8]
# 0 = moves take no time; 1 = real time.
time_scale = 0.0

[motion]
# Conservative: a real arm works near people.
speed_rad_s = 0.25
accel_rad_s2 = 0.5
# The sim needs no settling; a real arm needs about 0.5 s.
settle_s = 0.0
# Arrival check: every joint within this of its waypoint, rad.
joint_tol_rad = 0.002

[daemon]
host = "127.0.0.1"
port = 5077
"""
    part_lines = [
        "# Part 1: a stator-vane-like part (23 regions), the demo part.",
        "# Waypoints: joint angles, rad (UR order base..wrist 3); tcp_pose: [x, y, z, rx, ry, rz], m and rad.",
        "# Calibration images are made by 'imgpipe calibrate --part 1' and not committed.",
        "[part]",
        "id = 1",
        'name = "stator vane (demo)"',
        f"pose = {{ position_mm = {_fmt([1000 * v for v in PART_CENTRE_M], 1)}, rotvec_rad = [0.0, 0.0, 0.0] }}",
        "",
        "[camera]",
        'aperture = "22"',
        'shutterspeed = "1/100"',
        'iso = "5000"',
        "",
        "[processing]",
        "output_size = [500, 500]",
        'model = "auto"',
        'aspect = "stretch"',
        "",
    ]
    for rid in ids:
        q, pose = wps[rid - 1]
        kind, val = _mask_for(rid, size)
        if kind == "image":
            mask = f'"{val}"'
            ok, buf = cv2.imencode(".png", _mask_image(rid, size), [cv2.IMWRITE_PNG_BILEVEL, 1])
            atomic_write_bytes(ws.masks_dir(1) / val, buf.tobytes())
        elif kind == "polygon":
            mask = "{ polygon = [" + ", ".join(f"[{x}, {y}]" for x, y in val) + "] }"
        else:
            mask = f"{{ {kind} = [{', '.join(str(int(v)) for v in val)}] }}"
        part_lines += [
            "[[region]]",
            f"id = {rid}",
            f'calibration = "{calibration_name(rid)}"',
            f"mask = {mask}",
            f"waypoint = {_fmt(q)}",
            f"tcp_pose = {_fmt(pose)}",
            "",
        ]
    for path, text in ((ws.cell_toml, cell), (ws.part_toml(1), "\n".join(part_lines))):
        if overwrite or not path.exists():
            atomic_write_bytes(path, text.encode("utf-8"))
    return ws


# --------------------------------------------------------------------------- the demo run


def ground_truth_errors(ws: Workspace, part: int, run: str) -> dict[int, float]:
    """Per region: mean corner error, px, between registration's matrix and the sim's true H.

    The true H is in the chosen shot's journal record (``exif["sim_H"]``); the
    recovered one is ``manifest.csv``'s ``matrix``. Regions without both are left out.
    """
    run_dir = ws.capture_dir(part) / run
    chosen = select_shots(Journal(run_dir).records())
    records = {r.file: r for r in read_dataset_manifest(ws.dataset_dir(part, run), missing_ok=True)}
    out = {}
    for region, sel in chosen.items():
        rec = records.get(sel.shot.file)
        H_true = (sel.shot.exif or {}).get("sim_H")
        if rec is None or rec.matrix is None or not H_true:
            continue
        size = image_size(run_dir / sel.shot.file)
        out[region] = synth.corner_error(rec.matrix, np.array(json.loads(H_true)), size)
    return out


@dataclass
class DemoResult:
    workspace: Path
    created: bool
    calibration: Any = None
    capture: Any = None
    #: The processed dataset (process_run's result), when the capture ran.
    processed: Any = None
    dataset_dir: Optional[Path] = None
    counts: dict[str, int] = field(default_factory=dict)
    #: region -> mean corner error, px, vs the simulator's true pose error (sim only).
    gt_error_px: dict[int, float] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


def run_demo(
    ws: Workspace,
    *,
    part: int = 1,
    progress: Optional[Callable[[dict], None]] = None,
    confirm: Optional[Callable[[Any], bool]] = None,
    yes: bool = False,
    reshoot: int = 1,
    on_open: Optional[Callable[[Any, Any], None]] = None,
) -> DemoResult:
    """Calibrate where needed, capture ``part`` with processing, summarise.

    An empty (or new) workspace folder gets the demo workspace written first.
    """
    created = False
    if not ws.cell_toml.exists():
        if ws.root.exists() and any(ws.root.iterdir()):
            raise ConfigError(
                f"{ws.cell_toml}: not found, and {ws.root} is not empty; run 'imgpipe demo' in the repository root "
                "(the demo workspace) or pass --workspace NEW_FOLDER to have the demo workspace written there"
            )
        write_workspace(ws.root)
        created = True
    res = DemoResult(workspace=ws.root, created=created)
    cell = load_workspace_cell(ws)
    t0 = time.perf_counter()
    with devices(cell, ws, on_open=(lambda d: on_open(cell, d)) if on_open else None) as dev:
        res.calibration = calibrate.run_calibration(
            ws, part, robot=dev.robot, camera=dev.camera, daemon=dev.daemon, cell=cell, only_missing=True,
            progress=progress, confirm=confirm, yes=yes,
        )
        t1 = time.perf_counter()
        res.seconds["calibrate"] = t1 - t0
        if res.calibration is not None and res.calibration.fault:
            return res
        plan = capture.plan_capture(ws, part, cell=cell)
        engine = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter(),
                                       options=capture.RunOptions(yes=yes, confirm=confirm))
        if progress is not None:
            engine.subscribe(progress)
        live = live_processing.attach(engine, workspace=ws, reshoot=reshoot)
        res.capture = engine.run()
        res.processed = live.processed
        res.seconds["capture"] = time.perf_counter() - t1
    res.dataset_dir = ws.dataset_dir(part, plan.run)
    processed = res.processed
    if processed is not None:
        for r in processed.records:
            res.counts[r.status.value] = res.counts.get(r.status.value, 0) + 1
    if cell.camera == "sim":
        res.gt_error_px = ground_truth_errors(ws, part, plan.run)
    return res
