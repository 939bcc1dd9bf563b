# Sourced by the bench/run_gpu_*.sh scripts on the GPU machine: $OUT (the folder whose
# files come back), $S (the call's summary: the card, the commit, the date),
# core_build TARGETS... (the core-only tree in build-gpu; exits 1 on a build error) and
# core_programs DIR PROGRAMS... (the programs from the bundle $ARCHIVE, unpacked into
# DIR, where ARCHIVE is set, else built here: sets B, their folder, and L, the loader
# that runs one of them, empty for a program built here; exits 1 where one is missing).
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
core_programs() {
  local dir=$1 p
  shift
  L=()
  if [ -n "${ARCHIVE:-}" ]; then
    # Programs built elsewhere (EXTRA of bench/make_device_bundle.sh): no build here.
    W=${WORK_DIR:-$dir}
    source bench/gpu_bundle.sh
    unpack_bundle || exit 1
    for p in "$@"; do [ -x "$BD/bin/$p" ] || { echo "no bin/$p in $ARCHIVE" | tee -a "$S"; exit 1; }; done
    B="$BD/bin"
    L=("$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP")
  else
    core_build "$@"
  fi
}
