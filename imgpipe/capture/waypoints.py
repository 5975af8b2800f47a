"""Waypoints: one joint configuration (rad) and TCP pose per region, in ``part.toml``.

- :func:`record`: the arm in freedrive; Enter stores the current pose as the
  next region's waypoint, ``u`` undoes, ``q`` finishes.
- :func:`parse_urscript` / :func:`import_urscript`: the ``movej``/``movel``
  targets of a program exported from the teach pendant.
- :func:`problems` / :func:`check`: joint limits and count against the regions.
- :func:`write` stores waypoints into part.toml without disturbing the rest
  of the file (tomlkit round trip, atomic rewrite).

Joint angles are rad; TCP poses ``[x, y, z, rx, ry, rz]`` m and axis-angle
rad in the robot base frame.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
import tomlkit

from imgpipe.config import ConfigError, Part, edit_toml
import imgpipe.robot.kinematics as kinematics

__all__ = [
    "Waypoint",
    "problems",
    "check",
    "write",
    "record",
    "parse_urscript",
    "import_urscript",
    "table_rows",
    "format_ranges",
]

#: A usual UR5e working configuration (elbow up, tool down), rad: where IK starts looking.
HOME_Q = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

#: Decimal places stored: 1e-7 rad (~0.1 um at 1 m reach); poses 1e-7 m.
_DIGITS = 7


@dataclass(frozen=True)
class Waypoint:
    """Joint angles ``q`` (rad, 6) and the TCP pose there (m, rad), if known."""

    q: tuple[float, ...]
    tcp_pose: Optional[tuple[float, ...]] = None
    #: Where it came from, for messages ("line 12", "recorded").
    source: str = ""


def _limits() -> np.ndarray:
    return kinematics.JOINT_LIMITS


def joint_problem(q: Sequence[float]) -> Optional[str]:
    """Why ``q`` is not a usable UR5e joint configuration, or None."""
    if len(q) != 6:
        return f"has {len(q)} joint angles, expected 6"
    lim = _limits()
    for i, v in enumerate(q):
        if not math.isfinite(v):
            return f"joint {i + 1} is not a number"
        if v < lim[i, 0] or v > lim[i, 1]:
            return f"joint {i + 1} = {v:.4f} rad ({math.degrees(v):.1f} deg) is outside the limit [{lim[i, 0]:.3f}, {lim[i, 1]:.3f}] rad"
    return None


def problems(part: Part) -> list[str]:
    """Every reason the part's waypoints cannot be replayed (empty: fine)."""
    out = []
    missing = [r.id for r in part.regions if r.waypoint is None]
    if missing:
        out.append(
            f"{len(missing)} of {len(part.regions)} regions have no waypoint ({regions_text(missing)}); "
            f"record them with 'imgpipe waypoints record --part {part.id}' or import a pendant program"
        )
    for r in part.regions:
        if r.waypoint is not None:
            p = joint_problem(r.waypoint)
            if p:
                out.append(f"region {r.id}: waypoint {p}")
    seen: dict[tuple, int] = {}
    for r in part.regions:
        if r.waypoint is None:
            continue
        key = tuple(round(v, 4) for v in r.waypoint)
        if key in seen:
            out.append(f"region {r.id}: same waypoint as region {seen[key]} (Enter pressed twice?)")
        seen.setdefault(key, r.id)
    return out


def check(part: Part) -> None:
    """Raise :class:`ConfigError` (one line, naming part.toml) when the waypoints cannot be replayed."""
    p = problems(part)
    if p:
        more = f" (+{len(p) - 1} more; see 'imgpipe waypoints show --part {part.id}')" if len(p) > 1 else ""
        raise ConfigError(f"{part.source}: key 'region.waypoint': {p[0]}{more}")


def regions_text(ids: Sequence[int]) -> str:
    """``region 9`` for one id, ``regions 1-3, 7`` for several (:func:`format_ranges`)."""
    return ("region " if len(ids) == 1 else "regions ") + format_ranges(ids)


