#!/bin/bash
# One call on the GPU machine: the whole pipeline, files to DICOM on disk, of a 680-view
# acquisition at 512x512x200 (issue 18's benchmark). The full product (ITK, DCMTK,
# OpenCV...) does not build there, so it comes built: bench/make_device_bundle.sh packs
# ct4d with every Debian library it loads and the loader; here it runs through that
# loader with the host's CUDA driver and the toolkit's runtime and cuFFT.
#   here:  bash bench/make_device_bundle.sh   (build-cuda/bin/ct4d, CT4D_WITH_CUDA=ON)
#   there: run with carry ["bench/device-bundle.tar.xz"]:
#          echo <commit> > COMMIT; bash bench/run_gpu_pipeline.sh; cp -r gpu-logs/* $OUT/
# The acquisition: `ct4d phantom --preset small` with the 1024 x 768 panel binned 2 x 2
# (680 HND files of 512 x 384, 0.776 mm), the full-scan and phase FDKs on 512 x 512 x 200
# at 0.5 x 0.5 x 1 mm (the detector's axial coverage), every phase restored on the card,
# ten DICOM CT series written. The first run is timed stage by stage (report.json), a
# second run must redo nothing, a third (WORKERS) runs the phases three at a time on the
# card. The report (scripts/report.py, numpy) compares each
# phase with the truth on the truth's 2 mm grid (the 0.5 mm volumes averaged down).
# Exit status: 1 when the bundle does not start or the run fails, 0 otherwise.
set -o pipefail
OUT=${OUT:-$PWD/gpu-logs}
mkdir -p "$OUT"
S="$OUT/summary.txt"
nvidia-smi --query-gpu=name,clocks.sm,clocks.max.sm,memory.total,driver_version --format=csv > "$S" 2>&1
if [ -f COMMIT ]; then echo "commit $(cat COMMIT) (snapshot)" >> "$S"; fi
date -u >> "$S"
echo "host: $(nproc) CPU threads, $(free -g | awk '/Mem:/{print $2}') GiB" >> "$S"
ARCHIVE=${ARCHIVE:-bench/device-bundle.tar.xz}
W=${WORK_DIR:-/tmp/ct4d-pipeline}
source bench/gpu_bundle.sh
unpack_bundle || exit 1
bundled --list "$BD/ct4d" > "$OUT/libraries.txt" 2>&1
ct4d() { bundled "$BD/ct4d" "$@"; }
ct4d_t() { timeout "$1" "$BD/lib/ld-linux-x86-64.so.2" --library-path "$LP" "$BD/ct4d" "${@:2}"; }  # ct4d_t SECONDS ARGS...
export DCMDICTPATH="$BD/share/dicom.dic:$BD/share/private.dic"  # DCMTK's tags (the bundle carries them)
export CT4D_REPORT_SCRIPT="$PWD/scripts/report.py"  # the working tree's (it travels with the call)
ct4d --version >> "$S" 2>&1 || { echo "the bundle does not start (library path $LP)" | tee -a "$S"; exit 1; }
ct4d devices > "$OUT/devices.json" 2>&1
cat "$OUT/devices.json" >> "$S"
clock() { date +%s.%N; }
elapsed() { python3 -c "print(f'{$2 - $1:.2f}')"; }
# The disk under the work folder: 1 GiB written and fsynced, then read back cold-ish (the
# run writes about 6 GB, so its floor is this rate's share of the wall).
t=$(clock)
dd if=/dev/zero of="$W/disk-probe" bs=16M count=64 conv=fsync status=none
echo "disk ($(df -h "$W" | awk 'NR==2{print $1" "$2}')): 1 GiB written and fsynced in $(elapsed "$t" "$(clock)") s" >> "$S"
rm -f "$W/disk-probe"

t=$(clock)
ct4d_t 120 phantom --preset small --set binning=2 --set cine=false --out "$W/acq" > "$OUT/phantom.log" 2>&1
rc=$?
echo "phantom (not timed as the pipeline): exit $rc after $(elapsed "$t" "$(clock)") s; $(ls "$W/acq" | wc -l) entries, $(du -sh "$W/acq" | cut -f1)" | tee -a "$S"
[ $rc = 0 ] || { tail -20 "$OUT/phantom.log"; exit 1; }

