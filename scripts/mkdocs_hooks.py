"""mkdocs hooks (``hooks:`` in mkdocs.yml): add the generated reference pages to every build.

The pages are rendered from the code by ``scripts/docs_gen.py`` at build time and never
written into ``docs/``, so a page cannot drift from the code: ``mkdocs build --strict``
renders them afresh (a broken link or anchor in them fails the build like any page's).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import docs_gen  # noqa: E402  (scripts/ is not a package)
from mkdocs.structure.files import File  # noqa: E402


def on_files(files, config):
    for page in docs_gen.PAGES:
        existing = files.get_file_from_path(page)
        if existing is not None:
            files.remove(existing)
        files.append(File.generated(config, page, content=docs_gen.render(page)))
    return files


def on_page_markdown(markdown, page, config, files):
    if docs_gen.BENCH_MARKER in markdown:
        markdown = markdown.replace(docs_gen.BENCH_MARKER, docs_gen.benchmarks_table())
    return markdown
