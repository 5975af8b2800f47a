"""Finding a capture run's shots: the run folders under a path, and each run's part, name and inputs.

A run folder is ``capture/part_<N>/<run>/``; its shot list is ``manifest.json``
(:mod:`imgpipe.capture.journal` derives it from the journal) or, without one,
the ``region_<kk>.<ext>`` file names.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from imgpipe.config import ConfigError
from imgpipe.workspace import LATEST, RUN_MANIFEST_NAME, RUN_RE, check_run_name, parse_part_folder, parse_shot_name

__all__ = ["ShotInput", "discover_shots", "find_runs"]

_PREFERRED_EXT = {".jpg": 0, ".jpeg": 0, ".tif": 1, ".tiff": 1, ".png": 2}


@dataclass(frozen=True)
class ShotInput:
    """One input of a run: the region it shows and its file (absolute)."""

    region: Optional[int]
    path: Path
    #: Set when the input cannot be processed at all (no region in the name...).
    problem: Optional[str] = None
    #: The shot's SHA-256 (hex) as the capture run's shot list records it; None without one.
    sha256: Optional[str] = None


def discover_shots(run_dir: Path, *, part: Optional[int] = None) -> tuple[int, str, list[ShotInput]]:
    """Find a run's part, name and shots.

    With ``manifest.json`` its ``part``, ``run`` and ``shots`` are used;
    otherwise the part comes from the parent folder ``part_<N>`` (or
    ``part``) and each region from a ``region_<kk>.<ext>`` file name. Where a
    region has several files (RAW+JPEG, re-shoots ``_a<k>``), the newest
    attempt in the preferred format (JPEG, TIFF, PNG, raw) is used and the
    others are listed as superseded.

    Raises
    ------
    ConfigError : the folder is missing, or names no part.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir}: capture run folder not found; expected capture/part_<N>/<run>/")
    mpath = run_dir / RUN_MANIFEST_NAME
    if mpath.is_file():
        mpart, run, shots = _read_shot_list(mpath, run_dir)
        if part is not None and part != mpart:
            raise ConfigError(f"{mpath}: key 'part': manifest says part {mpart}, --part says {part}; drop --part or fix the manifest")
        return mpart, run, shots
    pid = part if part is not None else parse_part_folder(run_dir.parent.name)
    if pid is None:
        raise ConfigError(f"{run_dir}: cannot tell the part: no {RUN_MANIFEST_NAME} and the parent folder is not part_<N>; pass --part N")
    by_region: dict[int, list[Path]] = {}
    out: list[ShotInput] = []
    for f in sorted(run_dir.iterdir()):
        if not f.is_file() or f.name.startswith("."):
            continue
        named = parse_shot_name(f.name)
        if named:
            by_region.setdefault(named[0], []).append(f)
        elif f.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".cr2", ".dng"):
            out.append(ShotInput(None, f, f"file name does not name a region; rename it region_<kk>{f.suffix}"))
    for region, files in sorted(by_region.items()):

        def key(p: Path) -> tuple[int, int]:
            return (-parse_shot_name(p.name)[1], _PREFERRED_EXT.get(p.suffix.lower(), 3))

        files.sort(key=key)
        out.append(ShotInput(region, files[0]))
        for other in files[1:]:
            out.append(ShotInput(region, other, f"superseded by {files[0].name}"))
    return pid, run_dir.name, out


#: Part and region numbers in a shot list: 1..999999, the range the daemon takes.
_MAX_ID = 999_999
_SHAPE = "expected {'part': N, 'run': str, 'shots': [{'region': k, 'file': str}, ...]}"


def _listed_id(value: object) -> Optional[int]:
    # An int (or its decimal digits) in 1.._MAX_ID; None otherwise. No bool (True is 1), no float (2.5 is not 2).
    if isinstance(value, str) and value.isascii() and value.isdigit():
        value = int(value)
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= _MAX_ID:
        return value
    return None