# GRID="xy z sxy sz" and DEVICE=cpu try the script's flow on a small grid off the card.
read -r gxy gz gsxy gsz <<< "${GRID:-512 200 0.5 1}"
GRID=(--set fdk.size_xy=$gxy --set fdk.size_z=$gz --set fdk.spacing_xy_mm=$gsxy --set fdk.spacing_z_mm=$gsz)
DEV=${DEVICE:-cuda}
sync
t=$(clock)
ct4d_t "${RUN_LIMIT:-300}" --device "$DEV" run "$W/acq" --out "$W/run" "${GRID[@]}" > "$OUT/run.log" 2>&1
rc=$?
t1=$(clock)
echo "ct4d run (first): exit $rc after $(elapsed "$t" "$t1") s (wall, the report script included)" | tee -a "$S"
sync
echo "sync after the run: $(elapsed "$t1" "$(clock)") s" >> "$S"
cp "$W"/run/report.json "$OUT"/report.json 2>/dev/null  # the first run's times (the second rewrites it)
cp "$W"/run/work/recon/restored_00.json "$OUT"/ 2>/dev/null  # one restore's timeline
status=0
[ $rc = 0 ] || status=1
t=$(clock)
ct4d_t 90 --device "$DEV" run "$W/acq" --out "$W/run" "${GRID[@]}" > "$OUT/run2.log" 2>&1
echo "ct4d run (again, nothing changed): exit $? after $(elapsed "$t" "$(clock)") s" | tee -a "$S"
echo "DICOM files: $(find "$W/run/dicom" -name '*.dcm' | wc -l) in $(ls -d "$W"/run/dicom/*/ 2>/dev/null | wc -l) series, $(du -sh "$W/run/dicom" | cut -f1); work folder $(du -sh "$W/run/work" 2>/dev/null | cut -f1)" | tee -a "$S"
du -sh "$W"/run/work/* >> "$S" 2>/dev/null
leftovers=$(find "$W/run" -name '*.tmp*' -o -name '.*tmp*' | wc -l)
echo "temporary names left: $leftovers" | tee -a "$S"
# A call brings back few files: the report, two pictures, and the logs' tails in summary.txt.
cp "$W"/run/REPORT.md "$W"/run/report_coronal.png "$W"/run/report_slices.png "$OUT"/ 2>/dev/null
# WORKERS (default three on the one card): the same run from scratch with that many phase
# workers sharing the card, so that one phase's reading and writing overlaps another's
# compute. WORKERS=1 skips it.
NW=${WORKERS:-3}
if [ $rc = 0 ] && [ "$NW" -gt 1 ]; then
  devs=$(python3 -c "print(','.join(['$DEV' if '$DEV' == 'cpu' else 'cuda:0'] * $NW))")
  rm -rf "$W/run"  # the first run's work folder: the disk holds one
  sync
  t=$(clock)
  ct4d_t "${RUN3_LIMIT:-300}" --device "$DEV" run "$W/acq" --out "$W/run3" --devices "$devs" "${GRID[@]}" > "$OUT/run3.log" 2>&1
  rc3=$?
  echo "ct4d run --devices $devs (from scratch): exit $rc3 after $(elapsed "$t" "$(clock)") s (wall, the report script included)" | tee -a "$S"
  [ $rc3 = 0 ] || status=1
  cp "$W"/run3/report.json "$OUT"/report_workers.json 2>/dev/null
  echo "DICOM files (workers): $(find "$W/run3/dicom" -name '*.dcm' | wc -l) in $(ls -d "$W"/run3/dicom/*/ 2>/dev/null | wc -l) series; temporary names left: $(find "$W/run3" -name '*.tmp*' -o -name '.*tmp*' | wc -l)" | tee -a "$S"
fi
for f in phantom run run2 run3; do [ -f "$OUT/$f.log" ] || continue; { echo "--- $f.log (tail)"; tail -40 "$OUT/$f.log"; } >> "$S"; rm -f "$OUT/$f.log"; done
rm -f "$OUT/devices.json"
python3 - "$OUT/report.json" "$OUT/report_workers.json" >> "$S" 2>&1 <<'PY'
import json, os, sys
def summary(r):
    print(f"  wall (files to DICOM, the report script not included): {r['wall_seconds']:.2f} s; "
          f"report script {r.get('report_script_seconds', float('nan')):.2f} s")
    print("  stages: " + ", ".join(f"{k} {v['seconds']:.2f}" for k, v in r["stages"].items()))
    print("  totals: " + ", ".join(f"{k} {v:.2f}" for k, v in r["totals_seconds"].items()))
    o = r.get("outside_stages", {})
    print(f"  content hashing {o.get('content_hashing_seconds', float('nan')):.2f} s over "
          f"{o.get('content_hashed_bytes', 0) / 1e9:.2f} GB in {o.get('content_hashed_files', 0)} files")
    print("  phase worker fdk restore (restore itself: total result) export deliver")
    for p in r["phases"]:
        t = p.get("restore_summary", {}).get("seconds", {})
        print(f"  {p['bin']} {p.get('worker', '-')} {p['fdk']['seconds']:.2f} {p['restore']['seconds']:.2f} "
              f"({t.get('total', float('nan')):.2f} {t.get('result', float('nan')):.2f}) {p['export']['seconds']:.2f} "
              f"{p['deliver']['seconds']:.2f}")
for f in sys.argv[1:]:
    if os.path.exists(f):
        print(f"--- {os.path.basename(f)}: the times")
        summary(json.load(open(f)))
PY
exit $status
