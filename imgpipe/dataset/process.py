"""Processing capture runs into classifier inputs: the names callers import, from where they live.

- :mod:`imgpipe.dataset.discover`: a run's shots (:func:`discover_shots`, :func:`find_runs`);
- :mod:`imgpipe.dataset.regions`: a region's prepared calibration and the feature cache
  (:func:`load_region`, :func:`cached_region`, :func:`region_params`, :func:`prune_feature_cache`);
- :mod:`imgpipe.dataset.shot`: one shot (:class:`ShotTask`, the one worker :func:`run_shot`,
  :func:`submit_shot`, :func:`process_shot`, :func:`register_pair`);
- :mod:`imgpipe.dataset.batch`: runs through one pool (:func:`process_run`, :func:`process_runs`).

``manifest.csv`` is written only through :mod:`imgpipe.dataset.records`.
"""

from imgpipe.dataset.batch import BatchProgress, BatchResult, ProcessResult, process_run, process_runs
from imgpipe.dataset.discover import ShotInput, discover_shots, find_runs
from imgpipe.dataset.regions import (
    DEFAULT_CACHE_MAX_MB,
    PruneResult,
    RegionContext,
    cached_region,
    feature_cache_dir,
    load_region,
    prune_feature_cache,
    region_not_ready,
    region_params,
)
from imgpipe.dataset.shot import ShotTask, ShotTasks, process_shot, register_pair, run_shot, submit_shot

__all__ = [
    "ShotInput",
    "ProcessResult",
    "RegionContext",
    "discover_shots",
    "load_region",
    "process_shot",
    "process_run",
    "process_runs",
    "find_runs",
    "BatchResult",
    "BatchProgress",
    "ShotTask",
    "ShotTasks",
    "run_shot",
    "submit_shot",
    "feature_cache_dir",
    "prune_feature_cache",
    "PruneResult",
    "DEFAULT_CACHE_MAX_MB",
    "region_params",
    "region_not_ready",
    "cached_region",
    "register_pair",
]
