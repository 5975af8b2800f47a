"""The workspace layout: the one module that knows where things live and what they are called.

A workspace is a folder holding::

    cell.toml                                  the cell's devices
    calibration/part_<N>/part.toml             a part's definition, calibration images beside it
    calibration/part_<N>/runs/<time>/          the calibration runs' journals, kept at install
    masks/part_<N>/region_<kk>.png             image masks
    capture/part_<N>/<run>/region_<kk>.jpg     shots (re-shoots: region_<kk>_a<attempt>.jpg)
    capture/part_<N>/<run>/journal.jsonl       the run's append-only journal
    capture/part_<N>/<run>/manifest.json       the run's shot list, derived from the journal
    capture/part_<N>/latest                    points at the newest run
    dataset/part_<N>/<run>/region_<kk>.png     500x500 outputs, manifest.csv, report.html
    dataset/part_<N>/<run>/inspect.csv         defect scores (imgpipe inspect), region_<kk>.anomaly.png beside
    models/part_<N>/region_<kk>.npz            per-region defect models (imgpipe inspect train)
    .imgpipe-cache/                            feature cache, daemon state
    .imgpipe-cache/rehearsal/part_<N>/         the twin's rehearsal of a part's capture (a workspace)

It is chosen by ``--workspace``, else the ``IMGPIPE_WORKSPACE`` variable, else
the current directory. Every other module asks this one for a name or a path,
and for the way back from a path to (part, run, region).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

from imgpipe.errors import ConfigError
from imgpipe.imageio import atomic_write_bytes

__all__ = [
    "Workspace",
    "RunRef",
    "RUN_RE",
    "SHOT_RE",
    "JOURNAL_NAME",
    "RUN_MANIFEST_NAME",
    "DATASET_MANIFEST_NAME",
    "REPORT_NAME",
    "LATEST",
    "RESERVED_RUN_NAMES",
    "is_reserved_run_name",
    "part_folder",
    "parse_part_folder",
    "region_stem",
    "shot_stem",
    "attempt_stem",
    "parse_shot_name",
    "calibration_name",
    "mask_name",
    "output_name",
    "INSPECT_NAME",
    "pose_record_path",
    "anomaly_name",
    "model_name",
    "mesh_name",
    "SELECTION_NAME",
    "check_run_name",
    "dataset_run_dir",
    "THUMBS_DIR",
    "thumb_paths",
    "set_latest",
    "read_latest",
]

JOURNAL_NAME = "journal.jsonl"
RUN_MANIFEST_NAME = "manifest.json"
DATASET_MANIFEST_NAME = "manifest.csv"
REPORT_NAME = "report.html"
#: A scored run's defect scores, beside manifest.csv (imgpipe.inspect).
INSPECT_NAME = "inspect.csv"
PART_TOML = "part.toml"

#: Part numbers N (the folders part_<N>/) run 1..MAX_PART_ID: the workbench, ``imgpipe part new`` and every ``--part``.
MAX_PART_ID = 9999
CELL_TOML = "cell.toml"
#: A part's saved surface selection (workbench, ``imgpipe plan --select``), beside its part.toml.
SELECTION_NAME = "selection.json"
LATEST = "latest"
#: The calibration runs' journals, kept beside a part's calibration images.
CALIBRATION_RUNS = "runs"
#: Names a run may not take: ``latest`` is the pointer to the newest run. Compared without case
#: (:func:`is_reserved_run_name`): on macOS, Windows and SMB shares ``LATEST`` is the same folder.
RESERVED_RUN_NAMES = frozenset({LATEST})


def is_reserved_run_name(run: str) -> bool:
    """Whether ``run`` is a reserved name in any case (``latest``, ``LATEST``, ``Latest``...)."""
    return run.casefold() in {r.casefold() for r in RESERVED_RUN_NAMES}

# \Z, not $: "$" also matches before a trailing newline.
RUN_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}\Z")
SHOT_RE = re.compile(r"^region_(\d{1,3})(?:[._-].*)?\.(jpe?g|png|tiff?|cr2|cr3|nef|arw|dng|raw)\Z", re.IGNORECASE)
_PART_RE = re.compile(r"part_(\d+)")
_ATTEMPT_RE = re.compile(r"_a(\d+)$")


# --------------------------------------------------------------------------- names


def part_folder(part: int) -> str:
    """``part_<N>``: the folder name of part N under calibration/, masks/, capture/ and dataset/."""
    return f"part_{part}"


def parse_part_folder(name: str, *, canonical: bool = False) -> Optional[int]:
    """N of a ``part_<N>`` folder name, else None (``canonical``: ``part_01`` is not part 1)."""
    m = _PART_RE.fullmatch(name)
    if not m:
        return None
    n = int(m.group(1))
    return n if not canonical or name == part_folder(n) else None


def region_stem(region: int) -> str:
    """``region_<kk>``: the stem of a region's calibration image, mask, shot and output."""
    return f"region_{region:02d}"


