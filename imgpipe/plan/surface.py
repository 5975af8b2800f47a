"""The surface to inspect: faces chosen by the user (select / exclude), as face-index arrays.

A selection is a list of face indices of the mesh. On disk it is JSON: either
the bare list ``[0, 1, 2]`` or an object ``{"faces": [0, 1, 2]}`` as the
workbench saves it.
"""

from __future__ import annotations

import json
import os
import stat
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


#: A selection file may hold this many bytes per face of the mesh (each index at most once in ``faces`` and once in
#: ``exclude``, up to 7 digits, a comma and indentation), plus this much for the rest.
BYTES_PER_FACE, BYTES_FIXED = 32, 64 << 10


def max_selection_bytes(n_faces: int) -> int:
    """The largest selection file read for a mesh of ``n_faces`` faces, bytes."""
    return BYTES_FIXED + BYTES_PER_FACE * max(0, int(n_faces))


def _read_json(path: Path, n_faces: int) -> object:
    """The decoded JSON of a selection file: a regular file (never a device or FIFO, whose read would hang or not
    end) of at most :func:`max_selection_bytes`."""
    cap = max_selection_bytes(n_faces)
    try:
        # O_NONBLOCK: opening a FIFO to read does not wait for a writer; the type is checked on the open file.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise SelectionError(f"{path}: no such file; give a JSON list of face indices") from None
    except OSError as e:
        raise SelectionError(f"{path}: cannot open ({e.strerror or type(e).__name__}); give a JSON list of face indices") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise SelectionError(f"{path}: is a folder; give a JSON file of face indices")
        if not stat.S_ISREG(st.st_mode):
            raise SelectionError(f"{path}: not a regular file (a device, FIFO or socket); give a JSON file of face indices")
        if st.st_size > cap:
            raise SelectionError(f"{path}: {st.st_size:,} bytes is more than a selection of this mesh's {n_faces:,} faces "
                                 f"can hold ({cap:,}); was it made for another mesh?")
        with os.fdopen(fd, "rb") as f:
            fd = -1
            raw = f.read(cap + 1)
        if len(raw) > cap:  # grew since the stat
            raise SelectionError(f"{path}: more than {cap:,} bytes; was it made for another mesh?")
        return json.loads(raw.decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        what = "nested too deeply" if isinstance(e, RecursionError) else str(e)
        raise SelectionError(f"{path}: not readable JSON ({what}); expected a list of face indices") from None
    finally:
        if fd >= 0:
            os.close(fd)


def read_faces(path: Path | str, n_faces: int) -> np.ndarray:
    """Read a selection file (JSON, see :func:`parse_faces`; at most :func:`max_selection_bytes`)."""
    return parse_faces(_read_json(Path(path), n_faces), n_faces, str(path))


def read_selection(path: Path | str, n_faces: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(select, exclude) face indices of a saved selection: a list, or the workbench's
    ``{"faces": [...], "exclude": [...]}``, where an empty ``faces`` list means every face."""
    obj = _read_json(Path(path), n_faces)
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
