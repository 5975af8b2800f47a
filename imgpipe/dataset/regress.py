"""Nightly regression on the committed fixture set.

The fixture folder (``fixtures/`` by default) holds a small workspace with a
capture run whose ground-truth transforms are known, and the golden outputs::

    fixtures/workspace/   calibration/, masks/, capture/part_<N>/<run>/, cell.toml
    fixtures/workspace/truth.json  {"size": [w, h], "part", "run",
                          "shots": {file: {"region", "H" (shot -> calibration px)}},
                          "tolerances": {...}}
    fixtures/golden/region_<kk>.png   committed outputs
    fixtures/golden/qa.json           committed status, reason and QA metrics per shot

(``truth.json`` may also sit directly in the fixture folder.) The pipeline
runs on a temporary copy of the workspace, so the fixtures are never changed
except by ``update_golden``. Each shot is checked for:

- transform: mean corner error, px, of the recovered shot -> calibration
  matrix against the ground truth (``corner_error_px``);
- output: PSNR (dB) and SSIM against the golden output (``min_psnr_db``,
  ``min_ssim``; scikit-image);
- QA: status and every recorded metric against ``qa.json`` (relative
  tolerance ``qa_rel_tol`` plus a small absolute floor per metric,
  ``qa_abs_tol``).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from imgpipe.config import ConfigError
from imgpipe.imageio import ImageError, atomic_write_bytes, read_image
from imgpipe.core.qa import METRICS
from imgpipe.dataset.process import process_run
from imgpipe.dataset.records import ShotRecord
from imgpipe.dataset.report import write_report
from imgpipe.synth import corner_error
from imgpipe.workspace import Workspace, output_name, part_folder

__all__ = [
    "DEFAULT_TOLERANCES",
    "Fixtures",
    "ShotResult",
    "RegressionResult",
    "locate",
    "run_pipeline",
    "compare",
    "update_golden",
    "regress",
    "write_junit",
    "CHECKS",
]

DEFAULT_TOLERANCES = {
    "corner_error_px": 1.0,
    "min_psnr_db": 40.0,
    "min_ssim": 0.98,
    "qa_rel_tol": 0.05,
}
# Absolute floors for QA metrics near zero, where a relative tolerance means nothing.
DEFAULT_QA_ABS = {
    "sharpness": 0.0,
    "sharpness_ratio": 0.01,
    "luma_p1": 1.0,
    "luma_p50": 1.0,
    "luma_p99": 1.0,
    "clipped_dark": 1e-3,
    "clipped_bright": 1e-3,
    "glare_fraction": 1e-3,
    "glare_blob_px": 5.0,
}
GOLDEN_QA = "qa.json"
_COPY_MARK = ".imgpipe-regress-copy"


@dataclass(frozen=True)
class Fixtures:
    root: Path
    workspace: Path
    truth_path: Path
    golden: Path
    truth: dict
    tolerances: dict
    qa_abs: dict

    @property
    def part(self) -> int:
        return int(self.truth["part"])

    @property
    def run(self) -> str:
        return str(self.truth["run"])

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.truth["size"]
        return int(w), int(h)


def locate(fixtures: Path | str) -> Fixtures:
    """Find ``truth.json`` in ``fixtures`` or ``fixtures/workspace`` and read it.

    Raises
    ------
    ConfigError : no truth.json, or one without size/part/run/shots.
    """
    root = Path(fixtures)
    for ws in (root, root / "workspace"):
        if (ws / "truth.json").is_file():
            break
    else:
        raise ConfigError(f"{root}: no truth.json here or in {root / 'workspace'}; pass the fixture folder (default: fixtures)")
    tp = ws / "truth.json"
    try:
        truth = json.loads(tp.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigError(f"{tp}: not readable JSON ({e})") from None
    for key in ("size", "part", "run", "shots"):
        if key not in truth:
            raise ConfigError(f"{tp}: key '{key}': missing; expected size, part, run, shots, tolerances")
    given = truth.get("tolerances") or {}
    tol = {**DEFAULT_TOLERANCES, **{k: float(v) for k, v in given.items() if k in DEFAULT_TOLERANCES}}
    qa_abs = {**DEFAULT_QA_ABS, **{k: float(v) for k, v in (given.get("qa_abs_tol") or {}).items()}}
    return Fixtures(root=root, workspace=ws, truth_path=tp, golden=root / "golden", truth=truth, tolerances=tol, qa_abs=qa_abs)


def run_pipeline(fx: Fixtures, out_root: Path, *, workers: Optional[int] = None, report: bool = False,
                 progress: Optional[Callable[[int, int, Optional[ShotRecord]], None]] = None) -> tuple[list[ShotRecord], Path]:
    """Process the fixture run on a copy of the fixture workspace.

    Parameters
    ----------
    fx : from :func:`locate`.
    out_root : a folder for the copy and the outputs (``out_root/dataset/part_<N>/<run>/``).
    workers : worker processes for :func:`imgpipe.dataset.batch.process_run`.
    report : also write the HTML run report next to the outputs.
    progress : passed to :func:`~imgpipe.dataset.batch.process_run`.

    Returns
    -------
    (shot records, run output folder)
    """
    ws = Path(out_root) / "workspace"
    src = fx.workspace.resolve()
    if ws.resolve() == src or src in ws.resolve().parents or ws.resolve() in src.parents:
        raise ConfigError(f"{out_root}: --out must not contain or overlap the fixtures ({fx.workspace}); choose another folder")
    if ws.exists():
        if not (ws / _COPY_MARK).is_file():
            raise ConfigError(f"{ws}: exists and is not an earlier regress copy; choose another --out folder")
        shutil.rmtree(ws)
    ws.mkdir(parents=True)
    (ws / _COPY_MARK).write_text(f"copy of {src} made by imgpipe regress; safe to delete\n")
    for name in ("calibration", "masks", "capture"):
        if (fx.workspace / name).is_dir():
            shutil.copytree(fx.workspace / name, ws / name)
    if (fx.workspace / "cell.toml").is_file():
        shutil.copy2(fx.workspace / "cell.toml", ws / "cell.toml")
    run_dir = Workspace(ws).capture_dir(fx.part) / fx.run
    res = process_run(run_dir, workspace=Workspace(ws), workers=workers, force=True, report=False, progress=progress)
    if report:
        write_report(res.out_dir, workspace=ws, part=fx.part)
    return res.records, res.out_dir


@dataclass
class ShotResult:
    """One fixture shot: what was measured and which checks failed."""

    file: str
    region: int
    status: str = ""
    golden_status: Optional[str] = None
    corner_error_px: float = math.nan
    psnr_db: float = math.nan
    ssim: float = math.nan
    #: metric -> (current, golden), for the metrics recorded in qa.json.
    qa: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: (check, message) per failed check: "transform", "output", "qa", "status" or "fixture"
    #: (the fixture shot is not the one the goldens were recorded from).
    failures: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.failures

    @property
    def qa_worst(self) -> float:
        """Largest relative QA change (|cur - gold| / |gold|), NaN when none recorded."""
        vals = [abs(c - g) / abs(g) for c, g in self.qa.values() if g and not math.isnan(c) and not math.isnan(g)]
        return max(vals) if vals else math.nan


@dataclass
class RegressionResult:
    fixtures: Fixtures
    shots: list[ShotResult]
    out_dir: Path
    seconds: float = 0.0
    #: What --update-golden changed (one line each); None when not updating.
    changes: Optional[list[str]] = None

    @property
    def passed(self) -> bool:
        return all(s.passed for s in self.shots)

    @property
    def failures(self) -> int:
        return sum(len(s.failures) for s in self.shots)


def _f(v) -> float:
    # a golden qa.json value (a number, or null for NaN)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _output_file(rec: ShotRecord, out_dir: Path) -> Optional[Path]:
    p = out_dir / rec.output if rec.output else None
    return p if p is not None and p.is_file() else None


def _golden_name(region: int) -> str:
    return output_name(region)


def _psnr_ssim(golden: np.ndarray, out: np.ndarray) -> tuple[float, float]:
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity  # heavy (about 0.5 s): only when comparing

    if np.array_equal(golden, out):
        return math.inf, 1.0
    psnr = float(peak_signal_noise_ratio(golden, out, data_range=255))
    ssim = float(structural_similarity(golden, out, channel_axis=2 if out.ndim == 3 else None, data_range=255))
    return psnr, ssim


def _load_golden_qa(fx: Fixtures) -> dict:
    p = fx.golden / GOLDEN_QA
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text(encoding="utf-8")).get("shots", {})
    except (OSError, ValueError, AttributeError) as e:
        raise ConfigError(f"{p}: not readable golden QA JSON ({e}); rewrite it with imgpipe regress --update-golden") from None


def compare(fx: Fixtures, rows: list[ShotRecord], out_dir: Path) -> list[ShotResult]:
    """Check every ground-truth shot of the fixtures against a processed run (see the module docstring)."""
    tol = fx.tolerances
    golden_qa = _load_golden_qa(fx)
    by_file = {r.file: r for r in rows}
    results = []
    for name, truth in sorted(fx.truth["shots"].items(), key=lambda kv: (int(kv[1]["region"]), kv[0])):
        k = int(truth["region"])
        s = ShotResult(file=name, region=k)
        results.append(s)
        row = by_file.get(name)
        if row is None:
            s.failures.append(("status", f"{name}: not in the run's manifest.csv"))
            continue
        s.status = row.status.value
        s.seconds = row.seconds or 0.0
        # transform against ground truth
        H = row.matrix
        if H is None:
            s.failures.append(("transform", f"no transform recovered (status {s.status}: {row.reason})"))
        else:
            s.corner_error_px = corner_error(H, np.asarray(truth["H"], np.float64), fx.size)
            if not s.corner_error_px <= tol["corner_error_px"]:
                s.failures.append(("transform", f"mean corner error {s.corner_error_px:.3f} px > {tol['corner_error_px']:g} px"))
        # status and QA against the recorded ones
        g = golden_qa.get(name)
        if g is None:
            s.failures.append(("qa", f"no recorded QA for {name} in {fx.golden / GOLDEN_QA}; run imgpipe regress --update-golden"))
        else:
            s.golden_status = g.get("status")
            if g.get("sha256") and row.sha256 and g["sha256"] != row.sha256:
                s.failures.append(("fixture", f"{name} differs from the shot the goldens were recorded from (sha256 "
                                   f"{row.sha256[:12]}, recorded {g['sha256'][:12]}); if the fixtures were "
                                   "regenerated on purpose, run imgpipe regress --update-golden"))
            if s.golden_status != s.status:
                s.failures.append(("status", f"status {s.status!r} (recorded {s.golden_status!r}); reason now: {row.reason or '-'}"))
            for m, gv in (g.get("metrics") or {}).items():
                cur, gold = row.number(m) if m in row.qa else math.nan, _f(gv)
                s.qa[m] = (cur, gold)
                if math.isnan(gold) and math.isnan(cur):
                    continue
                allowed = tol["qa_rel_tol"] * abs(gold) + fx.qa_abs.get(m, 0.0)
                if not abs(cur - gold) <= allowed:
                    s.failures.append(("qa", f"{m} {cur:.6g} vs recorded {gold:.6g} (allowed +-{allowed:.3g})"))
        # output against the golden output
        out = _output_file(row, out_dir)
        gpath = fx.golden / _golden_name(k)
        if out is None and not gpath.is_file():
            continue  # no output now, none recorded (a quarantined shot): the status check covers it
        if out is None:
            s.failures.append(("output", f"no output written, but golden {gpath.name} exists"))
            continue
        if not gpath.is_file():
            s.failures.append(("output", f"no golden output {gpath}; run imgpipe regress --update-golden"))
            continue
        try:
            a = read_image(gpath, allow_gray=True).image
            b = read_image(out, allow_gray=True).image
        except ImageError as e:
            s.failures.append(("output", str(e)))
            continue
        if a.shape != b.shape:
            s.failures.append(("output", f"output is {b.shape[1]}x{b.shape[0]} px, golden {a.shape[1]}x{a.shape[0]} px"))
            continue
        s.psnr_db, s.ssim = _psnr_ssim(a, b)
        if not s.psnr_db >= tol["min_psnr_db"]:
            s.failures.append(("output", f"PSNR {s.psnr_db:.2f} dB < {tol['min_psnr_db']:g} dB against golden {gpath.name}"))
        if not s.ssim >= tol["min_ssim"]:
            s.failures.append(("output", f"SSIM {s.ssim:.4f} < {tol['min_ssim']:g} against golden {gpath.name}"))
    return results


def update_golden(fx: Fixtures, rows: list[ShotRecord], out_dir: Path) -> list[str]:
    """Rewrite ``golden/`` from a processed run; returns one line per change (empty: nothing changed)."""
    old_qa = _load_golden_qa(fx)
    by_file = {r.file: r for r in rows}
    changes: list[str] = []
    new_qa: dict[str, dict] = {}
    keep: set[str] = set()
    fx.golden.mkdir(parents=True, exist_ok=True)
    for name, truth in sorted(fx.truth["shots"].items(), key=lambda kv: (int(kv[1]["region"]), kv[0])):
        k = int(truth["region"])
        row = by_file.get(name)
        if row is None:
            continue
        entry = {
            "region": k,
            "sha256": row.sha256,
            "status": row.status.value,
            "reason": row.reason,
            "metrics": {m: row.number(m) for m in METRICS if m in row.qa},
        }
        new_qa[name] = entry
        old = old_qa.get(name)
        if old is None:
            changes.append(f"{name}: QA recorded (status {entry['status']})")
        else:
            if old.get("status") != entry["status"]:
                changes.append(f"{name}: status {old.get('status')} -> {entry['status']}")
            for m, v in entry["metrics"].items():
                ov = _f((old.get("metrics") or {}).get(m))
                if not (math.isclose(ov, v, rel_tol=1e-9, abs_tol=1e-12) or (math.isnan(ov) and math.isnan(v))):
                    changes.append(f"{name}: {m} {ov:.6g} -> {v:.6g}")
        out = _output_file(row, out_dir)
        gpath = fx.golden / _golden_name(k)
        if out is None:
            continue
        keep.add(gpath.name)
        data = out.read_bytes()
        if not gpath.is_file():
            changes.append(f"{gpath.name}: new golden output")
        elif gpath.read_bytes() != data:
            try:
                psnr, ssim = _psnr_ssim(read_image(gpath, allow_gray=True).image, read_image(out, allow_gray=True).image)
                changes.append(f"{gpath.name}: output changed (PSNR {psnr:.2f} dB, SSIM {ssim:.4f} against the old golden)")
            except (ImageError, ValueError):
                changes.append(f"{gpath.name}: output changed (old golden unreadable or another size)")
        else:
            continue
        atomic_write_bytes(gpath, data)
    for p in sorted(fx.golden.glob("region_*.png")):
        if p.name not in keep:
            p.unlink()
            changes.append(f"{p.name}: removed (the shot has no output now)")
    for name in sorted(set(old_qa) - set(new_qa)):
        changes.append(f"{name}: QA record removed")
    doc = {"part": fx.part, "run": fx.run, "shots": new_qa}
    text = json.dumps(doc, indent=2, sort_keys=True, allow_nan=True) + "\n"
    qp = fx.golden / GOLDEN_QA
    if not qp.is_file() or qp.read_text(encoding="utf-8") != text:
        atomic_write_bytes(qp, text.encode("utf-8"))
    return changes


def regress(
    fixtures: Path | str,
    *,
    update: bool = False,
    out: Optional[Path | str] = None,
    workers: Optional[int] = None,
    report: bool = False,
    progress: Optional[Callable[[int, int, Optional[ShotRecord]], None]] = None,
) -> RegressionResult:
    """Run the pipeline on the fixtures and check it (see the module docstring).

    Parameters
    ----------
    fixtures : the fixture folder.
    update : rewrite the goldens from this run first (``--update-golden``);
        the ground-truth transform checks still apply.
    out : keep the copy and the outputs here (default: a temporary folder,
        deleted afterwards; ``RegressionResult.out_dir`` then no longer exists).
    workers : worker processes.
    report : write the HTML run report next to the outputs (useful with ``out``).
    progress : called as ``progress(done, total, record)`` while the fixture run is processed.
    """
    t0 = time.perf_counter()
    fx = locate(fixtures)
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="imgpipe-regress-")
        out = tmp.name
    try:
        rows, out_dir = run_pipeline(fx, Path(out), workers=workers, report=report, progress=progress)
        changes = update_golden(fx, rows, out_dir) if update else None
        shots = compare(fx, rows, out_dir)
    finally:
        if tmp is not None:
            tmp.cleanup()
    return RegressionResult(fixtures=fx, shots=shots, out_dir=out_dir, seconds=time.perf_counter() - t0, changes=changes)


def _clean(v: float):
    """JSON-safe number: NaN -> None, inf -> "inf"."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


