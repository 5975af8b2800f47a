# The documentation site: `mkdocs build --strict` (docs extra: pip install -e '.[dev]').
# Stack: mkdocs-material + mkdocstrings[python]; why: docs/about-these-docs.md.
site_name: imgpipe
site_description: Robotic visual-inspection cell for curved metal parts, from photographs to a classifier dataset
docs_dir: docs
strict: true
hooks:
  - scripts/mkdocs_hooks.py
theme:
  name: material
  font: false  # no Google Fonts: the site works offline
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: blue grey
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true
  - pymdownx.inlinehilite
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - The demo cell: tutorials/demo-cell.md
      - Your part from CAD: tutorials/part-from-cad.md
      - Your part taught by hand: tutorials/part-by-hand.md
      - The real cell: tutorials/real-cell.md
      - Processing on a cluster: tutorials/cluster.md
      - The defect check: tutorials/defect-check.md
  - How-to:
      - how-to/index.md
      - Process runs: how-to/process.md
      - Register one pair: how-to/register.md
      - Capture and calibrate: how-to/capture.md
      - Run the demo: how-to/demo.md
      - Plan views from CAD: how-to/plan.md
      - Use the workbench: how-to/ui.md
      - Camera: how-to/camera.md
      - Waypoints and masks: how-to/waypoints.md
      - The capture daemon: how-to/daemon.md
      - Regression, report, export: how-to/quality.md
      - Parts and the cache: how-to/part-and-cache.md
      - Check the cell: how-to/doctor.md
  - Concepts:
      - concepts/index.md
      - Workspace layout: concepts/workspace.md
      - Registration and the pose warp: concepts/registration.md
      - The twin and its truth: concepts/twin.md
      - Planning: concepts/planning.md
      - Planning evidence: concepts/planning-evidence.md
      - Image QA: concepts/qa.md
      - Capture engine and journal: concepts/capture.md
      - Finding defects: concepts/inspect.md
      - Architecture: architecture.md
  - Reference:
      - reference/index.md
      - Command line: reference/cli.md
      - Configuration keys: reference/config.md
      - File formats: reference/formats.md
      - Python API: reference/api.md
  - Troubleshooting:
      - troubleshooting/index.md
      - Error messages: troubleshooting/errors.md
  - Benchmarks: benchmarks.md
  - About these docs: about-these-docs.md