def _read_shot_list(mpath: Path, run_dir: Path) -> tuple[int, str, list[ShotInput]]:
    """(part, run, shots) of a run's ``manifest.json``.

    A shot whose region is not a region number is refused by itself (its
    ShotInput carries the problem, the batch records it and goes on); a file
    that is not JSON of the expected shape, a bad ``part`` or ``run``, or a
    shot without a plain file name is a ConfigError naming the key.
    """
    try:
        man = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ConfigError(f"{mpath}: not a readable JSON shot list ({_one_line(e)}); re-derive it from the journal or remove it") from None
    if not isinstance(man, dict):
        raise ConfigError(f"{mpath}: {_SHAPE}, got a JSON {type(man).__name__}")
    for key in ("part", "shots"):
        if key not in man:
            raise ConfigError(f"{mpath}: key {key!r}: missing; {_SHAPE}")
    mpart = _listed_id(man["part"])
    if mpart is None:
        raise ConfigError(f"{mpath}: key 'part': expected a part number 1..{_MAX_ID}, got {_show(man['part'])}; fix the shot list")
    if not isinstance(man["shots"], list):
        raise ConfigError(f"{mpath}: key 'shots': expected a list of {{'region': k, 'file': str}}, got {_show(man['shots'])}; fix the shot list")
    run = man.get("run", run_dir.name)
    try:  # the run name becomes a folder of the dataset: a path here would write anywhere
        check_run_name(run)
    except ConfigError as e:
        raise ConfigError(f"{mpath}: key 'run': {e}; fix the manifest or remove its 'run' key") from None
    shots = []
    for i, s in enumerate(man["shots"]):
        key = f"shots[{i}]"
        if not isinstance(s, dict):
            raise ConfigError(f"{mpath}: key {key!r}: expected {{'region': k, 'file': str}}, got {_show(s)}; fix the shot list")
        f = s.get("file")
        if not isinstance(f, str) or not f or "\x00" in f or Path(f).name != f or f in (".", ".."):
            raise ConfigError(f"{mpath}: key '{key}.file': expected a plain file name inside the run folder, got {_show(f)}; fix the shot list")
        path = run_dir / f
        region = _listed_id(s.get("region"))
        problem = None
        if region is None:
            # this shot alone is refused: the rest of the run goes on
            problem = (f"{mpath.name}: key '{key}.region': expected a region number 1..{_MAX_ID}, got {_show(s.get('region'))}; "
                       "fix the shot list or re-shoot the region")
        shots.append(ShotInput(region, path, problem, sha256=_listed_sha256(s)))
    return mpart, run, shots


def _show(value: object) -> str:
    # a value from the file, short and on one line (never a whole list, object or long string)
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "an object"
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:120]


def find_runs(paths: Sequence[Path | str]) -> list[Path]:
    """The capture run folders under ``paths``, each once, in order.

    A path is a run folder (``capture/part_<N>/<run>/``: shots or a shot list in
    it), a part folder (``capture/part_<N>/``: every run in it; the ``latest``
    pointer is not a run) or a capture folder (``capture/``: every run of every
    part). A run given twice, through ``latest``, or inside a part folder also
    given, is listed once (by its resolved path).

    Raises
    ------
    ConfigError : a path that is not a folder.
    """
    out: dict[Path, None] = {}
    for given in paths:
        p = Path(given).resolve()
        if not p.is_dir():
            raise ConfigError(f"{given}: capture run folder not found; expected capture/, capture/part_<N>/ or capture/part_<N>/<run>/")
        if _is_run_folder(p):
            out.setdefault(p, None)
        elif parse_part_folder(p.name) is not None:
            for r in _runs_of_part(p):
                out.setdefault(r, None)
        else:
            parts = sorted(d for d in p.iterdir() if d.is_dir() and parse_part_folder(d.name) is not None)
            if not parts:
                out.setdefault(p, None)  # discover_shots says what is wrong with it
            for d in parts:
                for r in _runs_of_part(d):
                    out.setdefault(r, None)
    return list(out)


def _is_run_folder(p: Path) -> bool:
    if (p / RUN_MANIFEST_NAME).is_file() or parse_part_folder(p.parent.name) is not None:
        return True
    return any(f.is_file() and parse_shot_name(f.name) for f in p.iterdir())


def _runs_of_part(part_dir: Path) -> list[Path]:
    return sorted({d.resolve() for d in part_dir.iterdir()
                   if d.name != LATEST and not d.name.startswith(".") and d.is_dir() and RUN_RE.fullmatch(d.name)})


def _listed_sha256(shot: object) -> Optional[str]:
    # The journal's hash of the shot as taken: a shot list written before it was recorded has none.
    value = shot.get("sha256") if isinstance(shot, dict) else None
    return value.lower() if isinstance(value, str) and len(value) == 64 else None
