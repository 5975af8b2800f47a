"""The capture daemon's client side: talk to a running daemon, and shoot through it.

:class:`DaemonClient` speaks the line protocol of :mod:`imgpipe.capture.daemon`;
:class:`DaemonShooter` is the capture engine's :class:`~imgpipe.capture.shots.Shooter`
through it (the daemon owns the camera and journals the shot; the engine adds the pose).
"""

from __future__ import annotations

import json
import os
import select
import socket
import time
from pathlib import Path
from typing import Any, Optional, Sequence

from imgpipe.capture.journal import ShotTakenRecord
from imgpipe.capture.shots import ShotOutcome, ShotRequest
from imgpipe.config import ConfigError, Part, load_workspace_cell
from imgpipe.errors import ImgpipeError
from imgpipe.workspace import Workspace

__all__ = ["DaemonError", "DaemonClient", "DaemonShooter", "running", "STATE_FILE"]

#: The daemon's state file (pid, host, port) in the workspace's cache folder.
STATE_FILE = "daemon.json"



class DaemonError(ImgpipeError, RuntimeError):
    """The daemon answered ``ERR <code> <message>`` (or could not be reached: code ``unreachable``)."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


def _fmt_pose(p: Sequence[float]) -> str:
    v = [float(x) for x in p]
    if len(v) != 6:
        raise ValueError("a pose is 6 numbers [x, y, z, rx, ry, rz]")
    return ",".join(format(x, ".10g") for x in v)


class DaemonClient:
    """Talk to a running daemon. One connection, reused across requests."""

    def __init__(self, host: str = "127.0.0.1", port: int = 5077, token: Optional[str] = None, *,
                 timeout: float = 300.0, connect_timeout: float = 5.0):
        self.host = "127.0.0.1" if host in ("0.0.0.0", "") else ("::1" if host == "::" else host)
        self.port = int(port)
        self.token = token
        self.timeout = timeout
        self.connect_timeout = connect_timeout
        self._sock: Optional[socket.socket] = None
        self._file: Any = None

    def __enter__(self) -> "DaemonClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def connect(self) -> None:
        try:
            s = socket.create_connection((self.host, self.port), timeout=self.connect_timeout)
        except OSError as e:
            raise DaemonError("unreachable", f"no imgpipe daemon at {self.host}:{self.port} ({e}); start one with "
                                             "'imgpipe daemon'") from None
        s.settimeout(self.timeout)
        self._sock, self._file = s, s.makefile("rb")
        if self.token:
            reply = self._roundtrip(f"TOKEN {self.token}")
            if reply != "OK TOKEN":
                self.close()
                raise DaemonError("auth", reply)

    def close(self) -> None:
        for x in (self._file, self._sock):
            try:
                if x is not None:
                    x.close()
            except OSError:
                pass
        self._sock = self._file = None

    def _roundtrip(self, line: str) -> str:
        assert self._sock is not None
        try:
            self._sock.sendall(line.encode("ascii") + b"\n")
            raw = self._file.readline(64 * 1024)
        except OSError as e:
            self.close()
            raise DaemonError("unreachable", f"connection to the daemon lost ({e})") from None
        if not raw:
            self.close()
            raise DaemonError("unreachable", "the daemon closed the connection")
        return raw.decode("ascii", "replace").rstrip("\r\n")

    def _dropped(self) -> bool:
        """Whether the daemon closed our idle connection (it then sent ``ERR evicted`` or EOF unasked)."""
        try:
            r, _, _ = select.select([self._sock], [], [], 0)
        except (OSError, ValueError):
            return True
        return bool(r)  # between requests the daemon never sends anything else

    def request(self, line: str) -> str:
        """Send one request line; return the text after ``OK `` or raise :class:`DaemonError`.

        An idle connection the daemon closed to give its slot to a new client is replaced by a new one
        first; if that happens while this request is on its way, the daemon never read it (it answers
        ``ERR evicted`` instead), so it is sent once more on a new connection.
        """
        if self._sock is not None and self._dropped():
            self.close()
        if self._sock is None:
            self.connect()
        reply = self._roundtrip(line)
        if reply.startswith("ERR evicted"):
            self.close()
            self.connect()
            reply = self._roundtrip(line)
        if reply.startswith("OK"):
            return reply[3:]
        if reply.startswith("ERR "):
            code, _, msg = reply[4:].partition(" ")
            raise DaemonError(code, msg)
        raise DaemonError("protocol", f"unexpected reply {reply[:100]!r}")

    def ping(self) -> bool:
        return self.request("PING") == "PONG"

    def status(self) -> dict[str, Any]:
        return json.loads(self.request("STATUS"))

    def settings(self) -> dict[str, Any]:
        return json.loads(self.request("SETTINGS"))

    def capture(self, part: int, region: int, run: Optional[str] = None, nominal: Optional[Sequence[float]] = None,
                actual: Optional[Sequence[float]] = None, joints: Optional[Sequence[float]] = None) -> tuple[str, str]:
        """One shot; returns (path relative to the workspace, sha256).

        ``nominal`` / ``actual``: TCP poses (m, axis-angle rad); ``joints``: actual q1..q6 (rad). All
        are journaled with the shot; the sim camera renders from nominal and actual.
        """
        line = f"CAPTURE {int(part)} {int(region)}" + (f" {run}" if run else "")
        if nominal is not None:
            line += f" nominal={_fmt_pose(nominal)}"
        if actual is not None:
            line += f" actual={_fmt_pose(actual)}"
        if joints is not None:
            line += f" joints={_fmt_pose(joints)}"
        rel, _, sha = self.request(line).partition(" ")
        return rel, sha


def running(workspace: Workspace, *, token: Optional[str] = None, timeout: float = 2.0) -> Optional[tuple[str, int]]:
    """(host, port) of the daemon serving ``workspace`` if one is up and answers PING, else None."""
    path = workspace.cache / STATE_FILE
    try:
        st = json.loads(path.read_text())
        pid, host, port = int(st["pid"]), str(st["host"]), int(st["port"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass
    if st.get("token_required") and token is None:
        try:
            token = load_workspace_cell(workspace).daemon.token
        except ConfigError:
            token = None
    try:
        with DaemonClient(host, port, token, timeout=timeout, connect_timeout=timeout) as c:
            if c.ping():
                return host, port
    except DaemonError as e:
        if e.code == "auth":
            return host, port  # up, but we lack the token
    return None


class DaemonShooter:
    """Shoot through a running capture daemon (it owns the camera and journals the shot)."""

    via = "daemon"

    def __init__(self, client: DaemonClient):
        self.client = client

    def prepare(self, part: Part) -> None:
        return None  # the daemon applies and verifies the exposure before each run

    def shoot(self, request: ShotRequest) -> ShotOutcome:
        rq = request
        t = time.perf_counter()
        rel, sha = self.client.capture(rq.part.id, rq.region, rq.run, nominal=rq.view.nominal_tcp,
                                       actual=rq.view.actual_tcp)
        shoot_s = time.perf_counter() - t
        name = Path(rel).name
        if not (rq.run_dir / name).is_file():
            raise ConfigError(f"the capture daemon wrote {rel}, which is not in {rq.run_dir}: it serves another workspace")
        rec = ShotTakenRecord(run=rq.run, part=rq.part.id, region=rq.region, file=name, sha256=sha, attempt=rq.attempt,
                              source="daemon")
        return ShotOutcome(rec, (), shoot_s, has_pose=False)
