#!/usr/bin/env bash
# Installs what is missing, builds ct4d and runs the whole test suite.
#   scripts/test.sh            full build (CPU + CUDA compiled where nvcc exists), all tests
#   BUILD_DIR=... JOBS=... scripts/test.sh
# GPU tests skip where no GPU answers.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${BUILD_DIR:-build}
JOBS=${JOBS:-$(nproc)}

bash scripts/setup.sh
cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release
cmake --build "$BUILD_DIR" -j "$JOBS"
cd "$BUILD_DIR"
ctest -j "$JOBS" --output-on-failure --timeout 900
