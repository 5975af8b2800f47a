"""Rehearse a part's capture on the digital twin before the robot moves: ``imgpipe rehearse --part N``.

The part (its part.toml, mesh and masks) goes into a scratch workspace of its own,
``.imgpipe-cache/rehearsal/part_<N>/`` (:meth:`imgpipe.workspace.Workspace.rehearsal_dir`), with a
copy of the cell in which both devices are the twin's: the sim robot, with the cell's layout and a
repeatability error, and the sim camera rendering the part's mesh under the cell's light at the
camera's image size. There the production path runs as a user runs it: calibration, then
``runs`` captures, each processed live (registration, the pose warp and its gates, image QA)
without re-shoots, each run a new visit. A region is predicted ``ok`` when every rehearsal shot
of it came out ok; otherwise the worst status and its reason are its prediction.

Nothing here touches the cell's own devices or files: the scratch workspace is rewritten each time.
The forecast alone is kept beside part.toml (:mod:`imgpipe.capture.forecast`), with a hash of the
part's inputs, so that the workbench shows each region's prediction and says when the part changed after it.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import tomlkit

from imgpipe.capture import calibrate
from imgpipe.capture.devices import devices
from imgpipe.capture.engine import RunOptions, plan_capture
from imgpipe.capture.forecast import inputs_sha256, write_forecast
from imgpipe.capture.live import capture_live
from imgpipe.config import Cell, ConfigError, cell_geometry, jsonable, load_workspace_cell, load_workspace_part
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import Workspace

__all__ = ["RegionForecast", "Rehearsal", "rehearse", "rehearsal_cell"]

#: The rehearsal's calibration run.
CALIBRATION_RUN = "rehearsal-calibration"
#: Worse first: a region's prediction is the worst status any of its rehearsal shots got.
_RANK = {"failed": 0, "quarantined": 1, "flagged": 2, "skipped": 3, "ok": 4}


@dataclass
class RegionForecast:
    """A region's predicted status over the rehearsal runs: ``status`` the worst, ``reason`` its
    reason, ``statuses`` per run, ``true_p95_px`` registration's true error per run (px, full res)."""

    region: int
    status: str = "missing"
    reason: str = ""
    statuses: list[str] = field(default_factory=list)
    true_p95_px: list[Optional[float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"region": self.region, "status": self.status, "reason": self.reason, "statuses": list(self.statuses),
                "true_p95_px": [None if v is None else round(v, 3) for v in self.true_p95_px]}


@dataclass
class Rehearsal:
    """The rehearsal of one part: per region its forecast, the scratch workspace, the runs."""

    part: int
    workspace: Workspace
    runs: list[str] = field(default_factory=list)
    regions: dict[int, RegionForecast] = field(default_factory=dict)
    #: The calibration run's problem (a fault, or images refused as showing no part), if any.
    calibration_problem: str = ""
    #: :func:`inputs_sha256` of the part as rehearsed.
    inputs_sha256: str = ""

    @property
    def ok(self) -> bool:
        return not self.calibration_problem and bool(self.regions) and all(r.status == "ok" for r in self.regions.values())

    @property
    def yield_first_shot(self) -> float:
        """Share of the rehearsal shots that came out ok (every shot is a first shot: no re-shoots)."""
        st = [s for r in self.regions.values() for s in r.statuses]
        return sum(s == "ok" for s in st) / len(st) if st else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"part": self.part, "workspace": str(self.workspace.root), **self.forecast()}

    def forecast(self) -> dict[str, Any]:
        """What ``rehearsal.json`` keeps of it: no paths, so the same rehearsal writes the same bytes."""
        return {"runs": list(self.runs), "ok": self.ok, "yield_first_shot": round(self.yield_first_shot, 4),
                "calibration_problem": self.calibration_problem, "inputs_sha256": self.inputs_sha256,
                "regions": [self.regions[k].to_dict() for k in sorted(self.regions)]}


def rehearsal_cell(cell: Cell, *, seed: int = 0) -> str:
    """The scratch cell.toml: ``cell`` with both devices the twin's, the mesh scene at the camera's
    image size, no seeded defects, no delays; the layout, motion, light and repeatability kept."""
    d = jsonable(cell.model_dump(exclude_none=True, exclude={"source", "ur_rtde", "gphoto2", "daemon"}))
    geo = cell_geometry(cell)
    d["camera"], d["robot"] = "sim", "sim"
    sc = d.setdefault("sim_camera", {})
    sc.update(scene="mesh", width=geo.image_px[0], height=geo.image_px[1], defects=0, delay_s=0.0, seed=seed)
    d.setdefault("sim_robot", {}).update(time_scale=0.0)
    d.setdefault("motion", {})["settle_s"] = 0.0
    doc = tomlkit.document()
    doc.add(tomlkit.comment("imgpipe rehearse: the cell with the twin's devices (rewritten each time; do not edit)"))
    for k, v in d.items():
        doc[k] = v
    return tomlkit.dumps(doc)