def pose_record_path(image: Path) -> Path:
    """``dir/IMG.jpg`` -> ``dir/IMG.pose.json``: the robot's pose at which an installed calibration image was shot."""
    image = Path(image)
    return image.with_name(image.stem + ".pose.json")


def attempt_stem(stem: str, attempt: int = 1) -> str:
    """``stem`` for the first attempt, ``<stem>_a2`` for the second, ...: how a re-shot file is named."""
    return stem if attempt <= 1 else f"{stem}_a{attempt}"


def shot_stem(region: int, attempt: int = 1) -> str:
    """``region_01`` for the first attempt, ``region_01_a2`` for the second, ..."""
    return attempt_stem(region_stem(region), attempt)


def parse_shot_name(name: str) -> Optional[tuple[int, int]]:
    """(region, attempt) of a shot file name such as ``region_03_a2.jpg``; None if it names no region."""
    m = SHOT_RE.match(name)
    if not m:
        return None
    a = _ATTEMPT_RE.search(Path(name).stem)
    return int(m.group(1)), int(a.group(1)) if a else 1


def calibration_name(region: int, ext: str = ".jpg") -> str:
    """The default calibration image name of a region, relative to calibration/part_<N>/."""
    return region_stem(region) + ext


def mask_name(region: int) -> str:
    """The default image-mask name of a region, relative to masks/part_<N>/."""
    return region_stem(region) + ".png"


def mesh_name(ext: str) -> str:
    """The name an uploaded CAD mesh gets in calibration/part_<N>/ (``ext`` with its dot, e.g. ``.stl``)."""
    return "mesh" + ext


def output_name(region: int) -> str:
    """The processed 500x500 output of a region in a dataset run folder."""
    return region_stem(region) + ".png"


def anomaly_name(region: int) -> str:
    """The anomaly map of a region's output in a dataset run folder (``region_<kk>.anomaly.png``)."""
    return region_stem(region) + ".anomaly.png"


def model_name(region: int) -> str:
    """A region's defect model, relative to models/part_<N>/ (``region_<kk>.npz``)."""
    return region_stem(region) + ".npz"


def check_run_name(run: object) -> str:
    """``run`` if it is a safe run folder name, else :class:`ConfigError`.

    1..64 letters, digits, ``_ - .``, starting with a letter or digit (a folder
    name, not a path), and not a reserved name (``latest``).
    """
    if not isinstance(run, str) or not RUN_RE.fullmatch(run):
        raise ConfigError(
            f"run name {run!r}: expected 1-64 letters, digits, '_', '-' or '.', starting with a letter or digit "
            "(a folder name, not a path)"
        )
    if is_reserved_run_name(run):
        same = "" if run == LATEST else f" (on macOS, Windows and SMB shares the same name as {LATEST!r})"
        raise ConfigError(f"run name {run!r}: reserved{same}: {LATEST!r} points at the newest run; choose another name")
    return run


def dataset_run_dir(root: Path | str, part: int, run: str) -> Path:
    """``<root>/part_<N>/<run>``: where a run's outputs go under a dataset root (the workspace's or ``--out``)."""
    return Path(root) / part_folder(part) / run


#: Hidden folder of a processed run that holds the report's thumbnails (not an output: export ignores it).
THUMBS_DIR = ".thumbs"


def thumb_paths(out_dir: Path, file: str, sha256: str, status: str) -> tuple[Path, Path]:
    """(input thumbnail, output thumbnail) paths of a shot record in a processed run folder:
    ``.thumbs/<shot file>.<sha256[:16]>.<status>.{in,out}.jpg``."""
    stem = f"{file}.{(sha256 or 'nohash')[:16]}.{status}"
    d = Path(out_dir) / THUMBS_DIR
    return d / f"{stem}.in.jpg", d / f"{stem}.out.jpg"


