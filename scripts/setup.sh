#!/usr/bin/env bash
# One set-up path for a fresh Debian 12 machine with Python >= 3.11:
# apt prerequisites, a .venv in the repository root, the package with its test extras.
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(
  libusb-1.0-0          # open3d needs it at import
  libgl1 libgomp1       # open3d / opencv runtime libraries
  build-essential make  # firmware host build (unit tests + emulator)
  gcc-arm-none-eabi     # firmware cross-build for the Teensy 3.2 (Cortex-M4)
  aravis-tools          # arv-fake-gv-camera: a real GigE Vision peer for tests
  systemd               # systemd-analyze verify of the unit file
  openssl               # scripts/make_test_ca.sh (mTLS test certificates)
)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

PY=${PYTHON:-python3}
"$PY" -c 'import sys; assert sys.version_info >= (3, 11), "Python >= 3.11 required"'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
echo "set-up done: .venv ready (activate with: source .venv/bin/activate)"
