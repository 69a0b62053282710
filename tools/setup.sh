#!/usr/bin/env bash
# Set up everything ChuteScope needs on a Debian/Ubuntu machine with Python 3.11:
# the system library open3d loads (libusb-1.0), Debian's Blender and Xvfb for the GUI tests,
# Debian's Chromium for the report's browser test, a virtual environment in .venv with the pinned
# packages, and the .pth line that makes the checkout importable as `chutescope`.
# Safe to run again: it does only what is missing or out of date.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
say() { [ "${CHUTESCOPE_QUIET:-0}" = 1 ] || echo "setup: $*" >&2; }

as_root() {
  if [ "$(id -u)" = 0 ]; then "$@"
  elif command -v sudo >/dev/null 2>&1; then sudo "$@"
  else echo "setup: need root for: $* — run it as root, then run this again" >&2; exit 1
  fi
}

apt_install() {
  say "installing Debian packages: $*"
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

PY="${CHUTESCOPE_PYTHON:-}"
if [ -z "$PY" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null 2>&1 && \
       "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      PY="$(command -v "$candidate")"; break
    fi
  done
fi
if [ -z "$PY" ]; then
  echo "setup: Python 3.11 is needed (bpy 5.0.1 is built for it); install python3.11 and run again" >&2
  exit 1
fi

# open3d dlopens libusb-1.0 at import
if ! ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null; then   # not -q: an early exit SIGPIPEs ldconfig, and pipefail reads that as absent
  command -v apt-get >/dev/null 2>&1 || { echo "setup: install libusb-1.0 (needed by open3d)" >&2; exit 1; }
  apt_install libusb-1.0-0
fi

# the GUI tests run Debian's Blender (3.4) in a real window under Xvfb
if ! command -v blender >/dev/null 2>&1 || ! command -v xvfb-run >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1; then
    apt_install --no-install-recommends blender xvfb xauth
  else
    say "no apt-get: install Blender and Xvfb (xvfb-run) yourself, or the GUI tests are skipped"
  fi
fi

# the report test opens report.html in Debian's headless Chromium (tests/core/report/test_report.py)
if ! command -v chromium >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1; then
    apt_install --no-install-recommends chromium
  else
    say "no apt-get: install Chromium (a chromium command) yourself, or the report's browser test is skipped"
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  if ! "$PY" -c 'import ensurepip, venv' 2>/dev/null; then
    apt_install python3.11-venv || apt_install python3-venv
  fi
  say "creating $VENV"
  "$PY" -m venv "$VENV"
fi

# reinstall whenever requirements.txt or requirements.lock changes (their hash is the stamp); pip itself
# goes to its pin in the lock first (tools/lock.py writes the lock; tests/core/front_doors/test_lock.py
# checks the venv against it)
STAMP="$VENV/.chutescope-requirements"
WANT="$(cat "$ROOT/requirements.txt" "$ROOT/requirements.lock" | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
  say "installing pinned packages (first time: several minutes, ~1.5 GB)"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip -c "$ROOT/requirements.lock"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r "$ROOT/requirements.txt" -c "$ROOT/requirements.lock"
  echo "$WANT" > "$STAMP"
fi

# `import chutescope` from this checkout, for the CLI, the tests and worker processes
"$VENV/bin/python" - "$ROOT" <<'PY'
import sys, sysconfig
from pathlib import Path
site = Path(sysconfig.get_paths()["purelib"])
(site / "_chutescope_checkout.py").write_text(f"""\"\"\"Written by tools/setup.sh: this checkout is the package `chutescope`.\"\"\"
import importlib.util
import sys

ROOT = {sys.argv[1]!r}
if "chutescope" not in sys.modules:
    _spec = importlib.util.spec_from_file_location("chutescope", ROOT + "/__init__.py",
                                                   submodule_search_locations=[ROOT])
    sys.modules["chutescope"] = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(sys.modules["chutescope"])
""")
(site / "chutescope_checkout.pth").write_text("import _chutescope_checkout\n")
PY
