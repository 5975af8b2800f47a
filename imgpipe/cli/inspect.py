"""CLI commands: inspect (score), inspect train, inspect evaluate."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
import typer.core
from rich.markup import escape
from rich.table import Table

from imgpipe.cli._common import EXIT_OK, EXIT_PROBLEM, PART_RANGE, WorkspaceOpt, bad_input_exits, console, print_json, workspace
from imgpipe.cli.quality import _bar, _fmt


class _ScoreByDefault(typer.core.TyperGroup):
    """``imgpipe inspect RUN...`` scores; ``imgpipe inspect train|evaluate ...`` are sub-commands."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["score", *args]
        return super().parse_args(ctx, args)


inspect_app = typer.Typer(
    cls=_ScoreByDefault, no_args_is_help=True, rich_markup_mode=None, pretty_exceptions_enable=False,
    help=("Find defects: per-region models trained on good parts (inspect train), scoring of processed runs "
          "(inspect RUN... = inspect score RUN...), evaluation against the twin's truth (inspect evaluate)."),
)

RunsArg = typer.Argument(..., help="Processed runs: dataset/part_<N>/<run>/ folders, or run names with --part.")
PartOpt = typer.Option(None, "--part", **PART_RANGE, help="Part number N (needed with run names).")


@inspect_app.command("score")
def score_cmd(
    runs: List[str] = RunsArg,
    part: Optional[int] = PartOpt,
    as_json: bool = typer.Option(False, "--json", help="Print the rows of every run's inspect.csv as one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Score every ok output of each run with its region's model (models/part_<N>/).

    Writes, beside manifest.csv, inspect.csv (region, file, score, verdict, defects) and
    region_<kk>.anomaly.png per scored output (8-bit, the output's size; grey = 64 x score, so 0 is
    normal and 64 the threshold). A score above 1 is a defect. Exit 0 when every scored output is
    good, 1 when any is a defect, 2 on bad input (no model for the outputs' settings, a run with no
    ok outputs).
    """
    from imgpipe.inspect.run import Models, resolve_runs, score_run

    w = workspace(ws)
    results = []
    with _bar("inspect") as bar, bad_input_exits():
        refs = resolve_runs(w, runs, part)
        models = {}
        for ref in refs:
            task = bar.add_task(escape(ref.name), total=None)

            def progress(done: int, total: int, what: str, task=task) -> None:
                bar.update(task, completed=done, total=total, description=escape(what))

            m = models.setdefault(ref.part, Models(w, ref.part))
            results.append(score_run(w, ref, models=m, progress=progress))
    table = Table(title="inspect")
    for col in ("run", "region", "score", "verdict", "blobs"):
        table.add_column(col, no_wrap=True)
    for r in results:
        for row in r.rows:
            v = row["verdict"]
            style = {"defect": "[red]defect[/]", "good": "[green]good[/]"}.get(v, v)
            table.add_row(escape(r.run.name), str(row["region"]), _fmt(row["score"], ".3f") if row["score"] is not None else "-",
                          style, str(len(row["defects"])))
    console.print(table)
    defect = 0
    for r in results:
        c = r.counts()
        defect += c.get("defect", 0)
        console.print(f"{escape(str(r.path))}: " + ", ".join(f"{n} {k}" for k, n in sorted(c.items())), soft_wrap=True)
    if as_json:
        print_json({"runs": [{"part": r.run.part, "run": r.run.name, "inspect_csv": str(r.path), "rows": r.rows}
                             for r in results]})
    raise typer.Exit(EXIT_PROBLEM if defect else EXIT_OK)


@inspect_app.command("train")
def train_cmd(
    runs: List[str] = RunsArg,
    part: int = typer.Option(..., "--part", **PART_RANGE, help="Part number N: the models go to models/part_<N>/."),
    channels: str = typer.Option("grey", "--channels", help="grey (luma) or colour (the largest of the B, G, R scores)."),
    tolerance_px: int = typer.Option(1, "--tolerance", min=0, max=5, help="Residual misalignment tolerated, output px."),
    shading_px: float = typer.Option(4.0, "--shading", min=0.0, max=100.0,
                                     help="Sigma of the shading taken off each output before scoring, output px (0: keep it)."),
    margin: float = typer.Option(1.0, "--margin", min=0.5, max=5.0, help="Threshold over the cross-fitted good scores' 99 % quantile (below 1 more good parts alarm)."),
    as_json: bool = typer.Option(False, "--json", help="Print the trained regions as one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Train one defect model per region from the ok outputs of good parts' runs (one run = one part).

    Each output's shading is taken off; each model then keeps the median and MAD spread of every
    output px, tolerates the given misalignment, and sets its threshold by cross-fitting on the
    training parts. It stores the params fingerprint
    (manifest.csv) of its outputs: outputs made with other masks, output size or aspect are refused.
    Exit 0 ok, 2 bad input (too few good parts: the message says how many are needed).
    """
    from imgpipe.inspect.run import TrainOptions, resolve_runs, train_part

    w = workspace(ws)
    with _bar("train") as bar, bad_input_exits():
        if channels not in ("grey", "colour"):
            raise typer.BadParameter(f"--channels {channels!r}: expected grey or colour")
        refs = resolve_runs(w, runs, part)
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=total, description=escape(what))

        opts = TrainOptions(channels=channels, tolerance_px=tolerance_px, highpass_px=shading_px, margin=margin)
        res = train_part(w, part, refs, options=opts, progress=progress)
    for k, (n, thr, path) in sorted(res.trained.items()):
        console.print(f"region {k}: {n} good parts, threshold {thr:.2f} robust z -> {escape(str(path))}", soft_wrap=True)
    for k, n in sorted(res.too_few.items()):
        console.print(f"[yellow]region {k}: not trained: {n} good part(s); needs at least {res.needed}[/]")
    if as_json:
        print_json({"part": part, "trained": {str(k): {"parts": n, "threshold_z": round(t, 4), "model": str(p)}
                                               for k, (n, t, p) in sorted(res.trained.items())},
                    "too_few": {str(k): n for k, n in sorted(res.too_few.items())}, "needed": res.needed})
    raise typer.Exit(EXIT_OK)


#: The issue's targets: (key, at least / at most, value).
TARGETS = (("image_auroc", ">=", 0.99), ("pixel_auroc", ">=", 0.98), ("aupro_30", ">=", 0.90),
           ("detection_rate", ">=", 0.95), ("false_alarms_per_image", "<=", 0.1))


@inspect_app.command("evaluate")
def evaluate_cmd(
    runs: List[str] = RunsArg,
    part: Optional[int] = PartOpt,
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Measure the models on simulated runs against the twin's truth.

    Image AUROC (an output is defective when a truth defect lands in its scored px), pixel AUROC,
    AUPRO up to 30 % FPR (MVTec AD's), the detection rate of visible defects by kind and size
    (found: a blob above the threshold touches the defect's pixels grown by 2 px), and false alarms
    (blobs touching no defect) per image, at the models' thresholds. Exit 0 when the issue's targets
    are met, 1 when not, 2 on bad input (a real run, no model).
    """
    from imgpipe.inspect.run import evaluate_runs, resolve_runs

    w = workspace(ws)
    with _bar("evaluate") as bar, bad_input_exits():
        refs = resolve_runs(w, runs, part)
        task = bar.add_task("", total=None)

        def progress(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=total, description=escape(what))

        res = evaluate_runs(w, refs, progress=progress)
    j = res.to_json()
    table = Table(title=f"inspect evaluate: {res.images} outputs ({res.defective_images} with defects) of {len(refs)} run(s)")
    for col in ("figure", "value", "target"):
        table.add_column(col)
    met = True
    for key, op, want in TARGETS:
        v = j[key]
        ok = v is not None and (v >= want if op == ">=" else v <= want)
        met &= ok
        table.add_row(key, _fmt(v, ".4f") if v is not None else "-", f"{op} {want:g} " + ("[green]met[/]" if ok else "[red]not met[/]"))
    console.print(table)
    for what, d in (("kind", j["by_kind"]), ("size", j["by_size"])):
        console.print(f"found by {what}: " + (", ".join(f"{k} {v['found']}/{v['visible']}" for k, v in d.items()) or "-"))
    if as_json:
        print_json({**j, "targets_met": met})
    raise typer.Exit(EXIT_OK if met else EXIT_PROBLEM)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the app."""
    app.add_typer(inspect_app, name="inspect")
