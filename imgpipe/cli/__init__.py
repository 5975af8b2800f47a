"""The ``imgpipe`` command line. Each command lives in a small module here,
parses its options, calls one library function and renders the result.

Exit codes: 0 ok, 1 the work found a problem (a rejected fit, a quarantined
shot, a regression), 2 bad input (a missing or invalid file or option).
"""

from __future__ import annotations

import typer

from imgpipe.cli import camera, capture, core, part, plan, quality, ui

app = typer.Typer(
    name="imgpipe",
    help="Robotic visual-inspection cell: capture, register, mask and crop shots into a classifier dataset.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for _mod in (core, camera, capture, quality, plan, part, ui):
    _mod.register(app)


def main() -> None:
    app()
