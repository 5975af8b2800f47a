"""Write a plan's views into a part's part.toml as [[region]] tables, for replay."""

from __future__ import annotations

from pathlib import Path

import tomlkit

from imgpipe.config import ConfigError, edit_toml
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import calibration_name

__all__ = ["write_part_regions"]


def write_part_regions(result, path: Path, part_id: int, *, force: bool = False, name: str = "", pose=None, mesh_file=None) -> dict:
    """Replace the [[region]] tables of ``path`` with the plan's reachable views.

    Each region gets ``id``, ``calibration = "region_XX.jpg"``, ``mask =
    {circle = [cx, cy, r]}`` (calibration-image px), ``tcp_pose`` (m, rad,
    camera TCP in the base frame) and ``waypoint`` (joint angles, rad). The
    rest of the file is kept (tomlkit). A missing file is created.

    Parameters
    ----------
    result : a :class:`imgpipe.plan.PlanResult` with reachability checked.
    pose : (position_mm, rotvec_rad) written as [part.pose] when the file has none.
    mesh_file : the planned mesh file; when ``path`` is created it is copied beside it
        (atomically; an existing copy with the same bytes is kept) and named in ``[part] mesh``.

    Raises
    ------
    ConfigError : regions exist and ``force`` is false; or reach was not checked.
    """
    path = Path(path)
    if result.reach is None:
        raise ConfigError(f"{path}: writing regions needs TCP poses: give the part pose ([part.pose] or --part-pose)")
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
    cx, cy, r = result.camera.mask_circle_px()
    order = [i for i in result.visit_order() if result.reach[i].reachable]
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
            pt = tomlkit.inline_table()
            pt["position_mm"] = [round(float(x), 3) for x in pose[0]]
            pt["rotvec_rad"] = [round(float(x), 6) for x in pose[1]]
            part["pose"] = pt
        aot = tomlkit.aot()
        for k, i in enumerate(order, start=1):
            rr = result.reach[i]
            t = tomlkit.table()
            t["id"] = k
            t["calibration"] = calibration_name(k)
            m = tomlkit.inline_table()
            m["circle"] = [cx, cy, r]
            t["mask"] = m
            t["tcp_pose"] = [round(float(x), 6) for x in rr.tcp_pose]
            t["waypoint"] = [round(float(x), 6) for x in rr.q]
            t.comment(f"plan view {i}, patch {int(result.views.patch[i])}, roll {rr.roll_rad:.3f} rad")
            aot.append(t)
        if "region" in doc:
            del doc["region"]
        doc["region"] = aot
    return {"path": str(path), "regions": len(order), "skipped_unreachable": sum(not r.reachable for r in result.reach),
            "created": created, "mesh": mesh_name}
