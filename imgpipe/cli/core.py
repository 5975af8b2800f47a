"""CLI commands: register, process."""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.markup import escape
from rich.table import Table

from imgpipe.cli._common import EXIT_BAD_INPUT, EXIT_OK, EXIT_PROBLEM, PART_RANGE, WorkspaceOpt, bad_input_exits, console, fail, print_json, workspace
from imgpipe.config import ConfigError
from imgpipe.core.register import MODEL_NAMES
from imgpipe.dataset.pair import pair_limits
from imgpipe.dataset.process import DEFAULT_CACHE_MAX_MB, process_runs, register_pair
from imgpipe.imageio import ImageError

#: The choices of --model, from the one list of model names (imgpipe.core.register.MODEL_NAMES).
Model = Enum("Model", {n: n for n in MODEL_NAMES}, type=str)
MODELS = MODEL_NAMES  # the one list, as the tests and callers name it


def register_cmd(
    calib: Path = typer.Argument(..., help="Calibration image of the region (JPEG, PNG, TIFF or raw)."),
    image: Path = typer.Argument(..., help="Production shot to register to it."),
    model: Model = typer.Option(Model("auto"), "--model", "-m", help="Transform model; auto starts from similarity and goes up only when the fit needs it."),
    as_json: bool = typer.Option(False, "--json", help="Print exactly one JSON object on stdout."),
    part: Optional[int] = typer.Option(None, "--part", **PART_RANGE, help="Check the fit against part N's [processing.limits] (default: the default limits)."),
    no_limits: bool = typer.Option(False, "--no-limits", help="A pair from outside a cell: any rotation, shift, scale and perspective; only the fit's quality (inliers, RMSE) is checked."),
) -> None:
    """Register one shot to its calibration image.

    The matrix maps IMAGE pixel coordinates to CALIB pixel coordinates at full
    resolution. Exit 0 when the fit is accepted, 1 when it was rejected, 2 on
    bad input.
    """
    model = model.value
    try:
        limits = pair_limits(workspace(None) if part is not None and not no_limits else None, part, no_limits=no_limits)
        fit = register_pair(calib, image, model=model, limits=limits)
    except (ImageError, ConfigError) as e:
        if as_json:
            print_json({"matrix": None, "ok": False, "reason": str(e), "matches": 0, "inliers": 0, "rmse_px": None, "model": model,
                        "error": str(e), "exit_code": EXIT_BAD_INPUT})
        raise fail(str(e))
    if as_json:
        print_json(
            {
                "matrix": fit.matrix.tolist() if (fit.ok and fit.matrix is not None) else None,
                "ok": bool(fit.ok),
                "reason": fit.reason,
                "matches": int(fit.matches),
                "inliers": int(fit.inliers),
                "rmse_px": float(fit.rmse_px) if fit.rmse_px == fit.rmse_px else None,
                "model": fit.model,
            }
        )
    else:
        verdict = "[green]accepted[/]" if fit.ok else f"[red]rejected[/]: {escape(fit.reason or '')}"
        console.print(f"{escape(str(image))} -> {escape(str(calib))}: {verdict}")
        console.print(
            f"  model {fit.model}, {fit.matches} matches, {fit.inliers} inliers ({fit.inlier_ratio:.0%}), RMSE {fit.rmse_px:.3f} px"
        )
        if fit.matrix is not None:
            console.print(
                f"  shift ({fit.shift_px[0]:+.2f}, {fit.shift_px[1]:+.2f}) px, rotation {fit.rotation_deg:+.3f} deg, scale {fit.scale:.5f}"
            )
    raise typer.Exit(EXIT_OK if fit.ok else EXIT_PROBLEM)


