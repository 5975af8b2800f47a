"""The documentation site: it builds strictly, its generated reference covers the code, and the
commands its pages show are real (the tutorials' are run, at reduced size).

Skips, in one line, when the docs packages (the dev extra's mkdocs-material and mkdocstrings) are
not installed.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

_MISSING = [m for m in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python") if importlib.util.find_spec(m.split(".")[0]) is None
            or (m == "mkdocstrings_handlers.python" and importlib.util.find_spec("mkdocstrings_handlers") is None)]
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=f"docs extra missing ({', '.join(_MISSING)}): pip install -e '.[dev]'")

sys.path.insert(0, str(ROOT / "scripts"))
import docs_gen  # noqa: E402

#: The tutorials' shots: a tenth of the real sensor's side.
SMALL = (624, 416)


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), "NO_MKDOCS_2_WARNING": "1",
            "COLUMNS": "160"}


# --------------------------------------------------------------------------- the build


def test_the_site_builds_strictly_offline(tmp_path):
    """`mkdocs build --strict`: no broken link or anchor, no missing reference, no griffe warning (generated pages
    included); everything comes from installed packages (nothing is fetched at build time)."""
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")], cwd=ROOT,
                       env={**_env(), "no_proxy": "*", "HTTP_PROXY": "http://127.0.0.1:9", "HTTPS_PROXY": "http://127.0.0.1:9"},
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    site = tmp_path / "site"
    for page in ("index.html", "reference/cli/index.html", "reference/config/index.html", "reference/formats/index.html",
                 "reference/api/index.html", "troubleshooting/errors/index.html", "tutorials/part-from-cad/index.html"):
        assert (site / page).is_file(), page
    api = (site / "reference/api/index.html").read_text()
    assert "imgpipe.core.register" in api and "read_dataset_manifest" in api


# --------------------------------------------------------------------------- the generated reference


def test_every_config_key_has_a_description_type_and_default():
    keys = docs_gen.config_keys()
    assert len(keys) > 100
    undocumented = [f"{k.file} {k.table} {k.name} ({k.owner})" for k in keys if not k.description.strip()]
    assert not undocumented, "config keys without a description (add a #: comment or Field(description=...)): " + ", ".join(undocumented)
    assert all(k.type and (k.default or k.type.startswith(("table", "array of tables"))) for k in keys)


def test_every_schema_field_is_in_the_config_reference():
    from imgpipe.config import schema

    page = docs_gen.config_reference()
    owners = {k.owner for k in docs_gen.config_keys()}
    for cls in (schema.Cell, schema.SimCameraOptions, schema.Gphoto2Options, schema.SimRobotOptions, schema.URRtdeOptions,
                schema.MotionOptions, schema.DaemonOptions, schema.PartPose, schema.Part, schema.CameraSettings,
                schema.Processing, schema.PlannedFor, schema.Region, schema.Limits, schema.QAThresholds):
        fields = cls.model_fields if hasattr(cls, "model_fields") else cls.__dataclass_fields__
        for name in fields:
            if name in schema.INTERNAL_FIELDS or (cls is schema.Cell and name == "source"):
                continue
            assert f"{cls.__name__}.{name}" in owners, f"{cls.__name__}.{name}"
            assert f"| `{name if name != 'regions' else 'region'}` |" in page, name
    assert "≥ 64, ≤ 12480" in page and "`6240`" in page  # [sim_camera] width: the Field's range and default


def test_a_key_added_without_a_description_is_caught():
    from pydantic import BaseModel, Field

    class Extra(BaseModel):
        #: Documented.
        a: int = 1
        b: float = Field(2.0, ge=0)

    keys = {k.name: k for k in docs_gen._keys_of(Extra, "cell.toml", "[extra]")}
    assert keys["a"].description == "Documented." and keys["b"].description == ""
    assert keys["b"].range == "≥ 0" and keys["b"].default == "2"


def test_the_cli_reference_lists_every_command_and_option():
    from imgpipe.cli import COMMANDS

    page = docs_gen.cli_reference()
    paths = docs_gen.command_paths()
    for name in COMMANDS:
        assert f"imgpipe {name}" in paths and f"{{#imgpipe-{name}}}" in page
    for sub in ("imgpipe camera list", "imgpipe waypoints record", "imgpipe masks preview", "imgpipe part new", "imgpipe cache prune"):
        assert sub in paths and f"`{sub}`" in page
    assert "--scheduler" in page and "--reshoot" in page and "--part" in page


def test_every_manifest_column_and_journal_event_is_described():
    from imgpipe.capture import journal
    from imgpipe.dataset.records import COLUMNS

    assert set(COLUMNS) <= set(docs_gen.MANIFEST_COLUMNS), set(COLUMNS) - set(docs_gen.MANIFEST_COLUMNS)
    page = docs_gen.formats_reference()
    for c in COLUMNS:
        assert f"| `{c}` |" in page
    for ev in journal.EVENTS:
        assert f"### `{ev}`" in page
    assert "T_camera_part" in page and "centre_px" in page


def test_every_error_raised_in_the_code_is_listed():
    """Counted independently of the AST walk: each `raise TYPE(` and each `fail(f"` / `fail("` in imgpipe/."""
    msgs = docs_gen.error_messages()
    src = {p: p.read_text() for p in (ROOT / "imgpipe").rglob("*.py")}
    for t in docs_gen.ERROR_TYPES:
        n = sum(len(re.findall(rf"^\s*raise (?:\w+\.)?{t}\(", s, re.M)) for s in src.values())
        assert sum(m.kind == t for m in msgs) == n, t
    n_fail = sum(len(re.findall(r"\bfail\(\s*f?[\"']", s)) for s in src.values())
    assert sum(m.kind == "fail" for m in msgs) >= n_fail
    page = docs_gen.errors_reference()
    assert "no end-of-image marker" in page or "truncated JPEG" in page
    assert "needs the" in page  # the missing-extra message


# --------------------------------------------------------------------------- pages against the code


def _code_blocks(md: str) -> list[tuple[str, str, str]]:
    """(language, attributes, body) of each fenced block of a page."""
    return [(m.group(1), m.group(2), m.group(3)) for m in re.finditer(r"^```(\w*)([^\n]*)\n(.*?)^```", md, re.S | re.M)]


def _command_lines(md: str) -> list[str]:
    out = []
    for lang, _, body in _code_blocks(md):
        if lang in ("bash", "console", "sh", "text", ""):
            for line in body.splitlines():
                line = line.strip()
                m = re.search(r"(?:^|&& |\.venv/bin/)(imgpipe (?:[a-z][\w-]*)(?: [^#]*)?)", line)
                if m and not line.startswith("#"):
                    out.append(m.group(1).strip())
    return out


def test_every_command_a_page_shows_exists_with_its_options():
    """Each `imgpipe ...` line in a code block of any page names a real command and only options it has."""
    tree = {tuple(p): c for p, c, _ in docs_gen._walk_commands()}
    bad = []
    for page in sorted(DOCS.rglob("*.md")):
        for line in _command_lines(page.read_text()):
            words = line.split()[1:]
            path: tuple[str, ...] = ()
            while words and (*path, words[0]) in tree:
                path = (*path, words.pop(0))
            cmd = tree[path]
            known = {"--help"}
            for p in cmd.params:
                known |= set(getattr(p, "opts", ())) | set(getattr(p, "secondary_opts", ()))
            if not path:
                known |= {"--install-completion", "--show-completion"}
                if words and not words[0].startswith("-"):
                    bad.append(f"{page.relative_to(ROOT)}: {line}: no such command")
                    continue
            for tok in re.findall(r"(?<![\w-])(--?[a-zA-Z][\w-]*)", " ".join(words)):
                if tok not in known:
                    bad.append(f"{page.relative_to(ROOT)}: {line}: {tok} is not an option of imgpipe {' '.join(path)}")
    assert not bad, "\n".join(bad)


def test_every_benchmark_result_names_a_benchmark_and_has_a_date_and_machine():
    rows = docs_gen.benchmark_results()
    assert docs_gen.BENCH_MARKER in (DOCS / "benchmarks.md").read_text()
    for r in rows:
        file, test = r["test"].split("::")
        assert re.search(rf"^def {re.escape(test.split('[')[0])}\(", (ROOT / "benchmarks" / file).read_text(), re.M), r["test"]
        assert re.fullmatch(r"\d{4}-\d\d-\d\d", r["date"]) and r["machine"] and r["measured"] and r["target"]


def test_the_pictures_are_there_and_small():
    images = sorted((DOCS / "images").glob("*.png"))
    assert {p.name for p in images} >= {"twin_shot.png", "report.png", "plan_3d.png"}
    for p in images:
        assert p.stat().st_size < 300_000, p
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_short_readme():
    short = (ROOT / "README.md").read_text()
    lines = short.splitlines()
    assert len(lines) <= 160
    first = re.search(r"^```\w*\n(.*?)^```", short, re.S | re.M).group(1)
    # The two set-up commands come first: .ci/run runs the second one.
    assert first.splitlines()[0].startswith("bash scripts/setup.sh && .venv/bin/imgpipe demo")
    assert first.splitlines()[1].startswith("bash scripts/setup.sh --test && .venv/bin/pytest")
    assert "bash scripts/setup.sh --test && .venv/bin/pytest" in (ROOT / ".ci" / "run").read_text()
    assert short.index("```") < short.index("| command"), "set-up comes first"
    pics = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", short)
    assert pics and all((ROOT / p).is_file() and p.startswith("docs/images/") for p in pics)  # made by scripts/docs_images.py
    # it is read as the repository's README.md: every link resolves from the root
    links = re.findall(r"(?<!!)\[[^\]]*\]\(([^)#]+)(?:#[^)]*)?\)", short)
    assert links and [x for x in links if not (ROOT / x).exists()] == []
    from imgpipe.cli import COMMANDS

    table = short[short.index("| command"):]
    assert [c for c in COMMANDS if f"`imgpipe {c}" not in table] == [], "every command in the table"


# --------------------------------------------------------------------------- the tutorials, run


def _run_tutorial(page: str, cwd: Path) -> list[tuple[str, int, str]]:
    """Run a tutorial's `bash` blocks line by line in ``cwd`` (a `cd` moves it; `toml` blocks with a title are written
    there first, at the reduced image size). Returns (command, exit code, output) for each line."""
    return _run_blocks(DOCS / "tutorials" / page, cwd, lambda lang, attrs: lang == "bash")


def _run_blocks(path: Path, cwd: Path, wanted) -> list[tuple[str, int, str]]:
    md = path.read_text()
    page = path.name
    done = []
    here = cwd
    for lang, attrs, body in _code_blocks(md):
        if lang == "toml":
            m = re.search(r'title="([^"]+)"', attrs)
            if m:
                text = re.sub(r"^width = \d+", f"width = {SMALL[0]}", body, flags=re.M)
                text = re.sub(r"^height = \d+", f"height = {SMALL[1]}", text, flags=re.M)
                (cwd / m.group(1)).parent.mkdir(parents=True, exist_ok=True)
                (cwd / m.group(1)).write_text(text)
            continue
        if not wanted(lang, attrs):
            continue
        for line in body.splitlines():
            line = line.split(" #")[0].strip() if not line.strip().startswith("python -c") else line.strip()
            if not line or line.startswith("#"):
                continue
            if line.startswith("cd "):
                here = (here / line[3:].strip()).resolve()
                continue
            cmd = line
            if cmd.startswith("imgpipe "):
                cmd = f"{shlex.quote(sys.executable)} -m imgpipe " + cmd[len("imgpipe "):]
            elif cmd.startswith("python "):
                cmd = f"{shlex.quote(sys.executable)} " + cmd[len("python "):]
            r = subprocess.run(cmd, shell=True, cwd=here, env=_env(), capture_output=True, text=True, timeout=900)
            done.append((line, r.returncode, r.stdout + r.stderr))
            allowed = (0, 1) if line.startswith("imgpipe ") else (0,)  # 1: the work found a problem (a quarantined shot)
            assert r.returncode in allowed, f"{page}: `{line}` exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    assert done, f"{page}: no bash commands"
    return done


@pytest.mark.slow
def test_tutorial_the_demo_cell(tmp_path):
    pytest.importorskip("moderngl")
    from imgpipe import demo

    demo.write_workspace(tmp_path / "demo-ws", scene="mesh", size=SMALL, regions=[1, 2, 3])
    done = _run_tutorial("demo-cell.md", tmp_path)
    assert [c for c, _, _ in done][0] == "imgpipe demo --workspace demo-ws --yes"
    ws = tmp_path / "demo-ws"
    runs = [p for p in (ws / "dataset" / "part_1").iterdir() if p.is_dir()]
    assert runs and all((r / "manifest.csv").is_file() and (r / "report.html").is_file() for r in runs)
    assert (ws / "export" / "index.csv").is_file()


@pytest.mark.slow
def test_tutorial_your_part_from_cad_in_both_mounts(tmp_path):
    pytest.importorskip("trimesh")
    pytest.importorskip("moderngl")
    from imgpipe.config import load_part

    _run_tutorial("part-from-cad.md", tmp_path)
    for cell, mount in (("gripper-cell", "part_in_gripper"), ("arm-cell", "camera_on_arm")):
        part = load_part(tmp_path / cell / "calibration" / "part_5" / "part.toml")
        assert part.planned_for is not None and part.planned_for.mount == mount
        assert part.regions and all(r.waypoint is not None and r.mask is not None for r in part.regions)
        runs = [p for p in (tmp_path / cell / "dataset" / "part_5").iterdir() if p.is_dir()]
        assert runs and (runs[0] / "manifest.csv").is_file()


@pytest.mark.slow
def test_tutorial_your_part_taught_by_hand(tmp_path):
    pytest.importorskip("moderngl")
    from imgpipe import demo
    from imgpipe.config import load_part

    demo.write_workspace(tmp_path, scene="mesh", size=SMALL, regions=[1, 2])
    _run_tutorial("part-by-hand.md", tmp_path)
    assert load_part(tmp_path / "calibration" / "part_7" / "part.toml", draft=True).name == "my bracket"
    assert (tmp_path / "calibration" / "part_1" / "region_01.jpg").is_file()


#: How-to pages and their "try it" blocks, in the order they run on one demo workspace (demo.md makes the run).
HOW_TO = ("demo.md", "process.md", "register.md", "capture.md", "plan.md", "camera.md", "waypoints.md", "quality.md",
          "part-and-cache.md", "doctor.md")


def test_every_how_to_try_block_is_run():
    runs = {p.name for p in (DOCS / "how-to").glob("*.md") if 'title="try it' in p.read_text()}
    assert runs == set(HOW_TO)


@pytest.mark.slow
def test_how_to_pages_try_it_on_the_demo_workspace(tmp_path):
    pytest.importorskip("moderngl")
    pytest.importorskip("trimesh")
    from imgpipe import demo

    demo.write_workspace(tmp_path, scene="mesh", size=SMALL, regions=[1, 2, 3])
    for page in HOW_TO:
        _run_blocks(DOCS / "how-to" / page, tmp_path, lambda lang, attrs: lang == "bash" and 'title="try it' in attrs)
    assert (tmp_path / "plan.json").is_file() and (tmp_path / "plan.png").is_file()
    assert (tmp_path / "export-mvtec" / "index.csv").is_file() and (tmp_path / "calibration" / "part_4" / "part.toml").is_file()
