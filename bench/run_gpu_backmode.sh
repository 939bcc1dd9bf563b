#!/bin/bash
# One call on the GPU machine comparing the exact back projection's modes (the restore's
# adjoint): the recon CUDA tests (the tiled mode's adjoint test among them), the device
# projector's and the restore's CUDA tests under CT4D_BACK_MODE=3, then bench_restore at
# 256^3 and 512 x 512 x 200 and bench_recon_gpu's projector pair under the default mode
# (2, merged cells) and the tiled mode (3), alternating. Logs go to $OUT.
#   BUDGET=560 bash bench/run_gpu_backmode.sh
set -o pipefail
BUDGET=${BUDGET:-560}
BUILD_LIMIT=$((BUDGET - 60))
source bench/gpu_common.sh
core_build ct4d_recon_tests ct4d_device_projector_tests ct4d_restore_tests bench_restore bench_recon_gpu
status=0
t() { local name=$1 lim=$2; shift 2; timeout "$lim" "$@" >> "$OUT/tests.log" 2>&1; local rc=$?; echo "$name: exit $rc" >> "$S"; [ $rc = 0 ] || status=2; }
RC=$(find $B -name ct4d_recon_tests -type f | head -1)
DP=$(find $B -name ct4d_device_projector_tests -type f | head -1)
RT=$(find $B -name ct4d_restore_tests -type f | head -1)
BR=$(find $B -name bench_restore -type f | head -1)
BG=$(find $B -name bench_recon_gpu -type f | head -1)
F='*cuda*:*Cuda*:*CUDA*'
t "recon CUDA tests" 120 "$RC" --gtest_filter="$F"
t "device projector tests, mode 3" 60 env CT4D_BACK_MODE=3 "$DP"
t "restore CUDA tests, mode 3" 150 env CT4D_BACK_MODE=3 "$RT" --gtest_filter="$F"
grep -E "^\[  (PASSED|FAILED) |Failure|Expected|Which is|TiledBack" "$OUT/tests.log" >> "$S"
for round in 1 2; do
  for mode in 2 3; do
    echo "== mode $mode, round $round" >> "$OUT/bench_restore.log"
    CT4D_BACK_MODE=$mode timeout 60 "$BR" cuda 256 256 256 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
    CT4D_BACK_MODE=$mode timeout 60 "$BR" cuda 512 512 200 680 512 384 3 >> "$OUT/bench_restore.log" 2>&1 || status=2
  done
done
grep -E "^== |adjoint|one NLCG|^restore:|restored NCC|restore benchmark on" "$OUT/bench_restore.log" >> "$S"
for mode in 2 3; do
  echo "== mode $mode" >> "$OUT/bench_recon.log"
  CT4D_BACK_MODE=$mode timeout 150 "$BG" 3 >> "$OUT/bench_recon.log" 2>&1 || status=2
done
grep -E "^== |exact adjoint|exact trilinear" "$OUT/bench_recon.log" >> "$S"
cat "$S"
exit $status
