#!/usr/bin/env python3
"""Report of a demo run (scripts/demo.sh): sorting against the phantom's true phases,
each phase FDK and the prior against the phantom's truth volumes (time beside error),
and pictures. Writes OUT/REPORT.md and OUT/report_*.png. Needs only numpy (installed by
scripts/setup.sh): it reads ct4d's MetaImage files and writes PNG itself."""
import csv
import json
import os
import struct
import sys
import zlib

import numpy as np

_MET_TYPES = {"MET_FLOAT": "<f4", "MET_DOUBLE": "<f8", "MET_SHORT": "<i2", "MET_USHORT": "<u2",
              "MET_UCHAR": "u1", "MET_CHAR": "i1", "MET_INT": "<i4", "MET_UINT": "<u4"}


def load(p):
    """A single-file, uncompressed MetaImage (.mha) as (array z,y,x; origin; spacing)."""
    with open(p, "rb") as f:
        data = f.read()
    h, pos = {}, 0
    while True:
        end = data.index(b"\n", pos)
        k, _, v = data[pos:end].decode("latin-1").partition("=")
        h[k.strip()] = v.strip()
        pos = end + 1
        if k.strip() == "ElementDataFile":
            break
    if h.get("ElementDataFile") != "LOCAL" or h.get("CompressedData", "False") == "True":
        raise SystemExit(f"{p}: only single-file uncompressed MetaImage is read here")
    dims = [int(x) for x in h["DimSize"].split()]
    ch = int(h.get("ElementNumberOfChannels", "1"))
    arr = np.frombuffer(data, dtype=_MET_TYPES[h["ElementType"]], count=int(np.prod(dims)) * ch, offset=pos)
    arr = arr.reshape(dims[::-1] + ([ch] if ch > 1 else [])).astype(np.float64)
    return arr, np.array([float(x) for x in h["Offset"].split()]), np.array([float(x) for x in h["ElementSpacing"].split()])


def write_png(gray, path):
    """8-bit greyscale PNG."""
    h, w = gray.shape
    raw = b"".join(b"\x00" + gray[r].tobytes() for r in range(h))
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)


def circ(a, b):
    d = np.abs(np.asarray(a) - np.asarray(b)) % 1.0
    return np.minimum(d, 1.0 - d)


