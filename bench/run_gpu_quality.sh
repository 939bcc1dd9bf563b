#!/bin/bash
# One call on the GPU machine: the restore's quality on the `small` phantom at 2 mm
# against each phase's ceiling, for several restore settings on one acquisition. The
# phantom with its ceiling (`truth_ceiling=true`: the FDK of all views with the breathing
# frozen at each phase), then `ct4d --device cuda run` once per item of CONFIGS (items
# separated by ";", each a list of --set key=value, "" the defaults), sharing one work
# folder so that only the restores are redone; bench/compare_runs.py's lines per run and
# per phase go to $OUT/summary.txt, the runs' logs to $OUT/runs.log, and the REPORT.md and
# coronal picture of run KEEP_RUN (0, 1, ...) beside them. Before the runs, the restore's CUDA
# tests and bench_restore at 256^3 and 512 x 512 x 200 (the bundle's bin/, when there).
#   here:  EXTRA="build-cuda/tests/restore/ct4d_restore_tests build-cuda/bench/bench_restore" \
#            bash bench/make_device_bundle.sh
#   there: carry ["bench/device-bundle.tar.xz"]:
#          CONFIGS="; --set restore.refine_iterations=10" bash bench/run_gpu_quality.sh
# PRESET (default small) picks the phantom and PHANTOM_SET adds its settings (e.g.
# "--set ct_pixel_mm=2"); SKIP_TESTS=1 and SKIP_BENCH=1 leave out the tests and the
# benchmark (a second preset in the same call).
# Exit status: 1 when the bundle does not start or the phantom fails, 2 when a test or a
# run fails, 0 otherwise.
set -o pipefail
source bench/gpu_common.sh  # OUT, S (the card, the commit, the date)
ARCHIVE=${ARCHIVE:-bench/device-bundle.tar.xz}
W=${WORK_DIR:-/tmp/ct4d-quality}
source bench/gpu_bundle.sh
unpack_bundle || exit 1
export DCMDICTPATH="$BD/share/dicom.dic:$BD/share/private.dic"
export CT4D_REPORT_SCRIPT="$PWD/scripts/report.py"
bundled "$BD/ct4d" --version >> "$S" 2>&1 || { echo "the bundle does not start (library path $LP)" | tee -a "$S"; exit 1; }
status=0
if [ -x "$BD/bin/ct4d_restore_tests" ] && [ -z "${SKIP_TESTS:-}" ]; then
  timeout "${TEST_LIMIT:-200}" "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$BD/bin/ct4d_restore_tests" \
    --gtest_filter="${TEST_FILTER:-*cuda*:*Cuda*:*CUDA*}" > "$OUT/tests.log" 2>&1
  rc=$?
  echo "restore CUDA tests: exit $rc" >> "$S"
  grep -E "^\[  (PASSED|FAILED) |Failure|Expected|Which is|^refine|^ncc" "$OUT/tests.log" >> "$S"
  [ $rc = 0 ] || status=2
fi
if [ -x "$BD/bin/bench_restore" ] && [ -z "${SKIP_BENCH:-}" ]; then  # the clinical path's iteration and whole restore, with and without the refinement
  for g in "256 256 256" "512 512 200"; do
    # shellcheck disable=SC2086
    timeout 120 "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$BD/bin/bench_restore" cuda $g 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
  done
  grep -E "one NLCG|^image refinement|^restore|restored NCC|restore benchmark on" "$OUT/bench_restore.log" >> "$S"
fi
t=$(date +%s)
timeout 300 "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$BD/ct4d" phantom --preset "${PRESET:-small}" \
  --set truth_ceiling=true ${PHANTOM_SET:-} --out "$W/acq" > "$OUT/phantom.log" 2>&1 || { tail -20 "$OUT/phantom.log" | tee -a "$S"; exit 1; }
echo "phantom ${PRESET:-small} ${PHANTOM_SET:-}: $(( $(date +%s) - t )) s" >> "$S"
i=0
IFS=';' read -ra items <<< "${CONFIGS:-}"
[ ${#items[@]} -gt 0 ] || items=("")
for c in "${items[@]}"; do
  t=$(date +%s)
  # shellcheck disable=SC2086  # each item is a list of options
  timeout "${RUN_LIMIT:-240}" "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$BD/ct4d" --device cuda $c run "$W/acq" \
    --out "$W/run$i" --work "$W/work" > "$OUT/run$i.log" 2>&1
  rc=$?
  echo "run $i [${c:-defaults}]: exit $rc after $(( $(date +%s) - t )) s" >> "$S"
  [ $rc = 0 ] || { status=2; tail -5 "$OUT/run$i.log" >> "$S"; }
  cat "$OUT/run$i.log" >> "$OUT/runs.log" && rm -f "$OUT/run$i.log"  # few files come back: one log for every run
  if [ "${KEEP_RUN:-}" = "$i" ]; then  # this run's report and its coronal picture
    cp "$W/run$i/REPORT.md" "$OUT/REPORT_run$i.md" 2>/dev/null
    cp "$W/run$i/report_coronal.png" "$OUT/coronal_run$i.png" 2>/dev/null
  fi
  python3 bench/compare_runs.py --phases "$W/run$i" >> "$S" 2>&1
  i=$((i + 1))
done
exit $status
