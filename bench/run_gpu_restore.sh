#!/bin/bash
# One call on the GPU machine for the restore: core-only build of the restore and recon
# tests and benchmarks, the CUDA tests (restore engine, device-resident projector pair,
# CPU against CUDA), the restore benchmark at the goal sizes, the recon benchmark, the
# compute of a whole 10-phase run (bench_phases), then compute-sanitizer on the restore's CUDA tests while time is left. Every step has its own
# time limit so that what ran comes back even when the call runs out. Logs go to $OUT.
# Exit status: 1 when the build fails, 2 when a test or a benchmark fails, 0 otherwise.
# Back here, `python3 bench/gpu_table.py LOGS [--peers LOGS_OF_run_gpu_peers.sh] --results
# bench/RESULTS.md` turns the call's logs into RESULTS.md's generated GPU table.
set -o pipefail
export CT4D_REQUIRE_REFERENCES=0  # the GPU machine has no itk-rtk; only CUDA tests run here
OUT=${OUT:-$PWD/gpu-logs}
BUDGET=${BUDGET:-570}
mkdir -p "$OUT"
B=build-gpu
S="$OUT/summary.txt"
status=0
left() { echo $((BUDGET - SECONDS)); }
step() {  # step NAME LIMIT LOG command...: runs when LIMIT seconds are left, bounded by them
  local name=$1 limit=$2 log=$3
  shift 3
  if [ "$(left)" -lt 20 ]; then echo "$name: skipped, $(left) s left" | tee -a "$S"; return; fi
  [ "$limit" -gt "$(left)" ] && limit=$(left)
  local t0=$SECONDS
  timeout "$limit" "$@" >> "$log" 2>&1
  local rc=$?
  echo "$name: exit $rc after $((SECONDS - t0)) s" | tee -a "$S"
  [ $rc = 0 ] || status=2
}
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,memory.total,driver_version --format=csv > "$S" 2>&1
if [ -f COMMIT ]; then echo "commit $(cat COMMIT) (snapshot)" >> "$S"; else git log -1 --format='%H %cd' >> "$S" 2>/dev/null; fi
date -u >> "$S"
cmake -S . -B $B -G "Unix Makefiles" -DCMAKE_BUILD_TYPE=Release -DCT4D_CORE_ONLY=ON > "$OUT/build.log" 2>&1 ||
  { tail -30 "$OUT/build.log"; exit 1; }
# QUICK=1 (little device time): the restore's and the device projector's tests and the
# restore benchmark only. SWEEP=0 leaves out bench_restore's sweep of variants, MEMCHECK=0
# compute-sanitizer. On a host with several GPUs the two-GPU tests run (they skip on one)
# and bench_phases runs again with one worker per GPU.
TARGETS="ct4d_restore_tests ct4d_recon_tests ct4d_device_projector_tests bench_restore bench_recon_gpu bench_phases"
[ "${QUICK:-0}" = 1 ] && TARGETS="ct4d_restore_tests ct4d_device_projector_tests bench_restore"
timeout $((BUDGET - 40)) cmake --build $B -j16 --target $TARGETS -- -k >> "$OUT/build.log" 2>&1 ||
  { echo "BUILD FAILED:"; grep -E "error" -A3 "$OUT/build.log" | head -40; exit 1; }
echo "build: done after $SECONDS s" | tee -a "$S"
DP=$(find $B -name ct4d_device_projector_tests -type f | head -1)
RT=$(find $B -name ct4d_restore_tests -type f | head -1)
RC=$(find $B -name ct4d_recon_tests -type f | head -1)
F='*cuda*:*Cuda*:*CUDA*'
step "restore CUDA tests" 150 "$OUT/tests.log" "$RT" --gtest_filter="$F"
[ -n "$DP" ] && step "device projector tests" 60 "$OUT/tests.log" "$DP"
BR=$(find $B -name bench_restore -type f | head -1)
if [ "${SWEEP:-1}" = 1 ]; then
  step "bench_restore 256^3" 200 "$OUT/bench_restore.log" "$BR" cuda 256 256 256 680 512 384 5 sweep
else
  step "bench_restore 256^3" 120 "$OUT/bench_restore.log" "$BR" cuda 256 256 256 680 512 384 3
fi
[ -n "$RC" ] && step "recon CUDA tests" 150 "$OUT/tests.log" "$RC" --gtest_filter="$F"
grep -E "^\[  (PASSED|FAILED|SKIPPED) |^\[       OK|tests ran|Failure|Expected|Which is" "$OUT/tests.log" | tee -a "$S" | head -80
BR=$(find $B -name bench_restore -type f | head -1)
BG=$(find $B -name bench_recon_gpu -type f | head -1)
step "bench_restore 512x512x200" 150 "$OUT/bench_restore.log" "$BR" cuda 512 512 200 680 512 384 3
cat "$OUT/bench_restore.log"
if [ -n "$BG" ]; then
  step "bench_recon_gpu" 90 "$OUT/bench_recon.log" "$BG" 3
  tail -30 "$OUT/bench_recon.log"
fi
BP=$(find $B -name bench_phases -type f | head -1)
if [ -n "$BP" ]; then
  step "bench_phases 512x512x200" 150 "$OUT/bench_phases.log" "$BP" cuda 512 512 200 680 512 384
  # One worker per GPU where the host has several (what `ct4d run --devices` does).
  NGPU=$(nvidia-smi -L 2> /dev/null | grep -c '^GPU')
  if [ "$NGPU" -ge 2 ]; then
    step "bench_phases 512x512x200, $NGPU workers" 150 "$OUT/bench_phases.log" "$BP" cuda 512 512 200 680 512 384 workers=$NGPU
  fi
  cat "$OUT/bench_phases.log"
fi
if [ "${MEMCHECK:-1}" = 1 ] && command -v compute-sanitizer > /dev/null; then
  step "memcheck restore CUDA" 150 "$OUT/memcheck.log" compute-sanitizer --tool memcheck --error-exitcode 9 "$RT" \
    --gtest_filter='*RestoreBackend.GradientMatchesFiniteDifferences/*uda*:*RestoreBackend.NonFinitePixelsAreLeftOut/*uda*'
  grep -E "ERROR SUMMARY|PASSED|FAILED" "$OUT/memcheck.log" | head | tee -a "$S"
fi
[ $status = 0 ] && echo "run_gpu_restore: all passed" | tee -a "$S" || echo "run_gpu_restore: FAILURES (see $OUT)" | tee -a "$S"
exit $status