def to_png(arr, lo, hi, path):
    a = np.clip((arr - lo) / (hi - lo), 0, 1)
    scale = max(1, 512 // max(1, arr.shape[0]))
    a = np.repeat(np.repeat(a, scale, axis=0), scale, axis=1)
    write_png(np.ascontiguousarray((a * 255).astype(np.uint8)), path)


def main(out):
    truth_dir = os.path.join(out, "acquisition", "truth")
    tj = json.load(open(os.path.join(truth_dir, "truth.json")))
    mu_w = tj.get("mu_water_per_mm", 0.0195)
    sort = json.load(open(os.path.join(out, "sorted", "sort.json")))
    timings = {}
    for line in open(os.path.join(out, "timings.txt")):
        k, v = line.split()
        timings[k] = int(v) / 1000.0

    # Sorting against the true phase of every view.
    true_phase = {}
    with open(os.path.join(truth_dir, "views.csv")) as f:
        for r in csv.DictReader(f):
            true_phase[int(r["index"])] = float(r["phase"])
    err = []
    with open(os.path.join(out, "sorted", "phases.csv")) as f:
        for r in csv.DictReader(f):
            if int(r["bin"]) >= 0:
                err.append(circ(float(r["phase"]), true_phase[int(r["index"])]))
    err = np.array(err)

    # Volumes against the truth (same grid), inside the body.
    rows = []
    bins = sort["bins"]
    truth0, org, sp = load(os.path.join(truth_dir, "phase_00.mha"))
    body = truth0 > 0.5 * mu_w
    zz, yy, xx = np.meshgrid(*[np.arange(n) for n in truth0.shape], indexing="ij")
    X, Y, Z = org[0] + xx * sp[0], org[1] + yy * sp[1], org[2] + zz * sp[2]

    def metrics(v, t):
        a, b = v[body], t[body]
        ncc = float(np.corrcoef(a, b)[0, 1])
        rmse_hu = float(np.sqrt(np.mean((a - b) ** 2)) / mu_w * 1000)
        return ncc, rmse_hu

    def centroid(v, c):
        """Tumour centre of mass: attenuation above lung + half the way to tissue within 18 mm of c."""
        m = (X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2 < 18.0 ** 2
        w = np.clip(v - 0.6 * mu_w, 0, None) * m
        return np.array([(w * X).sum(), (w * Y).sum(), (w * Z).sum()]) / max(w.sum(), 1e-30)

    def restore_summary(k):
        p = os.path.join(out, "recon", f"restored_{k:02d}.json")
        return json.load(open(p)) if os.path.exists(p) else None

    have_restore = restore_summary(0) is not None
    ex = min(range(bins), key=lambda k: tj["phases"][k]["mean_s"])
    prior, _, _ = load(os.path.join(out, "recon", "prior.mha"))
    mean_truth, _, _ = load(os.path.join(truth_dir, "mean_all_views.mha"))
    p_ncc, p_rmse = metrics(prior, mean_truth)
    dvf = {}
    if have_restore:
        for k in range(bins):
            dvf[k] = (load(os.path.join(out, "recon", f"dvf_{k:02d}.mha"))[0], load(os.path.join(truth_dir, f"dvf_phase_{k:02d}.mha"))[0])
    vols = {}
    for k in range(bins):
        t, _, _ = load(os.path.join(truth_dir, f"phase_{k:02d}.mha"))
        v, _, _ = load(os.path.join(out, "recon", f"phase_{k:02d}.mha"))
        c = tj["phases"][k].get("tumour0_centre_mm", [0, 0, 0])
        ct = centroid(t, c)
        rep = sort["bin_reports"][k]
        dropped = rep.get("dropped", None)
        views = f"{rep['views']} / {dropped}" if dropped is not None else f"{rep['views']}"
        row = {"k": k, "views": views, "gap": rep["largest_gap_deg"], "fdk": metrics(v, t),
               "fdk_com": float(np.linalg.norm(centroid(v, c) - ct)), "prior": metrics(prior, t),
               "prior_com": float(np.linalg.norm(centroid(prior, c) - ct)), "fdk_s": timings.get(f"fdk_phase_{k}", float("nan"))}
        r = None
        if have_restore:
            r, _, _ = load(os.path.join(out, "recon", f"restored_{k:02d}.mha"))
            js = restore_summary(k)
            row.update({"rest": metrics(r, t), "rest_com": float(np.linalg.norm(centroid(r, c) - ct)),
                        "rest_s": timings.get(f"restore_phase_{k}", float("nan")), "it": js["iterations"],
                        "term": js["termination"]})
            # The field relative to the end-exhale phase against the truth's (the prior is the
            # motion-blurred full scan, the truth's reference the end-exhale state: the
            # difference of two phases' fields cancels the reference).
            d_ours = dvf[k][0] - dvf[ex][0]
            d_true = dvf[k][1] - dvf[ex][1]
            e = np.linalg.norm(d_ours - d_true, axis=-1)[body]
            row["dvf_err"] = (float(np.mean(e)), float(np.percentile(e, 95)))
        vols[k] = (v, t, r)
        rows.append(row)

    # Pictures: coronal slices through the first tumour at end inhale and end exhale.
    tumour = tj["phases"][0].get("tumour0_centre_mm", [0, 0, 0])
    j = int(round((tumour[1] - org[1]) / sp[1]))
    j = min(max(j, 0), truth0.shape[1] - 1)
    lo, hi = 0.0, 1.6 * mu_w
    panels = []
    for k in (0, ex):
        panels += [vols[k][1][:, j, :], vols[k][0][:, j, :]] + ([vols[k][2][:, j, :]] if have_restore else [])
    panels.append(prior[:, j, :])
    gap = np.full((panels[0].shape[0], 4), hi)
    montage = np.concatenate(sum(([np.flipud(p), gap] for p in panels), [])[:-1], axis=1)
    to_png(montage, lo, hi, os.path.join(out, "report_coronal.png"))

    total = timings.get("total", float("nan"))
    md = []
    md.append("# ct4d demo report\n")
    md.append(f"Synthetic acquisition: preset `{tj.get('preset')}`, seed {tj.get('seed')}; "
              f"{sort['views']} views. Stages run: phantom, ingest, sort, FDK (prior and per phase), "
              + ("restore of every phase from the full-scan FDK prior, DICOM export of the restored phases.\n" if have_restore else
                 "DICOM export of the per-phase FDKs (no restore ran).\n"))
    md.append("## Time per stage (this machine, CPU)\n")
    md.append("| stage | s |\n|---|---|")
    for k in ("phantom", "ingest", "sort", "fdk_prior", "export"):
        if k in timings:
            md.append(f"| {k} | {timings[k]:.2f} |")
    md.append(f"| fdk, all {bins} phases | {sum(r['fdk_s'] for r in rows):.2f} |")
    if have_restore:
        md.append(f"| restore, all {bins} phases | {sum(r['rest_s'] for r in rows):.2f} |")
    md.append(f"| total | {total:.2f} |\n")
    md.append("## Sorting\n")
    md.append(f"Signal `{sort['signal']}` (quality {sort['quality']:.3f}), median period {sort['median_period_s']:.2f} s, "
              f"{sort['irregular_cycles']} irregular cycles, {sort['excluded_views']} views excluded. "
              f"Phase error against the truth: median {100 * np.median(err):.2f}% of a cycle, "
              f"95th percentile {100 * np.percentile(err, 95):.2f}%.\n")
    md.append("![sorting](sorted/sort.png)\n")
    md.append("## Volumes against the truth of each phase (inside the body)\n")
    md.append(f"Full-scan prior against the time-averaged truth: NCC {p_ncc:.3f}, RMSE {p_rmse:.0f} HU "
              f"(FDK {timings.get('fdk_prior', float('nan')):.2f} s). Per phase, against that phase's truth: NCC, RMSE (HU) and "
              "the tumour's centre-of-mass error (mm) of the phase FDK, of the prior itself and of the restored phase; "
              "the restored field's error against the true field, relative to the end-exhale phase (mean and 95th "
              "percentile, mm).\n")
    if have_restore:
        md.append("| phase | views kept / dropped | gap (deg) | FDK NCC | FDK HU | FDK mm | prior NCC | prior HU | prior mm | restored NCC | "
                  "restored HU | restored mm | field err mm (mean / p95) | iterations | stop | restore s |")
        md.append("|" + "---|" * 16)
        for r in rows:
            md.append(f"| {r['k']} | {r['views']} | {r['gap']:.0f} | {r['fdk'][0]:.3f} | {r['fdk'][1]:.0f} | {r['fdk_com']:.1f} | "
                      f"{r['prior'][0]:.3f} | {r['prior'][1]:.0f} | {r['prior_com']:.1f} | **{r['rest'][0]:.3f}** | "
                      f"**{r['rest'][1]:.0f}** | **{r['rest_com']:.1f}** | {r['dvf_err'][0]:.1f} / {r['dvf_err'][1]:.1f} | "
                      f"{r['it']} | {r['term']} | {r['rest_s']:.1f} |")
    else:
        md.append("| phase | views kept / dropped | gap (deg) | FDK NCC | FDK HU | FDK mm | FDK time (s) |\n|---|---|---|---|---|---|---|")
        for r in rows:
            md.append(f"| {r['k']} | {r['views']} | {r['gap']:.0f} | {r['fdk'][0]:.3f} | {r['fdk'][1]:.0f} | {r['fdk_com']:.1f} | "
                      f"{r['fdk_s']:.2f} |")
    md.append("\nCoronal slices through the tumour, left to right: " +
              (f"truth, FDK and restored at end inhale (phase 0), the same at end exhale (phase {ex}), "
               if have_restore else f"truth and FDK at end inhale (phase 0), the same at end exhale (phase {ex}), ") +
              "and the full-scan prior (motion blurred).\n")
    md.append("![coronal](report_coronal.png)\n")
    md.append("DICOM: `dicom/` holds one CT series per " + ("restored " if have_restore else "") +
              "phase and the prior, one study and frame of reference (`dicom/export.json`).\n")
    open(os.path.join(out, "REPORT.md"), "w").write("\n".join(md) + "\n")
    worst = min(rows, key=lambda r: (r["rest"][0] - max(r["fdk"][0], r["prior"][0])) if have_restore else r["fdk"][0])
    line = (f"report: {os.path.join(out, 'REPORT.md')}: phase error median {100 * np.median(err):.2f}% p95 "
            f"{100 * np.percentile(err, 95):.2f}%; FDK NCC {min(r['fdk'][0] for r in rows):.3f}..{max(r['fdk'][0] for r in rows):.3f}; "
            f"prior NCC {p_ncc:.3f}")
    if have_restore:
        line += (f"; restored NCC {min(r['rest'][0] for r in rows):.3f}..{max(r['rest'][0] for r in rows):.3f}, "
                 f"RMSE {min(r['rest'][1] for r in rows):.0f}..{max(r['rest'][1] for r in rows):.0f} HU, tumour COM "
                 f"{max(r['rest_com'] for r in rows):.2f} mm at most")
    print(line)
    if "--check" in sys.argv and have_restore:
        # Every restored phase beats both the prior and its FDK on NCC and RMSE, and the
        # prior on the tumour's centre of mass; against the FDK's centroid (noisy but
        # unbiased) it may trail by at most a quarter voxel.
        quarter = 0.25 * float(np.max(sp))
        bad = [r["k"] for r in rows if not (r["rest"][0] > max(r["fdk"][0], r["prior"][0]) and
                                           r["rest"][1] < min(r["fdk"][1], r["prior"][1]) and
                                           r["rest_com"] < r["prior_com"] and r["rest_com"] <= r["fdk_com"] + quarter)]
        if bad:
            raise SystemExit(f"report: restored phases {bad} do not beat both the prior and their FDK")


def fdk_grid(path):
    """The `ct4d --set fdk.*` options that reconstruct on the grid of a (centred) volume."""
    arr, _, sp = load(path)
    nz, _, nx = arr.shape
    return (f"--set fdk.size_xy={nx} --set fdk.size_z={nz} --set fdk.spacing_xy_mm={sp[0]:g} "
            f"--set fdk.spacing_z_mm={sp[2]:g}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--fdk-grid":
        print(fdk_grid(sys.argv[2]))
    else:
        main(sys.argv[1])
