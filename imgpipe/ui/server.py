"""The workbench's web server: FastAPI routes over :mod:`imgpipe.ui.parts`, planning jobs and runs.

Binds to loopback by default; any other address needs a token (as the
capture daemon: :func:`imgpipe.capture.daemon.is_loopback`). With a token every
``/api`` request carries ``Authorization: Bearer <token>`` (or ``?token=``
for server-sent events and links). Bad input gets a 4xx with a one-line
``{"error": "..."}`` and writes nothing; saves that edit part.toml need
``If-Match: <etag>`` and get 409 "changed on disk, reload" when the file
changed since.

Cross-site requests: every state-changing request (anything but GET/HEAD/OPTIONS)
is refused with 403 when its ``Origin`` is not this server or its
``Sec-Fetch-Site`` is not ``same-origin``/``none``, and it must carry the page
token (``X-Imgpipe-Page``): a random value made at each launch and written into
the page the server serves, so only that page (not a form or script on another
site, which cannot read it) can change anything. With ``--token`` a valid
bearer token stands in for the page token.

Resource limits: request bodies at most :data:`MAX_JSON_BODY` (JSON) or
:data:`MAX_FORM_BODY` (uploads) bytes (413), JSON nested at most
:data:`MAX_JSON_DEPTH` deep (400), and the planning jobs' own bounds
(:class:`imgpipe.ui.planjob.Jobs`). Every error, an unknown route or a bug
included, is a JSON ``{"error": "..."}``.

FastAPI and uvicorn are the optional ``[ui]`` extra: they are imported when
the app is made (see :func:`require_extra`). The routes live beside it, one module per concern:
:mod:`imgpipe.ui.part_routes` (parts, meshes, masks, planning) and :mod:`imgpipe.ui.capture_routes`
(runs, their defects and this server's capture).
"""


import contextlib
import hmac
import json
import secrets
import socket
import threading
import time
from pathlib import Path
from typing import Any, Iterator, Optional

from imgpipe.config import ConfigError
from imgpipe.capture.daemon import is_loopback
from imgpipe.extras import missing_extra
from imgpipe.imageio import OutputError
from imgpipe.ui import meshes
from imgpipe.ui import parts
from imgpipe.ui.capture_routes import add_capture_routes
from imgpipe.ui.jsonbody import MAX_JSON_DEPTH, json_depth  # noqa: F401  (their old home)
from imgpipe.ui.part_routes import add_part_routes, add_plan_routes
from imgpipe.workspace import Workspace

__all__ = ["require_extra", "check_bind", "add_auth", "add_error_handlers", "create_app", "serve", "background_server", "STATIC"]

STATIC = Path(__file__).parent / "static"


def require_extra() -> None:
    """Raise :class:`imgpipe.extras.MissingExtraError` naming the ``ui`` extra when the web stack is absent."""
    try:
        import fastapi  # noqa: F401  (optional extra)
        import uvicorn  # noqa: F401
        import python_multipart  # noqa: F401
    except ImportError as e:
        raise missing_extra("ui", e, what="imgpipe ui") from None


def check_bind(host: str, token: Optional[str]) -> None:
    """Loopback, or a token: raise ConfigError otherwise (and for a malformed token)."""
    if token is not None and (not token or any(c.isspace() for c in token) or len(token) > 200):
        raise ConfigError("ui: token must be 1..200 characters without spaces")
    if not is_loopback(host) and not token:
        raise ConfigError(
            f"ui: listening on {host} (not loopback) needs a token: pass --token T; the page is then opened "
            "as http://HOST:PORT/?token=T"
        )


#: Largest JSON request body, bytes: a selection of every face of a 2-million-face mesh.
MAX_JSON_BODY = 16 << 20
#: Largest multipart body (a mesh or mask upload), bytes: the upload limit and room for the form around it.
MAX_FORM_BODY = parts.MAX_UPLOAD + (1 << 20)


class BodyLimit:
    """ASGI middleware: refuse request bodies over their limit (413, JSON) before they are read into memory.

    A ``Content-Length`` over the limit is refused at once; a body without one (chunked) is counted as it
    arrives and refused once over.
    """

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        form = headers.get("content-type", "").startswith("multipart/")
        limit = MAX_FORM_BODY if form else MAX_JSON_BODY
        what = "an upload" if form else "a JSON body"
        reason = f"request body: more than {limit} bytes, the limit for {what}"
        try:
            declared = int(headers.get("content-length", "0"))
        except ValueError:
            declared = 0
        if declared > limit:
            return await _send_json(send, 413, {"error": reason})
        seen = 0

        async def counted() -> Any:
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    raise parts.UIError(reason, status=413)
            return msg

        return await self.app(scope, counted, send)


