"""The capture daemon: one long-running process owns the camera and serves capture requests.

libgphoto2 lets one process claim a camera, so ``imgpipe daemon`` holds it for
the whole session and serves ``imgpipe capture`` and robot programs on the UR
controller over a line-based TCP protocol (ASCII, one request per line,
``\\n`` or ``\\r\\n``; one reply line per request)::

    TOKEN <token>                 -> OK TOKEN              (first line, when a token is set)
    PING                          -> OK PONG
    CAPTURE <part> <region> [<run>] [nominal=x,y,z,rx,ry,rz] [actual=x,y,z,rx,ry,rz] [joints=q1,..,q6]
                                  -> OK <relative path> <sha256>
    STATUS                        -> OK {json}
    SETTINGS                      -> OK {json}   (exposure read back from the camera)
    QUIT                          -> OK BYE
    anything wrong                -> ERR <code> <message>
    (unasked, then closed)        -> ERR evicted <message>   (an idle connection whose slot a new client took)

Poses are UR TCP poses (m, axis-angle rad); URScript's ``p[x, y, z, rx, ry, rz]``
form is accepted as well. The client never names a path: the daemon writes
``capture/part_<N>/<run>/region_<kk>.jpg`` (a reshoot of the same region in
the same run: ``region_<kk>_a<attempt>.jpg``) and returns that path relative
to the workspace.

Captures are serialized. A shot that started is finished, saved, hashed and
journaled even if its client disconnects. SIGTERM / SIGINT stop accepting,
let the shot in flight finish, then exit. It binds 127.0.0.1 unless told
otherwise; any other address needs a shared token.

Slots: at most ``MAX_CLIENTS`` connections, ``MAX_PER_ADDRESS`` from one
address. Idle connections never lock anyone out: when a new client finds no
free slot, the connection idle longest is closed for it (one not yet past the
token first, then one of the address holding the most), with ``ERR evicted``
sent first; a connection in a request is never closed. Only when every slot is
in a request is the new client told ``ERR busy``. :class:`DaemonClient`
reconnects by itself when its idle connection was evicted (the request was
never read, so it is sent again), so the capture client always gets through.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import os
import select
import signal
import socket
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Optional

from imgpipe.camera import Camera, CameraError, make_camera
from imgpipe.capture.client import STATE_FILE, DaemonClient, DaemonError, running
from imgpipe.capture.journal import ArmPose, FaultRecord, RunStartRecord, write_manifest
from imgpipe.capture.protocol import MAX_LINE, ProtocolError, Request, parse_request
from imgpipe.capture.shots import ShotRequest, ShotService
from imgpipe.config import CameraSettings, Cell, ConfigError, Part, load_workspace_cell, load_workspace_part
from imgpipe.imageio import atomic_write_bytes
from imgpipe.workspace import Workspace

__all__ = [
    "MAX_LINE",
    "ProtocolError",
    "Request",
    "parse_request",
    "CaptureDaemon",
    "DaemonClient",
    "DaemonError",
    "running",
    "serve",
    "is_loopback",
    "STATE_FILE",
]

MAX_CLIENTS = 16
#: Connections one address may hold at once: one host cannot take every slot.
MAX_PER_ADDRESS = 8
#: s a new connection has to send its first line (the token, when one is set); then the idle limit applies.
FIRST_LINE_TIMEOUT_S = 10.0
#: s between requests before an idle connection is closed even when nobody needs its slot (a robot program
#: may wait minutes for an operator between shots; slots others need are freed at once by eviction).
IDLE_TIMEOUT_S = 900.0
@dataclass
class _Slot:
    """One accepted connection: its address, whether a request is being served, its last activity."""

    addr: str
    authed: bool
    busy: bool = False
    evicted: bool = False
    last: float = field(default_factory=time.monotonic)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _one_line(s: str) -> str:
    return " ".join(str(s).split())[:900]


def _utc_date() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%d")


# --------------------------------------------------------------------------- the daemon


class CaptureDaemon:
    """The server: owns the camera, serializes captures, journals every shot.

    Parameters
    ----------
    workspace : where captures go.
    cell : cell definition (default: the workspace's cell.toml).
    camera : a camera backend (default: the one cell.toml names).
    host, port, token : override ``[daemon]``; port 0 picks a free port.
    part : part whose exposure is applied at start (default: the workspace's
        only part, else the cell default F/22, 1/100 s, ISO 5000).
    first_line_timeout_s : s a new connection has to send its first line (or the token).
    max_per_address : connections one client address may hold at once (of ``MAX_CLIENTS``).
    """

    def __init__(
        self,
        workspace: Workspace,
        *,
        cell: Optional[Cell] = None,
        camera: Optional[Camera] = None,
        host: Optional[str] = None,
        port: Optional[int] = None,
        token: Optional[str] = None,
        part: Optional[int] = None,
        log: Optional[Callable[[str], None]] = None,
        first_line_timeout_s: float = FIRST_LINE_TIMEOUT_S,
        max_per_address: int = MAX_PER_ADDRESS,
    ):
        self.ws = workspace
        self.cell = cell or load_workspace_cell(workspace)
        opts = self.cell.daemon
        if host is None and not is_loopback(opts.host):
            # Listening beyond this machine is a decision made on the command line, each time.
            raise ConfigError(f"daemon: [daemon] host = {opts.host!r} is not loopback; pass it explicitly "
                              f"(--host {opts.host}) together with a token")
        self.host = host or opts.host
        self.port = opts.port if port is None else int(port)
        self.token = token if token is not None else opts.token
        if not is_loopback(self.host) and not self.token:
            raise ConfigError(
                f"daemon: listening on {self.host} (not loopback) needs a shared token: pass --token or set "
                "[daemon] token in cell.toml; clients then send 'TOKEN <token>' first"
            )
        if self.token is not None and (not self.token or any(c.isspace() for c in self.token) or len(self.token) > 200):
            raise ConfigError("daemon: token must be 1..200 characters without spaces")
        self.retries = opts.retries
        self.backoff_s = opts.backoff_s
        self.camera = camera or make_camera(self.cell, workspace=workspace)
        self.start_part = part
        self._log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self._stop = threading.Event()
        self._capture_lock = threading.Lock()
        self._conns_lock = threading.Lock()
        self._conns: dict[socket.socket, _Slot] = {}
        self.first_line_timeout_s = float(first_line_timeout_s)
        self.max_per_address = int(max_per_address)
        self._threads: list[threading.Thread] = []
        self._sock: Optional[socket.socket] = None
        self._parts: dict[int, tuple[float, Part]] = {}
        self.shots = ShotService(self.camera, retries=self.retries, backoff_s=self.backoff_s, source="daemon")
        self._applied: Optional[tuple[Any, ...]] = None
        self._in_flight: Optional[dict[str, Any]] = None
        self.stats = {"shots": 0, "errors": 0, "requests": 0}
        self.started = time.time()
        self.settings_read: dict[str, str] = {}
        self.camera_desc = ""

    # -- lifecycle
    @property
    def state_path(self) -> Path:
        return self.ws.cache / STATE_FILE

    def start(self) -> None:
        """Claim the camera, apply and verify the exposure, bind the socket, write the state file."""
        other = running(self.ws, token=self.token)
        if other is not None:
            raise ConfigError(f"daemon: another imgpipe daemon already serves this workspace on {other[0]}:{other[1]}")
        self.camera.open()
        try:
            settings = self._start_settings()
            self.settings_read = self.camera.apply_settings(settings)
            self.camera_desc = self.camera.describe()
            self._applied = ("start",)
            fam = socket.AF_INET6 if ":" in self.host else socket.AF_INET
            s = socket.socket(fam, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, self.port))
            except OSError as e:
                s.close()
                raise ConfigError(f"daemon: cannot listen on {self.host}:{self.port} ({e.strerror}); "
                                  "is another daemon running? choose --port") from None
            s.listen(32)
            self._sock = s
            self.port = s.getsockname()[1]
        except BaseException:
            self.camera.close()
            raise
        state = {"pid": os.getpid(), "host": self.host, "port": self.port, "started": self.started,
                 "backend": self.camera.backend, "token_required": bool(self.token)}
        atomic_write_bytes(self.state_path, (json.dumps(state) + "\n").encode())

    def _start_settings(self) -> CameraSettings:
        pid = self.start_part
        if pid is None:
            parts = self.ws.parts()
            pid = parts[0] if len(parts) == 1 else None
        if pid is None:
            return CameraSettings()
        try:
            return self._load_part(pid).camera
        except ProtocolError as e:
            raise ConfigError(f"daemon --part {pid}: {e}") from None

    def request_stop(self, *_: Any) -> None:
        """Stop accepting; the shot in flight finishes. Safe to call from a signal handler."""
        self._stop.set()

    def serve_forever(self) -> None:
        """Accept clients until :meth:`request_stop`, then drain and release the camera."""
        assert self._sock is not None, "call start() first"
        try:
            while not self._stop.is_set():
                try:
                    r, _, _ = select.select([self._sock], [], [], 0.2)
                except InterruptedError:
                    continue
                if not r:
                    continue
                try:
                    conn, peer = self._sock.accept()
                except OSError:
                    continue
                addr = peer[0] if isinstance(peer, tuple) else str(peer)
                with self._conns_lock:
                    refused, victim = self._admit(conn, addr)
                if victim is not None:
                    self._evict(*victim)
                if refused:
                    _send(conn, refused)
                    conn.close()
                    continue
                t = threading.Thread(target=self._serve_client, args=(conn, peer), daemon=True)
                self._threads.append(t)
                t.start()
                self._threads = [x for x in self._threads if x.is_alive()]
        finally:
            self._shutdown()

    def _admit(self, conn: socket.socket, addr: str) -> tuple[Optional[str], Optional[tuple[socket.socket, str, str]]]:
        """Give ``conn`` a slot (hold ``_conns_lock``): returns (refusal line or None, connection evicted for it).

        With no free slot the idle connection to close is chosen among the address's own when it is at its
        cap, else among all: not past the token first, then of the address holding the most, then idle longest.
        """
        same = [c for c, sl in self._conns.items() if sl.addr == addr]
        pool, why = None, ""
        if len(same) >= self.max_per_address:
            pool, why = same, f"{addr} holds {self.max_per_address} connections"
        elif len(self._conns) >= MAX_CLIENTS:
            pool, why = list(self._conns), f"all {MAX_CLIENTS} connections are taken"
        victim = None
        if pool is not None:
            idle = [c for c in pool if not self._conns[c].busy]
            if not idle:
                return f"ERR busy {why}, each in a request; try again in a moment", None
            held = Counter(sl.addr for sl in self._conns.values())
            c = min(idle, key=lambda c: (self._conns[c].authed, -held[self._conns[c].addr], self._conns[c].last))
            sl = self._conns.pop(c)
            sl.evicted = True  # its thread sees this under the lock and never starts a request on it
            victim = (c, sl.addr, f"ERR evicted idle for {time.monotonic() - sl.last:.0f} s and {why}; a new client "
                         "needed the slot; reconnect")
        self._conns[conn] = _Slot(addr, authed=not self.token)
        return None, victim

    def _evict(self, conn: socket.socket, addr: str, notice: str) -> None:
        """Tell an idle connection why it is closed (never blocking on a peer that does not read), then wake its
        thread, which closes it."""
        try:
            conn.send(notice.encode("ascii", "replace") + b"\n", socket.MSG_DONTWAIT)
        except OSError:
            pass
        try:
            conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._log(f"{addr}: {notice[4:]}")

    def _shutdown(self) -> None:
        self._stop.set()
        if self._sock is not None:
            self._sock.close()
        with self._conns_lock:
            for c, sl in self._conns.items():
                if not sl.busy:  # idle: wake its reader; a busy one finishes its shot and replies
                    try:
                        c.shutdown(socket.SHUT_RD)
                    except OSError:
                        pass
        for t in self._threads:
            t.join()
        with self._capture_lock:  # nobody holds it any more; wait in case
            pass
        try:
            self.camera.close()
        except CameraError:
            pass
        try:
            st = json.loads(self.state_path.read_text())
            if st.get("pid") == os.getpid():
                self.state_path.unlink()
        except (OSError, ValueError):
            pass
        self._log("imgpipe daemon: stopped")

    # -- one client
    def _serve_client(self, conn: socket.socket, peer: Any) -> None:
        peer_s = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        # A connection that never sends must not hold a slot for long.
        conn.settimeout(self.first_line_timeout_s)
        f = conn.makefile("rb")
        authed = not self.token
        first = True
        try:
            while not self._stop.is_set():
                try:
                    line = f.readline(MAX_LINE + 1)
                except TimeoutError:
                    if first:
                        self._log(f"{peer_s}: closed: nothing sent within {self.first_line_timeout_s:g} s")
                    break
                except (OSError, ValueError):
                    break
                if not line:
                    break
                if first:
                    first = False
                    conn.settimeout(IDLE_TIMEOUT_S)
                if not line.endswith(b"\n"):
                    if len(line) > MAX_LINE:
                        _send(conn, f"ERR too_long request longer than {MAX_LINE} bytes; closing")
                        _drain_and_close(conn)
                    break  # a line cut off by EOF is never executed
                with self._conns_lock:
                    slot = self._conns.get(conn)
                    if slot is None or slot.evicted:
                        break  # its slot went to a new client before this line was read: never executed
                    slot.busy = True
                    slot.last = time.monotonic()
                try:
                    if not authed:
                        authed = self._auth(line)
                        _send(conn, "OK TOKEN" if authed else "ERR auth expected 'TOKEN <token>' as the first line")
                        if not authed:
                            self._log(f"{peer_s}: refused (bad or missing token)")
                            _drain_and_close(conn)
                            break
                        slot.authed = True
                        continue
                    reply, close = self._dispatch(line, peer_s)
                finally:
                    with self._conns_lock:
                        slot.busy = False
                        slot.last = time.monotonic()
                if not _send(conn, reply) or close:
                    break
        finally:
            with self._conns_lock:
                self._conns.pop(conn, None)
            try:
                f.close()
                conn.close()
            except OSError:
                pass

    def _auth(self, line: bytes) -> bool:
        want = b"TOKEN " + (self.token or "").encode()
        got = line.rstrip(b"\r\n")
        return hmac.compare_digest(got, want)

    def _dispatch(self, line: bytes, peer: str) -> tuple[str, bool]:
        self.stats["requests"] += 1
        try:
            req = parse_request(line)
            if req.verb == "PING":
                return "OK PONG", False
            if req.verb == "QUIT":
                return "OK BYE", True
            if req.verb == "STATUS":
                return "OK " + json.dumps(self.status(), separators=(",", ":")), False
            if req.verb == "SETTINGS":
                with self._capture_lock:
                    got = self.camera.read_settings()
                return "OK " + json.dumps({"read_back": got, "applied_for": self._applied_desc()},
                                          separators=(",", ":")), False
            rel, sha = self.capture(req, peer=peer)
            return f"OK {rel} {sha}", False
        except ProtocolError as e:
            self.stats["errors"] += 1
            self._log(f"{peer}: ERR {e.code} {e}")
            return f"ERR {e.code} {_one_line(str(e))}", e.code == "too_long"
        except CameraError as e:
            self.stats["errors"] += 1
            self._log(f"{peer}: ERR {e.code} {e}")
            return f"ERR {e.code} {_one_line(str(e))}", False
        except Exception as e:  # never let one request kill the server
            self.stats["errors"] += 1
            self._log(f"{peer}: ERR internal {type(e).__name__}: {e}")
            return f"ERR internal {_one_line(f'{type(e).__name__}: {e}')}", False

    def _applied_desc(self) -> Any:
        a = self._applied
        if not a:
            return None
        return {"start": True} if a[0] == "start" else {"part": a[0], "run": a[1]}

    def status(self) -> dict[str, Any]:
        with self._conns_lock:
            clients = len(self._conns)
        return {
            "pid": os.getpid(),
            "backend": self.camera.backend,
            "camera": self.camera_desc,  # cached: libgphoto2 must not be used from two threads
            "host": self.host,
            "port": self.port,
            "busy": self._in_flight is not None,
            "in_flight": self._in_flight,
            "clients": clients,
            "stopping": self._stop.is_set(),
            "uptime_s": round(time.time() - self.started, 1),
            **self.stats,
        }

    # -- captures
    def _load_part(self, pid: int) -> Part:
        path = self.ws.part_toml(pid)
        try:
            mtime = path.stat().st_mtime
        except OSError:
            raise ProtocolError("unknown_part", f"part {pid}: no {path.relative_to(self.ws.root)} in the workspace") from None
        cached = self._parts.get(pid)
        if cached and cached[0] == mtime:
            return cached[1]
        try:
            part = load_workspace_part(self.ws, pid)
        except ConfigError as e:
            raise ProtocolError("unknown_part", f"part {pid}: {e}") from None
        self._parts[pid] = (mtime, part)
        return part

    def capture(self, req: Request, *, peer: str = "local") -> tuple[str, str]:
        """Serve one CAPTURE: returns (path relative to the workspace, sha256 of the primary file)."""
        part = self._load_part(req.part)
        ids = [r.id for r in part.regions]
        if req.region not in ids:
            raise ProtocolError("unknown_region", f"part {part.id} has no region {req.region} (regions: "
                                                  f"{', '.join(map(str, ids))})")
        run = req.run or _utc_date()
        with self._capture_lock:
            if self._stop.is_set():
                raise ProtocolError("shutting_down", "daemon is stopping; nothing was shot")
            self._in_flight = {"part": part.id, "region": req.region, "run": run, "client": peer}
            try:
                return self._shoot(part, req, run, peer)
            finally:
                self._in_flight = None

    def _shoot(self, part: Part, req: Request, run: str, peer: str) -> tuple[str, str]:
        run_dir = self.ws.capture_dir(part.id) / run
        journal = self.shots.journal(run_dir)
        base = {"run": run, "part": part.id, "source": "daemon"}
        if self._applied != (part.id, run):
            # Before each run: apply and prove the part's exposure again.
            try:
                self.settings_read = self.shots.prepare(part)
            except CameraError as e:
                journal.append(FaultRecord(**base, region=req.region, kind=f"camera_{e.code}", code=e.code,
                                           message=str(e)))
                raise
            self._applied = (part.id, run)
            self.camera_desc = self.camera.describe()
            journal.append(RunStartRecord(**base, settings=self.settings_read, camera=self.camera_desc,
                                          backend=self.camera.backend))
        attempt = self.shots.next_attempt(run_dir, req.region)
        out = self.shots.shoot(ShotRequest(part, run, run_dir, req.region, attempt, client=peer,
                                           pose=ArmPose(req.joints, req.actual, req.nominal)))
        write_manifest(run_dir, part=part.id, run=run, journal=journal)
        self.stats["shots"] += 1
        rel = (run_dir / out.file).relative_to(self.ws.root).as_posix()
        self._log(f"{peer}: shot part {part.id} region {req.region} run {run} -> {rel} "
                  f"(retries {out.record.retries}{', EXPOSURE MISMATCH' if out.problems else ''})")
        if out.problems:
            raise ProtocolError("exposure", f"{rel} saved but its EXIF exposure is wrong: {'; '.join(out.problems)}")
        return rel, out.sha256


def _drain_and_close(conn: socket.socket, limit: int = 1 << 20) -> None:
    """Close after an error reply without a TCP reset eating that reply: stop sending, discard input briefly."""
    try:
        conn.shutdown(socket.SHUT_WR)
        conn.settimeout(0.5)
        n = 0
        while n < limit:
            chunk = conn.recv(65536)
            if not chunk:
                break
            n += len(chunk)
    except OSError:
        pass


def _send(conn: socket.socket, line: str) -> bool:
    try:
        conn.sendall(line.encode("ascii", "replace") + b"\n")
        return True
    except OSError:  # the client went away; the shot is saved and journaled all the same
        return False


def serve(
    workspace: Workspace,
    *,
    host: Optional[str] = None,
    port: Optional[int] = None,
    token: Optional[str] = None,
    part: Optional[int] = None,
    camera: Optional[Camera] = None,
    on_ready: Optional[Callable[[CaptureDaemon], None]] = None,
) -> None:
    """Run the daemon in this process until SIGTERM / SIGINT (see module docstring)."""
    d = CaptureDaemon(workspace, host=host, port=port, token=token, part=part, camera=camera)
    d.start()
    old = {s: signal.signal(s, d.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        if on_ready:
            on_ready(d)
        d.serve_forever()
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def main(argv: Optional[list[str]] = None) -> int:
    """``python -m imgpipe.capture.daemon`` (same as ``imgpipe daemon``, without the rest of the CLI)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m imgpipe.capture.daemon", description=__doc__.split("\n")[0])
    ap.add_argument("--workspace", "-w", default=None)
    ap.add_argument("--host", default=None)
    ap.add_argument("--port", type=int, default=None)
    ap.add_argument("--token", default=None)
    ap.add_argument("--part", type=int, default=None)
    a = ap.parse_args(argv)
    ws = Workspace.find(a.workspace)

    def ready(d: CaptureDaemon) -> None:
        print(f"imgpipe daemon: camera {d.camera_desc}; listening on {d.host}:{d.port}", file=sys.stderr, flush=True)

    try:
        serve(ws, host=a.host, port=a.port, token=a.token, part=a.part, on_ready=ready)
    except (ConfigError, CameraError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
