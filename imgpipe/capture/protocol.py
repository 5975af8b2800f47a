"""The capture daemon's request protocol: one ASCII line per request, parsed and validated.

The verbs, replies and pose forms are described in :mod:`imgpipe.capture.daemon`. Parsing needs
no socket, camera or workspace: :func:`parse_request` turns a line into a :class:`Request` or
raises :class:`ProtocolError` (``ERR <code> <message>``). Poses are UR TCP poses (m, axis-angle
rad), joints in rad.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Optional

from imgpipe.errors import ImgpipeError
from imgpipe.workspace import RUN_RE, is_reserved_run_name

__all__ = ["MAX_LINE", "ProtocolError", "Request", "parse_request"]

#: Longest request line, bytes (including the newline). Longer lines are refused and the connection closed.
MAX_LINE = 1024
_INT_RE = re.compile(r"^[1-9][0-9]{0,5}$")
_POSE_RE = re.compile(r"\b(nominal|actual|joints)=p?\[([^\]\n]*)\]")
_POSE_KEYS = ("nominal", "actual", "joints")
#: A UR5e reaches 0.85 m; anything beyond a few metres is a unit mistake (mm sent as m).
_MAX_POSE_M = 5.0



class ProtocolError(ImgpipeError):
    """A request the daemon refuses: ``ERR <code> <message>``."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Request:
    verb: str
    part: Optional[int] = None
    region: Optional[int] = None
    run: Optional[str] = None
    nominal: Optional[tuple[float, ...]] = None
    actual: Optional[tuple[float, ...]] = None
    joints: Optional[tuple[float, ...]] = None


def _posint(s: str, what: str) -> int:
    if not _INT_RE.match(s):
        raise ProtocolError("bad_request", f"{what} must be a positive integer (1..999999), got {s[:40]!r}")
    return int(s)


def _pose(s: str, what: str) -> tuple[float, ...]:
    parts = [p.strip() for p in s.split(",")]
    if len(parts) != 6:
        form = "q1..q6 (rad)" if what == "joints" else "x,y,z,rx,ry,rz (m, rad)"
        raise ProtocolError("bad_request", f"{what} needs 6 comma-separated numbers {form}, got {len(parts)}")
    try:
        v = tuple(float(p) for p in parts)
    except ValueError:
        raise ProtocolError("bad_request", f"{what}: not a number in {s[:80]!r}") from None
    if not all(math.isfinite(x) for x in v):
        raise ProtocolError("bad_request", f"{what}: values must be finite")
    if what == "joints":
        if max(abs(x) for x in v) > 2 * math.pi + 1e-9:
            raise ProtocolError("bad_request", "joints: beyond the UR5e limit of +-2*pi rad; send radians")
        return v
    if max(abs(x) for x in v[:3]) > _MAX_POSE_M or max(abs(x) for x in v[3:]) > 4 * math.pi:
        raise ProtocolError("bad_request", f"{what}: position beyond {_MAX_POSE_M} m or rotation beyond 4*pi rad; "
                                           "send metres and radians")
    return v


def parse_request(line: bytes) -> Request:
    """Validate one request line (without authentication). Raises :class:`ProtocolError`."""
    if len(line) > MAX_LINE:
        raise ProtocolError("too_long", f"request longer than {MAX_LINE} bytes")
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("bad_request", "request is not ASCII") from None
    text = text.rstrip("\r\n")
    if any(ord(c) < 32 and c != "\t" or ord(c) == 127 for c in text):
        raise ProtocolError("bad_request", "control characters in request")
    poses: dict[str, str] = {}
    for m in _POSE_RE.finditer(text):
        if m.group(1) in poses:
            raise ProtocolError("bad_request", f"{m.group(1)}= given twice")
        poses[m.group(1)] = m.group(2)
    text = _POSE_RE.sub(" ", text)
    tokens = text.split()
    if not tokens:
        raise ProtocolError("bad_request", "empty request; expected PING, CAPTURE, STATUS, SETTINGS or QUIT")
    verb = tokens[0].upper()
    args = []
    for t in tokens[1:]:
        if "=" in t:
            k, _, v = t.partition("=")
            if k not in _POSE_KEYS:
                raise ProtocolError("bad_request", f"unknown option {k[:20]!r}; expected nominal=, actual= or joints=")
            if k in poses:
                raise ProtocolError("bad_request", f"{k}= given twice")
            poses[k] = v
        else:
            args.append(t)
    if verb in ("PING", "STATUS", "SETTINGS", "QUIT"):
        if args or poses:
            raise ProtocolError("bad_request", f"{verb} takes no arguments")
        return Request(verb)
    if verb != "CAPTURE":
        raise ProtocolError("unknown_command", f"unknown command {tokens[0][:20]!r}; expected PING, CAPTURE, STATUS, "
                                               "SETTINGS or QUIT")
    if not 2 <= len(args) <= 3:
        raise ProtocolError("bad_request", "usage: CAPTURE <part> <region> [<run>] [nominal=x,y,z,rx,ry,rz] "
                                           "[actual=x,y,z,rx,ry,rz] [joints=q1,...,q6]")
    part = _posint(args[0], "part")
    region = _posint(args[1], "region")
    run = None
    if len(args) == 3:
        run = args[2]
        if not RUN_RE.match(run) or run in (".", ".."):
            raise ProtocolError("bad_run", f"run name {run[:70]!r}: letters, digits, '_', '-', '.' only (max 64), "
                                           "starting with a letter or digit; a client never names a path")
        if is_reserved_run_name(run):  # in any case: LATEST is the pointer's folder on case-insensitive disks
            raise ProtocolError("bad_run", f"run name {run!r}: reserved, 'latest' (in any case) points at the newest run; "
                                           "choose another name")
    nominal = _pose(poses["nominal"], "nominal") if "nominal" in poses else None
    actual = _pose(poses["actual"], "actual") if "actual" in poses else None
    joints = _pose(poses["joints"], "joints") if "joints" in poses else None
    return Request("CAPTURE", part, region, run, nominal, actual, joints)
