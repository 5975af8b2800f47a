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
        try:
            man = json.loads(mpath.read_text(encoding="utf-8"))
            mpart = int(man["part"])
            shots = [ShotInput(int(s["region"]), run_dir / str(s["file"]), sha256=_listed_sha256(s)) for s in man["shots"]]
        except (ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"{mpath}: key {e}: expected {{'part': N, 'run': str, 'shots': [{{'region': k, 'file': str}}]}}") from None
        if part is not None and part != mpart:
            raise ConfigError(f"{mpath}: key 'part': manifest says part {mpart}, --part says {part}; drop --part or fix the manifest")
        for s in shots:
            if s.path.parent != run_dir:
                raise ConfigError(f"{mpath}: key 'shots': file {s.path.name!r} must be a plain file name inside the run folder")
        run = man.get("run", run_dir.name)
        try:  # the run name becomes a folder of the dataset: a path here would write anywhere
            check_run_name(run)
        except ConfigError as e:
            raise ConfigError(f"{mpath}: key 'run': {e}; fix the manifest or remove its 'run' key") from None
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
