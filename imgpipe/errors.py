"""The error every edge of imgpipe raises for bad input: one line naming the file, what is wrong and what to do."""

from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A part or cell definition, a folder or a file is missing or invalid. The message is one line."""
