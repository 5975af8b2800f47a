"""Editing: change a TOML file in place with tomlkit, keeping its comments and layout, atomically."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from imgpipe.errors import ConfigError
from imgpipe.imageio import atomic_write_bytes

if TYPE_CHECKING:
    import tomlkit

__all__ = ["edit_toml"]


@contextlib.contextmanager
def edit_toml(path: Path | str) -> Iterator[tomlkit.TOMLDocument]:
    """Edit a TOML file in place, keeping its comments and layout.

    The file is rewritten atomically (temporary file, fsync, rename, same
    permissions) only when the block exits without an exception and changed
    something; otherwise it is left untouched.

    Raises
    ------
    ConfigError : the file is missing, unreadable or not valid TOML.
    """
    import tomlkit  # ~10 ms to import, and only an edit needs it: every command imports imgpipe.config

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found; nothing to edit, create it first") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text; save it as UTF-8") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror}); check its permissions") from None
    try:
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.ParseError as e:
        raise ConfigError(f"{path}: not valid TOML: {' '.join(str(e).split())}; fix the syntax") from None
    yield doc
    new = tomlkit.dumps(doc)
    if new != text:
        atomic_write_bytes(path, new.encode("utf-8"))