#: The checks of one fixture shot, in report order: each is one JUnit testcase.
CHECKS = ("fixture", "transform", "status", "qa", "output")


def write_junit(result: RegressionResult, path: Path | str) -> Path:
    """JUnit XML: one testcase per check of each fixture shot (see :data:`CHECKS`), with at
    most one ``<failure>`` each, as the Ant JUnit schema allows.

    A check that failed more than once (several QA metrics) has one failure
    whose message is the first and whose text lists them all.
    """
    fx = result.fixtures
    cls = f"regress.{part_folder(fx.part)}.{fx.run}"
    suites = ET.Element("testsuites", name="imgpipe regress")
    n_failed = sum(1 for s in result.shots for c in CHECKS if any(fc == c for fc, _ in s.failures))
    suite = ET.SubElement(
        suites,
        "testsuite",
        name=f"imgpipe.dataset.regress.{part_folder(fx.part)}.{fx.run}",
        tests=str(len(result.shots) * len(CHECKS)),
        failures=str(n_failed),
        errors="0",
        skipped="0",
        time=f"{result.seconds:.3f}",
    )
    props = ET.SubElement(suite, "properties")
    for k, v in sorted(fx.tolerances.items()):
        ET.SubElement(props, "property", name=f"tolerance.{k}", value=f"{v:g}")
    ET.SubElement(props, "property", name="fixtures", value=str(fx.root))
    for s in result.shots:
        measured = json.dumps(
            {
                "region": s.region,
                "status": s.status,
                "golden_status": s.golden_status,
                "corner_error_px": _clean(s.corner_error_px),
                "psnr_db": _clean(s.psnr_db),
                "ssim": _clean(s.ssim),
                "qa": {m: [_clean(c), _clean(g)] for m, (c, g) in s.qa.items()},
            }
        )
        for i, check in enumerate(CHECKS):
            # the shot's time is on its first testcase, so the suite's times add up
            tc = ET.SubElement(suite, "testcase", classname=f"{cls}.{s.file}", name=check,
                               time=f"{s.seconds if i == 0 else 0.0:.3f}")
            msgs = [m for c, m in s.failures if c == check]
            if msgs:
                more = f" (and {len(msgs) - 1} more)" if len(msgs) > 1 else ""
                f = ET.SubElement(tc, "failure", type=check, message=msgs[0] + more)
                f.text = "\n".join(msgs)
            out = ET.SubElement(tc, "system-out")
            out.text = measured
    ET.indent(suites)
    path = Path(path)
    atomic_write_bytes(path, ET.tostring(suites, encoding="utf-8", xml_declaration=True))
    return path
