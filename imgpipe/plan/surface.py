"""The surface to inspect: faces chosen by the user (select / exclude), as face-index arrays.

A selection is a list of face indices of the mesh. On disk it is JSON: either
the bare list ``[0, 1, 2]`` or an object ``{"faces": [0, 1, 2]}`` as the
workbench saves it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from imgpipe.errors import ImgpipeError

__all__ = ["SelectionError", "parse_faces", "read_faces", "surface_faces"]


class SelectionError(ImgpipeError, ValueError):
    """A selection file or array that is not a list of face indices of this mesh."""

    code = "bad_selection"


def parse_faces(obj, n_faces: int, source: str = "<selection>") -> np.ndarray:
    """Face indices from a decoded JSON value (a list, or ``{"faces": [...]}``), validated, sorted, unique.

    Raises
    ------
    SelectionError : one line naming ``source``, what is wrong and what to do.
    """
    if isinstance(obj, dict):
        if "faces" not in obj:
            raise SelectionError(f"{source}: expected a list of face indices or {{\"faces\": [...]}}; got an object with keys {sorted(obj)}")
        obj = obj["faces"]
    if not isinstance(obj, (list, tuple, np.ndarray)):
        raise SelectionError(f"{source}: expected a list of face indices; got {type(obj).__name__}")
    bad = [x for x in obj if isinstance(x, bool) or not isinstance(x, (int, np.integer))]
    if bad:
        raise SelectionError(f"{source}: face indices must be integers; got {bad[0]!r}")
    f = np.asarray(obj, dtype=np.int64).ravel()
    out = f[(f < 0) | (f >= n_faces)]
    if len(out):
        raise SelectionError(
            f"{source}: face index {int(out[0])} is outside 0..{n_faces - 1} (the mesh has {n_faces} faces); "
            "was the selection made on another mesh?"
        )
    return np.unique(f)


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SelectionError(f"{path}: no such file; give a JSON list of face indices") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SelectionError(f"{path}: not readable JSON ({e}); expected a list of face indices") from None


def read_faces(path: Path | str, n_faces: int) -> np.ndarray:
    """Read a selection file (JSON, see :func:`parse_faces`)."""
    return parse_faces(_read_json(Path(path)), n_faces, str(path))


def read_selection(path: Path | str, n_faces: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(select, exclude) face indices of a saved selection: a list, or the workbench's
    ``{"faces": [...], "exclude": [...]}``, where an empty ``faces`` list means every face."""
    obj = _read_json(Path(path))
    if isinstance(obj, dict) and "exclude" in obj:
        faces = obj.get("faces") or None
        sel = None if faces is None else parse_faces(faces, n_faces, f"{path}: faces")
        return sel, parse_faces(obj["exclude"], n_faces, f"{path}: exclude")
    return parse_faces(obj, n_faces, str(path)), None


def surface_faces(n_faces: int, select=None, exclude=None) -> np.ndarray | None:
    """(faces,) bool: the faces to inspect (``select``, default all, minus ``exclude``); None for all."""
    if select is None and exclude is None:
        return None
    keep = np.zeros(n_faces, bool)
    if select is None:
        keep[:] = True
    else:
        keep[parse_faces(select, n_faces, "select")] = True
    if exclude is not None:
        keep[parse_faces(exclude, n_faces, "exclude")] = False
    if not keep.any():
        raise SelectionError("select/exclude: no face is left to inspect")
    return keep
