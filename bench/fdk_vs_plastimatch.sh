#!/bin/bash
# CPU FDK, ct4d against plastimatch fdk, side by side on the same HND views and grid
# (static phantom, full fan, 400 x 300 mm imager as plastimatch assumes).
# Usage: bench/fdk_vs_plastimatch.sh [CT4D_BINARY] [WORKDIR]
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
CT4D=$(readlink -f "${1:-build/bin/ct4d}")
W=${2:-$(mktemp -d)}
VIEWS=${VIEWS:-360}
mkdir -p "$W"
cd "$W"
rm -rf acq ing
# The OBI's 1024 x 768 detector of 0.388 mm binned 4x4: 256 x 192 views of 1.552 mm (before
# 2026-12-18 this script also set detector_nu=256, which the preset's 4x4 binning then made
# 64 x 48 views of 6.2 mm while the table said 256 x 192).
"$CT4D" phantom --preset small --out acq --set static=true --set views=$VIEWS --set binning=4 \
  --set truth_nx=128 --set truth_ny=128 --set truth_nz=80 \
  --set truth_spacing_mm=2 --set photons_per_pixel=1000000 > phantom.log 2>&1
"$CT4D" ingest acq --out ing > ingest.log 2>&1
# What is really computed, read back from the files (never the sizes asked for).
header() { { grep -a -m1 "^$2 = " "$1" || true; } | cut -d= -f2- | sed 's/^ //'; }
echo "views read back from ing/projections.mha: $(header ing/projections.mha DimSize) (u v views)," \
  "pixel $(header ing/projections.mha ElementSpacing | cut -d' ' -f1-2) mm"
echo "cpu: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2)"
# Alternating runs (the machine may be shared): minimum and all wall times of each.
REPS=${REPS:-3}
t_ours=(); t_hann=(); t_pl=(); c_ours=(); c_pl=()
# wall seconds; CPU seconds (user + system) of the run go to $log.cpu
wall() { local log=$1 s e; shift; s=$(date +%s.%N); /usr/bin/time -f "%U %S" -o "$log.cpu" "$@" > "$log" 2>&1; e=$(date +%s.%N); echo "$e - $s" | bc; }
cpu_of() { awk '{print $1 + $2}' "$1.cpu"; }
for r in $(seq $REPS); do
  t_ours+=($(wall fdk_ram-lak.log "$CT4D" --set device=cpu --set fdk.size_xy=128 --set fdk.size_z=80 --set fdk.spacing_xy_mm=2 \
    --set fdk.spacing_z_mm=2 --set fdk.window=ram-lak fdk ing --force --out ct4d_ram-lak.mha)); c_ours+=($(cpu_of fdk_ram-lak.log))
  t_pl+=($(wall plastimatch.log plastimatch fdk -I acq/acquisition -O plastimatch.mha -r "128 128 80" -z "256 256 160")); c_pl+=($(cpu_of plastimatch.log))
  t_hann+=($(wall fdk_hann.log "$CT4D" --set device=cpu --set fdk.size_xy=128 --set fdk.size_z=80 --set fdk.spacing_xy_mm=2 \
    --set fdk.spacing_z_mm=2 --set fdk.window=hann fdk ing --force --out ct4d_hann.mha))
done
min() { printf '%s\n' "$@" | sort -g | head -1; }
echo "ct4d fdk ram-lak: min $(min "${t_ours[@]}") s (all: ${t_ours[*]})"
echo "ct4d fdk hann:    min $(min "${t_hann[@]}") s (all: ${t_hann[*]})"
echo "plastimatch fdk:  min $(min "${t_pl[@]}") s (all: ${t_pl[*]})"
echo "CPU time (user+sys): ct4d ram-lak min $(min "${c_ours[@]}") s (all: ${c_ours[*]}); plastimatch min $(min "${c_pl[@]}") s (all: ${c_pl[*]})"
echo "last runs: ct4d $(grep -o 'filter [0-9.]* s, backprojection [0-9.]* s' fdk_ram-lak.log); plastimatch $(grep -m1 -o 'Backprojection time = [0-9.]*' plastimatch.log) s"
echo "speed-up (min/min, ram-lak): $(echo "$(min "${t_pl[@]}") / $(min "${t_ours[@]}")" | bc -l | cut -c1-5)"
for v in ct4d_ram-lak.mha ct4d_hann.mha plastimatch.mha; do
  n=$(header "$v" ct4d_views)
  echo "$v read back: $(header "$v" DimSize) voxels of $(header "$v" ElementSpacing) mm${n:+, from $n views}"
done
python3 "$HERE/compare_volumes.py" acq/truth/mean_all_views.mha ct4d_ram-lak.mha ct4d_hann.mha plastimatch.mha
