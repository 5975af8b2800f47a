"""A picture of a plan: the mesh, its patches, uncovered samples and the views (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imgpipe.imageio import atomic_write_bytes

__all__ = ["draw_plan"]


def draw_plan(result, out: Path, *, max_faces: int = 6000, max_points: int = 15000, dpi: int = 110) -> Path:
    """Render ``result`` (a PlanResult) to a PNG at ``out`` (written atomically)."""
    import io

    # matplotlib is heavy and only figures need it.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    mesh, s = result.mesh, result.samples
    rng = np.random.default_rng(0)
    fig = plt.figure(figsize=(9, 8))
    ax = fig.add_subplot(111, projection="3d")
    f = np.arange(len(mesh.faces))
    if len(f) > max_faces:
        f = np.sort(rng.choice(f, max_faces, replace=False))
    ax.add_collection3d(Poly3DCollection(mesh.vertices[mesh.faces[f]], facecolor=(0.8, 0.8, 0.85, 0.15), edgecolor="none"))
    hit = np.asarray(result.cov.sum(axis=0)).ravel() > 0
    idx = np.arange(len(s))
    if len(idx) > max_points:
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    cmap = plt.get_cmap("tab20b")
    ok = idx[hit[idx]]
    ax.scatter(*s.points[ok].T, s=1.5, c=cmap(result.sample_patch[ok] % 20), depthshade=False)
    miss = idx[~hit[idx] & result.inspectable[idx]]
    if len(miss):
        ax.scatter(*s.points[miss].T, s=6, c="red", depthshade=False, label=f"uncovered ({int((~hit & result.inspectable).sum())})")
    v = result.views
    if len(v.positions):
        L = 0.35 * result.camera.focus_mm
        ax.quiver(*v.positions.T, *(v.directions * L).T, color=cmap(v.patch % 20), linewidth=0.6, arrow_length_ratio=0.25)
        o = result.visit_order()
        if len(o) > 1:
            ax.plot(*v.positions[o].T, color="0.3", linewidth=0.4, alpha=0.6)
    lo = np.minimum(mesh.bounds[0], v.positions.min(axis=0) if len(v.positions) else mesh.bounds[0])
    hi = np.maximum(mesh.bounds[1], v.positions.max(axis=0) if len(v.positions) else mesh.bounds[1])
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r), ax.set_ylim(c[1] - r, c[1] + r), ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x mm"), ax.set_ylabel("y mm"), ax.set_zlabel("z mm")
    ax.set_title(
        f"{Path(result.source).name}: {result.method}, {result.n_views} views "
        f"({result.n_views / max(result.lower_bound, 1e-9):.2f}x bound), coverage {100 * result.coverage:.2f}%"
    )
    if len(miss):
        ax.legend(loc="upper left")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
