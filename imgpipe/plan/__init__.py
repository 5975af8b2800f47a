"""View planning from a part's CAD mesh (issue 6).

Entry point: :func:`plan_mesh` (in :mod:`imgpipe.plan.planner`). Methods: ``cover`` (default:
lattice views plus greedy set cover with a checked coverage model) and ``thesis`` (the K-means
baseline, reimplemented faithfully). All geometry is in the mesh's own frame, mm; nothing is
re-centred. This face only hands names on, lazily: ``import imgpipe.plan.choices`` (or any light
submodule) does not load trimesh; looking up ``imgpipe.plan.plan_mesh`` loads the planner.
"""

from imgpipe._lazy import attach

__getattr__, __dir__ = attach(__name__, {
    "imgpipe.plan.planner": ("PlanResult", "plan_mesh", "plan_views", "MAX_SAMPLES"),
    "imgpipe.geometry.camera": ("CameraModel",),
    "imgpipe.plan.cover": ("CoverParams", "ViewSet", "patches", "plan_cover"),
    "imgpipe.plan.coverage": ("Box", "Plane", "Scene", "coverage_fraction", "coverage_matrix"),
    "imgpipe.geometry.mesh": ("UNITS", "LoadedMesh", "MeshError", "check_mesh", "load_mesh"),
    "imgpipe.plan.order": ("OrderResult", "order_branches", "order_views", "route_stats"),
    "imgpipe.plan.reach": ("MoveCheck", "ReachConfig", "ViewReach", "check_moves", "check_reach", "view_states"),
    "imgpipe.plan.sample": ("Samples", "poisson_disk"),
    "imgpipe.plan.surface": ("SelectionError", "parse_faces", "read_faces", "read_selection", "surface_faces"),
    "imgpipe.plan.thesis": ("plan_thesis",),
    "imgpipe.plan.verify": ("VERIFY_DENSITY", "VERIFY_MIN_SAMPLES", "fresh_coverage", "fresh_count", "uniform_samples"),
    "imgpipe.plan.gripper": ("gripper_table",),
    "imgpipe.plan.choices": ("METHODS",),
})

__all__ = [
    "plan_mesh", "plan_views", "read_faces", "SelectionError", "LoadedMesh", "PlanResult", "CameraModel",
    "CoverParams", "ReachConfig", "Plane", "Box", "MeshError", "load_mesh", "METHODS",
]
