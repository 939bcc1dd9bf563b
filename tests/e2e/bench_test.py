"""`ct4d bench --case quick` as a user runs it: the CSV, the markdown table and the PNG
plot exist and hold sane figures (sizes read back, errors that fall with more views,
restored phases better than the prior, the Pareto front consistent, the peers measured
or saying why not). Usage: bench_test.py CT4D."""
import csv
import os
import struct
import subprocess
import sys
import tempfile

CT4D = sys.argv[1]
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def f(x):
    return float(x) if x not in ("", None) else None


with tempfile.TemporaryDirectory() as d:
    out = os.path.join(d, "bench")
    r = subprocess.run([CT4D, "bench", "--case", "quick", "--out", out], capture_output=True, text=True)
    print(r.stdout[-4000:], r.stderr[-4000:])
    check(r.returncode == 0, f"ct4d bench --case quick exits 0 (got {r.returncode})")
    if r.returncode != 0:
        sys.exit(1)
    for name in ("bench.csv", "bench.md", "bench.png", "bench.json"):
        check(os.path.getsize(os.path.join(out, name)) > 0, f"{name} written")
    png = open(os.path.join(out, "bench.png"), "rb").read()
    check(png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR", "bench.png is a PNG")
    w, h = struct.unpack(">II", png[16:24])
    check(w >= 400 and h >= 200, f"bench.png is {w} x {h}")
    rows = list(csv.DictReader(open(os.path.join(out, "bench.csv"))))
    md = open(os.path.join(out, "bench.md")).read()

    # A usage error and a missing case fail loudly.
    bad = subprocess.run([CT4D, "bench", "--case", "no-such-case", "--out", os.path.join(d, "x")], capture_output=True,
                         text=True)
    check(bad.returncode != 0 and "no-such-case" in bad.stderr, "an unknown case exits non-zero, naming it")
    env = dict(os.environ, CT4D_BENCH_SCRIPT=os.path.join(d, "missing.py"))
    gone = subprocess.run([CT4D, "bench", "--case", "quick", "--out", os.path.join(d, "y")], capture_output=True,
                          text=True, env=env)
    check(gone.returncode != 0 and "missing.py" in gone.stderr, "a missing bench script exits non-zero, naming it")
    env = dict(os.environ, PATH=os.path.join(d, "empty"))
    nopy = subprocess.run([CT4D, "bench", "--case", "quick", "--out", os.path.join(d, "z")], capture_output=True,
                          text=True, env=env)
    check(nopy.returncode != 0 and "python3" in nopy.stderr, "no python3 on PATH exits non-zero, saying so")
    again = subprocess.run([CT4D, "bench", "--case", "quick", "--out", out], capture_output=True, text=True)
    check(again.returncode != 0 and "exists" in again.stderr, "an existing output folder is refused without --force")

check(len(rows) >= 15, f"{len(rows)} rows")
for col in ("device", "commit", "date"):
    check(all(r[col] for r in rows), f"every row names its {col}")
check(rows[0]["device"].startswith(("CPU ", "GPU ")), f"device: {rows[0]['device']}")
check(rows[0]["path"].startswith("clinical"), "the clinical path comes first")
check(f"commit {rows[0]['commit']}" in md and rows[0]["device"] in md, "the table names the commit and the device")
check(md.count("\n| ") == len(rows) + 1, "one markdown row per CSV row")

# The static FDK sweep: sizes read back, error falls with the views.
static = [r for r in rows if r["stage"] == "fdk" and r["path"].startswith("static")]
check(len(static) == 12, f"{len(static)} static FDK rows (2 binnings x 3 view steps x 2 grids)")
check({r["views"] for r in static} == {"120", "60", "30"}, "views read back: 120, 60, 30")
check({r["grid"] for r in static} == {"64x64x48 @ 4x4x4 mm", "128x128x96 @ 2x2x2 mm"}, "grids read back")
check({r["detector"] for r in static} == {"128x96 @ 3.104 mm", "256x192 @ 1.552 mm"}, "detectors read back")
for r in static:
    check(0.6 < f(r["ncc"]) <= 1 and 20 < f(r["rmse_hu"]) < 300, f"{r['variant']} {r['grid']}: NCC {r['ncc']}, "
          f"{r['rmse_hu']} HU")
    check(0 < f(r["wall_s"]) < 60, f"{r['variant']} {r['grid']}: {r['wall_s']} s")
for b in ("binning 8", "binning 4"):
    for g in ("64x64x48", "128x128x96"):
        e = {r["views"]: f(r["rmse_hu"]) for r in static if b in r["variant"] and r["grid"].startswith(g)}
        check(e["120"] < e["30"], f"{b}, {g}: 120 views ({e['120']} HU) beat 30 ({e['30']} HU)")

# The clinical path: the restored phase beats its prior and its own FDK.
fdk_phase = [r for r in rows if r["stage"] == "fdk" and r["path"].startswith("clinical")]
prior = [r for r in rows if r["stage"] == "restore" and "prior" in r["program"]]
rest = [r for r in rows if r["program"] == "ct4d restore"]
check(len(fdk_phase) == 1 and len(prior) == 1 and len(rest) >= 3, "clinical rows: phase FDK, prior, restores")
best = min(rest, key=lambda r: f(r["rmse_hu"]))
check(f(best["rmse_hu"]) < f(prior[0]["rmse_hu"]) and f(best["rmse_hu"]) < f(fdk_phase[0]["rmse_hu"]),
      f"best restore {best['rmse_hu']} HU beats the prior ({prior[0]['rmse_hu']}) and the phase FDK "
      f"({fdk_phase[0]['rmse_hu']})")
check(f(best["ncc"]) > f(prior[0]["ncc"]), f"restored NCC {best['ncc']} > prior {prior[0]['ncc']}")
check(int(fdk_phase[0]["views"]) < 30 and prior[0]["views"] == "120", "a phase bin's views, the prior's 120")

# The Pareto front: marked, and no marked point beaten on both time and error.
def group(r):
    return r["stage"] + ": " + r["path"].split(":")[0].split(",")[0]


for stage in sorted({group(r) for r in rows}):
    pts = [r for r in rows if group(r) == stage and r["wall_s"] and r["rmse_fit_hu"]]
    front = [r for r in pts if r["pareto"] == "yes"]
    check(front, f"{stage}: a Pareto front")
    for r in pts:
        beaten = any(f(q["wall_s"]) <= f(r["wall_s"]) and f(q["rmse_fit_hu"]) <= f(r["rmse_fit_hu"]) and q is not r
                     and (f(q["wall_s"]) < f(r["wall_s"]) or f(q["rmse_fit_hu"]) < f(r["rmse_fit_hu"])) for q in pts)
        check((r["pareto"] == "yes") == (not beaten), f"{stage} {r['program']} {r['variant']}: pareto {r['pareto']}")

# The peers: ct4d, plastimatch and RTK on the same raw files, each measured or saying why.
peers = {r["program"].split()[0]: r for r in rows if r["path"].startswith("peers")}
check(set(peers) == {"ct4d", "plastimatch", "RTK"}, f"peer rows: {sorted(peers)}")
check(peers["ct4d"]["time_ratio"] == "1.00", "ct4d's own ratio is 1.00")
for name, r in peers.items():
    check(all(r[c] == "raw HND files" for c in ("input",)), f"{name}: input raw HND files")
    measured = bool(r["wall_s"])
    check(measured or r["note"].startswith(("not run", "failed")), f"{name}: measured or says why ({r['note'][:80]})")
    if measured:
        check(r["grid"] == "64x64x48 @ 4x4x4 mm" and r["views"] == "120", f"{name}: grid {r['grid']}, views {r['views']}")
        check(f(r["time_ratio"]) > 0, f"{name}: ratio {r['time_ratio']}")
if peers["RTK"]["wall_s"]:
    # Same filter, same data: RTK's error within 10% of ct4d's (ct4d's FDK is tested against RTK's).
    a, b = f(peers["ct4d"]["rmse_fit_hu"]), f(peers["RTK"]["rmse_fit_hu"])
    check(abs(a - b) < 0.1 * b, f"ct4d {a} HU and RTK {b} HU after fit agree within 10%")

if failures:
    print(f"{len(failures)} checks failed")
    sys.exit(1)
print("all checks passed")
