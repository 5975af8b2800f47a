"""The command line as a user meets it: --help of every command at 80 columns, --version, completion."""

from __future__ import annotations

import re

import typer
from typer.testing import CliRunner

import imgpipe
from imgpipe.cli import app

# A bracketed word of a help text: a TOML table ([part.pose], [motion]) or a prompt ([y/N]).
_BRACKETED = re.compile(r"\[[A-Za-z0-9_.\-/]+\]")


def _commands(cmd, path: tuple[str, ...] = ()):
    yield path, cmd
    if hasattr(cmd, "commands"):  # a group (typer vendors its own click)
        for name, sub in sorted(cmd.commands.items()):
            yield from _commands(sub, path + (name,))


def _source_help(cmd) -> str:
    texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
    return "\n".join(texts)


def test_every_bracketed_word_of_every_help_text_survives():
    root = typer.main.get_command(app)
    runner = CliRunner()
    seen: dict[str, set[str]] = {}
    for path, cmd in _commands(root):
        words = set(_BRACKETED.findall(_source_help(cmd)))
        r = runner.invoke(app, [*path, "--help"], prog_name="imgpipe", terminal_width=80)
        assert r.exit_code == 0, (path, r.output)
        missing = sorted(w for w in words if w not in r.output)
        assert not missing, f"imgpipe {' '.join(path)} --help lost {missing}:\n{r.output}"
        seen[" ".join(path)] = words
    # Not vacuous: the words the issue found deleted are among those checked.
    assert {"[part.pose]", "[part_pose]", "[motion]"} <= seen["plan"], seen["plan"]
    assert sum(len(w) for w in seen.values()) >= 5


def test_version():
    r = CliRunner().invoke(app, ["--version"], prog_name="imgpipe")
    assert r.exit_code == 0 and r.output.strip() == f"imgpipe {imgpipe.__version__}"


def test_shell_completion_completes_command_names():
    runner = CliRunner()
    env = {"_IMGPIPE_COMPLETE": "complete_bash", "COMP_WORDS": "imgpipe pro", "COMP_CWORD": "1"}
    r = runner.invoke(app, [], prog_name="imgpipe", env=env)
    assert r.output.split() == ["process"], r.output
    env = {"_IMGPIPE_COMPLETE": "complete_bash", "COMP_WORDS": "imgpipe waypoints ", "COMP_CWORD": "2"}
    r = runner.invoke(app, [], prog_name="imgpipe", env=env)
    assert "validate" in r.output.split(), r.output
    r = runner.invoke(app, ["--help"], prog_name="imgpipe")
    assert "--install-completion" in r.output and "--show-completion" in r.output
