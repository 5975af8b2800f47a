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

import gc
import importlib
from typing import Optional

import typer
import typer.core
import typer.exceptions
import typer.main

import imgpipe
from imgpipe.cli._common import EXIT_BAD_INPUT, EXIT_PROBLEM, fail, json_mode, print_json_error
from imgpipe.extras import MissingExtraError

#: Every top-level command, in help order, and the module under imgpipe.cli whose ``register(app)`` defines it.
#: A command's module is imported only when that command runs (or for --help and completion): ``imgpipe process``
#: does not pay for the robot's, the planner's or the web server's imports.
COMMANDS: dict[str, str] = {
    "register": "core", "process": "core",
    "daemon": "camera",
    "capture": "capture", "calibrate": "capture", "demo": "capture", "rehearse": "capture",
    "regress": "quality", "report": "quality", "export": "quality",
    "plan": "plan",
    "ui": "ui",
    "camera": "camera",
    "waypoints": "capture", "masks": "capture",
    "part": "part",
    "cache": "cache",
    "doctor": "doctor",
    "inspect": "inspect",
}

#: Commands that process shots in a worker pool: the pool's forkserver is started before their module is imported,
#: so that it imports the processing modules on the other core meanwhile.
_POOL_COMMANDS = frozenset({"process", "demo", "rehearse"})

_SETTINGS = dict(pretty_exceptions_enable=False, rich_markup_mode=None)
_loaded: dict[str, typer.core.TyperGroup] = {}


def command_group(module: str) -> typer.core.TyperGroup:
    """The click group of the commands one ``imgpipe.cli`` module registers (imported on first use)."""
    if module not in _loaded:
        mod = importlib.import_module(f"imgpipe.cli.{module}")
        sub = typer.Typer(**_SETTINGS)
        mod.register(sub)
        _loaded[module] = typer.main.get_group(sub)
    return _loaded[module]


class _LazyGroup(typer.core.TyperGroup):
    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, name: str):
        if name not in COMMANDS:
            return None
        return command_group(COMMANDS[name]).get_command(ctx, name)

    def parse_args(self, ctx, args):
        # --json anywhere in the command's arguments (before a bare --): its stdout holds one JSON value
        # however it ends, a usage error or a crash included (see _common.json_mode).
        own = args[: args.index("--")] if "--" in args else args
        json_mode.wanted, json_mode.printed = "--json" in own, False
        return super().parse_args(ctx, args)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (typer.Exit, typer.Abort):
            raise
        except typer.exceptions.TyperException as e:  # a bad option or argument: printed with the usage to stderr
            print_json_error(e.format_message(), e.exit_code)
            raise
        except MissingExtraError as e:
            print_json_error(str(e), EXIT_BAD_INPUT)
            raise
        except Exception as e:
            print_json_error(f"internal error: {type(e).__name__}: {e}", EXIT_PROBLEM)
            raise
        finally:
            json_mode.wanted = json_mode.printed = False

    def resolve_command(self, ctx, args):
        # only a command about to run (not --help, the root's help listing, or completion) warms the pool
        if args and args[0] in _POOL_COMMANDS and not ctx.resilient_parsing and "--help" not in args:
            from imgpipe.dataset import pool  # here, not at the top: the other commands need no multiprocessing

            pool.warm_up()
        return super().resolve_command(ctx, args)

app = typer.Typer(
    name="imgpipe",
    help="Robotic visual-inspection cell: capture, register, mask and crop shots into a classifier dataset.",
    no_args_is_help=True,
    add_completion=True,
    cls=_LazyGroup,
    **_SETTINGS,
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


def main() -> None:
    try:
        app()
    except MissingExtraError as e:  # raised where the optional library is first imported
        fail(str(e))  # prints the one line
        raise SystemExit(EXIT_BAD_INPUT) from None
    finally:
        # The process ends here: exempt what exists from the interpreter's garbage collections at exit (~0.1 s
        # of traversing trimesh's, scipy's and pydantic's objects in `imgpipe plan`). Files and pools are closed
        # by the commands and by atexit handlers, never by the collector; the OS takes the memory back.
        gc.freeze()
