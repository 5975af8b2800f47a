"""CLI commands: register, process."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.markup import escape
from rich.table import Table

from imgpipe.cli._common import EXIT_OK, EXIT_PROBLEM, WorkspaceOpt, bad_input_exits, console, fail, print_json, workspace
from imgpipe.config import ConfigError
from imgpipe.imageio import ImageError

MODELS = ("auto", "similarity", "affine", "homography")


def register_cmd(
    calib: Path = typer.Argument(..., help="Calibration image of the region (JPEG, PNG, TIFF or raw)."),
    image: Path = typer.Argument(..., help="Production shot to register to it."),
    model: str = typer.Option("auto", "--model", "-m", help="auto | similarity | affine | homography. auto starts from similarity."),
    as_json: bool = typer.Option(False, "--json", help="Print exactly one JSON object on stdout."),
    part: Optional[int] = typer.Option(None, "--part", help="Check the fit against part N's [processing.limits] (default: the default limits)."),
    no_limits: bool = typer.Option(False, "--no-limits", help="A pair from outside a cell: any rotation, shift, scale and perspective; only the fit's quality (inliers, RMSE) is checked."),
) -> None:
    """Register one shot to its calibration image.

    The matrix maps IMAGE pixel coordinates to CALIB pixel coordinates at full
    resolution. Exit 0 when the fit is accepted, 1 when it was rejected, 2 on
    bad input.
    """
    from imgpipe.dataset.pair import pair_limits
    from imgpipe.dataset.process import register_pair

    if model not in MODELS:
        raise fail(f"--model {model!r}: expected one of {', '.join(MODELS)}")
    try:
        limits = pair_limits(workspace(None) if part is not None and not no_limits else None, part, no_limits=no_limits)
        fit = register_pair(calib, image, model=model, limits=limits)
    except (ImageError, ConfigError) as e:
        if as_json:
            print_json({"matrix": None, "ok": False, "reason": str(e), "matches": 0, "inliers": 0, "rmse_px": None, "model": model})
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
    run_dir: Path = typer.Argument(..., help="Capture run folder: capture/part_<N>/<run>/."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Dataset root. Default: <workspace>/dataset."),
    part: Optional[int] = typer.Option(None, "--part", help="Part number, when the folder has no manifest.json and is not under part_<N>/."),
    workers: Optional[int] = typer.Option(None, "--workers", "-j", min=1, help="Worker processes. Default: all cores."),
    force: bool = typer.Option(False, "--force", help="Redo shots already done (default: skip them and resume)."),
    strict: bool = typer.Option(False, "--strict", help="Quarantine shots that image QA flags, instead of flagging them."),
    as_json: bool = typer.Option(False, "--json", help="Print the manifest rows as one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Turn a capture run into 500x500 classifier inputs plus manifest.csv.

    Writes OUT/part_<N>/<run>/region_<kk>.png and manifest.csv (one row per
    input). Re-runs resume. Exit 0 when every shot is ok or flagged, 1 when
    any was quarantined or failed, 2 on bad input.
    """
    from imgpipe.dataset.process import process_run

    w = workspace(ws) if ws is not None else None
    with Progress(
        TextColumn("[bold]processing[/]"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("{task.description}"),
        console=console, transient=False,
    ) as bar:
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, row: Optional[dict]) -> None:
            desc = f"{row['file']}: {row['status']}" if row else ""
            bar.update(task, completed=done, total=total, description=desc)

        try:
            with bad_input_exits():
                res = process_run(run_dir, workspace=w, out=out, part=part, workers=workers, force=force, strict=strict, progress=progress)
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]: finished shots are kept; run the same command again to resume")
            raise typer.Exit(130)
    table = Table(title=f"part {res.part}, run {res.run}", show_lines=False)
    for col in ("region", "file", "status", "model", "inliers", "rmse_px", "reason"):
        table.add_column(col, overflow="fold")
    colour = {"ok": "green", "flagged": "yellow", "quarantined": "red", "failed": "red", "skipped": "dim"}
    for r in res.rows:
        reason = r["reason"].split(": ", 1)[-1] if r["reason"] else ""
        table.add_row(str(r["region"]), escape(r["file"]), f"[{colour.get(r['status'], 'white')}]{r['status']}[/]", r["model"], str(r["inliers"]), r["rmse_px"], escape(reason))
    console.print(table)
    counts = {s: res.count(s) for s in ("ok", "flagged", "quarantined", "failed", "skipped")}
    console.print(
        "summary: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v) + f" ({res.reused} reused) in {res.seconds:.1f} s -> {res.out_dir}"
    )
    if as_json:
        print_json({"part": res.part, "run": res.run, "out": str(res.out_dir), "counts": counts, "rows": res.rows})
    raise typer.Exit(EXIT_OK if res.ok else EXIT_PROBLEM)


def register(app: typer.Typer) -> None:
    app.command("register")(register_cmd)
    app.command("process")(process_cmd)
