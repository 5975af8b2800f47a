"""The workbench: a local web app to set up a part and watch its runs (``imgpipe ui``).

:mod:`imgpipe.ui.parts` edits part files (no web framework; ``imgpipe part
new`` uses it too), :mod:`imgpipe.ui.planjob` runs the planner in the
background, :mod:`imgpipe.ui.runs` lists and tails runs, and
:mod:`imgpipe.ui.server` is the FastAPI app (the optional ``[ui]`` extra; its routes in
:mod:`imgpipe.ui.part_routes` and :mod:`imgpipe.ui.capture_routes`)
serving the vendored, offline page in ``static/``.
"""
