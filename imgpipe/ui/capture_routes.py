"""The workbench's capture routes (:mod:`imgpipe.ui.capturejob`): start, confirm, pause, stop, status.

``GET /api/capture``: the devices cell.toml selects (before anything opens) and this server's
capture, if any. ``POST /api/parts/{id}/capture`` ``{"process", "resume", "run"}`` starts one (202).
``POST /api/captures/{job}/confirm`` ``{"move": true|false}`` answers a real robot's confirmation;
``POST /api/captures/{job}/pause`` and ``.../stop`` end it. Every one of them is a state-changing
request: the server's cross-site checks and page token apply (:func:`imgpipe.ui.server.cross_site_reason`).
"""

import asyncio
from typing import Any

from imgpipe.ui.capturejob import CaptureOptions, Captures, cell_devices
from imgpipe.ui.jsonbody import read_json
from imgpipe.ui.parts import UIError
from imgpipe.workspace import Workspace

__all__ = ["add_capture_routes"]


def add_capture_routes(app: Any, ws: Workspace) -> Captures:
    """Add the capture routes to the FastAPI ``app`` of workspace ``ws``; returns their :class:`Captures`."""
    from fastapi import APIRouter, Request  # optional extra, as in imgpipe.ui.server

    router = APIRouter()
    captures = Captures(ws)

    @router.get("/api/capture")
    async def capture_state():
        job = captures.current
        return {"devices": await asyncio.to_thread(cell_devices, ws), "capture": job.status() if job else None}

    @router.post("/api/parts/{part_id}/capture", status_code=202)
    async def capture_start(part_id: int, request: Request):
        opt = CaptureOptions.parse(await read_json(request))
        job = await asyncio.to_thread(captures.start, part_id, opt)
        return job.status()

    @router.get("/api/captures/{job_id}")
    async def capture_get(job_id: str):
        return captures.get(job_id).status()

    @router.post("/api/captures/{job_id}/confirm")
    async def capture_confirm(job_id: str, request: Request):
        d = await read_json(request)
        if not isinstance(d, dict) or set(d) != {"move"} or not isinstance(d["move"], bool):
            raise UIError('confirm: expected {"move": true} (move the robot) or {"move": false}')
        job = captures.get(job_id)
        job.answer(d["move"])
        return job.status()

    @router.post("/api/captures/{job_id}/pause")
    async def capture_pause(job_id: str):
        job = captures.get(job_id)
        job.pause()
        return job.status()

    @router.post("/api/captures/{job_id}/stop")
    async def capture_stop(job_id: str):
        job = captures.get(job_id)
        job.stop()
        return job.status()

    app.include_router(router)
    return captures
