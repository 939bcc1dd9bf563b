#!/bin/bash
# One call on the GPU machine: the tiled exact forward against forward_kernel, and the
# tiled kernels' brick depth and the back projection's block shape (CT4D_BACK_CHUNK,
# CT4D_BACK_BLOCK), each through bench_restore's forward, adjoint and iteration at 256^3
# and 512 x 512 x 200; then the recon's, the device projector's and the restore's CUDA
# tests with either forward. Logs go to $OUT.
set -o pipefail
BUDGET=${BUDGET:-560}
BUILD_LIMIT=$((BUDGET - 60))
source bench/gpu_common.sh
core_build ct4d_recon_tests ct4d_device_projector_tests ct4d_restore_tests bench_restore
status=0
BR=$(find $B -name bench_restore -type f | head -1)
for size in "256 256 256" "512 512 200"; do
  r=$(CT4D_FORWARD_TILED=0 timeout 40 "$BR" cuda $size 680 512 384 3 2>&1 | grep -E "forward projection \(exact|adjoint \(exact|one NLCG" | tr -s ' ' | tr '\n' ';')
  echo "grid $size, defaults, forward_kernel: $r" >> "$S"
  for chunk in 8 16 32; do
    for block in 32x8 16x16 64x4 32x16; do
      r=$(CT4D_FORWARD_TILED=1 CT4D_BACK_CHUNK=$chunk CT4D_BACK_BLOCK=$block timeout 40 "$BR" cuda $size 680 512 384 3 2>&1 | grep -E "forward projection \(exact|adjoint \(exact|one NLCG" | tr -s ' ' | tr '\n' ';')
      echo "grid $size, chunk $chunk, back block $block, tiled forward: $r" >> "$S"
    done
  done
done
F='*cuda*:*Cuda*:*CUDA*'
for fwd in 0 1; do
  for T in ct4d_recon_tests ct4d_device_projector_tests ct4d_restore_tests; do
    X=$(find $B -name $T -type f | head -1)
    filter="$F"
    [ $T = ct4d_device_projector_tests ] && filter='*'  # every test of that binary is a GPU test
    CT4D_FORWARD_TILED=$fwd timeout 150 "$X" --gtest_filter="$filter" > "$OUT/$T.$fwd.log" 2>&1; rc=$?
    echo "$T (CT4D_FORWARD_TILED=$fwd): exit $rc; $(grep -E '^\[  (PASSED|FAILED) |Failure|relative L2' "$OUT/$T.$fwd.log" | head -8 | tr '\n' ' ')" >> "$S"
    [ $rc = 0 ] || status=2
  done
done
cat "$S"
exit $status