async def _send_json(send: Any, status: int, body: dict[str, Any]) -> None:
    data = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode())]})
    await send({"type": "http.response.body", "body": data})


#: Methods that change nothing; every other one passes the cross-site checks of :func:`cross_site_reason`.
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: The request header carrying the page token, and the page's <meta> that hands it to the page's script.
PAGE_HEADER = "X-Imgpipe-Page"
PAGE_META = "imgpipe-page"


def page_html(page_token: str) -> str:
    """index.html with this launch's page token in a ``<meta name="imgpipe-page">`` (read by app.js)."""
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    return html.replace("<head>", f'<head>\n<meta name="{PAGE_META}" content="{page_token}">', 1)


def cross_site_reason(headers: Any, scheme: str, page_token: str, *, bearer_ok: bool = False) -> str:
    """Why a state-changing request is refused as cross-site ("" when it is not).

    ``Sec-Fetch-Site`` (sent by every current browser) must be ``same-origin`` or ``none`` (typed
    by the user); ``same-site`` is refused too, since another port on 127.0.0.1 is "same-site". An
    ``Origin`` must be this server (the Host header, already checked to be a loopback name or behind a
    token). Without either header (curl, scripts) the page token decides, as it does for everyone:
    only a page this launch served knows it. ``bearer_ok``: the request carried the right ``--token``.
    """
    sfs = headers.get("sec-fetch-site", "")
    if sfs and sfs not in ("same-origin", "none"):
        return f"cross-site request refused (Sec-Fetch-Site: {sfs[:40]}); use the workbench page itself"
    origin = headers.get("origin")
    if origin is not None:
        own = f"{scheme}://{headers.get('host', '')}"
        if origin != own:
            return f"request from {origin[:80]!r} refused: not this workbench ({own}); use the workbench page itself"
    if bearer_ok:
        return ""
    given = headers.get(PAGE_HEADER.lower(), "")
    if not hmac.compare_digest(given.encode(), page_token.encode()):
        return (f"missing or stale page token ({PAGE_HEADER}): reload the workbench page "
                "(each launch of imgpipe ui gives it a new one)")
    return ""


def add_error_handlers(app: Any) -> None:
    """Every error as one JSON line ``{"error": "..."}``: the API's own (UIError with its status, ConfigError 400,
    OutputError 507), Starlette's (an unknown route, a wrong method), validation (422) and a bug (500)."""
    from fastapi.exceptions import RequestValidationError  # optional extra
    from fastapi.responses import JSONResponse
    from starlette.exceptions import HTTPException as StarletteHTTPException

    @app.exception_handler(parts.UIError)
    async def _ui_error(_req: Any, e: parts.UIError):
        return JSONResponse({"error": str(e)}, status_code=e.status)

    @app.exception_handler(ConfigError)
    async def _config_error(_req: Any, e: ConfigError):
        return JSONResponse({"error": " ".join(str(e).split())}, status_code=400)

    @app.exception_handler(OutputError)
    async def _output_error(_req: Any, e: OutputError):
        return JSONResponse({"error": " ".join(str(e).split())}, status_code=507)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(req: Any, e: StarletteHTTPException):
        # Starlette's own (an unknown route, a wrong method) as {"error"} like every other error.
        msg = f"no such route: {req.method} {req.url.path}" if e.status_code == 404 and e.detail == "Not Found" else str(e.detail)
        return JSONResponse({"error": " ".join(msg.split())}, status_code=e.status_code, headers=getattr(e, "headers", None))

    @app.exception_handler(Exception)
    async def _bug(_req: Any, e: Exception):
        # A bug still answers with one JSON line (uvicorn logs the traceback).
        return JSONResponse({"error": f"internal error: {type(e).__name__}: {' '.join(str(e).split())[:300]}"}, status_code=500)

    @app.exception_handler(RequestValidationError)
    async def _validation(_req: Any, e: RequestValidationError):
        err = e.errors()[0] if e.errors() else {"loc": (), "msg": "invalid request"}
        where = ".".join(str(x) for x in err.get("loc", ()) if x not in ("body", "path", "query"))
        return JSONResponse({"error": f"{where or 'request'}: {err.get('msg', 'invalid')}"}, status_code=422)