def format_ranges(ids: Sequence[int]) -> str:
    """Region ids as short ranges: [1, 2, 3, 7] -> '1-3, 7'."""
    ids = sorted(ids)
    out, start, prev = [], None, None
    for i in ids + [None]:
        if start is None:
            start = prev = i
        elif i is not None and i == prev + 1:
            prev = i
        else:
            out.append(str(start) if start == prev else f"{start}-{prev}")
            start = prev = i
    return ", ".join(out)


def _arr(values: Sequence[float]) -> tomlkit.items.Array:
    a = tomlkit.array()
    a.extend([round(float(v), _DIGITS) for v in values])
    return a


def write(part: Part, waypoints: Sequence[Waypoint], *, first_region: int | None = None) -> list[int]:
    """Store waypoints into part.toml, one per region in order from ``first_region`` (default the first).

    Only the ``waypoint`` and ``tcp_pose`` keys of those regions change;
    comments, order and every other key stay as they were.

    Returns
    -------
    The region ids written.

    Raises
    ------
    ConfigError : more waypoints than regions from ``first_region``, or a waypoint outside the joint limits.
    """
    ids = [r.id for r in part.regions]
    start = ids.index(first_region) if first_region is not None else 0
    targets = ids[start : start + len(waypoints)]
    if len(waypoints) > len(ids) - start:
        raise ConfigError(
            f"{part.source}: key 'region': {len(waypoints)} waypoints but only {len(ids) - start} regions "
            f"from region {ids[start]}; the program and the part do not match"
        )
    for rid, w in zip(targets, waypoints):
        p = joint_problem(w.q)
        if p:
            raise ConfigError(f"{part.source}: key 'region.waypoint': waypoint for region {rid} ({w.source or 'recorded'}) {p}")
    with edit_toml(part.source) as doc:
        tables = doc["region"]
        by_id = {int(t["id"]): t for t in tables}
        for rid, w in zip(targets, waypoints):
            t = by_id[rid]
            t["waypoint"] = _arr(w.q)
            if w.tcp_pose is not None:
                t["tcp_pose"] = _arr(w.tcp_pose)
            elif "tcp_pose" in t:
                del t["tcp_pose"]
    return targets


# --------------------------------------------------------------------------- record


def record(
    part: Part,
    robot,
    *,
    read: Callable[[str], str] = input,
    say: Callable[[str], None] = print,
    save: bool = True,
) -> list[Waypoint]:
    """Record one waypoint per region with the arm in freedrive.

    Each line read: empty (Enter) stores the arm's current joint angles and TCP pose
    as the next region's waypoint; ``u`` undoes the last; ``q`` (or end of input)
    finishes. Freedrive is switched off again however this ends.

    Returns
    -------
    The waypoints recorded, in region order; with ``save`` they are written to
    part.toml (regions 1..k when fewer than all were recorded; the rest keep theirs).
    """
    ids = [r.id for r in part.regions]
    got: list[Waypoint] = []
    robot.freedrive(True)
    try:
        say(f"Freedrive on. Move the arm to region {ids[0]}; Enter = store, u = undo, q = finish ({len(ids)} regions).")
        while True:
            nxt = ids[len(got)] if len(got) < len(ids) else None
            prompt = f"region {nxt} [Enter/u/q]: " if nxt is not None else "all regions stored [u/q]: "
            try:
                line = read(prompt).strip().lower()
            except EOFError:
                line = "q"
            if line in ("q", "quit"):
                break
            if line in ("u", "undo"):
                if got:
                    got.pop()
                    say(f"undone: region {ids[len(got)]} is next again")
                else:
                    say("nothing to undo")
                continue
            if line:
                say(f"unknown key {line!r}: Enter stores, u undoes, q finishes")
                continue
            if nxt is None:
                say("every region has a waypoint: u to undo the last, q to save")
                continue
            q = tuple(float(v) for v in robot.joints())
            tcp = tuple(float(v) for v in robot.tcp_pose())
            p = joint_problem(q)
            if p:
                say(f"not stored: {p}")
                continue
            got.append(Waypoint(q, tcp, source="recorded"))
            say(f"region {nxt}: q = [{', '.join(f'{math.degrees(v):.2f}' for v in q)}] deg, "
                f"tcp = [{', '.join(f'{1000 * v:.1f}' for v in tcp[:3])}] mm")
    finally:
        robot.freedrive(False)
    if save and got:
        write(part, got)
        if len(got) < len(ids):
            rest = ids[len(got):]
            keep = "keeps its" if len(rest) == 1 else "keep their"
            say(f"warning: only {len(got)} of {len(ids)} regions recorded; {regions_text(rest)} {keep} old waypoint")
    return got


