"""Part 2, the CAD cell (``imgpipe demo --part 2``): plan -> calibrate -> capture --process on the twin.

The automated cell of the brief: the camera rides on the arm (``mount = "camera_on_arm"``), the
part (the demo vane, :mod:`imgpipe.sim.vane`) stands still on the table, and the sim camera
renders its mesh (``[sim_camera] scene = "mesh"``) at the pose the sim robot actually reaches.
It is a cell of its own, so it is a workspace of its own: ``<workspace>/cad/`` (written on
first use from :mod:`imgpipe.config.template`; everything it writes stays inside it).

:func:`run_cad_demo` plans views from the mesh and writes them with their masks as part 2's
regions, through the library functions of ``imgpipe plan --part 2`` (``imgpipe.plan.cell``), calibrates,
captures with live processing, and summarises: coverage, views, registration's true error
(``true_err_*``), the defects in ok outputs (:func:`imgpipe.dataset.truth_labels.defects_in_outputs`)
and the usable coverage, predicted and measured (:mod:`imgpipe.dataset.usable_coverage`), by the truth.
"""

from __future__ import annotations

import time
import tomllib
from pathlib import Path
from typing import Any, Callable, Optional

from imgpipe import sim
from imgpipe.capture import calibrate
from imgpipe.capture.devices import devices
from imgpipe.config import cell_geometry, cell_toml_text, load_workspace_cell, part_toml_header
from imgpipe.config.geometry import CANON_IMAGE_PX
from imgpipe.dataset.summary import add_inspection, status_counts
from imgpipe.dataset.truth_labels import defects_in_outputs
from imgpipe.dataset.usable_coverage import add_usable_coverage
from imgpipe.demo.manual import DEMO_CALIBRATION_RUN, MESH_NAME, DemoResult, capture_runs
from imgpipe.imageio import atomic_write_bytes
from imgpipe.plan import Plane
from imgpipe.plan.cell import plan_for_cell, write_cell_plan
from imgpipe.workspace import Workspace

__all__ = ["CAD_PART", "CAD_DIR", "write_cad_workspace", "run_cad_demo"]

CAD_PART = 2
#: The CAD cell's workspace, inside the workspace the demo runs in.
CAD_DIR = "cad"
PART_POSITION_MM = (450.0, 0.0, 0.0)
#: The tent's panel, 1 m from the part's middle, up and toward +y, as the manual cell's (base frame, mm).
LIGHT_CENTRE_MM = (450.0, 450.1, 943.0)
#: tool0 -> camera optical centre (m, rad): the cell's [motion] tcp_offset, which plan, robot and twin read.
TOOL = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)


def write_cad_workspace(root: Path | str, *, size: tuple[int, int] = CANON_IMAGE_PX, defects: int = 24, seed: int = 0,
                        robot_seed: int = 1, repeatability_scale: float = 1.0,
                        vane: sim.VaneParams = sim.VaneParams()) -> Workspace:
    """Write the CAD cell into ``root`` (cell.toml, part 2's part.toml and mesh) where missing.

    Parameters
    ----------
    size : the sim camera's image size, px (the Canon's by default; tests pass less).
    defects : seeded defects per part. repeatability_scale : times the sim robot's default
        repeatability (1.5/1.5/0.3 mm, 0.05/0.05/0.8 deg, 1-sigma in the tool frame).
    vane : the part's design (:class:`imgpipe.sim.VaneParams`).
    """
    ws = Workspace(Path(root))
    ws.part_dir(CAD_PART).mkdir(parents=True, exist_ok=True)
    ws.capture.mkdir(parents=True, exist_ok=True)
    cell = cell_toml_text(
        title="The CAD demo cell: the camera rides on a simulated UR5e, the part (the demo vane) stands on the table.",
        size=size, seed=seed, robot_seed=robot_seed, scene="mesh", defects=defects, mount="camera_on_arm",
        repeatability_scale=repeatability_scale, tcp_offset=TOOL, part_pose_mm=(PART_POSITION_MM, (0.0, 0.0, 0.0)),
        light_centre_mm=LIGHT_CENTRE_MM, daemon=False)
    if not ws.cell_toml.exists():
        atomic_write_bytes(ws.cell_toml, cell.encode("utf-8"))
    mesh_path = ws.part_dir(CAD_PART) / MESH_NAME
    if not mesh_path.exists():
        atomic_write_bytes(mesh_path, sim.make_vane(vane).export(file_type="stl"))
    toml = ws.part_toml(CAD_PART)
    if not toml.exists():
        text = "\n".join(part_toml_header(CAD_PART, "demo vane (CAD cell)", mesh=MESH_NAME,
                                           pose_mm=(PART_POSITION_MM, (0.0, 0.0, 0.0))))
        atomic_write_bytes(toml, text.encode("utf-8"))
    return ws