def _scratch(ws: Workspace, part_id: int, cell: Cell, seed: int) -> Workspace:
    """A fresh scratch workspace holding the part (part.toml, mesh, selections, masks) and the twin's cell."""
    part = load_workspace_part(ws, part_id)
    if part.mesh is None:
        raise ConfigError(f"{part.source}: key 'part.mesh': not set; the rehearsal renders the part's mesh "
                          "(set [part] mesh = \"<file>.stl\")")
    root = ws.rehearsal_dir(part_id)
    if root.exists():
        shutil.rmtree(root)
    sw = Workspace(root)
    sw.part_dir(part_id).mkdir(parents=True)
    for f in ws.part_dir(part_id).iterdir():  # part.toml, the mesh, selections; not images or runs
        if f.is_file() and f.suffix.lower() in (".toml", ".stl", ".ply", ".obj", ".json"):
            shutil.copy2(f, sw.part_dir(part_id) / f.name)
    if ws.masks_dir(part_id).is_dir():
        shutil.copytree(ws.masks_dir(part_id), sw.masks_dir(part_id))
    sw.capture.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(sw.cell_toml, rehearsal_cell(cell, seed=seed).encode("utf-8"))
    return sw


def rehearse(ws: Workspace, part_id: int, *, runs: int = 2, seed: int = 0,
             progress: Optional[Callable[[Any], None]] = None) -> Rehearsal:
    """Rehearse part ``part_id``'s capture on the twin: calibrate, then ``runs`` captures processed
    live, in a scratch workspace (see the module). Returns each region's forecast, also written to
    ``rehearsal.json`` beside part.toml (:func:`imgpipe.capture.forecast.write_forecast`; on a calibration fault too).

    Raises
    ------
    ConfigError : the part has no mesh, or its set-up is invalid (one line).
    """
    if runs < 1:
        raise ValueError("runs must be >= 1")
    cell = load_workspace_cell(ws)
    sw = _scratch(ws, part_id, cell, seed)
    scell = load_workspace_cell(sw)
    out = Rehearsal(part_id, sw, inputs_sha256=inputs_sha256(ws, part_id))
    # A fixed name, not the time's: the twin draws a run's noise and light from its name (same seeds, same forecast).
    cplan = calibrate.plan_calibration(sw, part_id, cell=scell, run=CALIBRATION_RUN)
    with devices(scell, sw, use_daemon=False) as dev:
        cal = calibrate.run_calibration(sw, part_id, robot=dev.robot, camera=dev.camera, cell=scell, progress=progress,
                                        yes=True, plan=cplan)
        if cal is not None and (cal.fault or cal.refused):
            why = cal.fault.get("message", str(cal.fault)) if cal.fault else "; ".join(
                f"region {k}: {w}" for k, (_, w) in sorted(cal.refused.items()))
            out.calibration_problem = why
            for k in cal.refused:
                out.regions[k] = RegionForecast(k, "quarantined", f"calibration image refused: {cal.refused[k][1]}")
            if cal.fault:
                write_forecast(ws, part_id, out.forecast())
                return out
        for k in range(runs):
            plan = plan_capture(sw, part_id, cell=scell, run=f"rehearsal-{k + 1}")
            done = capture_live(sw, plan, dev=dev, options=RunOptions(yes=True),
                                subscribers=(progress,), reshoot=0, report=False)
            out.runs.append(plan.run)
            for r in (done.processed.records if done.processed is not None else []):
                fc = out.regions.setdefault(r.region, RegionForecast(r.region, "ok"))
                st = r.status.value
                fc.statuses.append(st)
                fc.true_p95_px.append(r.true_err_p95_px)
                if _RANK.get(st, 0) < _RANK.get(fc.status, 0):
                    why = r.reason or ""
                    # The scratch shot's path says nothing to the user: keep what is wrong.
                    fc.status, fc.reason = st, why.split(": ", 1)[-1] if why.startswith(str(sw.root)) else why
    write_forecast(ws, part_id, out.forecast())
    return out
