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

# Test and report tooling only (never linked into the product): numpy for the demo
# report; pydicom and itk-rtk as independent readers and references in the tests.
PY=${PYTHON:-python3}
if command -v "$PY" >/dev/null 2>&1; then
  if ! "$PY" -m pip --version >/dev/null 2>&1; then
    echo "setup: installing pip"
    $SUDO apt-get install -y -qq --no-install-recommends python3-pip >/dev/null || true
  fi
  # A system Python that refuses pip (PEP 668) gets the packages in the user's site.
  pip_install() { "$PY" -m pip install -q "$@" 2>/dev/null || "$PY" -m pip install -q --user --break-system-packages "$@"; }
  if ! "$PY" -c "import pydicom, numpy" >/dev/null 2>&1; then
    echo "setup: installing pydicom and numpy"
    pip_install pydicom numpy || echo "setup: warning: pydicom/numpy not installed; python checks will skip"
  fi
  if ! "$PY" -c "from itk import RTK" >/dev/null 2>&1; then
    echo "setup: installing itk-rtk (reference for the tests)"
    pip_install itk-rtk || echo "setup: warning: itk-rtk not installed; RTK reference checks will skip"
  fi
fi
echo "setup: done"
