# Sourced by the bench/run_gpu_*.sh scripts on the GPU machine: $OUT (the folder whose
# files come back), $S (the call's summary: the card, the commit, the date) and
# core_build TARGETS... (the core-only tree in build-gpu; exits 1 on a build error).
OUT=${OUT:-$PWD/gpu-logs}
mkdir -p "$OUT"
S="$OUT/summary.txt"
nvidia-smi --query-gpu=name,clocks.max.sm,memory.total,driver_version --format=csv > "$S" 2>&1
if [ -f COMMIT ]; then echo "commit $(cat COMMIT) (snapshot)" >> "$S"; fi
date -u >> "$S"
B=build-gpu
core_build() {
  cmake -S . -B $B -G "Unix Makefiles" -DCMAKE_BUILD_TYPE=Release -DCT4D_CORE_ONLY=ON > "$OUT/build.log" 2>&1 &&
    timeout "${BUILD_LIMIT:-400}" cmake --build $B -j16 --target "$@" >> "$OUT/build.log" 2>&1 ||
    { echo "BUILD FAILED"; grep -E "error" -A3 "$OUT/build.log" | head -40; exit 1; }
  echo "build: done after $SECONDS s" >> "$S"
}
