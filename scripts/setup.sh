#!/usr/bin/env bash
# Set up imgpipe on a fresh machine: a virtual environment in .venv with the
# package and its dev extras (every optional extra plus the test tools), at the
# versions in constraints.txt. With --test, also Chromium (Debian's package) for
# the report's browser test, when run as root on Debian/Ubuntu.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
# constraints.txt pins the whole dependency tree (OpenCV's SIFT decides the
# regression goldens) on the Python it was frozen with; other versions resolve freely.
# IMGPIPE_EXTRAS=all (or camera,robot,...) installs a cell PC without the test tools.
.venv/bin/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[${IMGPIPE_EXTRAS:-dev}]"
# An editable install is not byte-compiled (pip compiles only what it copies): compile it here, so that no
# process (every `imgpipe` command, every pool worker) compiles the package again where PYTHONDONTWRITEBYTECODE is set.
.venv/bin/python -m compileall -q imgpipe >/dev/null
pinned=$(.venv/bin/python -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
if ! grep -q "python_version == \"$pinned\"" constraints.txt; then
  echo "setup: note: constraints.txt has no pins for Python $pinned; dependencies resolved unpinned (goldens may differ)"
fi
# The digital twin's renderer (imgpipe.sim, the [sim] extra) needs EGL and Mesa's OpenGL drivers.
if ! ldconfig -p 2>/dev/null | grep -q "libEGL_mesa.so.0" || [ -z "$(ls /usr/lib/*/dri/swrast_dri.so 2>/dev/null)" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing libegl1 libegl-mesa0 libgl1-mesa-dri (Debian packages) for the sim renderer"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null
  else
    echo "setup: EGL/Mesa not found and not root: the sim renderer will not run (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"
  fi
fi
if [ "${1:-}" = "--test" ]; then
  if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      echo "setup: installing chromium (Debian package) for the report's browser test"
      DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
    else
      echo "setup: chromium not found and not root: the browser test will be skipped (apt-get install chromium)"
    fi
  fi
fi
echo "setup: ok (.venv/bin/imgpipe)"