# --------------------------------------------------------------------------- latest pointer


def set_latest(capture_part_dir: Path, run: str) -> Path:
    """Point ``capture/part_<N>/latest`` at ``run``: a relative symlink, else a text file holding the name."""
    link = capture_part_dir / LATEST
    tmp = capture_part_dir / f".{LATEST}.{os.getpid()}.tmp"
    try:
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(run, tmp, target_is_directory=True)
        if link.is_dir() and not link.is_symlink():
            raise OSError("latest is a real folder")
        os.replace(tmp, link)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        if link.is_symlink():
            link.unlink()
        atomic_write_bytes(link, (run + "\n").encode())
    return link


def read_latest(capture_part_dir: Path) -> Optional[str]:
    """The run ``capture/part_<N>/latest`` points at, or None when there is none."""
    link = capture_part_dir / LATEST
    if link.is_symlink():
        return Path(os.readlink(link)).name
    if link.is_file():
        return link.read_text(encoding="utf-8").strip()
    return None


# --------------------------------------------------------------------------- the workspace


@dataclass(frozen=True)
class Workspace:
    root: Path

    @classmethod
    def find(cls, explicit: Path | str | None = None) -> "Workspace":
        """The workspace: ``explicit`` (--workspace), else $IMGPIPE_WORKSPACE, else the current folder.

        Empty values count as unset; ``~`` is expanded; the root is made absolute.
        The folder is not required to exist (commands that create one use this too).
        """
        root = (str(explicit) if explicit is not None else "") or os.environ.get("IMGPIPE_WORKSPACE", "") or os.getcwd()
        return cls(Path(root).expanduser().resolve())

    @classmethod
    def of_run_folder(cls, run_dir: Path | str, *, need_calibration: bool = True) -> Optional["Workspace"]:
        """The workspace holding ``<ws>/capture/part_<N>/<run>`` or ``<ws>/dataset/part_<N>/<run>``, if it is one.

        With ``need_calibration`` the folder counts only when it has a ``calibration/``.
        """
        run_dir = Path(run_dir).resolve()
        if parse_part_folder(run_dir.parent.name) is None:
            return None
        root = run_dir.parent.parent.parent
        return cls(root) if not need_calibration or (root / "calibration").is_dir() else None

    @classmethod
    def of_part_folder(cls, part_dir: Path | str) -> Optional["Workspace"]:
        """The workspace holding ``<ws>/calibration/part_<N>`` (a part's folder), if it is one."""
        part_dir = Path(part_dir).resolve()
        if parse_part_folder(part_dir.name) is None or part_dir.parent.name != "calibration":
            return None
        return cls(part_dir.parent.parent)

    # -- folders
    @property
    def calibration(self) -> Path:
        return self.root / "calibration"

    @property
    def masks(self) -> Path:
        return self.root / "masks"

    @property
    def capture(self) -> Path:
        return self.root / "capture"

    @property
    def dataset(self) -> Path:
        return self.root / "dataset"

    @property
    def models(self) -> Path:
        """``models/``: the defect models (imgpipe inspect train), one folder per part."""
        return self.root / "models"

    @property
    def cache(self) -> Path:
        return self.root / ".imgpipe-cache"

    @property
    def feature_cache(self) -> Path:
        """``.imgpipe-cache/features/``: each region's calibration features and output geometry."""
        return self.cache / "features"

    def rehearsal_dir(self, part: int) -> Path:
        """``.imgpipe-cache/rehearsal/part_<N>/``: a scratch workspace where the twin rehearses the part's capture."""
        return self.cache / "rehearsal" / part_folder(part)

    @property
    def cell_toml(self) -> Path:
        return self.root / CELL_TOML

    def part_dir(self, part: int) -> Path:
        return self.calibration / part_folder(part)

    def part_toml(self, part: int) -> Path:
        return self.part_dir(part) / PART_TOML

    def calibration_runs_dir(self, part: int) -> Path:
        """``calibration/part_<N>/runs``: each installed calibration run's folder (journal) by time."""
        return self.part_dir(part) / CALIBRATION_RUNS

    def masks_dir(self, part: int) -> Path:
        return self.masks / part_folder(part)

    def capture_dir(self, part: int) -> Path:
        return self.capture / part_folder(part)

    def dataset_dir(self, part: int, run: str) -> Path:
        return dataset_run_dir(self.dataset, part, run)

    def models_dir(self, part: int) -> Path:
        """``models/part_<N>``: part N's per-region defect models."""
        return self.models / part_folder(part)

    def model_path(self, part: int, region: int) -> Path:
        """``models/part_<N>/region_<kk>.npz``: one region's defect model."""
        return self.models_dir(part) / model_name(region)

    def run(self, part: int, name: str) -> "RunRef":
        """The run ``name`` of ``part`` (``latest`` resolved); the name is checked, the folder need not exist."""
        if name == LATEST:
            found = read_latest(self.capture_dir(part))
            if found is None:
                raise ConfigError(
                    f"{self.capture_dir(part) / LATEST}: no latest run for part {part}; "
                    f"run 'imgpipe capture --part {part}' first"
                )
            name = found
        return RunRef(self, part, check_run_name(name))

    # -- listing
    def free_run_names(self, part: int, prefix: str, count: int) -> list[str]:
        """The first ``count`` names ``<prefix><k>`` (k = 1, 2, ...) that no capture run of ``part`` has yet."""
        out: list[str] = []
        k = 0
        while len(out) < count:
            k += 1
            if not (self.capture_dir(part) / check_run_name(f"{prefix}{k}")).exists():
                out.append(f"{prefix}{k}")
        return out

    def parts(self) -> list[int]:
        """Part numbers N with a ``calibration/part_<N>/part.toml``, ascending.

        Only canonical folder names count (``part_01`` is not part 1: part_toml(1)
        would not find it).
        """
        out = []
        if self.calibration.is_dir():
            for d in self.calibration.iterdir():
                n = parse_part_folder(d.name, canonical=True)
                if n and (d / PART_TOML).is_file():
                    out.append(n)
        return sorted(out)

    def dataset_runs(self, root: Optional[Path] = None) -> Iterator[tuple[int, str, Path]]:
        """(part, run, folder) of every processed run (a folder with manifest.csv) under the dataset root, sorted."""
        root = self.dataset if root is None else Path(root)
        for pdir in sorted(root.iterdir()) if root.is_dir() else ():
            pid = parse_part_folder(pdir.name)
            if pid is None or not pdir.is_dir():
                continue
            for rdir in sorted(pdir.iterdir()):
                if (rdir / DATASET_MANIFEST_NAME).is_file():
                    yield pid, rdir.name, rdir


