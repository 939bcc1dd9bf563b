"""The whole chain on the tiny phantom: phantom -> ingest -> sort -> FDK (prior and
one phase) -> export, as a user runs it; every output read back by an independent tool.
Skips (77) when pydicom, numpy or itk is missing, fails where references are
required (tests/common/reference.py)."""
import csv
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
import reference  # noqa: E402

np = reference.module("numpy")
pydicom = reference.module("pydicom")
itk = reference.module("itk")

CT4D = sys.argv[1]
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def run(*args):
    r = subprocess.run([CT4D, *args], capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout, r.stderr)
        raise SystemExit(f"ct4d {' '.join(args)} exited {r.returncode}")
    return r


def load(p):
    return itk.array_from_image(itk.imread(p, itk.F)).astype(np.float64)


with tempfile.TemporaryDirectory() as d:
    acq, ing, srt = (os.path.join(d, x) for x in ("acq", "ing", "sorted"))
    run("phantom", "--preset", "tiny", "--out", acq)
    run("ingest", acq, "--out", ing)
    run("sort", ing, "--out", srt)
    grid = ["--set", "fdk.size_xy=64", "--set", "fdk.size_z=48", "--set", "fdk.spacing_xy_mm=4",
            "--set", "fdk.spacing_z_mm=4"]
    prior = os.path.join(d, "prior.mha")
    run(*grid, "fdk", ing, "--out", prior)
    summary = json.load(open(os.path.join(srt, "sort.json")))
    best = max(summary["bin_reports"], key=lambda b: (b["usable"], -b["largest_gap_deg"]))
    k = best["bin"]
    phase = os.path.join(d, "phase.mha")
    run(*grid, "fdk", ing, "--phases", os.path.join(srt, "phases.csv"), "--phase", str(k), "--out", phase)

    truth = os.path.join(acq, "truth")
    mu_w = json.load(open(os.path.join(truth, "truth.json")))["mu_water_per_mm"]
    t_mean = load(os.path.join(truth, "mean_all_views.mha"))
    t_phase = load(os.path.join(truth, f"phase_{k:02d}.mha"))
    body = t_mean > 0.5 * mu_w
    v_prior, v_phase = load(prior), load(phase)
    ncc_prior = np.corrcoef(v_prior[body], t_mean[body])[0, 1]
    ncc_phase = np.corrcoef(v_phase[body], t_phase[body])[0, 1]
    # Quantitative: the prior's mean attenuation inside the body matches the truth's.
    rel_mean = abs(v_prior[body].mean() - t_mean[body].mean()) / t_mean[body].mean()
    ncc_all = np.corrcoef(v_prior.ravel(), t_mean.ravel())[0, 1]
    check(ncc_all > 0.95, f"prior FDK vs truth NCC over the volume {ncc_all:.3f} > 0.95")
    check(ncc_prior > 0.75, f"prior FDK vs truth NCC inside the body {ncc_prior:.3f} > 0.75")
    check(rel_mean < 0.05, f"prior mean attenuation within 5% of truth ({100 * rel_mean:.2f}%)")
    check(ncc_phase > 0.4, f"phase {k} FDK ({best['views']} views) vs truth NCC {ncc_phase:.3f} > 0.4")

    # A right sort from a wrong one: the FDK of bin k and of bin k + N/2 (half a breath
    # away) each correlate better with their own truth than with the other's, where the
    # two truths differ (the voxels that move; over the whole body the two NCCs differ in
    # the third decimal). Measured on tiny: 0.878 against 0.814 and 0.737 against 0.644;
    # with every view's bin moved by N/2 (a wrong sort) the pairs swap. The change
    # between the two FDKs also correlates with the change between the two truths
    # (measured 0.30; -0.30 for the wrong sort).
    n_bins = len(summary["bin_reports"])
    k2 = (k + n_bins // 2) % n_bins
    phase2 = os.path.join(d, "phase2.mha")
    run(*grid, "fdk", ing, "--phases", os.path.join(srt, "phases.csv"), "--phase", str(k2), "--out", phase2)
    t_phase2 = load(os.path.join(truth, f"phase_{k2:02d}.mha"))
    moving = body & (np.abs(t_phase - t_phase2) > 0.1 * mu_w)
    v_phase2 = load(phase2)

    def ncc_in(a, b):
        return np.corrcoef(a[moving], b[moving])[0, 1]

    check(moving.sum() > 100, f"{moving.sum()} voxels move between phases {k} and {k2}")
    own, other = ncc_in(v_phase, t_phase), ncc_in(v_phase, t_phase2)
    check(own > other + 0.02, f"phase {k} FDK: NCC with truth {k} {own:.3f} > with truth {k2} {other:.3f} + 0.02 (moving voxels)")
    own2, other2 = ncc_in(v_phase2, t_phase2), ncc_in(v_phase2, t_phase)
    check(own2 > other2 + 0.02,
          f"phase {k2} FDK: NCC with truth {k2} {own2:.3f} > with truth {k} {other2:.3f} + 0.02 (moving voxels)")
    change = ncc_in(v_phase - v_phase2, t_phase - t_phase2)
    check(change > 0.15, f"FDK change {k} - {k2} against truth change: NCC {change:.3f} > 0.15 (moving voxels)")

    # Left and right: the tumour sits in one lung; at its true centre the phase FDK
    # shows soft tissue, at the point mirrored left-right, lung.
    c = json.load(open(os.path.join(truth, "truth.json")))["phases"][k]["tumour0_centre_mm"]
    img = itk.imread(phase, itk.F)
    origin, spacing = np.array(itk.origin(img)), np.array(itk.spacing(img))
    def at(p):
        i, j, kk = np.round((np.array(p) - origin) / spacing).astype(int)
        return v_phase[kk - 1:kk + 2, j - 1:j + 2, i - 1:i + 2].mean() / mu_w
    here, mirror_x = at(c), at([-c[0], c[1], c[2]])
    check(here > 0.6 and mirror_x < 0.5, f"tumour at its true side: {here:.2f} vs mirrored left-right {mirror_x:.2f} (mu/mu_water)")

    # Sorting against the truth.
    tp = {}
    with open(os.path.join(truth, "views.csv")) as f:
        for r in csv.DictReader(f):
            tp[int(r["index"])] = float(r["phase"])
    err = []
    with open(os.path.join(srt, "phases.csv")) as f:
        for r in csv.DictReader(f):
            e = abs(float(r["phase"]) - tp[int(r["index"])]) % 1.0
            err.append(min(e, 1 - e))
    check(np.median(err) < 0.02, f"median phase error {100 * np.median(err):.2f}% < 2%")

    # Export, then read back with pydicom and dciodvfy.
    out = os.path.join(d, "dicom")
    run("export", "--out", out, "--prior", prior, phase)
    check(not glob.glob(os.path.join(d, ".part*")), "no staging folder left behind")
    series = sorted(glob.glob(os.path.join(out, "*", "")))
    check(len(series) == 2, f"2 series written ({len(series)})")
    files = sorted(glob.glob(os.path.join(out, f"phase_{k:02d}", "*.dcm")))
    check(len(files) == 48, f"48 slices in phase_{k:02d} ({len(files)})")
    ds = [pydicom.dcmread(f) for f in files]
    label = f"CT {100 * k // summary['bins']}% FDK"
    for x in ds[:1]:
        check(x.SOPClassUID == "1.2.840.10008.5.1.4.1.1.2", "CT Image Storage")
        check(x.SeriesDescription == label, f"bin {k} exported alone is described as '{label}' ({x.SeriesDescription})")
    prior_ds = pydicom.dcmread(sorted(glob.glob(os.path.join(out, "prior", "*.dcm")))[0])
    check(prior_ds.FrameOfReferenceUID == ds[0].FrameOfReferenceUID, "one frame of reference")
    check(prior_ds.StudyInstanceUID == ds[0].StudyInstanceUID, "one study")
    # Patient, study and frame of reference are the planning CT's, carried by ingest.
    plan = pydicom.dcmread(sorted(glob.glob(os.path.join(acq, "planning_ct", "*.dcm")))[0])
    check(ds[0].PatientID == plan.PatientID, f"the planning CT's patient ({ds[0].PatientID})")
    check(ds[0].StudyInstanceUID == plan.StudyInstanceUID, "the planning CT's study")
    check(ds[0].FrameOfReferenceUID == plan.FrameOfReferenceUID, "the planning CT's frame of reference")
    check(ds[0].PatientPosition == plan.PatientPosition, f"the planning CT's patient position ({ds[0].PatientPosition})")
    manifest = json.load(open(os.path.join(ing, "manifest.json")))["ingest"]
    check(manifest["orientation_source"].startswith("planning CT"), "orientation from the planning CT")
    r = subprocess.run([CT4D, "--set", "ingest.orientation=FFS", "ingest", acq, "--out", os.path.join(d, "ffs")],
                       capture_output=True, text=True)
    check(r.returncode == 2 and "ingest.orientation" in r.stderr,
          f"a setting that contradicts the planning CT's Patient Position is an error ({r.returncode})")
    z = sorted(float(x.ImagePositionPatient[2]) for x in ds)
    check(np.allclose(np.diff(z), 4.0, atol=1e-3), "slices 4 mm apart")
    hu = np.stack([x.pixel_array * float(x.RescaleSlope) + float(x.RescaleIntercept) for x in
                   sorted(ds, key=lambda x: float(x.ImagePositionPatient[2]))])
    # One HU map for every series, from the prior's air and tissue peaks (export.json).
    hm = json.load(open(os.path.join(out, "export.json")))["hu_map"]
    check(hm["method"] == "data" and hm["source"] == "prior", f"HU map from the prior's peaks ({hm['method']}, {hm['source']})")
    check(abs(hm["slope_hu_mm"] * hm["air_mu_per_mm"] + hm["intercept_hu"] + 1000) < 0.01 and
          abs(hm["slope_hu_mm"] * hm["tissue_mu_per_mm"] + hm["intercept_hu"] - hm["tissue_hu"]) < 0.01,
          f"the map pins air to -1000 HU and tissue to {hm['tissue_hu']} HU "
          f"(the fixed constant would read that tissue {hm['fixed_map_tissue_hu']:+.1f} HU)")
    hu_ref = hm["slope_hu_mm"] * v_phase + hm["intercept_hu"]
    inside = (hu_ref > -1000) & (hu_ref < 3000)
    check(np.abs(hu[inside] - hu_ref[inside]).max() <= 1.0, "DICOM pixels equal the volume under the HU map to 1 HU")
    if shutil.which("dciodvfy"):
        r = subprocess.run(["dciodvfy", files[0]], capture_output=True, text=True)
        errors = [l for l in (r.stdout + r.stderr).splitlines() if l.startswith("Error")]
        check(not errors, f"dciodvfy: no errors ({errors[:3]})")

    # Bad input: a truncated HND makes ingest fail, naming the file, and writes nothing.
    bad = os.path.join(d, "bad")
    shutil.copytree(acq, bad)
    victim = sorted(glob.glob(os.path.join(bad, "acquisition", "*.hnd")))[5]
    with open(victim, "r+b") as f:
        f.truncate(2000)
    r = subprocess.run([CT4D, "ingest", bad, "--out", os.path.join(d, "bad_ing")], capture_output=True, text=True)
    check(r.returncode == 3, f"truncated HND: exit code 3 ({r.returncode})")
    check(os.path.basename(victim) in r.stderr, "the error names the file")
    check(not os.path.exists(os.path.join(d, "bad_ing")), "nothing written for a broken acquisition")

print(f"{len(failures)} failed" if failures else "all checks passed")
sys.exit(1 if failures else 0)
