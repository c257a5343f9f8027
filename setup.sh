#!/usr/bin/env bash
# One-time set-up of volcone on a fresh machine: an LLVM that Dr.Jit 1.5 can use, then the package.
# Safe to run again. Exits non-zero with a clear message where it cannot make the LLVM backend work.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}

have_llvm() {  # a libLLVM >= 16 in the usual places (Dr.Jit 1.5 aborts with 14/15)
  local f
  for f in /usr/lib/*/libLLVM-1[6-9]*.so* /usr/lib/*/libLLVM-[2-9][0-9]*.so* \
           /usr/lib/llvm-1[6-9]/lib/libLLVM*.so* /usr/lib/llvm-[2-9][0-9]/lib/libLLVM*.so*; do
    [ -e "$f" ] && return 0
  done
  return 1
}

if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && ! have_llvm; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "setup: installing libllvm19 (Dr.Jit's LLVM backend needs LLVM >= 16) ..."
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq libllvm19 >/dev/null || apt-get install -y -qq libllvm18 >/dev/null \
      || apt-get install -y -qq libllvm17 >/dev/null || apt-get install -y -qq libllvm16 >/dev/null || true
  fi
  if ! have_llvm; then
    echo "setup: ERROR: no libLLVM >= 16 found. Dr.Jit 1.5's LLVM backend aborts with LLVM 14/15." >&2
    echo "       Install one (Debian/Ubuntu, as root: apt-get install libllvm19) or set" >&2
    echo "       DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so (version >= 16), then run this again." >&2
    exit 1
  fi
fi

echo "setup: installing volcone and its dependencies (pip) ..."
$PY -m pip install -q --disable-pip-version-check -e ".[test]" 2>&1 | grep -v -i "warning: running pip as" || true
$PY -c "import volcone, mitsuba, drjit" || { echo "setup: ERROR: the Python install failed (see above)" >&2; exit 1; }
command -v pyenv >/dev/null 2>&1 && pyenv rehash 2>/dev/null || true  # expose the `volcone` script
$PY -m volcone doctor
