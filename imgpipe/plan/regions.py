"""A plan's views as a part's [[region]] tables (waypoints for replay), in either cell layout."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import tomlkit

from imgpipe.config import ConfigError, edit_toml
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import calibration_name

__all__ = ["PlannedRegion", "arm_regions", "write_part_regions"]


@dataclass(frozen=True)
class PlannedRegion:
    """One region to write: the plan's view index, the roll about the optical axis (rad), the joint
    angles (rad, UR order base..wrist 3), the TCP pose [x, y, z, rx, ry, rz] (m, rad, base frame)
    and the patch the view was planned for (-1: none), and its fixture set-up (the number of its
    ``[[part.setup]]``, 1-based; 0: the part's one pose)."""

    view: int
    roll_rad: float
    q: tuple[float, ...]
    tcp_pose: tuple[float, ...]
    patch: int = -1
    setup: int = 0


def arm_regions(result) -> list[PlannedRegion]:
    """The camera-on-arm regions of a plan (:class:`imgpipe.plan.PlanResult` with reach checked):
    its reachable views in visiting order. Raises ConfigError when reach was not checked."""
    if result.reach is None:
        raise ConfigError("writing regions needs TCP poses: give the part pose ([part.pose] or --part-pose)")
    return [PlannedRegion(int(i), float(result.reach[i].roll_rad), tuple(float(v) for v in result.reach[i].q),
                          tuple(float(v) for v in result.reach[i].tcp_pose), int(result.views.patch[i]))
            for i in result.visit_order() if result.reach[i].reachable]


def _pose_table(pose) -> tomlkit.items.InlineTable:
    pt = tomlkit.inline_table()
    pt["position_mm"] = [round(float(x), 3) for x in pose[0]]
    pt["rotvec_rad"] = [round(float(x), 6) for x in pose[1]]
    return pt


def write_part_regions(regions: Sequence[PlannedRegion], path: Path, part_id: int, *,
                       circle: tuple[float, float, float], force: bool = False, name: str = "", pose=None,
                       mesh_file=None, planned_for: Optional[dict] = None, skipped: int = 0, setups=()) -> dict:
    """Replace the [[region]] tables of ``path`` with ``regions`` (in order, ids from 1).

    Each region gets ``id``, ``calibration = "region_XX.jpg"``, ``mask = {circle = [cx, cy, r]}``
    (``circle``: calibration-image px; :func:`imgpipe.plan.masks.write_region_masks` then narrows
    it to what can be inspected), ``tcp_pose`` (m, rad, TCP in the base frame) and ``waypoint``
    (joint angles, rad). The rest of the file is kept (tomlkit). A missing file is created.

    Parameters
    ----------
    pose : (position_mm, rotvec_rad) written as [part.pose] when the file has none.
    mesh_file : the planned mesh file; when ``path`` is created it is copied beside it
        (atomically; an existing copy with the same bytes is kept) and named in ``[part] mesh``.
    planned_for : written as ``[part.planned_for]`` (the mount and tool the waypoints assume,
        :meth:`imgpipe.config.CellGeometry.planned_for`), replacing what was there.
    skipped : planned views left out (unreachable), reported back.
    setups : (position_mm, rotvec_rad) poses written as the ``[[part.setup]]`` tables, replacing them
        (a plan over set-ups it chose); a region with a set-up gets ``setup = N`` (1-based) either way.

    Raises
    ------
    ConfigError : regions exist and ``force`` is false.
    """
    path = Path(path)
    created, mesh_name = False, None
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = tomlkit.document()
        doc.add(tomlkit.comment(f"part {part_id}: created by `imgpipe plan`"))
        t = tomlkit.table()
        t["id"] = part_id
        t["name"] = name or f"part {part_id}"
        if mesh_file is not None:
            src = Path(mesh_file)
            mesh_name = src.name
            dst = path.parent / mesh_name
            data = src.read_bytes()
            if not (dst.exists() and dst.read_bytes() == data):
                if dst.exists():
                    raise ConfigError(f"{dst}: a different file of that name is already there; rename it or the mesh")
                atomic_write_bytes(dst, data)
            t["mesh"] = mesh_name
        doc["part"] = t
        atomic_write_bytes(path, tomlkit.dumps(doc).encode("utf-8"))
        created = True
    cx, cy, r = (float(v) for v in circle)
    with edit_toml(path) as doc:
        existing = doc.get("region")
        if existing and not force:
            raise ConfigError(
                f"{path}: key 'region': already has {len(existing)} [[region]] table(s); pass --force to replace them"
            )
        part = doc.get("part")
        if part is None:
            part = tomlkit.table()
            part["id"] = part_id
            doc["part"] = part
        if pose is not None and "pose" not in part:
            part["pose"] = _pose_table(pose)
        if setups:
            sa = tomlkit.aot()
            for sp in setups:
                t = tomlkit.table()
                pt = _pose_table(sp)
                t["position_mm"], t["rotvec_rad"] = pt["position_mm"], pt["rotvec_rad"]
                sa.append(t)
            if "setup" in part:
                del part["setup"]
            part["setup"] = sa
        if planned_for is not None:
            pf = tomlkit.inline_table()
            for k, v in planned_for.items():
                pf[k] = _pose_table((v["position_mm"], v["rotvec_rad"])) if isinstance(v, dict) else v
            part["planned_for"] = pf
        aot = tomlkit.aot()
        for k, rr in enumerate(regions, start=1):
            t = tomlkit.table()
            t["id"] = k
            t["calibration"] = calibration_name(k)
            m = tomlkit.inline_table()
            m["circle"] = [cx, cy, r]
            t["mask"] = m
            t["tcp_pose"] = [round(float(x), 7) for x in rr.tcp_pose]
            t["waypoint"] = [round(float(x), 7) for x in rr.q]
            if rr.setup:
                t["setup"] = int(rr.setup)
            patch = f", patch {rr.patch}" if rr.patch >= 0 else ""
            t.comment(f"plan view {rr.view}{patch}, roll {rr.roll_rad:.3f} rad")
            aot.append(t)
        if "region" in doc:
            del doc["region"]
        doc["region"] = aot
    return {"path": str(path), "regions": len(regions), "skipped_unreachable": int(skipped), "created": created,
            "mesh": mesh_name}
