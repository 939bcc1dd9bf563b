#!/bin/bash
# One call on the GPU machine: the tiled exact back projection's brick depth and block
# shape (CT4D_BACK_CHUNK, CT4D_BACK_BLOCK), each through bench_restore's adjoint and
# iteration at 256^3 and 512 x 512 x 200; then the restore's and the recon's CUDA tests at
# the defaults. Logs go to $OUT.
set -o pipefail
OUT=${OUT:-$PWD/gpu-logs}
mkdir -p "$OUT"
S="$OUT/summary.txt"
nvidia-smi --query-gpu=name,clocks.max.sm,memory.total,driver_version --format=csv > "$S" 2>&1
if [ -f COMMIT ]; then echo "commit $(cat COMMIT) (snapshot)" >> "$S"; fi
date -u >> "$S"
B=build-gpu
cmake -S . -B $B -G "Unix Makefiles" -DCMAKE_BUILD_TYPE=Release -DCT4D_CORE_ONLY=ON > "$OUT/build.log" 2>&1 &&
  timeout 400 cmake --build $B -j16 --target ct4d_recon_tests ct4d_device_projector_tests ct4d_restore_tests bench_restore >> "$OUT/build.log" 2>&1 ||
  { echo "BUILD FAILED"; grep -E "error" -A3 "$OUT/build.log" | head -40; exit 1; }
status=0
BR=$(find $B -name bench_restore -type f | head -1)
for size in "256 256 256" "512 512 200"; do
  for chunk in 8 16 32; do
    for block in 32x8 16x16 64x4 32x16; do
      r=$(CT4D_BACK_CHUNK=$chunk CT4D_BACK_BLOCK=$block timeout 40 "$BR" cuda $size 680 512 384 3 2>&1 | grep -E "adjoint \(exact|one NLCG" | tr -s ' ' | tr '\n' ';')
      echo "grid $size, chunk $chunk, block $block: $r" >> "$S"
    done
  done
done
F='*cuda*:*Cuda*:*CUDA*'
for T in ct4d_recon_tests ct4d_device_projector_tests ct4d_restore_tests; do
  X=$(find $B -name $T -type f | head -1)
  timeout 150 "$X" --gtest_filter="$F" > "$OUT/$T.log" 2>&1; rc=$?
  echo "$T: exit $rc; $(grep -E '^\[  (PASSED|FAILED) ' "$OUT/$T.log" | tr '\n' ' ')" >> "$S"
  [ $rc = 0 ] || status=2
done
cat "$S"
exit $status
