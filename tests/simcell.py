"""A small simulated cell for tests of several areas (capture, CLI messages, workspace)."""

from __future__ import annotations

from pathlib import Path

from imgpipe import demo
from imgpipe.config import edit_toml
from imgpipe.workspace import Workspace

#: Shot size of the small cell, px: fast, and large enough for registration to pass.
SIZE = (390, 260)


def tiny_ws(root: Path, n: int = 3, **sim_robot) -> Workspace:
    """The demo workspace at ``root`` with regions 1..n at :data:`SIZE`; ``sim_robot`` keys set in cell.toml."""
    ws = demo.write_workspace(root, size=SIZE, regions=list(range(1, n + 1)))
    if sim_robot:
        with edit_toml(ws.cell_toml) as doc:
            for k, v in sim_robot.items():
                doc["sim_robot"][k] = v
    return ws
