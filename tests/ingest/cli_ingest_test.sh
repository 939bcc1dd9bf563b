#!/bin/sh
# `ct4d ingest` and `ct4d info` end to end on the tiny phantom: outputs present and
# consistent; a broken acquisition fails with the input-error code and writes nothing.
set -u
CT4D="$1"
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$CT4D" phantom --preset tiny --set views=40 --out "$T/acq" > "$T/phantom.log" 2>&1 || fail "phantom: $(tail -3 "$T/phantom.log")"
"$CT4D" ingest "$T/acq" --out "$T/out" > "$T/ingest.log" 2>&1 || fail "ingest: $(tail -3 "$T/ingest.log")"
for f in projections.mha geometry.xml trace.csv views.csv manifest.json planning_ct.mha; do
  [ -s "$T/out/$f" ] || fail "missing output $f"
done
[ "$(wc -l < "$T/out/views.csv")" -eq 41 ] || fail "views.csv should have 40 rows"
grep -q '"views": 40' "$T/out/manifest.json" || fail "manifest: views"
grep -q '"method": "xray-window"' "$T/out/manifest.json" || fail "manifest: trace sync"
[ "$(grep -c '"sha256"' "$T/out/manifest.json")" -ge 42 ] || fail "manifest: checksums"
grep -q 'ProjectionOffsetX\|<Projection>' "$T/out/geometry.xml" || fail "geometry.xml"

# An existing output folder is not replaced without --force.
"$CT4D" ingest "$T/acq" --out "$T/out" > /dev/null 2>&1 && fail "ingest over an existing folder succeeded"
"$CT4D" ingest "$T/acq" --out "$T/out" --force > /dev/null 2>&1 || fail "ingest --force"

# A truncated projection: exit code 3 (input error) naming the file; nothing written.
cp -r "$T/acq" "$T/bad"
P=$(ls "$T/bad/acquisition/"*.hnd | sed -n 7p)
head -c 3000 "$P" > "$T/cut" && mv "$T/cut" "$P"
"$CT4D" ingest "$T/bad" --out "$T/bad_out" > "$T/bad.log" 2>&1
rc=$?
[ $rc -eq 3 ] || fail "truncated HND: exit $rc, expected 3"
grep -q "$(basename "$P")" "$T/bad.log" || fail "the error does not name the file: $(cat "$T/bad.log")"
[ ! -e "$T/bad_out" ] || fail "output written for a broken acquisition"
[ ! -e "$T/bad_out.partial" ] || fail "partial output left behind"

# ct4d info prints JSON headers.
"$CT4D" info "$(ls "$T/acq/acquisition/"*.hnd | head -1)" > "$T/info.json" || fail "info HND"
grep -q '"dCTProjectionAngle"' "$T/info.json" || fail "info: HND header"
"$CT4D" info "$T/acq/rpm/trace.vxp" | grep -q '"xray_windows"' || fail "info VXP"
"$CT4D" info "$T/acq/acquisition/ProjectionInfo.xml" | grep -q '"kind": "OBI"' || fail "info XML"
echo "ok"
