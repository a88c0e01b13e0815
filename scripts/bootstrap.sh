#!/usr/bin/env bash
# Create the virtual environment with the pinned stack. Usage: bootstrap.sh PYTHON VENV
set -euo pipefail
PYTHON=${1:-python3}
VENV=${2:-.venv}

if ! command -v "$PYTHON" >/dev/null; then
  echo "bootstrap: $PYTHON not found; install Python 3.11 (Debian: apt-get install python3 python3-venv)" >&2
  exit 1
fi
ver=$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
if [ "$ver" != "3.11" ]; then
  echo "bootstrap: $PYTHON is Python $ver; poppy_ctrl's pinned stack needs Python 3.11" >&2
  exit 1
fi
# Debian's python3 ships venv without ensurepip unless python3-venv is installed.
if ! "$PYTHON" -c 'import ensurepip, venv' >/dev/null 2>&1; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    apt-get update -q && apt-get install -y -q python3-venv
  else
    echo "bootstrap: the venv module is missing; run: sudo apt-get install python3-venv" >&2
    exit 1
  fi
fi
"$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -c constraints.txt -e ".[qp,bench,dev,sim,robot,cluster]"
# pypot and poppy-humanoid (pinned in constraints.txt) without their declared dependencies (see `robot`).
"$VENV/bin/python" -m pip install -q --no-deps -c constraints.txt pypot poppy-humanoid
# The viewer's browser tests drive Debian's headless chromium through Playwright (never `playwright install`).
if [ ! -x /usr/bin/chromium ]; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium
  else
    echo "bootstrap: /usr/bin/chromium is missing (the viewer's browser tests skip); run: sudo apt-get install chromium" >&2
  fi
fi
# The walk tracker's Gauss-Newton step is compiled to C once per machine (poppy_ctrl/codegen.py); without a
# C compiler CasADi's virtual machine evaluates it instead (the same walks, generated ~2x slower).
if ! command -v "${CC:-cc}" >/dev/null; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q gcc libc6-dev
  else
    echo "bootstrap: no C compiler (walks are generated more slowly); run: sudo apt-get install gcc" >&2
  fi
fi
