#!/bin/bash
# One call on the GPU machine comparing the exact back projection's modes (the restore's
# adjoint): the recon CUDA tests (the tiled modes' adjoint test among them), the device
# projector's and the restore's CUDA tests under the last of MODES, then bench_restore at
# 256^3 and 512 x 512 x 200 and bench_recon_gpu's projector pair under each of MODES,
# alternating, two rounds. A mode is B, B:F or B:F:S, CT4D_BACK_MODE=B (0..3),
# CT4D_FORWARD_TILED=F (0 or 1, default 1) and CT4D_BACK_FIXED=S (mode 3's fixed-point
# sums, 0 or 1, default 1); default MODES "2:0 3:1": the untiled pair and
# the tiled pair (the default). Logs go to $OUT. (The register variants B 4 and F 2
# measured slower on an H200 on 2026-12-24 and were removed, as were the float brick of
# mode 3 and the forward's weighted-sum samples, measured against their replacements
# that day: bench/RESULTS.md.)
#   BUDGET=560 [MODES="2:0 3:1"] [PROFILE=1] [ARCHIVE=bench/device-bundle.tar.xz] bash bench/run_gpu_backmode.sh
# (ARCHIVE: the programs come built in the bundle's bin/, EXTRA of make_device_bundle.sh;
# a bin/bench_restore_base there, bench_restore of the commit to compare against, runs
# beside bench_restore under each mode, alternating, as "base").
set -o pipefail
BUDGET=${BUDGET:-560}
MODES=${MODES:-2:0 3:1}
LAST=${MODES##* }
# env_of B[:F]: the environment of that mode.
env_of() {
  local b f=1 s=1
  IFS=: read -r b f s <<< "$1"
  echo "CT4D_BACK_MODE=$b CT4D_FORWARD_TILED=${f:-1} CT4D_BACK_FIXED=${s:-1}"
}
BUILD_LIMIT=$((BUDGET - 60))
source bench/gpu_common.sh
PROGS="ct4d_recon_tests ct4d_device_projector_tests ct4d_restore_tests bench_restore bench_recon_gpu"
core_programs /tmp/ct4d-backmode $PROGS
status=0
t() { local name=$1 lim=$2; shift 2; timeout "$lim" "$@" >> "$OUT/tests.log" 2>&1; local rc=$?; echo "$name: exit $rc" >> "$S"; [ $rc = 0 ] || status=2; }
RC=$(find $B -name ct4d_recon_tests -type f | head -1)
DP=$(find $B -name ct4d_device_projector_tests -type f | head -1)
RT=$(find $B -name ct4d_restore_tests -type f | head -1)
BR=$(find $B -name bench_restore -type f | head -1)
BG=$(find $B -name bench_recon_gpu -type f | head -1)
BB=$(find $B -name bench_restore_base -type f | head -1)
F='*cuda*:*Cuda*:*CUDA*'
t "recon CUDA tests" 120 "${L[@]}" "$RC" --gtest_filter="$F"
t "device projector tests, mode $LAST" 60 env $(env_of "$LAST") "${L[@]}" "$DP"
t "restore CUDA tests, mode $LAST" 150 env $(env_of "$LAST") "${L[@]}" "$RT" --gtest_filter="$F"
grep -E "^\[  (PASSED|FAILED) |Failure|Expected|Which is|TiledBack" "$OUT/tests.log" >> "$S"
for round in 1 2; do
  for mode in $MODES; do
    echo "== mode $mode, round $round" >> "$OUT/bench_restore.log"
    env $(env_of "$mode") timeout 60 "${L[@]}" "$BR" cuda 256 256 256 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
    env $(env_of "$mode") timeout 60 "${L[@]}" "$BR" cuda 512 512 200 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
    if [ -n "$BB" ]; then
      echo "== base, mode $mode, round $round" >> "$OUT/bench_restore.log"
      env $(env_of "$mode") timeout 60 "${L[@]}" "$BB" cuda 256 256 256 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
      env $(env_of "$mode") timeout 60 "${L[@]}" "$BB" cuda 512 512 200 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
    fi
  done
done
grep -E "^== |forward projection|adjoint|one NLCG|^restore:|restored NCC|restore benchmark on" "$OUT/bench_restore.log" >> "$S"
for mode in $MODES; do
  echo "== mode $mode" >> "$OUT/bench_recon.log"
  env $(env_of "$mode") timeout 150 "${L[@]}" "$BG" 3 >> "$OUT/bench_recon.log" 2>&1 || status=2
done
grep -E "^== |exact adjoint|exact trilinear" "$OUT/bench_recon.log" >> "$S"
# PROFILE=1: Nsight Compute's view of the pair's kernels at 256^3 under the last mode
# (speed of light, occupancy, warp stalls), where the image has ncu and may read counters.
if [ "${PROFILE:-0}" = 1 ]; then
  if command -v ncu > /dev/null; then
    env $(env_of "$LAST") timeout 150 ncu --kernel-name regex:'tiled_kernel' --launch-skip 2 --launch-count 2 \
      --section SpeedOfLight --section Occupancy --section WarpStateStats --section MemoryWorkloadAnalysis --section InstructionStats --section SchedulerStats \
      "${L[@]}" "$BR" cuda 256 256 256 680 512 384 1 > "$OUT/ncu.log" 2>&1
    echo "ncu: exit $?" >> "$S"
  else
    echo "ncu: not in this image" >> "$S"
  fi
fi
cat "$S"
exit $status
