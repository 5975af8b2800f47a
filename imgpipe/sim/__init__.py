"""The digital twin: the part's CAD mesh seen by the cell's camera, with ground truth.

Scene (:mod:`imgpipe.sim._scene`): :func:`surface_mesh`, :func:`intrinsics`, :func:`look_at`,
:class:`Defect`, :func:`sample_defects`, :func:`project`; one physical part's form: :class:`Form`,
:func:`vary_form`, :func:`form_offset`. Renderer (:mod:`imgpipe.sim._render`):
:func:`render` (BGR image, depth, defect labels), :func:`render_geometry` (exact part-frame
point / normal / depth / labels per pixel), :func:`silhouette`, :func:`glare_condition`, :class:`RenderOptions`.
The cell's light per view (:mod:`imgpipe.geometry.light`, re-exported): :func:`view_light`, :func:`camera_in_base`.
Truth (:mod:`imgpipe.sim.truth`): :func:`make_truth`, :func:`write_truth`, :func:`read_truth`,
:func:`truth_defects`.
The demo part: :mod:`imgpipe.sim.vane`.

Frames: part frame (mm); OpenCV camera frame (mm: x right, y down, z forward);
image px (pixel centres at integers). ``T_camera_part`` maps part -> camera.
"""

from imgpipe.sim._render import (
    FAR_MM,
    MAX_DEFECTS,
    NEAR_MM,
    Geometry,
    Render,
    RendererUnavailable,
    RenderOptions,
    glare_condition,
    render,
    render_geometry,
    silhouette,
    renderer_info,
    visible_defects,
)
from imgpipe.sim._scene import (
    DEFECT_KINDS,
    Defect,
    Form,
    SurfaceMesh,
    camera_centre_in_part,
    camera_part_transform,
    intrinsics,
    look_at,
    project,
    form_offset,
    sample_defects,
    surface_mesh,
    vary_form,
)
from imgpipe.geometry.light import camera_in_base, view_light
from imgpipe.sim.truth import TRUTH_VERSION, make_truth, read_truth, truth_defects, truth_form, truth_path, write_truth
from imgpipe.sim.vane import VaneParams, make_vane

__all__ = [
    "FAR_MM", "MAX_DEFECTS", "NEAR_MM", "Geometry", "Render", "RendererUnavailable", "RenderOptions",
    "glare_condition", "render", "render_geometry", "silhouette", "renderer_info", "visible_defects",
    "DEFECT_KINDS", "Defect", "SurfaceMesh", "camera_centre_in_part", "camera_part_transform", "intrinsics", "look_at", "project",
    "sample_defects", "surface_mesh", "camera_in_base", "view_light", "Form", "form_offset", "vary_form",
    "TRUTH_VERSION", "make_truth", "read_truth", "truth_defects", "truth_form", "truth_path", "write_truth", "VaneParams", "make_vane",
]
