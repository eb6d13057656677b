#!/usr/bin/env bash
# Create (or reuse) .venv/ in the repository root and install nlosnet with all extras.
#
# - torch is pinned to the CPU build (constraints.txt) *before* anything else, so that no
#   package pulls a multi-GB CUDA build from PyPI;
# - libLLVM 19 (needed by Mitsuba's LLVM variants) is installed with apt-get when it is
#   missing and we are root; otherwise a warning says how to install it;
# - re-running is cheap: the install is skipped while pyproject.toml and constraints.txt
#   are unchanged (a stamp file in .venv records their hash).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

PYTHON=${PYTHON:-}
if [ -z "$PYTHON" ]; then
  for cand in python3.11 python3; do
    if command -v "$cand" >/dev/null 2>&1; then PYTHON=$cand; break; fi
  done
fi
[ -n "$PYTHON" ] || { echo "setup: no python3 found" >&2; exit 1; }

have_llvm19() {
  ldconfig -p 2>/dev/null | grep -qE 'libLLVM(-19\.so|\.so\.19)' && return 0
  ls /usr/lib/*/libLLVM-19.so* /usr/lib/*/libLLVM.so.19* >/dev/null 2>&1
}
if ! have_llvm19; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing libllvm19 (Mitsuba's LLVM variants need it)" >&2
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
  else
    echo "setup: warning: libLLVM 19 not found; Mitsuba simulation needs it (apt-get install libllvm19)" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $PYTHON" >&2
  "$PYTHON" -m venv .venv
fi

stamp=.venv/.nlosnet-setup
want=$(cat pyproject.toml constraints.txt | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! .venv/bin/python -c "import nlosnet" 2>/dev/null; then
  echo "setup: installing nlosnet[all] into .venv (torch pinned to the CPU build)" >&2
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -c constraints.txt "torch==2.13.0"
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[all]"
  echo "$want" > "$stamp"
fi
echo "setup: .venv ready" >&2
