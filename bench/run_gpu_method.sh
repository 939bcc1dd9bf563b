#!/bin/bash
# One call on the GPU machine: the method's own experiment (tests/restore/
# method_experiment_test.cpp: a Shepp-Logan slice stacked to 3D, its lungs shrunk, coronal
# arcs of 20 and 40 degrees) on the card, at its committed settings and then at each item
# of SWEEP (items separated by ";", each a list of the test's knobs, VAR=value separated
# by spaces). Each item's TS lines go to $OUT/summary.txt, the whole output to
# $OUT/method.log.
#   here:  EXTRA="build-cuda/tests/restore/ct4d_restore_tests" bash bench/make_device_bundle.sh
#   there: carry ["bench/device-bundle.tar.xz", "COMMIT"]:
#          SWEEP="CT4D_METHOD_LEVELS=60,30,15,7.5; CT4D_METHOD_IMAGE_STEP=1" bash bench/run_gpu_method.sh
# Exit status: 1 when the bundle does not start, 2 when the committed settings' test fails.
set -o pipefail
source bench/gpu_common.sh  # OUT, S
ARCHIVE=${ARCHIVE:-bench/device-bundle.tar.xz}
core_programs /tmp/ct4d-method ct4d_restore_tests
status=0
run_item() {  # $1: the knobs (may be empty)
  local rc
  echo "== ${1:-committed settings}" | tee -a "$OUT/method.log" >> "$S"
  # shellcheck disable=SC2086  # the knobs are VAR=value words
  env $1 timeout "${ITEM_LIMIT:-300}" "${L[@]}" "$B/ct4d_restore_tests" --gtest_filter='*MethodExperiment*/cuda' \
    >> "$OUT/method.log" 2>&1
  rc=$?
  grep -E "degree arc" "$OUT/method.log" | tail -8 | sed 's/ (the method.s report: 64% at 20 degrees, 96% at 40)//' >> "$S"
  echo "exit $rc" >> "$S"
  return $rc
}
run_item "" || status=2
IFS=';' read -ra items <<< "${SWEEP:-}"
for it in "${items[@]}"; do run_item "$it"; done
exit $status
