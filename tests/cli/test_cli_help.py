"""The command line as a user meets it: --help of every command at 80 columns, --version, completion."""

from __future__ import annotations

import re

import typer
from typer.testing import CliRunner

import imgpipe
from imgpipe.cli import app

# A bracketed word of a help text: a TOML table ([part.pose], [motion]) or a prompt ([y/N]).
_BRACKETED = re.compile(r"\[[A-Za-z0-9_.\-/]+\]")


def _source_help(cmd) -> str:
    texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
    return "\n".join(texts)


def test_every_bracketed_word_of_every_help_text_survives(cli_commands):
    runner = CliRunner()
    seen: dict[str, set[str]] = {}
    for path, cmd in cli_commands:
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


def test_lazy_command_table_names_what_each_module_registers():
    """COMMANDS (name -> module) is exactly what the modules register, so no command is lost or misfiled."""
    import importlib

    from imgpipe.cli import COMMANDS

    registered: dict[str, str] = {}
    for module in sorted(set(COMMANDS.values()) | {"cache", "camera", "capture", "core", "part", "plan", "quality", "ui"}):
        sub = typer.Typer()
        importlib.import_module(f"imgpipe.cli.{module}").register(sub)
        group = typer.main.get_group(sub)
        for name in group.list_commands(typer.Context(group)):
            assert name not in registered, f"{name} registered by {registered[name]} and {module}"
            registered[name] = module
    assert registered == COMMANDS


def test_process_does_not_import_the_other_command_groups(tmp_path):
    """`imgpipe process` loads only its own command group: not the robot, planner, twin or web server."""
    import subprocess
    import sys

    code = ("import sys\nfrom imgpipe.cli import main\nsys.argv = ['imgpipe', 'process', '--help']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith(('imgpipe', 'trimesh', 'scipy', 'fastapi')))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    loaded = set(r.stdout.splitlines()[-1].split())
    assert "imgpipe.cli.core" in loaded and "imgpipe.dataset.process" in loaded  # not vacuous
    unwanted = {m for m in loaded if m.startswith(("imgpipe.robot", "imgpipe.plan", "imgpipe.sim", "imgpipe.ui",
                                                   "imgpipe.cli.capture", "imgpipe.cli.plan", "trimesh", "scipy",
                                                   "fastapi"))}
    assert not unwanted, sorted(unwanted)


def test_the_pool_is_warmed_only_for_a_command_that_processes():
    """`imgpipe process RUN` starts the pool's forkserver at once (it imports on the other core meanwhile);
    `imgpipe --help` and `imgpipe process --help` start nothing."""
    import subprocess
    import sys

    def started(*argv: str) -> bool:
        code = ("import sys, multiprocessing.forkserver as f\nfrom imgpipe.cli import main\n"
                f"sys.argv = ['imgpipe', {', '.join(repr(a) for a in argv)}]\n"
                "try:\n    main()\nexcept SystemExit:\n    pass\n"
                "print(f._forkserver._forkserver_pid is not None)")
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        return r.stdout.splitlines()[-1] == "True"

    assert not started("--help")
    assert not started("process", "--help")
    assert started("process", "/nonexistent/run")
