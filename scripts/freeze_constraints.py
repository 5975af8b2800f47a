"""Write constraints.txt: the exact versions installed here of imgpipe's dependency tree.

Run it with the interpreter of the environment to freeze, from the repository root:

    .venv/bin/python scripts/freeze_constraints.py > constraints.txt

It reads the direct requirements (core + every extra) from pyproject.toml, follows
each installed distribution's own requirements, and prints ``name==version`` for
every distribution reached, like ``pip freeze`` filtered to the project. Each pin
carries this interpreter's ``python_version`` marker: pip applies the pins on the
Python they were frozen with (where the regression goldens were made) and ignores
them on the other supported versions.
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

import tomllib

try:
    from packaging.requirements import Requirement
except ImportError:  # pip always vendors it
    from pip._vendor.packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def main() -> int:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project.get("optional-dependencies", {})
    todo = [Requirement(r) for r in project["dependencies"]]
    for reqs in extras.values():
        todo += [Requirement(r) for r in reqs]
    pins: dict[str, str] = {}
    while todo:
        req = todo.pop()
        name = _canonical(req.name)
        if name == "imgpipe":  # an extra naming other extras ("imgpipe[camera,robot,plan]")
            for extra in req.extras:
                todo += [Requirement(r) for r in extras.get(extra, [])]
            continue
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in ("", *req.extras)):
            continue
        if name in pins:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            print(f"freeze_constraints: {req.name} is not installed here; install '.[dev]' first", file=sys.stderr)
            return 1
        pins[name] = dist.version
        for sub in dist.requires or []:
            r = Requirement(sub)
            if r.marker is None or any(r.marker.evaluate({"extra": e}) for e in ("", *req.extras)):
                # decided here, with the parent's extras ("mkdocstrings[python]" -> mkdocstrings-python;
                # extra == "python"): not to be judged again against the dependency's own extras
                r.marker = None
                todo.append(r)
    py = f"{sys.version_info.major}.{sys.version_info.minor}"
    print(f"# Exact versions of imgpipe's dependency tree, frozen on Python {py} (where fixtures/golden/ was made).")
    print("# Used by scripts/setup.sh (pip install -c constraints.txt). Update: see CONTRIBUTING.md, 'Refreezing constraints.txt'.")
    print("# Made by: .venv/bin/python scripts/freeze_constraints.py > constraints.txt")
    for name in sorted(pins):
        print(f'{name}=={pins[name]}; python_version == "{py}"')
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
