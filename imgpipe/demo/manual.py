"""Part 1, the manual cell (``imgpipe demo``): a simulated UR5e holds the demo vane under a fixed camera.

The manual cell of the thesis (``mount = "part_in_gripper"``): the camera is fixed in the base
frame (:data:`CAMERA_POSE_MM`, looking straight down into the tent), the arm holds the vane
(``calibration/part_1/vane.stl``, :mod:`imgpipe.sim.vane`) by its root block
(:data:`GRIP_OFFSET_MM`), and the sim camera renders the mesh at the pose the arm actually reaches.

:func:`write_workspace` writes the cell.toml and part.toml of :mod:`imgpipe.config.template`, then
plans the regions and masks from the mesh as ``imgpipe plan vane.stl --part 1`` does
(:mod:`imgpipe.plan.cell`); the repository root holds its output. ``scene = "flat"``: the flat
scene's part (:mod:`imgpipe.sim.flat`) that tests and fixtures use. :func:`run_demo` calibrates,
captures with live processing and returns the figures of :mod:`imgpipe.dataset.summary`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from imgpipe import sim
from imgpipe.capture import calibrate
from imgpipe.capture import engine as capture
from imgpipe.capture.devices import devices
from imgpipe.capture.live import capture_live
from imgpipe.config import ConfigError, cell_geometry, cell_toml_text, load_workspace_cell, part_toml_header
from imgpipe.config.geometry import CANON_IMAGE_PX
from imgpipe.dataset.summary import add_inspection, ground_truth_errors, run_summary, status_counts
from imgpipe.dataset.usable_coverage import UsableCoverage, add_usable_coverage
from imgpipe.imageio import atomic_write_bytes
from imgpipe.plan.cell import plan_for_cell, write_cell_plan
from imgpipe.sim import flat
from imgpipe.workspace import Workspace

__all__ = ["CAMERA_POSE_MM", "GRIP_OFFSET_MM", "MESH_NAME", "write_workspace", "DemoResult", "run_demo", "capture_runs"]

#: The manual cell's fixed camera: its optical frame (x right, y down, z forward) in the base frame,
#: (position mm, rotation vector rad): 650 mm above the table, looking straight down.
CAMERA_POSE_MM = ((-450.0, -130.0, 650.0), (math.pi, 0.0, 0.0))
#: Where the gripper holds the vane: the part frame (origin at the root block's bottom face, +z along
#: the span) in the TCP (tool0) frame, (position mm, rotation vector rad).
GRIP_OFFSET_MM = ((0.0, 0.0, 40.0), (0.0, 0.0, 0.0))
MESH_NAME = "vane.stl"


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
    size: tuple[int, int] = CANON_IMAGE_PX,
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
        part_lines = part_toml_header(1, "stator vane (demo)", pose_mm=([1000 * v for v in flat.PART_CENTRE_M], (0.0, 0.0, 0.0)),
                                      comments=["Part 1: a stator-vane-like part (23 regions), the flat demo part.",
                                                "Waypoints: joint angles, rad (UR order base..wrist 3); tcp_pose: [x, y, z, rx, ry, rz], m and rad.",
                                                "Calibration images are made by 'imgpipe calibrate --part 1' and not committed."])
        part_lines += flat.region_tables(ws, size, regions)
    for path, text in ((ws.cell_toml, cell), (ws.part_toml(1), "\n".join(part_lines))):
        if overwrite or not path.exists():
            atomic_write_bytes(path, text.encode("utf-8"))
    return ws


@dataclass
class DemoResult:
    """What a demo run did (:func:`run_demo`, :func:`imgpipe.demo.cad.run_cad_demo`): where
    everything is, and the last run's figures."""
    workspace: Path
    #: The demo workspace was written first (part 1).
    created: bool = False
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
    #: The CAD cell: views planned (regions), their coverage of the inspectable surface (NaN when
    #: planned before), defects of the run's part in ok outputs / seen in any shot (by the truth),
    #: and the CPU seconds of this process.
    views: int = 0
    coverage: float = float("nan")
    defects_ok: int = 0
    defects_seen: int = 0
    cpu_seconds: float = 0.0
    #: Mesh scene: the usable coverage, measured on the last run and predicted by part.toml (per run in ``runs``).
    usable: UsableCoverage = field(default_factory=lambda: UsableCoverage(None, reason="not measured"))


DEMO_RUN_PREFIX, DEMO_CALIBRATION_RUN = "demo-", "demo-calibration"  # the runs' names: demo-<k>; the calibration's


def capture_runs(ws: Workspace, part: int, cell: Any, dev: Any, summaries: list, *, runs: int = 1, reshoot: int = 1,
                 run: Optional[str] = None, progress: Optional[Callable[[Any], None]] = None,
                 confirm: Optional[Callable[[Any], bool]] = None, yes: bool = False) -> tuple[Any, Any, Any]:
    """``runs`` captures of ``part`` with live processing (as ``imgpipe capture --process``), each a
    new run (``run``: the one run's name); each run's :func:`run_summary` is appended to
    ``summaries``. Stops at a faulted run. Returns the last run's (plan, capture result, processed).
    Default names ``demo-<k>`` (the first free k), not the time: the twin draws each visit from the
    run's name, so a new demo workspace and the same seeds give the same statuses, run after run."""
    names = [run] if run is not None and runs <= 1 else ws.free_run_names(part, DEMO_RUN_PREFIX, max(1, runs))
    for name in names:
        plan = capture.plan_capture(ws, part, cell=cell, run=name)
        done = capture_live(ws, plan, dev=dev, options=capture.RunOptions(yes=yes, confirm=confirm),
                            subscribers=(progress,), reshoot=reshoot)
        if done.processed is not None:
            summaries.append({"run": plan.run, **run_summary(done.processed.records)})
        if done.result.fault:
            break
    return plan, done.result, done.processed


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
    per run in ``runs`` (:func:`imgpipe.dataset.summary.distribution`: their median and worst); the others
    describe the last run. ``run``: the one run's name (default ``demo-<k>``, see :func:`capture_runs`):
    the same name and seeds give the same visit.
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
            progress=progress, confirm=confirm, yes=yes, run=DEMO_CALIBRATION_RUN,
        )
        t1 = time.perf_counter()
        res.seconds["calibrate"] = t1 - t0
        if res.calibration is not None and res.calibration.fault:
            return res
        plan, res.capture, res.processed = capture_runs(ws, part, cell, dev, res.runs, runs=runs, reshoot=reshoot,
                                                        run=run, progress=progress, confirm=confirm, yes=yes)
        res.seconds["capture"] = time.perf_counter() - t1
    add_inspection(ws, part, res.runs)  # with stored detector models: each run's figures against the truth
    res.dataset_dir = ws.dataset_dir(part, plan.run)
    if res.processed is not None:
        res.counts, res.true_error_px = status_counts(res.processed.records)
    if res.scene == "mesh":
        res.usable = add_usable_coverage(ws, part, res.runs)
    if cell.camera == "sim" and res.scene == "flat":
        res.gt_error_px = ground_truth_errors(ws, part, plan.run)
    res.seconds["total"] = time.perf_counter() - t0
    return res
