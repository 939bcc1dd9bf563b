#!/bin/bash
# Packs a full ct4d build (with CUDA) and every shared library it loads, the dynamic
# loader included, into one archive for the GPU machine, which has none of the Debian
# libraries the full product links (ITK, DCMTK, OpenCV, yaml-cpp, spdlog). There it runs
# as `lib/ld-linux-x86-64.so.2 --library-path lib:<the host's libcuda folder> ct4d ...`
# (bench/run_gpu_pipeline.sh), so the whole pipeline, files to DICOM, can be timed on
# the card. The libraries are this machine's Debian packages, unchanged.
#   [EXTRA="PROGRAM..."] bench/make_device_bundle.sh [CT4D_BINARY] [ARCHIVE]
# (defaults: build-cuda/bin/ct4d, bench/device-bundle.tar.xz; the archive is git-ignored
# and travels to the GPU machine as a carried path). EXTRA: more programs of the CUDA
# build for bin/ of the bundle with their libraries (the compute core's tests and
# benchmarks, e.g. for bench/run_gpu_backmode.sh without a build there).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${1:-build-cuda/bin/ct4d}
ARCHIVE=${2:-bench/device-bundle.tar.xz}
[ -x "$BIN" ] || { echo "make_device_bundle: no executable $BIN (build it with -DCT4D_WITH_CUDA=ON)" >&2; exit 1; }
ldd "$BIN" | grep -q "not found" && { echo "make_device_bundle: $BIN has unresolved libraries:" >&2; ldd "$BIN" | grep "not found" >&2; exit 1; }
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
mkdir -p "$T/ct4d-bundle/lib"
# Every library the loader resolves, but not CUDA's: the driver must be the host's, and
# the runtime and cuFFT are the GPU machine's toolkit (the same CUDA 13.0 as here).
for prog in "$BIN" ${EXTRA:-}; do
  [ -x "$prog" ] || { echo "make_device_bundle: no executable $prog" >&2; exit 1; }
  ldd "$prog" | awk '/=>/ {print $3} /ld-linux/ && !/=>/ {print $1}' | grep -v '^$' | grep -Ev 'libcuda\.so|libcudart|libcufft'
done | sort -u | while read -r lib; do cp -L "$lib" "$T/ct4d-bundle/lib/"; done
if [ -n "${EXTRA:-}" ]; then
  mkdir -p "$T/ct4d-bundle/bin"
  for prog in $EXTRA; do cp "$prog" "$T/ct4d-bundle/bin/" && strip --strip-unneeded "$T/ct4d-bundle/bin/$(basename "$prog")" 2>/dev/null || true; done
fi
# DCMTK's data dictionaries (DCMDICTPATH on the GPU machine): without them DCMTK knows no tag.
mkdir -p "$T/ct4d-bundle/share"
for d in /usr/share/libdcmtk*/dicom.dic /usr/share/libdcmtk*/private.dic; do [ -f "$d" ] && cp "$d" "$T/ct4d-bundle/share/"; done
[ -f "$T/ct4d-bundle/share/dicom.dic" ] || { echo "make_device_bundle: no DCMTK dicom.dic under /usr/share/libdcmtk*" >&2; exit 1; }
cp "$BIN" "$T/ct4d-bundle/ct4d"
strip --strip-unneeded "$T/ct4d-bundle/ct4d" 2>/dev/null || true
echo "$(git rev-parse --short HEAD 2>/dev/null || echo unknown) $(date -u +%FT%TZ) $(uname -m)" > "$T/ct4d-bundle/BUILD"
n=$(ls "$T/ct4d-bundle/lib" | wc -l)
tar -C "$T" -cf - ct4d-bundle | xz -T0 -6 > "$ARCHIVE.tmp"
mv "$ARCHIVE.tmp" "$ARCHIVE"
echo "make_device_bundle: $ARCHIVE: ct4d$([ -n "${EXTRA:-}" ] && echo " and bin/: $(ls "$T/ct4d-bundle/bin" | tr '\n' ' ')") and $n libraries, $(du -h "$ARCHIVE" | cut -f1) (limit of a carried path: 64 MiB in all)"