def _plan(ws: Workspace, *, area_per_sample_mm2: float, seed: int) -> tuple[int, float]:
    """Plan part 2's regions and masks from its mesh (when it has none yet), as
    ``imgpipe plan vane.stl --part 2 --table 0,0,0,0,0,1`` does in this cell."""
    toml = ws.part_toml(CAD_PART)
    regions = tomllib.loads(toml.read_text(encoding="utf-8")).get("region") or []
    if regions:
        return len(regions), float("nan")  # planned before: the regions stand (delete them to re-plan)
    geo = cell_geometry(load_workspace_cell(ws), part_toml=toml)
    # With the cell given, selection uses only views the robot reaches: the default search is safe.
    cp = plan_for_cell(ws.part_dir(CAD_PART) / MESH_NAME, geo, seed=seed, area_per_sample_mm2=area_per_sample_mm2,
                       table=Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)))
    info = write_cell_plan(cp, toml, CAD_PART, force=True)
    return int(info["regions"]), cp.coverage


def run_cad_demo(
    ws: Workspace,
    *,
    size: tuple[int, int] = CANON_IMAGE_PX,
    area_per_sample_mm2: float = 100.0,
    seed: int = 0,
    run: Optional[str] = None,
    progress: Optional[Callable[[dict], None]] = None,
    confirm: Optional[Callable[[Any], bool]] = None,
    yes: bool = False,
    on_open: Optional[Callable[[Any, Any], None]] = None,
    workers: Optional[int] = None,
    runs: int = 1,
) -> DemoResult:
    """Run the CAD cell in ``ws`` (written first where missing, see :func:`write_cad_workspace`).

    Returns coverage (of the inspectable surface by the reachable views, on the planner's
    samples), views, the calibration and capture results, status counts, the true error per
    region and the defects that landed in ok outputs, wall seconds per stage and CPU seconds.
    ``runs`` > 1 (with ``run`` None) captures that many runs, each a new part on a new visit, and
    keeps one :func:`imgpipe.dataset.summary.run_summary` per run in ``runs``; the rest describes the last.
    """
    cpu0 = time.process_time()
    write_cad_workspace(ws.root, size=size, seed=seed)
    res = DemoResult(workspace=ws.root, scene="mesh")
    t0 = time.perf_counter()
    res.views, res.coverage = _plan(ws, area_per_sample_mm2=area_per_sample_mm2, seed=seed)
    res.seconds["plan"] = time.perf_counter() - t0
    cell = load_workspace_cell(ws)
    t1 = time.perf_counter()
    with devices(cell, ws, on_open=(lambda d: on_open(cell, d)) if on_open else None) as dev:
        res.calibration = calibrate.run_calibration(ws, CAD_PART, robot=dev.robot, camera=dev.camera, daemon=dev.daemon,
                                                    cell=cell, only_missing=True, progress=progress, confirm=confirm, yes=yes,
                                                    run=DEMO_CALIBRATION_RUN)
        t2 = time.perf_counter()
        res.seconds["calibrate"] = t2 - t1
        if res.calibration is not None and res.calibration.fault:
            return res
        plan, res.capture, res.processed = capture_runs(ws, CAD_PART, cell, dev, res.runs, runs=runs if run is None else 1,
                                                        reshoot=0, run=run, progress=progress, confirm=confirm, yes=yes)
        res.seconds["capture"] = time.perf_counter() - t2
    res.dataset_dir = ws.dataset_dir(CAD_PART, plan.run)
    if res.processed is not None:
        res.counts, res.true_error_px = status_counts(res.processed.records)
    res.defects_ok, res.defects_seen = defects_in_outputs(ws, CAD_PART, plan.run)
    add_inspection(ws, CAD_PART, res.runs)
    res.usable = add_usable_coverage(ws, CAD_PART, res.runs)
    res.seconds["total"] = time.perf_counter() - t0
    res.cpu_seconds = time.process_time() - cpu0
    return res