def process_cmd(
    run_dirs: list[Path] = typer.Argument(
        ..., help="Capture run folders (capture/part_<N>/<run>/), part folders (capture/part_<N>/: every run) or capture/ (every run of every part)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Dataset root. Default: <workspace>/dataset."),
    part: Optional[int] = typer.Option(None, "--part", **PART_RANGE, help="Part number, when the folder has no manifest.json and is not under part_<N>/."),
    workers: Optional[int] = typer.Option(None, "--workers", "-j", min=1, help="Worker processes. Default: all cores."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="tcp://HOST:PORT", help="Run the shots on the dask.distributed cluster whose scheduler is there, instead of local worker processes (--workers does not apply; needs imgpipe[dask]; README: Processing on a cluster)."),
    force: bool = typer.Option(False, "--force", help="Redo shots already done (default: skip them and resume)."),
    strict: bool = typer.Option(False, "--strict", help="Quarantine shots that image QA flags, instead of flagging them."),
    cache_max_mb: float = typer.Option(
        DEFAULT_CACHE_MAX_MB, "--cache-max-mb", min=0,
        help="Afterwards, prune the feature cache (.imgpipe-cache/features/) to this size, MB, least recently used first."),
    as_json: bool = typer.Option(False, "--json", help="Print the shot records (the manifest.csv rows, numbers as numbers) as one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Turn capture runs into 500x500 classifier inputs plus manifest.csv and report.html.

    Writes OUT/part_<N>/<run>/region_<kk>.png, manifest.csv (one row per
    input) and report.html. Several runs share one worker pool; each run is
    processed once however it is named. Re-runs resume. Exit 0 when every
    shot is ok or flagged, 1 when any was quarantined or failed, a region of
    a part has no shot, or a report could not be written; 2 on bad input.
    """
    t0 = time.perf_counter()
    w = workspace(ws) if ws is not None else None
    with Progress(
        TextColumn("[bold]processing[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("{task.description}"),
        console=console, transient=False,
    ) as bar:
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=total, description=escape(what))

        try:
            with bad_input_exits():
                batch = process_runs(run_dirs, workspace=w, out=out, part=part, workers=workers, force=force, strict=strict,
                                     progress=progress, cache_max_mb=cache_max_mb, scheduler=scheduler,
                                     _single=len(run_dirs) == 1)
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]: finished shots are kept; run the same command again to resume")
            raise typer.Exit(130)
    colour = {"ok": "green", "flagged": "yellow", "quarantined": "red", "failed": "red", "skipped": "dim"}
    many = len(batch.runs) > 1
    for e in batch.errors:
        console.print(f"[bold red]error:[/] {escape(e)}", soft_wrap=True)
    for w in (w for res in batch.runs for w in res.warnings):
        console.print(f"[yellow]warning:[/] {escape(w)}", soft_wrap=True)
    # Each problem is one line (the file, what is wrong, what to do), above the table, never folded into a cell.
    for res in batch.runs:
        for r in res.records:
            if r.reason and r.status != "ok":
                console.print(f"[{colour.get(r.status.value, 'white')}]{r.status}[/] region {r.region if r.region is not None else '?'}: "
                              f"{escape(r.reason)}", soft_wrap=True)
        if res.missing_regions:
            console.print(f"[red]missing[/]: no shot of region(s) {', '.join(map(str, res.missing_regions))} in part {res.part} "
                          f"run {res.run}; shoot them (imgpipe capture --part {res.part} --resume {res.run})", soft_wrap=True)
    if many:
        table = Table(title=f"{len(batch.runs)} runs", show_lines=False)
        for col in ("part", "run", "ok", "flagged", "quarantined", "failed", "skipped", "missing"):
            table.add_column(col, no_wrap=True)
        for res in batch.runs:
            c = res.counts()
            table.add_row(str(res.part), escape(res.run), *(str(c[k]) for k in ("ok", "flagged", "quarantined", "failed", "skipped")),
                          str(len(res.missing_regions)))
        console.print(table)
    for res in batch.runs if not many else ():
        table = Table(title=f"part {res.part}, run {res.run}", show_lines=False)
        for col in ("region", "file", "status", "model", "inliers", "rmse px"):
            table.add_column(col, no_wrap=True)
        for r in res.records:
            fit = r.registration
            table.add_row(
                str(r.region) if r.region is not None else "?", escape(r.file), f"[{colour.get(r.status.value, 'white')}]{r.status}[/]",
                fit.model if fit else "", str(fit.inliers) if fit else "", f"{fit.rmse_px:.2f}" if fit and fit.rmse_px is not None else "",
            )
        console.print(table)
    for res in batch.runs:
        for line in (res.manifest_error, res.report_error):
            if line:
                console.print(f"[bold red]error:[/] {escape(line)}", soft_wrap=True)
    if batch.pruned:
        p = batch.pruned
        console.print(f"feature cache: removed {p.removed} least recently used region(s), {p.freed_bytes / 1e6:.0f} MB "
                      f"(cap {cache_max_mb:g} MB)")
    counts = batch.counts()
    n_missing = sum(len(r.missing_regions) for r in batch.runs)
    missing = f", {n_missing} region(s) missing" if n_missing else ""
    where = (escape(str(batch.runs[0].out_dir)) if len(batch.runs) == 1
             else f"{len(batch.runs)} runs" + (f", {len(batch.errors)} not started" if batch.errors else ""))
    seconds = time.perf_counter() - t0  # everything: discovery, shots, reports
    console.print(
        "summary: " + (", ".join(f"{v} {k}" for k, v in counts.items() if v) or "no shots") + missing
        + f" ({batch.reused} reused) in {seconds:.1f} s -> {where}",
        soft_wrap=True,
    )
    if as_json:
        runs = [_run_json(res) for res in batch.runs]
        if len(run_dirs) == 1 and len(runs) == 1 and not batch.errors:
            print_json(runs[0])
        else:
            print_json({"counts": counts, "seconds": round(seconds, 3), "errors": batch.errors
                        + [e for res in batch.runs for e in (res.manifest_error, res.report_error) if e], "runs": runs})
    if batch.errors:
        raise typer.Exit(EXIT_BAD_INPUT)
    raise typer.Exit(EXIT_OK if batch.ok else EXIT_PROBLEM)


def _run_json(res) -> dict:
    return {
        "part": res.part, "run": res.run, "out": str(res.out_dir), "counts": res.counts(), "missing_regions": res.missing_regions,
        "report": str(res.report) if res.report else None, "errors": [e for e in (res.manifest_error, res.report_error) if e],
        "rows": [r.to_json() for r in res.records],
    }


def register(app: typer.Typer) -> None:
    app.command("register")(register_cmd)
    app.command("process")(process_cmd)
