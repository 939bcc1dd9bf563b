#!/usr/bin/env bash
# Export speed: 10 phases of 512x512x200 written as DICOM, then sent by C-STORE to an
# Orthanc started here on loopback (free ports, storage in a temporary folder, no
# plugins), stopped at the end. Usage: bench/export_bench.sh [BUILD_DIR] [ASSOCIATIONS]
# (defaults build and 8: series sent at once, each on its own association).
set -euo pipefail
BUILD=${1:-build}
ASSOC=${2:-8}
BENCH="$BUILD/bench/export_bench"
[ -x "$BENCH" ] || { echo "no $BENCH: build the target export_bench" >&2; exit 2; }
command -v Orthanc >/dev/null || { echo "Orthanc missing (scripts/setup.sh installs it)" >&2; exit 2; }
TMP=$(mktemp -d /tmp/ct4d_export_bench.XXXXXX)
ORTHANC_PID=
cleanup() {
  if [ -n "$ORTHANC_PID" ]; then kill "$ORTHANC_PID" 2>/dev/null || true; wait "$ORTHANC_PID" 2>/dev/null || true; fi
  rm -rf "$TMP"
}
trap cleanup EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
HTTP=$(free_port); DICOM=$(free_port)
mkdir -p "$TMP/orthanc/log"
cat > "$TMP/orthanc/orthanc.json" <<JSON
{"Name": "ct4d-bench", "HttpPort": $HTTP, "DicomPort": $DICOM, "DicomAet": "ORTHANC",
 "StorageDirectory": "$TMP/orthanc/storage", "IndexDirectory": "$TMP/orthanc/index", "Plugins": [],
 "RemoteAccessAllowed": false, "AuthenticationEnabled": false, "DicomCheckCalledAet": true,
 "DicomAlwaysAllowStore": false, "DicomCheckModalityHost": true,
 "DicomModalities": {"ct4d": ["CT4D", "127.0.0.1", 104]}, "DicomThreadsCount": $ASSOC}
JSON
Orthanc --logdir="$TMP/orthanc/log" "$TMP/orthanc/orthanc.json" >/dev/null 2>&1 &
ORTHANC_PID=$!
for _ in $(seq 100); do
  curl -sf "http://127.0.0.1:$HTTP/system" >/dev/null 2>&1 && break
  sleep 0.1
done
echo "commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), Orthanc $(Orthanc --version | head -1 | awk '{print $2}')"
/usr/bin/time -f "  export_bench process: %e s wall, %U s user, %S s system" "$BENCH" --out "$TMP/dicom" --node "ORTHANC@127.0.0.1:$DICOM" --associations "$ASSOC"
echo "Orthanc holds $(curl -sf "http://127.0.0.1:$HTTP/statistics" | python3 -c 'import json,sys; s=json.load(sys.stdin); print(s["CountSeries"], "series,", s["CountInstances"], "instances")')"
