"""Fixtures of the command-line tests."""

from __future__ import annotations

import pytest
import typer

from imgpipe.cli import app


def _walk(cmd, path: tuple[str, ...] = ()):
    yield path, cmd
    if hasattr(cmd, "list_commands"):  # a group (typer vendors its own click); the root loads its commands lazily
        ctx = typer.Context(cmd, info_name="imgpipe")
        for name in sorted(cmd.list_commands(ctx)):
            yield from _walk(cmd.get_command(ctx, name), path + (name,))


@pytest.fixture(scope="session")
def cli_commands() -> list[tuple[tuple[str, ...], object]]:
    """Every command of the app, root first: (words after ``imgpipe``, the click command)."""
    return list(_walk(typer.main.get_command(app)))
