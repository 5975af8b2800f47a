"""The ``imgpipe`` command line. Each command lives in a small module here,
parses its options, calls one library function and renders the result.

Exit codes: 0 ok, 1 the work found a problem (a rejected fit, a quarantined
shot, a regression), 2 bad input (a missing or invalid file or option, or a
missing optional extra).

Help texts are plain text, never Rich markup (``rich_markup_mode=None``
here, inherited by every command group): they name TOML tables such as
``[part.pose]`` and ``[motion]``, which markup would delete.

Shell completion: ``imgpipe --install-completion`` (bash, zsh, fish,
PowerShell), or ``imgpipe --show-completion`` to print the script.
"""

from __future__ import annotations

from typing import Optional

import typer

import imgpipe
from imgpipe.cli import cache, camera, capture, core, part, plan, quality, ui
from imgpipe.cli._common import EXIT_BAD_INPUT, fail
from imgpipe.extras import MissingExtraError

app = typer.Typer(
    name="imgpipe",
    help="Robotic visual-inspection cell: capture, register, mask and crop shots into a classifier dataset.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"imgpipe {imgpipe.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Optional[bool] = typer.Option(
        None, "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Robotic visual-inspection cell: capture, register, mask and crop shots into a classifier dataset."""


for _mod in (core, camera, capture, quality, plan, part, ui, cache):
    _mod.register(app)


def main() -> None:
    try:
        app()
    except MissingExtraError as e:  # raised where the optional library is first imported
        fail(str(e))  # prints the one line
        raise SystemExit(EXIT_BAD_INPUT) from None
