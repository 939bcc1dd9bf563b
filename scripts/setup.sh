#!/usr/bin/env bash
# Installs every build and test dependency of ct4d from Debian packages and PyPI.
# Idempotent: quick when everything is present.
set -euo pipefail

PKGS=(cmake ninja-build g++ pkg-config
  libinsighttoolkit5-dev libfftw3-dev libgdcm-tools
  libdcmtk-dev dcmtk
  libopencv-dev
  libboost-dev libboost-program-options-dev libboost-system-dev libboost-filesystem-dev
  libgtest-dev libgmock-dev
  libyaml-cpp-dev libspdlog-dev libcli11-dev nlohmann-json3-dev libxxhash-dev
  dicom3tools plastimatch orthanc)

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
# report; pydicom and itk-rtk as independent readers and references in the tests. The
# tests need them (CI fails without them), so a failed install stops setup here, loudly.
# CT4D_SKIP_REFERENCES=1 skips them on a machine that cannot reach PyPI: the reference
# tests then skip (and fail where CI=true or CT4D_REQUIRE_REFERENCES=1).
fail() { echo "setup: ERROR: $*" >&2; exit 1; }
PY=${PYTHON:-python3}
if [ "${CT4D_SKIP_REFERENCES:-0}" = 1 ]; then
  echo "setup: WARNING: CT4D_SKIP_REFERENCES=1: pydicom, numpy and itk-rtk not checked; the reference tests will skip" >&2
else
  command -v "$PY" >/dev/null 2>&1 || fail "no $PY: the test references (pydicom, numpy, itk-rtk) need Python 3 (or set PYTHON)"
  if ! "$PY" -m pip --version >/dev/null 2>&1; then
    echo "setup: installing pip"
    $SUDO apt-get install -y -qq --no-install-recommends python3-pip >/dev/null || fail "could not install python3-pip"
  fi
  # A system Python that refuses pip (PEP 668) gets the packages in the user's site.
  pip_install() { "$PY" -m pip install -q "$@" 2>/dev/null || "$PY" -m pip install -q --user --break-system-packages "$@"; }
  installed=0
  if ! "$PY" -c "import pydicom, numpy" >/dev/null 2>&1; then
    echo "setup: installing pydicom and numpy"
    installed=1
    pip_install pydicom numpy || fail "could not install pydicom and numpy with $PY -m pip (CT4D_SKIP_REFERENCES=1 skips them)"
  fi
  if ! "$PY" -c "from itk import RTK" >/dev/null 2>&1; then
    echo "setup: installing itk-rtk (reference for the tests)"
    installed=1
    pip_install itk-rtk || fail "could not install itk-rtk with $PY -m pip (CT4D_SKIP_REFERENCES=1 skips it)"
  fi
  # Installed is not enough: each must import, with the interpreter the tests use.
  if [ "$installed" = 1 ]; then
    err=$("$PY" -c "import pydicom, numpy; from itk import RTK" 2>&1) ||
      fail "the test references do not import with $PY after installing them: $(echo "$err" | tail -1)"
  fi
  echo "setup: references present (pydicom, numpy, itk-rtk)"
fi
echo "setup: done"
