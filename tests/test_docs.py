"""The documentation site: it builds strictly, its generated reference covers the code, and the
commands its pages show are real (the tutorials' are run, at reduced size).

Skips, in one line, when the docs packages (the dev extra's mkdocs-material and mkdocstrings) are
not installed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomlkit

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

_MISSING = [m for m in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python") if importlib.util.find_spec(m.split(".")[0]) is None
            or (m == "mkdocstrings_handlers.python" and importlib.util.find_spec("mkdocstrings_handlers") is None)]
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=f"docs extra missing ({', '.join(_MISSING)}): pip install -e '.[dev]'")

sys.path.insert(0, str(ROOT / "scripts"))
import docs_gen  # noqa: E402

#: The tutorials' shots: a tenth of the real sensor's side.
SMALL = (624, 416)


def _env(pythonpath: tuple[str, ...] = ()) -> dict:
    path = os.pathsep.join([*pythonpath, str(ROOT), os.environ.get("PYTHONPATH", "")])
    # the interpreter's bin first: a page's `dask scheduler` is the one installed beside imgpipe
    return {**os.environ, "PYTHONPATH": path, "NO_MKDOCS_2_WARNING": "1", "COLUMNS": "160",
            "PATH": str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")}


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
    # inspect.csv and rehearsal.json, from their codecs (each section up to the next)
    from imgpipe.dataset.scores import INSPECT_COLUMNS

    sections = dict(re.findall(r"^## (\S+)\n\n(.*?)(?=^## |\Z)", page, re.M | re.S))
    assert "Coming" not in sections["inspect.csv"] and all(f"`{c}`" in sections["inspect.csv"] for c in INSPECT_COLUMNS)
    assert all(f"`{k}`" in sections["rehearsal.json"] for k in ("inputs_sha256", "regions", "status", "true_p95_px"))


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


def _run_tutorial(page: str, cwd: Path, **kw) -> list[tuple[str, int, str]]:
    """Run a tutorial's `bash` blocks line by line in ``cwd`` (a `cd` moves it; `toml` blocks with a title are written
    there first, at the reduced image size). Returns (command, exit code, output) for each line."""
    return _run_blocks(DOCS / "tutorials" / page, cwd, lambda lang, attrs: lang == "bash", **kw)


def _write_toml_block(title: str, body: str, cwd: Path) -> None:
    """A `toml` block titled ``FILE`` is that whole file; one titled ``FILE: [table]`` is the keys a reader changes
    in it (merged into the file as it is, comments kept)."""
    body = re.sub(r"^width = \d+", f"width = {SMALL[0]}", body, flags=re.M)
    body = re.sub(r"^height = \d+", f"height = {SMALL[1]}", body, flags=re.M)
    name, _, part = title.partition(": ")
    path = cwd / name
    if not part:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(body)
        return
    doc = tomlkit.parse(path.read_text())
    for key, value in tomlkit.parse(body).items():
        if isinstance(value, dict) and key in doc:
            doc[key].update(value)
        else:
            doc[key] = value
    path.write_text(tomlkit.dumps(doc))


def _wait_for_port(port: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, f"background command exited {proc.returncode}"
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            time.sleep(0.2)
    raise AssertionError(f"nothing listens on port {port} after {timeout_s} s")


def _run_blocks(path: Path, cwd: Path, wanted, *, subst: dict[str, str] | None = None,
                pythonpath: tuple[str, ...] = ()) -> list[tuple[str, int, str]]:
    """Run the wanted blocks of a page. ``subst`` rewrites each command (a free port for the page's); a line ending in
    ``&`` runs in the background until the page is done (and, when it names ``--port N``, is waited for)."""
    md = path.read_text()
    page = path.name
    done = []
    here = cwd
    background: list[subprocess.Popen] = []
    try:
        for lang, attrs, body in _code_blocks(md):
            if lang == "toml":
                m = re.search(r'title="([^"]+)"', attrs)
                if m:
                    _write_toml_block(m.group(1), body, cwd)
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
                for a, b in (subst or {}).items():
                    cmd = cmd.replace(a, b)
                if cmd.startswith("imgpipe "):
                    cmd = f"{shlex.quote(sys.executable)} -m imgpipe " + cmd[len("imgpipe "):]
                elif cmd.startswith("python "):
                    cmd = f"{shlex.quote(sys.executable)} " + cmd[len("python "):]
                if cmd.endswith("&"):
                    log = open(cwd / f"background-{len(background)}.log", "w")
                    proc = subprocess.Popen(cmd[:-1], shell=True, cwd=here, env=_env(pythonpath), stdout=log,
                                            stderr=subprocess.STDOUT, start_new_session=True)
                    background.append(proc)
                    port = re.search(r"--port (\d+)", cmd)
                    if port:
                        _wait_for_port(int(port.group(1)), proc)
                    done.append((line, 0, ""))
                    continue
                r = subprocess.run(cmd, shell=True, cwd=here, env=_env(pythonpath), capture_output=True, text=True,
                                   stdin=subprocess.DEVNULL, timeout=900)
                done.append((line, r.returncode, r.stdout + r.stderr))
                allowed = (0, 1) if line.startswith("imgpipe ") else (0,)  # 1: the work found a problem (a quarantined shot)
                assert r.returncode in allowed, f"{page}: `{line}` exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    finally:
        for proc in background:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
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



def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_tutorial_processing_on_a_cluster(tmp_path):
    """The loopback cluster of the page: a scheduler and two worker processes started as shown, and the demo's run
    processed through them gives the local run's manifest rows (but `seconds`) and the same output bytes."""
    pytest.importorskip("moderngl")
    pytest.importorskip("distributed")
    from imgpipe import demo
    from imgpipe.dataset.records import read_dataset_manifest

    demo.write_workspace(tmp_path / "demo-ws", scene="mesh", size=SMALL, regions=[1, 3])
    done = _run_tutorial("cluster.md", tmp_path, subst={"8786": str(_free_port())})
    assert any("--scheduler tcp://127.0.0.1:" in c for c, _, _ in done)
    ws = tmp_path / "demo-ws"
    (run,) = [p.name for p in (ws / "dataset" / "part_1").iterdir() if p.is_dir()]
    local = read_dataset_manifest(ws / "dataset" / "part_1" / run / "manifest.csv")
    remote = read_dataset_manifest(ws / "dataset-cluster" / "part_1" / run / "manifest.csv")

    def rows(records, root):
        out = []
        for r in records:
            d = {k: v for k, v in vars(r).items() if k != "seconds"}
            out.append({k: str(v).replace(str(root), "ROOT") for k, v in d.items()})
        return sorted(out, key=lambda d: d["file"] if "file" in d else str(d))

    assert len(local) == 2 and rows(local, ws / "dataset") == rows(remote, ws / "dataset-cluster")
    for png in (ws / "dataset" / "part_1" / run).glob("region_*.png"):
        assert (ws / "dataset-cluster" / "part_1" / run / png.name).read_bytes() == png.read_bytes()


@pytest.mark.slow
def test_tutorial_the_defect_check(tmp_path):
    """Five good parts (defects = 0 merged into cell.toml as the page shows), a model per region, then a part with
    defects scored and evaluated against the twin's truth; the export ends it."""
    pytest.importorskip("moderngl")
    from imgpipe import demo
    from imgpipe.config import load_cell
    from imgpipe.inspect.run import read_inspect_csv
    from imgpipe.workspace import anomaly_name, model_name

    demo.write_workspace(tmp_path, scene="mesh", size=SMALL, regions=[1, 3])
    done = _run_tutorial("defect-check.md", tmp_path)
    assert load_cell(tmp_path / "cell.toml").sim_camera.defects == 8  # the second block merged, the rest kept
    assert load_cell(tmp_path / "cell.toml").sim_camera.width == SMALL[0]
    ran = [c for c, _, _ in done]
    assert ran.index("imgpipe inspect train --part 1 good01 good02 good03 good04 good05") < ran.index(
        "imgpipe inspect score --part 1 check01")
    check = tmp_path / "dataset" / "part_1" / "check01"
    rows = read_inspect_csv(check / "inspect.csv")
    assert rows and all((check / anomaly_name(r["region"])).is_file() for r in rows)
    assert all((tmp_path / "models" / "part_1" / model_name(r["region"])).is_file() for r in rows)
    assert {r["verdict"] for r in rows} <= {"good", "defect"}
    truth = [json.loads(p.read_text()) for p in (tmp_path / "capture" / "part_1" / "check01").glob("*.truth.json")]
    assert truth and sum(len(t.get("defects", [])) for t in truth) > 0  # the checked part does carry defects
    evaluate = next(o for c, _, o in done if c.startswith("imgpipe inspect evaluate"))
    assert "pixel_auroc" in evaluate and "aupro_30" in evaluate
    visible = [int(n) for n in re.findall(r"\b\d+/(\d+)", evaluate.split("found by kind:")[1].splitlines()[0])]
    assert sum(visible) > 0  # the twin's defects in view were counted
    assert read_inspect_csv(tmp_path / "dataset" / "part_1" / "check02" / "inspect.csv")  # scored live
    assert (tmp_path / "export-mvtec" / "index.csv").is_file()


#: Every process a page's command starts gets the cell's libraries as the stand-ins (python-gphoto2's and ur_rtde's
#: API over a simulated Canon EOS 6D Mark II and UR5e): the real backends' code runs, only the device is simulated.
STANDIN_SITECUSTOMIZE = """
import functools, sys, types
import gphoto2_standin, ur_rtde_standin

sys.modules["gphoto2"] = gphoto2_standin.make_module(gphoto2_standin.Body())
sys.modules["gphoto2"].body.widget("focusmode")._value = "Manual"  # the lens's switch on MF, as the page asks
_ctl = ur_rtde_standin.FakeController()
for _name, _cls in (("rtde_control", "RTDEControlInterface"), ("rtde_receive", "RTDEReceiveInterface"),
                    ("dashboard_client", "DashboardClient")):
    _mod = types.ModuleType(_name)
    setattr(_mod, _cls, functools.partial(getattr(ur_rtde_standin, _cls), _ctl))
    sys.modules[_name] = _mod
"""


@pytest.mark.slow
def test_tutorial_the_real_cell_against_the_libraries_stand_ins(tmp_path):
    """The page's commands on the demo workspace switched to the real backends: doctor finds both devices fit, the test
    shot's EXIF is the part's exposure, the dry run moves nothing, and calibrate without a terminal to confirm on
    moves nothing and says so (exit 1)."""
    pytest.importorskip("gphoto2")
    from imgpipe import demo
    from imgpipe.config import load_cell

    demo.write_workspace(tmp_path, scene="mesh", size=SMALL, regions=[1, 3])
    libs = tmp_path.parent / f"{tmp_path.name}-libs"
    libs.mkdir()
    (libs / "sitecustomize.py").write_text(STANDIN_SITECUSTOMIZE)
    done = dict((c, (rc, out)) for c, rc, out in _run_tutorial("real-cell.md", tmp_path,
                                                                pythonpath=(str(libs), str(ROOT / "tests"))))
    cell = load_cell(tmp_path / "cell.toml")
    assert (cell.camera, cell.robot, cell.ur_rtde.host) == ("gphoto2", "ur_rtde", "192.168.1.10")
    rc, out = done["imgpipe doctor"]
    assert rc == 0 and re.search(r"OK +camera lens", out) and re.search(r"OK +robot remote", out), out
    assert "FAIL" not in out
    rc, out = done["imgpipe camera shoot test.jpg"]
    assert rc == 0 and "REAL CAMERA" in out and "f/22  1/100 s  ISO 5000" in out
    assert (tmp_path / "test.jpg").stat().st_size > 0
    rc, out = done["imgpipe capture --part 1 --dry-run"]
    assert rc == 0 and "nothing moved" in out and not any((tmp_path / "capture").glob("part_1/*/region_*.jpg"))
    rc, out = done["imgpipe calibrate --part 1"]
    assert rc == 1 and "2 moves of a REAL robot" in out and "nothing moved" in out
    assert not list((tmp_path / "calibration" / "part_1").rglob("*.jpg"))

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
