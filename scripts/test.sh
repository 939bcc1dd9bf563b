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
ctest --test-dir "$BUILD_DIR" -j "$JOBS" --output-on-failure --timeout 900

# Every ingest parser (and core's XML reader) under AddressSanitizer and
# UndefinedBehaviorSanitizer: 100000 mutated inputs per parser, plus the ingest unit
# tests. CT4D_SKIP_SANITIZE=1 skips this part.
if [ "${CT4D_SKIP_SANITIZE:-0}" != "1" ]; then
  SAN_DIR=${SAN_DIR:-build-fuzz}
  cmake -S . -B "$SAN_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release -DCT4D_INGEST_FUZZ_SANITIZE=ON -DCT4D_WITH_CUDA=OFF
  cmake --build "$SAN_DIR" -j "$JOBS" --target ct4d_ingest_fuzz_asan ct4d_ingest_tests_asan
  ctest --test-dir "$SAN_DIR" -L sanitize -j "$JOBS" --output-on-failure --timeout 900
fi
