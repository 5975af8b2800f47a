"""The workbench's capture side: a part's runs (:mod:`imgpipe.ui.runs`: the list, the report, the live
events of a run) and this server's capture (:mod:`imgpipe.ui.capturejob`: start, confirm, pause, stop).

``GET /api/parts/{id}/runs``, ``.../runs/{run}/report``, ``.../runs/{run}/defects`` (the blobs of its
inspect.csv, :func:`~imgpipe.ui.runs.run_defects`) and ``.../runs/{run}/events`` (server-sent events
from the run's start, :class:`~imgpipe.ui.runs.RunFollow`).

``GET /api/capture``: the devices cell.toml selects (before anything opens) and this server's
capture, if any. ``POST /api/parts/{id}/capture`` ``{"process", "resume", "run"}`` starts one (202).
``POST /api/captures/{job}/confirm`` ``{"move": true|false}`` answers a real robot's confirmation;
``POST /api/captures/{job}/pause`` and ``.../stop`` end it. Every one of them is a state-changing
request: the server's cross-site checks and page token apply (:func:`imgpipe.ui.server.cross_site_reason`).
"""

import asyncio
import json
from typing import Any

from imgpipe.ui.capturejob import CaptureOptions, Captures, cell_devices
from imgpipe.ui.jsonbody import read_json
from imgpipe.ui.parts import UIError
from imgpipe.ui.runs import RunFollow, list_runs, report_path, run_defects
from imgpipe.workspace import Workspace

__all__ = ["add_capture_routes"]


def add_capture_routes(app: Any, ws: Workspace) -> Captures:
    """Add the run and capture routes to the FastAPI ``app`` of workspace ``ws``; returns its :class:`Captures`."""
    from fastapi import APIRouter, Request  # optional extra, as in imgpipe.ui.server
    from fastapi.responses import FileResponse, StreamingResponse

    router = APIRouter()
    captures = Captures(ws)

    @router.get("/api/parts/{part_id}/runs")
    async def runs(part_id: int):
        return await asyncio.to_thread(list_runs, ws, part_id)

    @router.get("/api/parts/{part_id}/runs/{run}/report")
    async def run_report(part_id: int, run: str):
        return FileResponse(report_path(ws, part_id, run), media_type="text/html")

    @router.get("/api/parts/{part_id}/runs/{run}/defects")
    async def run_defects_get(part_id: int, run: str):
        """The run's defect blobs from its inspect.csv (:func:`imgpipe.ui.runs.run_defects`)."""
        return await asyncio.to_thread(run_defects, ws, part_id, run)

    @router.get("/api/parts/{part_id}/runs/{run}/events")
    async def run_events(part_id: int, run: str, request: Request):
        """Server-sent events from the start of the run: ``record`` per journal line, ``result`` per new or
        changed manifest.csv row (a shot's processing status), ``end`` once the run and its processing are over."""
        follow = await asyncio.to_thread(RunFollow, ws, part_id, run)

        async def stream():
            yield "retry: 2000\n\n"
            idle = 0.0
            while True:
                for kind, data in await asyncio.to_thread(follow.poll):
                    yield f"event: {kind}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"
                    idle = 0.0
                if follow.done:
                    yield f"event: end\ndata: {json.dumps(follow.summary(), separators=(',', ':'))}\n\n"
                    return
                if await request.is_disconnected():
                    return
                await asyncio.sleep(0.25)
                idle += 0.25
                if idle >= 15:
                    idle = 0.0
                    yield ": keep-alive\n\n"

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"})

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
