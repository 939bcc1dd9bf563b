#!/usr/bin/env bash
# Installs every build and test dependency of ct4d from Debian packages and PyPI.
# Idempotent: quick when everything is present.
set -euo pipefail

PKGS=(cmake ninja-build g++ pkg-config
  libinsighttoolkit5-dev libfftw3-dev libgdcm-tools
  libdcmtk-dev dcmtk
  libopencv-dev
  libboost-program-options-dev libboost-system-dev libboost-filesystem-dev
  libgtest-dev libgmock-dev
  libyaml-cpp-dev libspdlog-dev libcli11-dev nlohmann-json3-dev
  dicom3tools plastimatch)

missing=()
for p in "${PKGS[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi

if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${#missing[@]} Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "setup: all Debian packages present"
fi

# Test tooling only (never linked into the product).
PY=${PYTHON:-python3}
if command -v "$PY" >/dev/null 2>&1; then
  if ! "$PY" -c "import pydicom, numpy" >/dev/null 2>&1; then
    echo "setup: installing pydicom and numpy for the tests"
    "$PY" -m pip install -q pydicom numpy || echo "setup: warning: pip install failed; python checks will skip"
  fi
  # RTK as an independent reference for the geometry and FDK tests.
  if ! "$PY" -c "from itk import RTK" >/dev/null 2>&1; then
    echo "setup: installing itk-rtk (reference for the tests)"
    "$PY" -m pip install -q itk-rtk || echo "setup: warning: itk-rtk not installed; RTK reference checks will skip"
  fi
fi
echo "setup: done"
