#!/usr/bin/env bash
# The main job on the built-in synthetic breathing acquisition: installs what is
# missing, builds ct4d, then runs every stage:
#   phantom (writes a real OBI acquisition folder) -> ingest -> sort -> FDK of the
#   full scan (the prior) and of each phase -> restore of each phase (the prior deformed
#   onto the phase's views) -> DICOM CT series of the restored phases -> report.
#   scripts/demo.sh [OUT_DIR] [PRESET]      (defaults: out/demo, small)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
OUT=${1:-out/demo}
PRESET=${2:-small}
BUILD_DIR=${BUILD_DIR:-build}

bash scripts/setup.sh
cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$BUILD_DIR" -j "$(nproc)" --target ct4d
CT4D="$ROOT/$BUILD_DIR/bin/ct4d"

rm -rf "$OUT"
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
LOG="$OUT/demo.log"
step() { echo "demo: $*"; }
ms() { echo $(( $(date +%s%N) / 1000000 )); }
t0=$(ms)
timed() {  # name, command...
  local name=$1; shift
  local a
  a=$(ms)
  "$@" >> "$LOG" 2>&1 || { echo "demo: $name failed; see $LOG" >&2; tail -5 "$LOG" >&2; exit 1; }
  echo "$name $(( $(ms) - a ))" >> "$OUT/timings.txt"
}

step "1/7 phantom ($PRESET) -> $OUT/acquisition"
timed phantom "$CT4D" phantom --preset "$PRESET" --out "$OUT/acquisition"

step "2/7 ingest"
timed ingest "$CT4D" ingest "$OUT/acquisition" --out "$OUT/ingested"

step "3/7 sort"
timed sort "$CT4D" sort "$OUT/ingested" --out "$OUT/sorted"

# Reconstruct on the truth grid so the report compares voxel for voxel.
GRID=$(python3 scripts/report.py --fdk-grid "$OUT/acquisition/truth/phase_00.mha")
BINS=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['bins'])" "$OUT/sorted/sort.json")

step "4/7 FDK of the full scan (the prior)"
mkdir -p "$OUT/recon"
# shellcheck disable=SC2086
timed fdk_prior "$CT4D" $GRID fdk "$OUT/ingested" --out "$OUT/recon/prior.mha"

step "5/7 FDK of each of the $BINS phases"
PHASES=()
for ((k = 0; k < BINS; k++)); do
  f=$(printf '%s/recon/phase_%02d.mha' "$OUT" "$k")
  # shellcheck disable=SC2086
  timed "fdk_phase_$k" "$CT4D" $GRID fdk "$OUT/ingested" --phases "$OUT/sorted/phases.csv" --phase "$k" --out "$f"
  PHASES+=("$f")
done

step "6/7 restore of each of the $BINS phases from the prior"
RESTORED=()
for ((k = 0; k < BINS; k++)); do
  f=$(printf '%s/recon/restored_%02d.mha' "$OUT" "$k")
  d=$(printf '%s/recon/dvf_%02d.mha' "$OUT" "$k")
  timed "restore_phase_$k" "$CT4D" restore "$OUT/ingested" --phases "$OUT/sorted/phases.csv" --phase "$k" \
    --prior "$OUT/recon/prior.mha" --out "$f" --dvf "$d"
  RESTORED+=("$f")
done

step "7/7 DICOM export of the restored phases and report"
timed export "$CT4D" export --out "$OUT/dicom" --prior "$OUT/recon/prior.mha" "${RESTORED[@]}"
echo "total $(( $(ms) - t0 ))" >> "$OUT/timings.txt"
python3 scripts/report.py "$OUT"
echo "demo: done in $(( ($(ms) - t0) / 1000 )) s. Report: $OUT/REPORT.md; DICOM: $OUT/dicom; log: $LOG"
