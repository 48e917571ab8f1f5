#!/usr/bin/env bash
# Idempotent setup of the independent Mitsuba 3 reference environment.
#
#   bash bench/setup_mitsuba.sh
#
# Creates bench/.venv-mitsuba (a plain venv, no system/project site packages)
# with mitsuba 3.x, usd-core and numpy, and makes sure Debian's libllvm19 is
# installed (Dr.Jit's LLVM backend, used by the llvm_ad_rgb variant, fails
# with LLVM 14-16). Writes bench/.venv-mitsuba/llvm_path with the .so path;
# bench/mitsuba_ref.py sets DRJIT_LIBLLVM_PATH from it if it is not set.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="$HERE/.venv-mitsuba"

# Pick a python: prefer Debian's /usr/bin/python3, else whatever python3 is.
PY=/usr/bin/python3
if ! [ -x "$PY" ] || ! "$PY" -c 'import venv, ensurepip' >/dev/null 2>&1; then
    PY="$(command -v python3)"
fi

# 1. LLVM 19 for Dr.Jit.
find_llvm() {
    dpkg -L libllvm19 2>/dev/null | grep -E '/libLLVM(-19)?\.so(\.[0-9.]+)?(\.1)?$' | head -n1 || true
}
LLVM_SO="$(find_llvm)"
if [ -z "$LLVM_SO" ]; then
    SUDO=""
    if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
    export DEBIAN_FRONTEND=noninteractive
    $SUDO apt-get install -y libllvm19 || { $SUDO apt-get update && $SUDO apt-get install -y libllvm19; }
    LLVM_SO="$(find_llvm)"
fi
if [ -z "$LLVM_SO" ]; then
    LLVM_SO="$(dpkg -L libllvm19 | grep -E 'libLLVM.*\.so' | head -n1)"
fi
echo "libLLVM: $LLVM_SO"

# 2. The venv.
if ! [ -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet 'mitsuba>=3.5,<4' usd-core numpy
echo "$LLVM_SO" > "$VENV/llvm_path"

# 3. Smoke test.
DRJIT_LIBLLVM_PATH="${DRJIT_LIBLLVM_PATH:-$LLVM_SO}" "$VENV/bin/python" - <<'EOF'
import mitsuba as mi, numpy, pxr.Usd
mi.set_variant("llvm_ad_rgb")
print("mitsuba", mi.__version__, "variant", mi.variant(), "numpy", numpy.__version__,
      "usd", pxr.Usd.GetVersion())
EOF
