"""Package faces that hand names on lazily (PEP 562), as scikit-image's ``lazy_loader.attach`` does.

A face lists which module defines each of its names; a name's module is imported the first time
the name is looked up, so importing one light submodule (``imgpipe.plan.choices``) does not load
the heavy ones (trimesh, scipy) through the package's ``__init__``. Standard library only.
"""

from __future__ import annotations

import importlib
import sys
from typing import Callable, Iterable, Mapping

__all__ = ["attach"]


def attach(package: str, names: Mapping[str, Iterable[str]]) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for the face of ``package``.

    Parameters
    ----------
    package : the package's ``__name__``.
    names : module name -> the names the face takes from it.
    """
    where = {name: module for module, given in names.items() for name in given}

    def __getattr__(name: str) -> object:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)  # looked up once
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
