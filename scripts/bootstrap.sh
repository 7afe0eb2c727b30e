#!/usr/bin/env bash
# Set up everything `make demo` and `make test` need on a Debian machine with Python 3.11:
# system packages (libusb-1.0-0 for Open3D; Node.js for the viewer page's bundled three.js and
# the glTF validator), a virtual environment in .venv, the project, and web/'s npm packages.
# `bootstrap.sh test` also installs what the tests drive for real: Chromium (the viewer page,
# headless), Blender (its glTF importer reads the rig), Xvfb and Mesa's Vulkan drivers (the rerun
# viewer's screenshot).
# Re-running is cheap: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."
MODE=${1:-demo}

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3; do
    if command -v "$c" >/dev/null 2>&1; then PY=$c; break; fi
  done
fi
if [ -z "$PY" ] || ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info[:2] >= (3, 11) else 1)'; then
  echo "bootstrap: Python 3.11 or newer is needed (set PYTHON=/path/to/python3.11)" >&2
  exit 1
fi

# System packages: Open3D needs libusb-1.0; creating a venv on Debian needs python3-venv.
need=()
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then need+=(libusb-1.0-0); fi
if [ ! -x .venv/bin/python ] && ! "$PY" -c 'import ensurepip, venv' >/dev/null 2>&1; then
  need+=("python3-venv")
fi
command -v node >/dev/null 2>&1 || need+=(nodejs)
command -v npm >/dev/null 2>&1 || need+=(npm)
if [ "$MODE" = test ]; then
  command -v chromium >/dev/null 2>&1 || need+=(chromium)
  command -v blender >/dev/null 2>&1 || need+=(blender)
  /usr/bin/python3 -c 'import numpy' >/dev/null 2>&1 || need+=(python3-numpy)  # Blender's
  command -v xvfb-run >/dev/null 2>&1 || need+=(xvfb xauth)
  [ -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] || [ -n "$(ls /usr/share/vulkan/icd.d/lvp_icd.*.json 2>/dev/null)" ] \
    || need+=(mesa-vulkan-drivers)
fi
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then SUDO=""
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO="sudo"
  else
    echo "bootstrap: missing system packages: ${need[*]}" >&2
    echo "bootstrap: install them as root, then run this again:  sudo apt-get install -y ${need[*]}" >&2
    exit 1
  fi
  echo "bootstrap: installing system packages: ${need[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv with $PY"
  "$PY" -m venv .venv
fi
stamp=.venv/.facerecon-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "bootstrap: installing the project and its dependencies into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[dev,mediapipe]'
  # mediapipe without its dependencies: they would replace the headless OpenCV with
  # opencv-contrib-python and pull jax; its runtime needs come with the [mediapipe] extra.
  .venv/bin/python -m pip install -q --no-deps 'mediapipe==0.10.14'
  touch "$stamp"
fi
.venv/bin/python -c 'import open3d, pymeshlab, rerun, cv2, mediapipe' \
  || { echo "bootstrap: the installed packages do not import (see above)" >&2; exit 1; }

# web/: three.js (bundled into OUT/viewer.html), esbuild (the bundler), the glTF validator.
# Installed when web/package-lock.json's content differs from what was installed last (its hash
# is kept in web/node_modules/.facerecon-lock), not by file times: a fresh checkout is no reason.
lock_sum=$(sha1sum web/package-lock.json | cut -d' ' -f1)
if [ "$(cat web/node_modules/.facerecon-lock 2>/dev/null)" != "$lock_sum" ]; then
  echo "bootstrap: installing web/'s npm packages"
  (cd web && npm ci --no-audit --no-fund --loglevel=error) \
    || { echo "bootstrap: npm ci in web/ failed (see above)" >&2; exit 1; }
  echo "$lock_sum" > web/node_modules/.facerecon-lock
fi
if [ -f web/viewer.js ] && { [ ! -f web/dist/viewer.bundle.js ] || [ web/viewer.js -nt web/dist/viewer.bundle.js ] \
    || [ web/node_modules/.facerecon-lock -nt web/dist/viewer.bundle.js ]; }; then
  (cd web && npm run --silent build >/dev/null) \
    || { echo "bootstrap: building web/dist/viewer.bundle.js failed (see above)" >&2; exit 1; }
fi
