"""The optional dependency groups (pyproject.toml's extras) and the one error a missing one gives.

A processing or labelling PC installs ``imgpipe`` alone; the cell PC adds
``[camera]`` and ``[robot]``, a planning PC ``[plan]``. Code that needs an
extra imports its library where it is used and turns the ImportError into
:class:`MissingExtraError`, which names the extra and the pip command::

    try:
        import gphoto2 as gp
    except ImportError as e:
        raise missing_extra("camera", e, what="the gphoto2 camera backend") from None

To add an extra: list it in pyproject.toml's ``[project.optional-dependencies]``
(and in ``all``), add its packages to :data:`EXTRAS`, and guard its imports so.
"""

from __future__ import annotations

from imgpipe.errors import ImgpipeError

__all__ = ["EXTRAS", "MissingExtraError", "missing_extra"]

#: extra name -> the distributions it installs (kept equal to pyproject.toml by tests/test_extras.py).
EXTRAS: dict[str, tuple[str, ...]] = {
    "camera": ("gphoto2",),
    "robot": ("ur-rtde",),
    "plan": ("trimesh", "embreex", "rtree", "scikit-learn"),
    "ui": ("fastapi", "uvicorn", "python-multipart"),
    "sim": ("moderngl",),
    "dask": ("dask", "distributed"),
}


class MissingExtraError(ImgpipeError, ImportError):
    """A feature's optional dependencies are not installed. The message is one line with the pip command."""

    code = "missing_extra"

    def __init__(self, message: str, extra: str) -> None:
        super().__init__(message)
        self.extra = extra

    def __reduce__(self):  # survive pickling across process pools
        return (type(self), (str(self), self.extra))


def missing_extra(extra: str, error: ImportError, *, what: str) -> MissingExtraError:
    """The error for ``what`` (e.g. "imgpipe plan") failing to import a package of ``extra``."""
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; expected one of {', '.join(EXTRAS)}")
    module = getattr(error, "name", None) or str(error)
    return MissingExtraError(
        f"{what} needs the '{extra}' extra ({module} is not installed): pip install 'imgpipe[{extra}]'", extra
    )
