# Sourced on the GPU machine by bench/run_gpu_pipeline.sh and bench/run_gpu_backmode.sh:
# unpacks the bundle of bench/make_device_bundle.sh ($ARCHIVE) into $W and sets BD (its
# folder) and LP (the library path: the bundle's libraries, the host's CUDA driver, the
# toolkit's runtime and cuFFT); bundled PROGRAM ARGS... runs a program of the bundle
# through its loader. Appends what it found to $S; returns 1 where it cannot unpack.
unpack_bundle() {
  rm -rf "$W" && mkdir -p "$W"
  tar -C "$W" -xJf "$ARCHIVE" || { echo "cannot unpack $ARCHIVE" | tee -a "$S"; return 1; }
  bundle_paths
}
# bundle_paths: BD and LP of a bundle already unpacked into $W.
bundle_paths() {
  BD="$W/ct4d-bundle"
  echo "bundle: $(cat "$BD/BUILD")" >> "$S"
  local libcuda nvcc_dir so f
  libcuda=$(ldconfig -p 2>/dev/null | awk '/libcuda\.so\.1 /{print $NF; exit}')
  [ -n "$libcuda" ] || libcuda=$(find / -name 'libcuda.so.1' -not -path '*/proc/*' 2>/dev/null | head -1)
  nvcc_dir=$(dirname "$(command -v nvcc)")
  LP="$BD/lib:$(dirname "$libcuda"):$nvcc_dir/../lib64:$nvcc_dir/../lib:$nvcc_dir/../targets/x86_64-linux/lib"
  for so in libcudart.so.13 libcufft.so.12; do  # the toolkit's, wherever this image keeps them
    if ! ls "$nvcc_dir"/../lib64/$so "$nvcc_dir"/../lib/$so "$nvcc_dir"/../targets/x86_64-linux/lib/$so > /dev/null 2>&1; then
      f=$(find / -name "$so" -not -path '/proc/*' 2>/dev/null | head -1)
      [ -n "$f" ] && LP="$LP:$(dirname "$f")"
    fi
  done
}
bundled() { "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$@"; }
