"""`--json`, one convention (issue 27 item 12): a flag that prints one JSON value on stdout, whatever the
command and however it ends; a file is written with `--json-out FILE`."""

import json

import pytest
from typer.testing import CliRunner

from imgpipe.cli import COMMANDS, app, command_group

runner = CliRunner()


def _commands():
    """(["camera", "shoot"], command) for every command and subcommand."""
    out = []
    for name, module in COMMANDS.items():
        cmd = command_group(module).get_command(None, name)
        subs = getattr(cmd, "commands", None)
        if subs:
            out += [([name, sub], c) for sub, c in subs.items()]
        else:
            out.append(([name], cmd))
    return out


def _with_json():
    return [(path, cmd) for path, cmd in _commands() if any("--json" in p.opts for p in cmd.params)]


def test_every_json_option_is_a_flag_and_a_file_is_json_out():
    found = _with_json()
    names = {" ".join(p) for p, _ in found}
    # The commands a user meets it on (more may follow, under the same rules).
    assert {"plan", "register", "process", "calibrate", "capture", "camera list", "camera shoot", "doctor"} <= names
    for path, cmd in found:
        (opt,) = [p for p in cmd.params if "--json" in p.opts]
        assert opt.is_flag and opt.opts == ["--json"], f"imgpipe {' '.join(path)}: --json must be a flag"
        assert "stdout" in (opt.help or ""), f"imgpipe {' '.join(path)}: --json's help must say it prints on stdout"
        files = [p for p in cmd.params if any(o.startswith("--json-") for o in p.opts)]
        assert all(p.opts == ["--json-out"] and not p.is_flag for p in files), path


@pytest.mark.parametrize("path", [p for p, _ in _with_json()], ids=lambda p: "-".join(p))
def test_a_usage_error_under_json_is_one_json_object(path, tmp_path):
    r = runner.invoke(app, [*path, "--json", "--no-such-option", "-w", str(tmp_path)])
    assert r.exit_code == 2
    doc = json.loads(r.stdout)
    assert doc == {"ok": False, "error": "No such option: --no-such-option", "exit_code": 2}
    assert "No such option" in r.stderr  # and the usual usage message for the person


def test_an_error_under_json_is_one_json_object_and_without_json_none(tmp_path):
    # A missing workspace file: a one-line error on stderr, and under --json the same line as JSON on stdout.
    r = runner.invoke(app, ["calibrate", "--part", "1", "--dry-run", "--json", "-w", str(tmp_path)])
    assert r.exit_code == 2
    doc = json.loads(r.stdout)
    assert doc["ok"] is False and doc["exit_code"] == 2
    assert doc["error"] == f"{tmp_path / 'cell.toml'}: cell definition not found; create it, or check --workspace / IMGPIPE_WORKSPACE"
    assert " ".join(r.stderr.split()) == f"error: {doc['error']}"
    r = runner.invoke(app, ["calibrate", "--part", "1", "--dry-run", "-w", str(tmp_path)])
    assert r.exit_code == 2 and r.stdout == ""