# --------------------------------------------------------------------------- URScript import

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_LIST = rf"\[\s*{_NUM}(?:\s*,\s*{_NUM}){{5}}\s*\]"
_ASSIGN = re.compile(rf"^\s*(?:global\s+|local\s+)?([A-Za-z_]\w*)\s*=\s*(p?)({_LIST})\s*$")
_MOVE = re.compile(r"^\s*(movej|movel)\s*\((.*)\)\s*$")
_SET_TCP = re.compile(rf"^\s*set_tcp\s*\(\s*p({_LIST})\s*\)\s*$")


def _floats(s: str) -> tuple[float, ...]:
    return tuple(float(v) for v in re.findall(_NUM, s))


def _first_arg(args: str) -> str:
    depth = 0
    for i, c in enumerate(args):
        if c in "([":
            depth += 1
        elif c in ")]":
            depth -= 1
        elif c == "," and depth == 0:
            return args[:i].strip()
    return args.strip()


@dataclass(frozen=True)
class _Target:
    line: int
    joints: Optional[tuple[float, ...]] = None
    pose: Optional[tuple[float, ...]] = None


def parse_urscript(text: str, *, name: str = "<script>") -> tuple[list[_Target], Optional[tuple[float, ...]]]:
    """The ``movej``/``movel`` targets of a URScript program, in program order.

    Understands literal targets (``movej([q...])``, ``movel(p[pose...])``),
    variables assigned a literal (``global Waypoint_1_p=p[...]``) and the
    pendant's ``get_inverse_kin(pose, qnear=q)`` form (``qnear`` is the joint
    configuration the pendant recorded).

    Returns
    -------
    targets, and the ``set_tcp`` offset (UR pose) if the program sets one.

    Raises
    ------
    ConfigError : a target the parser cannot resolve to numbers (names the line).
    """
    vars_: dict[str, tuple[str, tuple[float, ...]]] = {}
    tcp: Optional[tuple[float, ...]] = None
    out: list[_Target] = []

    def resolve(expr: str, lineno: int) -> tuple[str, tuple[float, ...]]:
        expr = expr.strip()
        if re.fullmatch(rf"p{_LIST}", expr):
            return "p", _floats(expr[1:])
        if re.fullmatch(_LIST, expr):
            return "q", _floats(expr)
        if expr in vars_:
            return vars_[expr]
        raise ConfigError(f"{name}: line {lineno}: cannot resolve target {expr!r} to numbers; "
                          "export the program with literal waypoints (fixed, not variable)")

    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].rstrip()
        if not line.strip() or line.lstrip().startswith("$"):
            continue
        m = _SET_TCP.match(line)
        if m:
            tcp = _floats(m.group(1))
            continue
        m = _ASSIGN.match(line)
        if m:
            vars_[m.group(1)] = ("p" if m.group(2) else "q", _floats(m.group(3)))
            continue
        m = _MOVE.match(line)
        if not m:
            continue
        arg = _first_arg(m.group(2))
        ik = re.fullmatch(r"get_inverse_kin\s*\((.*)\)", arg)
        if ik:
            inner = ik.group(1)
            pose_expr = _first_arg(inner)
            kind, pose = resolve(pose_expr, lineno)
            qn = re.search(r"qnear\s*=\s*(\[[^\]]*\]|[A-Za-z_]\w*)", inner)
            joints = resolve(qn.group(1), lineno)[1] if qn else None
            out.append(_Target(lineno, joints=joints, pose=pose if kind == "p" else None))
            continue
        kind, vals = resolve(arg, lineno)
        out.append(_Target(lineno, joints=vals if kind == "q" else None, pose=vals if kind == "p" else None))
    return out, tcp


