#!/bin/bash
# After bench/run_gpu_pipeline.sh on the same GPU machine: `ct4d run` again on its
# acquisition (in WORK_DIR, default /tmp/ct4d-pipeline) once per settings string, each from
# scratch into its own folder, and one line of figures per run against the first run's
# report (bench/compare_runs.py), to compare restore settings at 512 x 512 x 200 on the card.
#   [REFERENCE=gpu-logs/report.json] [GRID="xy z sxy sz"] [DEVICE=cpu] bash bench/run_gpu_compare.sh "restore.mass_preserving=true" ["k=v k2=v2" ...]
set -o pipefail
W=${WORK_DIR:-/tmp/ct4d-pipeline}
OUT=${OUT:-$PWD/gpu-logs}
mkdir -p "$OUT"
S="$OUT/compare.txt"
source bench/gpu_bundle.sh
[ -d "$W/acq" ] && [ -x "$W/ct4d-bundle/ct4d" ] || { echo "no acquisition or bundle in $W: run bench/run_gpu_pipeline.sh first" | tee -a "$S"; exit 1; }
bundle_paths
export DCMDICTPATH="$BD/share/dicom.dic:$BD/share/private.dic"
export CT4D_REPORT_SCRIPT="$PWD/scripts/report.py"
read -r gxy gz gsxy gsz <<< "${GRID:-512 200 0.5 1}"
GRID=(--set fdk.size_xy=$gxy --set fdk.size_z=$gz --set fdk.spacing_xy_mm=$gsxy --set fdk.spacing_z_mm=$gsz)
runs=()
[ -n "${REFERENCE:-}" ] && [ -f "$REFERENCE" ] && runs+=("$REFERENCE")
status=0
n=0
for settings in "$@"; do
  n=$((n + 1))
  args=()
  for kv in $settings; do args+=(--set "$kv"); done
  rm -rf "$W/cmp$n"
  timeout "${RUN_LIMIT:-240}" "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$BD/ct4d" --device "${DEVICE:-cuda}" "${args[@]}" \
    run "$W/acq" --out "$W/cmp$n" "${GRID[@]}" > "$OUT/cmp$n.log" 2>&1
  rc=$?
  echo "run $n ($settings): exit $rc" | tee -a "$S"
  [ $rc = 0 ] || { status=1; tail -5 "$OUT/cmp$n.log" >> "$S"; }
  cp "$W/cmp$n/report.json" "$OUT/report_cmp$n.json" 2>/dev/null && runs+=("$OUT/report_cmp$n.json")
  rm -f "$OUT/cmp$n.log"
  rm -rf "$W/cmp$n"  # the disk holds few runs of this size
done
python3 bench/compare_runs.py "${runs[@]}" >> "$S" 2>&1
cat "$S"
exit $status
