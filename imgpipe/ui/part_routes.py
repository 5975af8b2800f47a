"""The workbench's part side: parts (:mod:`imgpipe.ui.parts`), their meshes and surface selections
(:mod:`imgpipe.ui.meshes`), planning jobs (:mod:`imgpipe.ui.planjob`) and the regions' images and masks.

``GET/POST /api/parts``, ``GET /api/parts/{id}``, ``POST .../mesh``, ``GET .../mesh.glb``,
``GET/PUT .../selection``, ``POST .../grow``, ``GET .../setups`` (the regions' views by fixture set-up); ``POST .../plan`` (202), ``GET /api/jobs``,
``GET/DELETE /api/jobs/{job}``, ``POST .../regions``; ``GET .../regions/{r}/image``,
``GET/POST .../regions/{r}/mask-image``, ``PUT .../regions/{r}/mask``. Saves that edit part.toml need
``If-Match: <etag>`` and answer ``{"ok", "etag"}`` with an ``ETag`` header.
"""

import asyncio
from typing import Any, Optional

from imgpipe.ui import meshes
from imgpipe.ui import parts
from imgpipe.ui.jsonbody import read_json
from imgpipe.ui.planjob import Jobs, PlanOptions, write_regions
from imgpipe.workspace import Workspace

__all__ = ["add_part_routes", "add_plan_routes"]


def _if_match(request: Any) -> Optional[str]:
    return request.headers.get("if-match")


def _saved(etag: str, **extra: Any) -> Any:
    from fastapi.responses import JSONResponse  # optional extra, as in imgpipe.ui.server

    return JSONResponse({"ok": True, "etag": etag, **extra}, headers={"ETag": f'"{etag}"'})


def add_part_routes(app: Any, ws: Workspace) -> None:
    """Add the part, mesh, selection, region image and mask routes to the FastAPI ``app`` of workspace ``ws``."""
    from fastapi import APIRouter, File, Request, UploadFile  # optional extra, as in imgpipe.ui.server
    from fastapi.responses import JSONResponse, Response

    router = APIRouter()

    @router.get("/api/parts")
    async def parts_list():
        return parts.list_parts(ws)

    @router.post("/api/parts", status_code=201)
    async def parts_new(request: Request):
        d = await read_json(request)
        if not isinstance(d, dict) or set(d) - {"id", "name", "camera"}:
            raise parts.UIError('new part: expected {"id": N, "name": "...", "camera": {aperture, shutterspeed, iso}}')
        cam = d.get("camera")
        if cam is not None and not isinstance(cam, dict):
            raise parts.UIError("camera: expected {aperture, shutterspeed, iso}")
        parts.new_part(ws, d.get("id"), d.get("name"), cam)
        return parts.part_state(ws, d["id"])

    @router.get("/api/parts/{part_id}")
    async def part_get(part_id: int):
        st = parts.part_state(ws, part_id)
        return JSONResponse(st, headers={"ETag": f'"{st["etag"]}"'})

    @router.post("/api/parts/{part_id}/mesh")
    async def mesh_upload(part_id: int, request: Request, file: UploadFile = File(...)):
        data = await file.read(parts.MAX_UPLOAD + 1)
        etag = await asyncio.to_thread(meshes.save_mesh, ws, part_id, file.filename or "", data, _if_match(request))
        return _saved(etag)

    @router.get("/api/parts/{part_id}/mesh.glb")
    async def mesh_glb(part_id: int):
        glb = await asyncio.to_thread(meshes.mesh_glb, ws, part_id)
        n = len(meshes.part_mesh(ws, part_id).mesh.faces)
        return Response(glb, media_type="model/gltf-binary", headers={"X-Faces": str(n), "Cache-Control": "no-cache"})

    @router.get("/api/parts/{part_id}/selection")
    async def selection_get(part_id: int):
        return await asyncio.to_thread(meshes.read_selection, ws, part_id)

    @router.put("/api/parts/{part_id}/selection")
    async def selection_put(part_id: int, request: Request):
        d = await read_json(request)
        return _saved(await asyncio.to_thread(meshes.save_selection, ws, part_id, d, _if_match(request)))

    @router.post("/api/parts/{part_id}/grow")
    async def grow(part_id: int, request: Request):
        d = await read_json(request)
        if not isinstance(d, dict):
            raise parts.UIError('grow: expected {"face": i, "tolerance_deg": deg}')
        faces = await asyncio.to_thread(meshes.grow_region, ws, part_id, d.get("face"), d.get("tolerance_deg", 10.0))
        return {"faces": faces}

    @router.get("/api/parts/{part_id}/setups")
    async def setups_get(part_id: int):
        return await asyncio.to_thread(parts.setup_views, ws, part_id)

    @router.get("/api/parts/{part_id}/regions/{region_id}/image")
    async def region_image(part_id: int, region_id: int):
        jpg = await asyncio.to_thread(parts.region_image_jpeg, ws, part_id, region_id)
        return Response(jpg, media_type="image/jpeg", headers={"Cache-Control": "no-cache"})

    @router.get("/api/parts/{part_id}/regions/{region_id}/mask-image")
    async def region_mask(part_id: int, region_id: int):
        png = await asyncio.to_thread(parts.region_mask_png, ws, part_id, region_id)
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-cache"})

    @router.put("/api/parts/{part_id}/regions/{region_id}/mask")
    async def mask_put(part_id: int, region_id: int, request: Request):
        d = await read_json(request)
        mask = d.get("mask") if isinstance(d, dict) else None
        return _saved(await asyncio.to_thread(parts.save_mask, ws, part_id, region_id, mask, _if_match(request)))

    @router.post("/api/parts/{part_id}/regions/{region_id}/mask-image")
    async def mask_image(part_id: int, region_id: int, request: Request, file: UploadFile = File(...)):
        data = await file.read(parts.MAX_UPLOAD + 1)
        return _saved(await asyncio.to_thread(parts.save_mask_image, ws, part_id, region_id, data, _if_match(request)))

    app.include_router(router)