@dataclass(frozen=True)
class RunRef:
    """One capture run of one part: every path and name of it, both in capture/ and in dataset/."""

    workspace: Workspace
    part: int
    name: str

    @classmethod
    def from_folder(cls, run_dir: Path | str, *, part: Optional[int] = None,
                    workspace: Optional[Workspace] = None) -> "RunRef":
        """The run a ``capture/part_<N>/<run>`` or ``dataset/part_<N>/<run>`` folder is.

        ``part`` and ``workspace`` fill in what the path does not tell; the
        workspace defaults to the one the folder sits in, else :meth:`Workspace.find`.
        Raises ConfigError when the part cannot be told.
        """
        run_dir = Path(run_dir).resolve()
        if part is None:
            part = parse_part_folder(run_dir.parent.name)
        if part is None:
            raise ConfigError(f"{run_dir}: cannot tell the part: the parent folder is not part_<N>; pass --part N")
        ws = workspace or Workspace.of_run_folder(run_dir) or Workspace.find()
        return cls(ws, part, run_dir.name)

    @property
    def capture_dir(self) -> Path:
        """``capture/part_<N>/<run>``: the shots, journal and manifest.json."""
        return self.workspace.capture_dir(self.part) / self.name

    @property
    def journal_path(self) -> Path:
        return self.capture_dir / JOURNAL_NAME

    @property
    def run_manifest_path(self) -> Path:
        return self.capture_dir / RUN_MANIFEST_NAME

    @property
    def dataset_dir(self) -> Path:
        """``dataset/part_<N>/<run>``: the outputs, manifest.csv and report.html."""
        return self.workspace.dataset_dir(self.part, self.name)

    def shot_path(self, region: int, attempt: int = 1, ext: str = ".jpg") -> Path:
        return self.capture_dir / (shot_stem(region, attempt) + ext)

    def output_path(self, region: int) -> Path:
        return self.dataset_dir / output_name(region)

    def set_latest(self) -> Path:
        """Make ``capture/part_<N>/latest`` point at this run."""
        return set_latest(self.workspace.capture_dir(self.part), self.name)
