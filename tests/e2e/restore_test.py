"""The restore end to end on the tiny phantom, as a user runs it: phantom -> ingest ->
sort -> FDK of the full scan (the prior) and of every phase -> `ct4d restore` of every
phase. Every restored phase must beat both the prior it started from and its own FDK
against the phase's truth on NCC and RMSE (HU), and the prior on the tumour's centre of
mass, trailing the FDK's (noisy but unbiased) centroid by a quarter voxel at most
(scripts/report.py --check computes them, as for the demo's report). Also checks the
summary JSON and the field written beside each phase. Skips (77) without numpy."""
import json
import os
import subprocess
import sys
import tempfile
import time

try:
    import numpy as np  # noqa: F401  (report.py needs it)
except Exception as e:  # noqa: BLE001
    print("skip:", e)
    sys.exit(77)

CT4D, SRC = sys.argv[1], sys.argv[2]
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def run(*args):
    t = time.time()
    r = subprocess.run([CT4D, *args], capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout, r.stderr)
        raise SystemExit(f"ct4d {' '.join(args)} exited {r.returncode}")
    return r, int(1000 * (time.time() - t))


with tempfile.TemporaryDirectory() as out:
    acq, ing, srt, rec = (os.path.join(out, x) for x in ("acquisition", "ingested", "sorted", "recon"))
    os.makedirs(rec)
    timings = []
    _, ms = run("phantom", "--preset", "tiny", "--out", acq)
    timings.append(("phantom", ms))
    run("ingest", acq, "--out", ing)
    run("sort", ing, "--out", srt)
    grid = ["--set", "fdk.size_xy=64", "--set", "fdk.size_z=48", "--set", "fdk.spacing_xy_mm=4", "--set", "fdk.spacing_z_mm=4"]
    prior = os.path.join(rec, "prior.mha")
    _, ms = run(*grid, "fdk", ing, "--out", prior)
    timings.append(("fdk_prior", ms))
    bins = json.load(open(os.path.join(srt, "sort.json")))["bins"]
    phases = os.path.join(srt, "phases.csv")
    for k in range(bins):
        _, ms = run(*grid, "fdk", ing, "--phases", phases, "--phase", str(k), "--out", os.path.join(rec, f"phase_{k:02d}.mha"))
        timings.append((f"fdk_phase_{k}", ms))
        r, ms = run("restore", ing, "--phases", phases, "--phase", str(k), "--prior", prior,
                    "--out", os.path.join(rec, f"restored_{k:02d}.mha"), "--dvf", os.path.join(rec, f"dvf_{k:02d}.mha"))
        timings.append((f"restore_phase_{k}", ms))
        check("iteration" in r.stderr + r.stdout, f"phase {k}: a progress line per iteration")
    timings.append(("total", sum(ms for _, ms in timings)))
    with open(os.path.join(out, "timings.txt"), "w") as f:
        f.writelines(f"{k} {v}\n" for k, v in timings)

    for k in range(bins):
        js = json.load(open(os.path.join(rec, f"restored_{k:02d}.json")))
        check(js["kind"] == "restored" and js["phase_bin"] == k, f"phase {k}: summary names the kind and the bin")
        check(js["termination"] in ("data floor", "gradient tolerance", "cost change", "iteration limit", "line search failed"),
              f"phase {k}: termination reason '{js['termination']}'")
        check(js["data"]["final"] < js["data"]["initial"], f"phase {k}: data term lowered {js['data']['initial']:.4g} -> {js['data']['final']:.4g}")
        check(len(js["history"]) == js["iterations"] and js["iterations"] > 0, f"phase {k}: one history record per iteration")
        check(all(l["coefficients"] > 0 for l in js["levels"]), f"phase {k}: the model of every level reported")
        check(os.path.getsize(os.path.join(rec, f"dvf_{k:02d}.mha")) > 3 * 4 * 64 * 64 * 48, f"phase {k}: field written")
    check(not [f for f in os.listdir(rec) if "partial" in f or f.startswith(".")], "no temporary names left")

    r = subprocess.run([sys.executable, os.path.join(SRC, "scripts", "report.py"), out, "--check"], capture_output=True, text=True)
    print(r.stdout.strip(), r.stderr.strip())
    check(r.returncode == 0, "every restored phase beats the prior and its FDK on NCC and RMSE, the prior on tumour COM")
    check(os.path.exists(os.path.join(out, "REPORT.md")), "report written")

print(f"{len(failures)} failed" if failures else "all checks passed")
sys.exit(1 if failures else 0)