def add_plan_routes(app: Any, ws: Workspace) -> Jobs:
    """Add the planning routes (start, list, cancel, read a job; write its regions) to ``app``; returns its :class:`Jobs`."""
    from fastapi import APIRouter, Request  # optional extra, as in imgpipe.ui.server

    router = APIRouter()
    jobs = Jobs(ws)

    @router.post("/api/parts/{part_id}/plan", status_code=202)
    async def plan_start(part_id: int, request: Request):
        opt = PlanOptions.parse(await read_json(request))
        job = await asyncio.to_thread(jobs.start, part_id, opt)
        return job.status()

    @router.get("/api/jobs")
    async def jobs_list():
        return [j.status() for j in jobs.list()]

    @router.delete("/api/jobs/{job_id}")
    async def job_cancel(job_id: str):
        """Cancel a running plan (its worker stops at the planner's next stage), or discard a finished one."""
        return jobs.cancel(job_id).status()

    @router.get("/api/jobs/{job_id}")
    async def job_get(job_id: str):
        job = jobs.get(job_id)
        out = job.status()
        if job.state == "done":
            out["plan"] = job.view
        return out

    @router.post("/api/parts/{part_id}/regions")
    async def regions_write(part_id: int, request: Request):
        d = await read_json(request)
        if not isinstance(d, dict) or not isinstance(d.get("job"), str):
            raise parts.UIError('write regions: expected {"job": "<job id>", "force": false}')
        info = await asyncio.to_thread(write_regions, ws, jobs, part_id, d["job"], _if_match(request), force=bool(d.get("force")))
        jobs.mark_written(jobs.get(d["job"]))  # kept a while longer, to write it again; then forgotten
        return _saved(info.pop("etag"), **info)

    app.include_router(router)
    return jobs
