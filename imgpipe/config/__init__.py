"""Typed, validated part and cell definitions: TOML in, the schema's models out.

Everything read from ``part.toml`` and ``cell.toml`` passes through this
package. Errors are :class:`ConfigError` and name the file, the key and what
was expected, in one line. By job:

- :mod:`imgpipe.config.schema`: the typed models (Part, Region, Cell, ...). The
  pure core's option dataclasses (``Limits``, ``QAThresholds``, ``MaskSpec``) are
  their field types as they are.
- :mod:`imgpipe.config.load`: reading the TOML, reshaping and validating it.
- :mod:`imgpipe.config.messages`: a validation error as the one line naming the key.
- :mod:`imgpipe.config.geometry`: :func:`cell_geometry`, the one resolver of the mount, the tool and the
  part pose; :func:`check_planned_for`.
- :mod:`imgpipe.config.edit`: :func:`edit_toml`, tomlkit edits that keep comments, written atomically.
- :mod:`imgpipe.config.template`: :func:`cell_toml_text`, :func:`part_toml_header`, the text of a
  new simulated cell.toml and of a part.toml before its regions.

Import from here: ``from imgpipe.config import Part, load_part``.
"""

from __future__ import annotations

from pydantic_core import to_jsonable_python

from imgpipe.config.edit import edit_toml
from imgpipe.config.geometry import CellGeometry, cell_geometry, check_planned_for
from imgpipe.config.load import (
    load_cell,
    load_part,
    load_workspace_cell,
    load_workspace_part,
    read_part_plan_keys,
    read_part_pose,
    read_part_setups,
)
from imgpipe.config.schema import (
    SIM_CAMERA_FAULTS,
    SIM_ROBOT_FAULTS,
    UR5E_JOINT_LIMIT_RAD,
    CameraSettings,
    Cell,
    DaemonOptions,
    Gphoto2Options,
    Limits,
    MaskSpec,
    MotionOptions,
    Part,
    PartPose,
    Processing,
    QAThresholds,
    Region,
    SimCameraOptions,
    SimRobotOptions,
    URRtdeOptions,
)
from imgpipe.config.template import cell_toml_text, part_toml_header
from imgpipe.errors import ConfigError

__all__ = [
    "ConfigError",
    "CameraSettings",
    "Limits",
    "Processing",
    "QAThresholds",
    "MaskSpec",
    "Region",
    "Part",
    "PartPose",
    "read_part_pose",
    "read_part_setups",
    "read_part_plan_keys",
    "Cell",
    "SimCameraOptions",
    "Gphoto2Options",
    "SimRobotOptions",
    "URRtdeOptions",
    "MotionOptions",
    "DaemonOptions",
    "load_part",
    "load_cell",
    "load_workspace_part",
    "load_workspace_cell",
    "edit_toml",
    "CellGeometry",
    "cell_geometry",
    "check_planned_for",
    "cell_toml_text",
    "part_toml_header",
    "jsonable",
    "UR5E_JOINT_LIMIT_RAD",
    "SIM_CAMERA_FAULTS",
    "SIM_ROBOT_FAULTS",
]


def jsonable(value: object) -> object:
    """A setting (a schema model or a core option dataclass) as plain JSON data: dicts, lists, numbers, strings.

    The same form for both kinds (``model_dump(mode="json")`` of a model), so a
    fingerprint of settings does not change with where a class is defined.
    """
    return to_jsonable_python(value)
