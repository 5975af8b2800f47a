"""CLI commands: cache prune (the feature cache's size cap)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from imgpipe.cli._common import EXIT_OK, WorkspaceOpt, console, print_json, workspace
from imgpipe.dataset.process import DEFAULT_CACHE_MAX_MB, feature_cache_dir, prune_feature_cache

app = typer.Typer(help="The feature cache (.imgpipe-cache/features/): each region's calibration features and output geometry.",
                  no_args_is_help=True)


@app.command("prune")
def prune_cmd(
    max_mb: float = typer.Option(DEFAULT_CACHE_MAX_MB, "--max-mb", min=0,
                                 help="Keep at most this many MB (10^6 bytes), removing the least recently used regions first; 0 empties it."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    ws: Optional[Path] = WorkspaceOpt,
) -> None:
    """Shrink the feature cache to --max-mb. A removed region's features are made again when next needed.

    `imgpipe process` prunes to its --cache-max-mb after every batch. Exit 0.
    """
    d = feature_cache_dir(workspace(ws))
    res = prune_feature_cache(d, max_mb=max_mb)
    console.print(f"removed {res.removed} region(s), {res.freed_bytes / 1e6:.1f} MB; kept {res.kept}, "
                  f"{res.kept_bytes / 1e6:.1f} MB (cap {max_mb:g} MB) in {escape(str(d))}", soft_wrap=True)
    if as_json:
        print_json({"cache": str(d), "removed": res.removed, "freed_bytes": res.freed_bytes, "kept": res.kept,
                    "kept_bytes": res.kept_bytes, "max_mb": max_mb})
    raise typer.Exit(EXIT_OK)


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="cache")
