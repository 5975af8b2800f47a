"""The demo cell: a simulated UR5e and camera, and part 1, the demo stator vane.

Part 1 is the manual cell of the thesis (``mount = "part_in_gripper"``): the camera is fixed in
the base frame (:data:`CAMERA_POSE_MM`, looking straight down into the tent), the arm holds the
vane (``calibration/part_1/vane.stl``, :mod:`imgpipe.sim.vane`) by its root block
(:data:`GRIP_OFFSET_MM`) and presents each region to the camera, and the sim camera renders the
mesh at the pose the arm actually reaches (``[sim_camera] scene = "mesh"``).

:func:`write_workspace` writes the demo workspace (``cell.toml``, ``calibration/part_1/part.toml``
with waypoints and TCP poses, the mesh and the masks); the repository root holds its output.
With ``scene = "mesh"`` (the shipped demo) the regions and their masks are planned from the mesh by
the library function behind ``imgpipe plan vane.stl --part 1`` (:func:`imgpipe.plan.cell.plan_for_cell`
for the cell's mount, then :func:`imgpipe.plan.cell.write_cell_plan`): nothing here is demo-only.
``scene = "flat"`` writes the older 23-region layout (:func:`demo_waypoints`, a synthetic texture
through a homography, masks of every kind) that tests and fixtures use.

:func:`run_demo` is ``imgpipe demo``: calibrate where needed, capture part 1 with processing, and
return where everything is plus a summary: registration's true error per region against the
twin's truth (mesh scene), or the corner error against the simulator's known homography (flat).

The cell.toml / part.toml text of both demo cells (this one and :mod:`imgpipe.demo_cad`) is made
here: :func:`cell_toml_text`, :func:`part_toml_header`.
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

from imgpipe import sim, synth
from imgpipe.capture import calibrate
from imgpipe.capture import engine as capture
from imgpipe.capture.devices import devices
from imgpipe.capture.journal import Journal, select_shots
from imgpipe.config import ConfigError, cell_geometry, load_workspace_cell
from imgpipe.dataset import live as live_processing
from imgpipe.dataset.records import read_dataset_manifest
from imgpipe.imageio import atomic_write_bytes, image_size
from imgpipe.plan.cell import plan_for_cell, write_cell_plan
from imgpipe.robot import kinematics as K
from imgpipe.workspace import Workspace, calibration_name, mask_name, parse_shot_name

__all__ = ["PART_CENTRE_M", "CAMERA_POSE_MM", "GRIP_OFFSET_MM", "MESH_NAME", "demo_waypoints", "cell_toml_text", "part_toml_header", "write_workspace", "DemoResult", "run_demo",
           "ground_truth_errors", "true_error_summary", "run_summary", "distribution", "capture_runs"]

FULL_SIZE = (6240, 4160)
#: The flat scene's part: a cylinder patch centred here, base frame, m.
PART_CENTRE_M = (-0.50, -0.13, 0.05)
#: The manual cell's fixed camera: its optical frame (x right, y down, z forward) in the base frame,
#: (position mm, rotation vector rad): 650 mm above the table, looking straight down.
CAMERA_POSE_MM = ((-450.0, -130.0, 650.0), (math.pi, 0.0, 0.0))
#: Where the gripper holds the vane: the part frame (origin at the root block's bottom face, +z along
#: the span) in the TCP (tool0) frame, (position mm, rotation vector rad).
GRIP_OFFSET_MM = ((0.0, 0.0, 40.0), (0.0, 0.0, 0.0))
MESH_NAME = "vane.stl"
_RADIUS_M = 0.25
_STANDOFF_M = 0.30
_HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
N_REGIONS = 23
#: The sim robot's default repeatability (1-sigma in the tool frame), mm and deg.
REPEATABILITY = ((1.5, 1.5, 0.3), (0.05, 0.05, 0.8))


# --------------------------------------------------------------------------- the two cells' files


def _toml_list(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(round(float(v), 7)) for v in values) + "]"


def _pose_table(name: str, pose_mm: tuple[Sequence[float], Sequence[float]], comment: str) -> str:
    return (f"\n# {comment}\n[{name}]\nposition_mm = {_toml_list(pose_mm[0])}\n"
            f"rotvec_rad = {_toml_list(pose_mm[1])}\n")


def cell_toml_text(*, title: str, size: tuple[int, int], seed: int = 0, robot_seed: int = 1, delay_s: float = 0.0,
                   scene: str = "flat", defects: int = 24, mount: Optional[str] = None, repeatability_scale: float = 1.0,
                   tcp_offset: Optional[Sequence[float]] = None,
                   part_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   camera_pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   grip_offset_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None,
                   light_centre_mm: Optional[Sequence[float]] = None, daemon: bool = True) -> str:
    """The cell.toml of a simulated demo cell (both demo cells' one template).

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
        lines += ["# tool0 -> the camera's optical centre, m and rad.", f"tcp_offset = {_toml_list(tcp_offset)}"]
    text = "\n".join(lines) + "\n"
    if part_pose_mm is not None:
        text += _pose_table("part_pose", part_pose_mm, "Where the part stands, base frame.")
    if camera_pose_mm is not None:
        text += _pose_table("camera_pose", camera_pose_mm, "The fixed camera's optical frame (x right, y down, z forward), base frame.")
    if grip_offset_mm is not None:
        text += _pose_table("grip_offset", grip_offset_mm, "Where the gripper holds the part: the part frame in the TCP frame.")
    if light_centre_mm is not None:
        text += ("\n# The tent's bright panel, fixed in the cell (base frame, mm): its mirror image is glare.\n"
                 f'[light]\nkind = "panel"\ncentre_mm = {_toml_list(light_centre_mm)}\nnormal = [0.0, -0.45, -0.893]\n'
                 "size_mm = [312.5, 312.5]\n")
    if daemon:
        text += '\n[daemon]\nhost = "127.0.0.1"\nport = 5077\n'
    return text


def part_toml_header(part_id: int, name: str, *, comments: Sequence[str] = (), mesh: Optional[str] = None,
                     pose_mm: Optional[tuple[Sequence[float], Sequence[float]]] = None) -> list[str]:
    """The lines of a demo part.toml before its regions: [part] (id, name, mesh, pose), [camera], [processing]."""
    out = [f"# {c}" for c in comments] + ["[part]", f"id = {part_id}", f'name = "{name}"']
    if mesh is not None:
        out.append(f'mesh = "{mesh}"')
    if pose_mm is not None:
        out.append(f"pose = {{ position_mm = {_toml_list(pose_mm[0])}, rotvec_rad = {_toml_list(pose_mm[1])} }}")
    return out + ["", "[camera]", 'aperture = "22"', 'shutterspeed = "1/100"', 'iso = "5000"', "",
                  "[processing]", "output_size = [500, 500]", 'model = "auto"', 'aspect = "stretch"', ""]


# --------------------------------------------------------------------------- the flat scene's waypoints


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




# --------------------------------------------------------------------------- the mesh scene's regions


def _mesh_regions(ws: Workspace, size: tuple[int, int], vane: Any, seed: int, area_per_sample_mm2: float,
                  regions: Optional[Sequence[int]]) -> str:
    """Plan part 1 from its mesh and write its regions and masks, as ``imgpipe plan vane.stl --part 1``
    does in this cell (:func:`imgpipe.plan.cell.plan_for_cell`, :func:`imgpipe.plan.cell.write_cell_plan`).
    Returns the summary line for part.toml's header."""
    mesh_path = ws.part_dir(1) / MESH_NAME
    if not mesh_path.exists():
        atomic_write_bytes(mesh_path, sim.make_vane(vane).export(file_type="stl"))
    geo = cell_geometry(load_workspace_cell(ws), part_toml=ws.part_toml(1))
    cp = plan_for_cell(mesh_path, geo, seed=seed, area_per_sample_mm2=area_per_sample_mm2)
    if regions is not None:
        cp.regions = [r for k, r in enumerate(cp.regions, start=1) if k in set(regions)]
    write_cell_plan(cp, ws.part_toml(1), 1, force=True)
    return (f"{len(cp.regions)} regions: the reachable ones of {cp.result.n_views} views planned from the mesh, "
            f"covering {cp.coverage:.1%} of its inspectable surface (imgpipe plan vane.stl --part 1).")


def write_workspace(
    root: Path | str,
    *,
    scene: str = "flat",
    size: tuple[int, int] = FULL_SIZE,
    regions: Optional[Sequence[int]] = None,
    delay_s: float = 0.0,
    seed: int = 0,
    robot_seed: int = 1,
    overwrite: bool = False,
    vane: sim.VaneParams = sim.VaneParams(),
    area_per_sample_mm2: float = 100.0,
) -> Workspace:
    """Write the demo workspace into ``root``.

    Parameters
    ----------
    scene : ``"mesh"``: the shipped demo, the manual cell (part_in_gripper) rendering the vane,
        regions planned from its mesh (needs the twin's extras, ``imgpipe[sim]``); ``"flat"``: the
        23-region flat-texture layout tests and fixtures use.
    size : sim camera (and calibration image) size, px; masks are laid out for it.
    regions : which regions to include (default all).
    delay_s : the sim camera's per-shot delay, s.
    overwrite : replace an existing cell.toml / part.toml (masks are always rewritten).
    vane, area_per_sample_mm2 : mesh scene: the part's design (written as ``vane.stl`` when the
        file is missing) and the planner's surface area per coverage sample, mm^2.

    Returns
    -------
    The workspace.
    """
    if scene not in ("flat", "mesh"):
        raise ValueError(f"scene {scene!r}: expected 'flat' or 'mesh'")
    root = Path(root)
    ws = Workspace(root)
    for d in (ws.calibration, ws.masks, ws.capture, ws.part_dir(1), ws.masks_dir(1)):
        d.mkdir(parents=True, exist_ok=True)
    if scene == "mesh":
        cell = cell_toml_text(
            title="The demo cell: a simulated UR5e holds the demo vane under a fixed, simulated Canon EOS 6D Mark II.",
            size=size, seed=seed, robot_seed=robot_seed, delay_s=delay_s, scene="mesh", mount="part_in_gripper",
            camera_pose_mm=CAMERA_POSE_MM, grip_offset_mm=GRIP_OFFSET_MM)
        if overwrite or not ws.cell_toml.exists():
            atomic_write_bytes(ws.cell_toml, cell.encode("utf-8"))
        if overwrite or not ws.part_toml(1).exists():
            header = part_toml_header(1, "stator vane (demo)", mesh=MESH_NAME, comments=[
                "Part 1: the demo stator vane (vane.stl, mm, part frame), held by its root block.",
                "Waypoints: joint angles, rad (UR order base..wrist 3); tcp_pose: [x, y, z, rx, ry, rz], m and rad.",
                "Calibration images are made by 'imgpipe calibrate --part 1' and not committed.",
            ])
            atomic_write_bytes(ws.part_toml(1), "\n".join(header).encode("utf-8"))
            note = _mesh_regions(ws, size, vane, seed, area_per_sample_mm2, regions)
            first, rest = ws.part_toml(1).read_text(encoding="utf-8").split("\n", 1)
            atomic_write_bytes(ws.part_toml(1), f"{first}\n# {note}\n{rest}".encode("utf-8"))
        return ws
    else:
        cell = cell_toml_text(title="The demo cell (flat scene): a simulated UR5e and a simulated Canon EOS 6D Mark II.",
                              size=size, seed=seed, robot_seed=robot_seed, delay_s=delay_s, scene="flat")
        part_lines = part_toml_header(1, "stator vane (demo)", pose_mm=([1000 * v for v in PART_CENTRE_M], (0.0, 0.0, 0.0)),
                                      comments=["Part 1: a stator-vane-like part (23 regions), the flat demo part.",
                                                "Waypoints: joint angles, rad (UR order base..wrist 3); tcp_pose: [x, y, z, rx, ry, rz], m and rad.",
                                                "Calibration images are made by 'imgpipe calibrate --part 1' and not committed."])
        part_lines += _flat_regions(ws, size, regions)
    for path, text in ((ws.cell_toml, cell), (ws.part_toml(1), "\n".join(part_lines))):
        if overwrite or not path.exists():
            atomic_write_bytes(path, text.encode("utf-8"))
    return ws


def _flat_regions(ws: Workspace, size: tuple[int, int], regions: Optional[Sequence[int]]) -> list[str]:
    ids = list(regions) if regions is not None else list(range(1, N_REGIONS + 1))
    wps = demo_waypoints()
    lines: list[str] = []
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
        lines += [
            "[[region]]",
            f"id = {rid}",
            f'calibration = "{calibration_name(rid)}"',
            f"mask = {mask}",
            f"waypoint = {_toml_list(q)}",
            f"tcp_pose = {_toml_list(pose)}",
            "",
        ]
    return lines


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
    #: Flat scene: region -> mean corner error, px, vs the simulator's true homography.
    gt_error_px: dict[int, float] = field(default_factory=dict)
    #: Mesh scene: region -> (mean, p95) true registration error, full-resolution px, of the warp
    #: used, against the twin's truth (manifest.csv's true_err_* columns).
    true_error_px: dict[int, tuple[float, float]] = field(default_factory=dict)
    #: The sim camera's scene ("mesh" | "flat").
    scene: str = "flat"
    seconds: dict[str, float] = field(default_factory=dict)
    #: One summary per capture run (``runs`` > 1: each a new part on a new visit), see :func:`run_summary`.
    runs: list[dict[str, Any]] = field(default_factory=list)


def run_summary(records: Sequence[Any]) -> dict[str, Any]:
    """One capture run's figures from its dataset records: status counts, the first-shot yield (the
    share of regions whose first shot came out ok), and registration's true error (px, full res)."""
    regions = sorted({r.region for r in records})
    first_ok = {r.region for r in records if r.status.value == "ok" and (parse_shot_name(Path(r.file).name) or (0, 1))[1] == 1}
    te = {r.region: (r.true_err_mean_px, r.true_err_p95_px) for r in records
          if r.true_err_mean_px is not None and r.status.value != "skipped"}
    counts: dict[str, int] = {}
    for r in records:
        counts[r.status.value] = counts.get(r.status.value, 0) + 1
    return {"counts": counts, "regions": len(regions),
            "first_shot_yield": round(len(first_ok) / len(regions), 4) if regions else None,
            "true_error_px": true_error_summary(te)}


def distribution(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Median and worst over the runs of :func:`run_summary`'s figures: the first-shot yield (worst =
    lowest), the mean true error and the worst p95 (worst = highest), px."""
    def stat(vals: list, worst) -> Optional[dict[str, float]]:
        vals = [v for v in vals if v is not None]
        return {"median": round(float(np.median(vals)), 4), "worst": round(float(worst(vals)), 4)} if vals else None

    return {"runs": len(runs),
            "first_shot_yield": stat([r["first_shot_yield"] for r in runs], min),
            "true_error_mean_px": stat([r["true_error_px"]["mean"] for r in runs], max),
            "true_error_p95_worst_px": stat([r["true_error_px"]["p95_worst"] for r in runs], max)}


def capture_runs(ws: Workspace, part: int, cell: Any, dev: Any, summaries: list, *, runs: int = 1, reshoot: int = 1,
                 run: Optional[str] = None, progress: Optional[Callable[[Any], None]] = None,
                 confirm: Optional[Callable[[Any], bool]] = None, yes: bool = False) -> tuple[Any, Any, Any]:
    """``runs`` captures of ``part`` with live processing (as ``imgpipe capture --process``), each a
    new run (``run``: the one run's name); each run's :func:`run_summary` is appended to
    ``summaries``. Stops at a faulted run. Returns the last run's (plan, capture result, processed)."""
    stamp = capture.default_run_name()
    for k in range(max(1, runs)):
        name = run if runs <= 1 else f"{stamp}-{k + 1}"
        plan = capture.plan_capture(ws, part, cell=cell, run=name)
        engine = capture.CaptureEngine(plan, robot=dev.robot, shooter=dev.shooter(),
                                       options=capture.RunOptions(yes=yes, confirm=confirm))
        if progress is not None:
            engine.subscribe(progress)
        live = live_processing.attach(engine, workspace=ws, reshoot=reshoot)
        result = engine.run()
        if live.processed is not None:
            summaries.append({"run": plan.run, **run_summary(live.processed.records)})
        if result.fault:
            break
    return plan, result, live.processed


def run_demo(
    ws: Workspace,
    *,
    part: int = 1,
    progress: Optional[Callable[[dict], None]] = None,
    confirm: Optional[Callable[[Any], bool]] = None,
    yes: bool = False,
    reshoot: int = 1,
    on_open: Optional[Callable[[Any, Any], None]] = None,
    runs: int = 1,
    run: Optional[str] = None,
) -> DemoResult:
    """Calibrate where needed, capture ``part`` with processing, summarise.

    An empty (or new) workspace folder gets the demo workspace written first. ``runs`` > 1 captures
    that many runs, each a new part on a new visit (the twin's runs differ), and keeps one summary
    per run in ``runs`` (:func:`distribution` gives their median and worst); the other fields
    describe the last run. ``run``: the one run's name (default the time): the same name and
    seeds give the same visit.
    """
    created = False
    if not ws.cell_toml.exists():
        if ws.root.exists() and any(ws.root.iterdir()):
            raise ConfigError(
                f"{ws.cell_toml}: not found, and {ws.root} is not empty; run 'imgpipe demo' in the repository root "
                "(the demo workspace) or pass --workspace NEW_FOLDER to have the demo workspace written there"
            )
        write_workspace(ws.root, scene="mesh")
        created = True
    res = DemoResult(workspace=ws.root, created=created)
    cell = load_workspace_cell(ws)
    res.scene = cell.sim_camera.scene if cell.camera == "sim" else "real"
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
        plan, res.capture, res.processed = capture_runs(ws, part, cell, dev, res.runs, runs=runs, reshoot=reshoot,
                                                        run=run, progress=progress, confirm=confirm, yes=yes)
        res.seconds["capture"] = time.perf_counter() - t1
    res.dataset_dir = ws.dataset_dir(part, plan.run)
    processed = res.processed
    if processed is not None:
        for r in processed.records:
            res.counts[r.status.value] = res.counts.get(r.status.value, 0) + 1
            if r.true_err_mean_px is not None:
                res.true_error_px[r.region] = (r.true_err_mean_px, r.true_err_p95_px)
    if cell.camera == "sim" and res.scene == "flat":
        res.gt_error_px = ground_truth_errors(ws, part, plan.run)
    res.seconds["total"] = time.perf_counter() - t0
    return res


def true_error_summary(true_error_px: dict[int, tuple[float, float]]) -> dict[str, Any]:
    """Mean (of the per-region means), median and worst p95 of a run's true errors, px, and the
    region count (None values when there are none): what both demos print."""
    errs = list(true_error_px.values())
    return {
        "mean": round(float(np.mean([e[0] for e in errs])), 3) if errs else None,
        "p95_median": round(float(np.median([e[1] for e in errs])), 3) if errs else None,
        "p95_worst": round(float(max(e[1] for e in errs)), 3) if errs else None,
        "regions": len(errs),
    }
