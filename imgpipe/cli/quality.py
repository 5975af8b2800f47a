"""CLI commands: regress, report, export."""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from imgpipe.cli._common import EXIT_OK, EXIT_PROBLEM, PART_RANGE, WorkspaceOpt, bad_input_exits, console, print_json, workspace
from imgpipe.dataset.export import ClassBy, ExportFormat
from imgpipe.workspace import part_folder


def _bar(what: str) -> Progress:
    return Progress(TextColumn(f"[bold]{what}[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("{task.description}"), console=console, transient=False)


def _fmt(v: float, spec: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return format(v, spec)


def regress_cmd(
    fixtures: Path = typer.Argument(Path("fixtures"), help="Fixture folder: truth.json (here or in workspace/) and golden/."),
    junit: Optional[Path] = typer.Option(None, "--junit", help="Also write JUnit XML here (one testcase per check of each shot)."),
    update_golden: bool = typer.Option(False, "--update-golden", help="Rewrite golden/ from this run and show what changed."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Keep the run (workspace copy, outputs, report.html) here."),
    workers: Optional[int] = typer.Option(None, "--workers", "-j", min=1, help="Worker processes. Default: all cores."),
    as_json: bool = typer.Option(False, "--json", help="Print the results as one JSON object on stdout."),
) -> None:
    """Run the pipeline on the committed fixtures and compare with ground truth and goldens.

    Checks each shot's recovered transform against its ground truth (mean
    corner error, px), its output against the golden output (PSNR, SSIM) and
    its QA metrics and status against the recorded ones, with the tolerances
    in truth.json. Exit 0 when all pass, 1 on any regression, 2 on bad input.
    """
    from imgpipe.dataset import regress as regression

    with _bar("regress") as bar, bad_input_exits():
        task = bar.add_task("copying the fixtures", total=None)

        def progress(done: int, total: int, rec) -> None:
            desc = escape(f"{rec.file}: {rec.status}") if rec is not None else "processing"
            bar.update(task, completed=done, total=total, description=desc)

        res = regression.regress(fixtures, update=update_golden, out=out, workers=workers, report=out is not None, progress=progress)
    tol = res.fixtures.tolerances
    table = Table(
        title=f"regression: part {res.fixtures.part}, run {res.fixtures.run} ({res.fixtures.root})",
        caption=(
            f"tolerances: corner error <= {tol['corner_error_px']:g} px, PSNR >= {tol['min_psnr_db']:g} dB, "
            f"SSIM >= {tol['min_ssim']:g}, QA within {tol['qa_rel_tol']:.0%}"
        ),
    )
    for col in ("shot", "status", "corner px", "PSNR dB", "SSIM", "QA max \u0394", "result"):
        table.add_column(col, no_wrap=True)
    for s in res.shots:
        status = s.status if s.golden_status in (None, s.status) else f"{s.golden_status} -> {s.status}"
        checks = sorted({c for c, _ in s.failures})
        verdict = "[green]pass[/]" if s.passed else f"[red]FAIL[/] {','.join(checks)}"
        table.add_row(
            s.file, status, _fmt(s.corner_error_px, ".3f"), _fmt(s.psnr_db, ".2f"), _fmt(s.ssim, ".4f"),
            _fmt(s.qa_worst, ".1%"), verdict,
        )
    console.print(table)
    for s in res.shots:
        for check, msg in s.failures:
            console.print(f"  [red]{s.file}[/] {check}: {msg}", soft_wrap=True)
    if res.changes is not None:
        if res.changes:
            console.print(f"[bold]updated goldens in {res.fixtures.golden}[/] ({len(res.changes)} change(s)):")
            for c in res.changes:
                console.print(f"  {c}")
        else:
            console.print(f"goldens in {res.fixtures.golden}: unchanged")
    if junit is not None:
        regression.write_junit(res, junit)
        console.print(f"JUnit XML: {junit}")
    if out is not None:
        console.print(f"run kept in {res.out_dir}")
    failed = sum(1 for s in res.shots if not s.passed)
    console.print(
        ("[green]no regression[/]" if res.passed else f"[red]{failed} of {len(res.shots)} shot(s) regressed[/]")
        + f" in {res.seconds:.1f} s"
    )
    if as_json:
        print_json(
            {
                "passed": res.passed,
                "shots": [
                    {"file": s.file, "region": s.region, "status": s.status, "passed": s.passed,
                     "failures": [{"check": c, "message": m} for c, m in s.failures]}
                    for s in res.shots
                ],
                "changes": res.changes,
            }
        )
    raise typer.Exit(EXIT_OK if res.passed else EXIT_PROBLEM)


def report_cmd(
    run_out_dir: Path = typer.Argument(..., help="A processed run: dataset/part_<N>/<run>/ (manifest.csv and outputs)."),
    part: Optional[int] = typer.Option(None, "--part", **PART_RANGE, help="Part number, when the folder is not under part_<N>/."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Write RUN_OUT_DIR/report.html: contact sheet, per-shot registration, drift and QA plots.

    One self-contained file (images embedded, no network) to open in a browser.
    """
    from imgpipe.dataset.report import write_report

    with _bar("report") as bar, bad_input_exits():
        if not run_out_dir.is_dir():
            raise FileNotFoundError(f"{run_out_dir}: folder not found; expected a processed run (dataset/part_<N>/<run>/)")
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=total, description=escape(what))

        path = write_report(run_out_dir, workspace=workspace(ws).root if ws is not None else None, part=part, progress=progress)
    console.print(f"report: {path}")
    print(path.resolve().as_uri())


def export_cmd(
    out: Path = typer.Argument(..., help="Export folder (new, empty, or an earlier export to refresh)."),
    fmt: ExportFormat = typer.Option(
        ExportFormat.FOLDER, "--format", "-f", help="folder: ImageFolder tree (OUT/images/<class>/); anomalib: Folder datamodule layout; mvtec: MVTec AD, one category per region (OUT/part_<N>_region_<kk>/), good parts train, defect masks from the twin's truth."
    ),
    labels: Optional[Path] = typer.Option(
        None, "--labels", help="CSV with 'label' and either 'sha256' or 'part','region' (optional 'run', 'mask'). Without it, simulated runs are labelled from the twin's truth. Unlabelled shots go to OUT/unlabelled/."
    ),
    parts: Optional[List[int]] = typer.Option(None, "--part", **PART_RANGE, help="Only this part (repeatable)."),
    runs: Optional[List[str]] = typer.Option(None, "--run", help="Only this run (repeatable)."),
    normal_label: str = typer.Option("good", "--normal-label", help="Label meaning defect-free (anomalib layout: normal/)."),
    classes: ClassBy = typer.Option(ClassBy.LABEL, "--classes", help="label: a class per label; region: a class (anomalib: a datamodule) per region."),
    test_runs: Optional[List[str]] = typer.Option(None, "--test-run", help="Split by run: this run is test data (repeatable); the rest train."),
    test_fraction: Optional[float] = typer.Option(
        None, "--test-fraction", min=0.0, max=1.0, help="Split by run: this fraction of the runs (the last by name, i.e. the newest) is test data."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Lay out the ok shots of the workspace's dataset/ for a classifier team, with an index.csv.

    index.csv columns: image, part, run, region, sha256 (of the source shot), label, split, mask.
    A split by run keeps every shot of a run on one side. Flagged and quarantined
    shots are not exported. Exit 0 on success, 1 when an ok shot's output was
    missing, 2 on bad input.
    """
    from imgpipe.dataset.export import export_dataset, load_labels
    from imgpipe.dataset.mvtec import export_mvtec

    w = workspace(ws)
    with _bar("export") as bar, bad_input_exits():
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=total, description=escape(what))

        lab = load_labels(labels) if labels is not None else None
        if fmt == ExportFormat.MVTEC:
            res = export_mvtec(w, out, parts=parts or None, runs=runs or None, progress=progress)
        else:
            res = export_dataset(w.dataset, out, format=fmt, labels=lab, parts=parts or None, runs=runs or None,
                                 normal_label=normal_label, classes=classes, test_runs=test_runs or None,
                                 test_fraction=test_fraction, progress=progress)
    for e in res.errors:
        console.print(f"[red]error:[/] {escape(e)}", soft_wrap=True)
    for m in res.warnings:
        console.print(f"[yellow]warning:[/] {escape(m)}", soft_wrap=True)
    counts = ", ".join(f"{n} {k}" for k, n in sorted(res.counts.items())) or "nothing"
    skipped = ", ".join(f"{n} {k}" for k, n in sorted(res.skipped.items()))
    console.print(f"exported {len(res.rows)} image(s) ({counts}) as {fmt.value} to {escape(str(res.out))}"
                  + (f"; not exported: {skipped}" if skipped else ""), soft_wrap=True)
    if res.split:
        test = sorted(f"{pid}/{run}" for (pid, run), side in res.split.items() if side == "test")
        console.print(f"split by run: test = {', '.join(test)}; every other run is training data", soft_wrap=True)
    if as_json:
        print_json({"out": str(res.out), "format": fmt.value, "images": len(res.rows), "counts": res.counts, "skipped": res.skipped,
                    "errors": res.errors, "warnings": res.warnings,
                    "split": {f"{part_folder(p)}/{r}": side for (p, r), side in sorted(res.split.items())}})
    raise typer.Exit(EXIT_PROBLEM if res.errors else EXIT_OK)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.command("regress")(regress_cmd)
    app.command("report")(report_cmd)
    app.command("export")(export_cmd)
