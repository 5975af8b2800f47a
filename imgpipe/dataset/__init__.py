"""Dataset: processing capture runs into 500x500 outputs and manifest.csv, the run report, export and regression.

This face hands one name on lazily (:mod:`imgpipe._lazy`): the run report measures a simulated run's usable
coverage through it, since :mod:`imgpipe.dataset.usable_coverage` reads the truth labels, whose region contexts
import the report's thumbnails (a module-level import would close that loop).
"""

from imgpipe._lazy import attach

__getattr__, __dir__ = attach(__name__, {"imgpipe.dataset.usable_coverage": ("measure_usable_coverage",)})