def add_auth(app: Any, token: Optional[str], page_token: str) -> None:
    """The middleware every request passes: loopback Host names (without a token), the bearer ``token`` on
    /api (with one), and the cross-site checks of :func:`cross_site_reason` on state-changing requests."""
    from fastapi import Request  # optional extra
    from fastapi.responses import JSONResponse

    @app.middleware("http")
    async def _auth(request: Request, call_next):
        if not token:
            # Without a token only loopback names may address us: a web page elsewhere that re-points
            # its own host name at 127.0.0.1 (DNS rebinding) gets nothing.
            h = request.headers.get("host", "")
            name = h[1:].split("]", 1)[0] if h.startswith("[") else h.split(":", 1)[0]
            if not is_loopback(name):
                return JSONResponse({"error": f"Host {name!r} is not a loopback name; open http://127.0.0.1:PORT/"}, status_code=403)
        bearer_ok = False
        if token and request.url.path.startswith("/api/"):
            given = request.headers.get("authorization", "").removeprefix("Bearer ").strip() or request.query_params.get("token", "")
            if not hmac.compare_digest(given.encode(), token.encode()):
                return JSONResponse({"error": "missing or wrong token; open the page as /?token=<token>"}, status_code=401)
            bearer_ok = True
        if request.method not in SAFE_METHODS:
            refused = cross_site_reason(request.headers, request.url.scheme, page_token, bearer_ok=bearer_ok)
            if refused:
                return JSONResponse({"error": refused}, status_code=403)
        return await call_next(request)


def create_app(ws: Workspace, *, token: Optional[str] = None, warm: bool = True) -> Any:
    """The FastAPI app for workspace ``ws`` (a token, when given, is required on every /api request).

    ``warm``: read and index the parts' meshes in a background thread now, so first opens are fast.
    """
    require_extra()
    # Optional extra, imported here so the rest of imgpipe runs without it.
    from fastapi import FastAPI
    from fastapi.responses import HTMLResponse
    from fastapi.staticfiles import StaticFiles

    app = FastAPI(title="imgpipe workbench", docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(BodyLimit)
    if warm:
        threading.Thread(target=meshes.warm_meshes, args=(ws,), daemon=True, name="imgpipe-ui-warm").start()
    app.state.workspace = ws
    # A new page token for each launch: a page served by an earlier launch (or never served) has none.
    page_token = secrets.token_urlsafe(32)
    app.state.page_token = page_token
    add_auth(app, token, page_token)
    add_error_handlers(app)

    @app.get("/", include_in_schema=False)
    async def index():
        # The page carries this launch's page token; never cached, so a reload after a restart gets the new one.
        return HTMLResponse(page_html(page_token), headers={"Cache-Control": "no-store"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    add_part_routes(app, ws)
    app.state.jobs = add_plan_routes(app, ws)
    app.state.captures = add_capture_routes(app, ws)
    return app


def serve(ws: Workspace, *, host: str = "127.0.0.1", port: int = 8765, token: Optional[str] = None) -> None:
    """Serve the workbench until Ctrl-C / SIGTERM (blocking)."""
    check_bind(host, token)
    require_extra()
    import uvicorn  # optional extra

    app = create_app(ws, token=token)
    try:
        uvicorn.run(app, host=host, port=port, log_level="warning")
    finally:
        app.state.captures.shutdown()  # a capture in progress ends as paused, not cut off with the process


@contextlib.contextmanager
def background_server(ws: Workspace, *, host: str = "127.0.0.1", port: int = 0, token: Optional[str] = None) -> Iterator[str]:
    """Serve the workbench in a thread for the block; yields its base URL (``port=0``: a free port).

    For tests and benchmarks: the server stops (and its thread ends) when the block exits.
    """
    check_bind(host, token)
    require_extra()
    import uvicorn  # optional extra

    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    app = create_app(ws, token=token)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    server.install_signal_handlers = lambda: None  # not the main thread
    t = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True, name="imgpipe-ui")
    t.start()
    try:
        for _ in range(400):
            if server.started:
                break
            time.sleep(0.025)
        else:
            raise RuntimeError("ui: the server did not start within 10 s")
        h = f"[{host}]" if ":" in host else host
        yield f"http://{h}:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        t.join(10)
        sock.close()
        app.state.captures.shutdown()
