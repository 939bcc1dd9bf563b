#!/usr/bin/env bash
# The main job on the built-in synthetic breathing acquisition: installs what is
# missing, builds ct4d, writes the phantom (a real OBI acquisition folder with its truth)
# and runs `ct4d run` on it: ingest -> sort -> FDK of the full scan (the prior) and of
# each phase -> restore of each phase -> DICOM CT series of each restored phase, and the
# report (OUT/report.json, OUT/report.html, OUT/REPORT.md) against the phantom's truth.
#   scripts/demo.sh [OUT_DIR] [PRESET] [ct4d global options...]   (defaults: out/demo, small)
# Run again, it redoes nothing; interrupted, it resumes (the work folder is OUT/run/work).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
OUT=${1:-out/demo}
PRESET=${2:-small}
shift $(( $# < 2 ? $# : 2 ))
BUILD_DIR=${BUILD_DIR:-build}

bash scripts/setup.sh
cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$BUILD_DIR" -j "$(nproc)" --target ct4d
CT4D="$ROOT/$BUILD_DIR/bin/ct4d"

mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
# The acquisition is written once per preset (the same seed gives the same acquisition).
if [ ! -f "$OUT/acquisition/phantom.json" ] || ! grep -q "\"preset\": \"$PRESET\"" "$OUT/acquisition/phantom.json"; then
  rm -rf "$OUT/acquisition" "$OUT/run"
  echo "demo: phantom ($PRESET) -> $OUT/acquisition"
  "$CT4D" phantom --preset "$PRESET" --set truth_ceiling=true --out "$OUT/acquisition"  # with each phase's ceiling
fi
echo "demo: ct4d run $OUT/acquisition --out $OUT/run"
"$CT4D" "$@" run "$OUT/acquisition" --out "$OUT/run" 2>&1 | tee "$OUT/demo.log"
echo "demo: report: $OUT/run/report.html ($OUT/run/report.json, $OUT/run/REPORT.md); DICOM: $OUT/run/dicom; log: $OUT/demo.log"