def import_urscript(path: Path | str, part: Part, *, save: bool = True, q_start: Optional[Sequence[float]] = None) -> list[Waypoint]:
    """Read a pendant-exported program's targets as the part's waypoints (one per region, in order).

    Pose-only targets get joint angles from inverse kinematics, choosing the
    solution nearest the previous waypoint (or ``q_start``), as the arm's
    moveJ from there would; joint-only targets get their TCP pose from forward
    kinematics (with the program's ``set_tcp`` offset).

    Raises
    ------
    ConfigError : unreadable file, a target that cannot be resolved or reached,
        or a target count different from the region count.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    targets, tcp = parse_urscript(text, name=str(path))
    if not targets:
        raise ConfigError(f"{path}: no movej/movel targets found; export the program from the pendant as a .script file")
    if len(targets) != len(part.regions):
        raise ConfigError(
            f"{path}: {len(targets)} movej/movel targets but {part.source} defines {len(part.regions)} regions; "
            "one target per region, in region order, is expected"
        )
    tool = kinematics.as_matrix(tcp) if tcp is not None else None
    prev = np.asarray(q_start if q_start is not None else HOME_Q, dtype=float)
    out: list[Waypoint] = []
    for t, r in zip(targets, part.regions):
        src = f"{path.name} line {t.line}"
        if t.pose is not None:
            T = kinematics.pose_to_matrix(t.pose)
            near = t.joints if t.joints is not None else prev
            sols = kinematics.ik(T, tool=tool, q_near=near)
            if not len(sols):
                raise ConfigError(f"{path}: line {t.line}: pose for region {r.id} is out of the UR5e's reach (no IK solution)")
            q = tuple(float(v) for v in sols[0])
            pose = tuple(float(v) for v in t.pose)
        else:
            q = tuple(float(v) for v in t.joints)
            pose = tuple(float(v) for v in kinematics.matrix_to_pose(kinematics.fk(q, tool=tool)))
        out.append(Waypoint(q, pose, source=src))
        prev = np.asarray(q)
    for w, r in zip(out, part.regions):
        p = joint_problem(w.q)
        if p:
            raise ConfigError(f"{path}: {w.source}: waypoint for region {r.id} {p}")
    if save:
        write(part, out)
    return out


# --------------------------------------------------------------------------- show


def table_rows(part: Part) -> list[dict]:
    """One row per region: id, joint angles (deg), TCP position (mm) and rotation vector (rad), status."""
    rows = []
    for r in part.regions:
        row = {"region": r.id, "joints_deg": None, "tcp_mm": None, "rotvec_rad": None, "status": "ok"}
        if r.waypoint is None:
            row["status"] = "no waypoint"
        else:
            row["joints_deg"] = [round(math.degrees(v), 2) for v in r.waypoint]
            p = joint_problem(r.waypoint)
            if p:
                row["status"] = p
        pose = r.tcp_pose
        if pose is None and r.waypoint is not None:
            pose = tuple(kinematics.matrix_to_pose(kinematics.fk(r.waypoint)))
            if row["status"] == "ok":
                row["status"] = "ok (tcp from FK)"
        if pose is not None:
            row["tcp_mm"] = [round(1000 * v, 1) for v in pose[:3]]
            row["rotvec_rad"] = [round(v, 4) for v in pose[3:]]
        rows.append(row)
    return rows
