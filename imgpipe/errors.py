"""The errors imgpipe raises on purpose: one base, a machine word each, one line of message.

Every error an edge raises for something a user can fix derives from :class:`ImgpipeError`, also
keeping the built-in base callers catch (``ValueError`` for bad input, ``RuntimeError`` for a
device, ``OSError`` for an output, ``ImportError`` for a missing extra). ``code`` is a short
machine word (the class's, or the instance's: a camera's ``busy``, a robot's ``protective_stop``,
a daemon's ``bad_run``); the message names the file or device, what is wrong and what to do.
"""

from __future__ import annotations

__all__ = ["ImgpipeError", "ConfigError"]


class ImgpipeError(Exception):
    """The base of imgpipe's errors. ``code``: a short machine word for the kind of error."""

    code: str = "error"


class ConfigError(ImgpipeError, ValueError):
    """A part or cell definition, a folder or a file is missing or invalid. The message is one line."""

    code = "bad_input"
