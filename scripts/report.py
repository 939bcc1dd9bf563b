#!/usr/bin/env python3
"""Report of a `ct4d run` (which calls `report.py --run OUT` given a phantom's truth):
sorting against the phantom's true phases, each phase's FDK, the prior and the restored
phase against the truth volumes (time beside error), and pictures. Adds the figures to
OUT/report.json (key "quality"; --check fails unless every restored phase beats its prior
and its FDK, and comes within 0.003 NCC of its ceiling where the phantom wrote one) and writes OUT/report.html (self-contained), OUT/REPORT.md, OUT/report_*.png. Needs only numpy (installed by
scripts/setup.sh): it reads ct4d's MetaImage files and writes PNG itself."""
import concurrent.futures
import csv
import json
import os
import struct
import sys
import zlib

try:
    import numpy as np
except ImportError as e:  # `ct4d run` reads 77 as "no quality against the truth here"
    print(f"report: {e}", file=sys.stderr)
    sys.exit(77)

_MET_TYPES = {"MET_FLOAT": "<f4", "MET_DOUBLE": "<f8", "MET_SHORT": "<i2", "MET_USHORT": "<u2",
              "MET_UCHAR": "u1", "MET_CHAR": "i1", "MET_INT": "<i4", "MET_UINT": "<u4"}


def load(p, native=False):
    """A single-file, uncompressed MetaImage (.mha) as (array z,y,x; origin; spacing): in
    float64, or (native) in the file's own type, mapped rather than read (a large volume
    that is only averaged down is never copied whole)."""
    h, pos = {}, 0
    with open(p, "rb") as f:
        while True:
            line = f.readline()
            if not line:
                raise SystemExit(f"{p}: no ElementDataFile in the MetaImage header")
            pos += len(line)
            k, _, v = line.rstrip(b"\r\n").decode("latin-1").partition("=")
            h[k.strip()] = v.strip()
            if k.strip() == "ElementDataFile":
                break
    if h.get("ElementDataFile") != "LOCAL" or h.get("CompressedData", "False") == "True":
        raise SystemExit(f"{p}: only single-file uncompressed MetaImage is read here")
    dims = [int(x) for x in h["DimSize"].split()]
    ch = int(h.get("ElementNumberOfChannels", "1"))
    shape = tuple(dims[::-1] + ([ch] if ch > 1 else []))
    arr = np.memmap(p, dtype=_MET_TYPES[h["ElementType"]], mode="r", offset=pos, shape=shape)
    arr = np.asarray(arr) if native else arr.astype(np.float64)
    return arr, np.array([float(x) for x in h["Offset"].split()]), np.array([float(x) for x in h["ElementSpacing"].split()])


def on_grid(vol, grid):
    """(array, origin, spacing) on the truth's grid (shape, origin, spacing): itself where
    the grids agree; where the reconstruction grid is finer by whole factors with aligned
    voxel corners, each truth voxel's block of voxels averaged (the truth is a partial
    volume average too); otherwise the nearest voxel to each truth voxel's centre."""
    arr, org, sp = vol
    shape, org_t, sp_t = grid
    if arr.shape[:3] == tuple(shape) and np.allclose(org, org_t) and np.allclose(sp, sp_t):
        return np.asarray(arr, dtype=np.float64)
    ratio = sp_t / sp  # x, y, z
    first = (org_t - sp_t / 2 - (org - sp / 2)) / sp  # fine index of each truth voxel's first corner
    f, s = np.rint(ratio).astype(int), np.rint(first).astype(int)
    n = np.array(shape[::-1])  # x, y, z
    if (np.allclose(ratio, f, atol=1e-6) and np.allclose(first, s, atol=1e-3) and (f >= 1).all() and (s >= 0).all()
            and (s + n * f <= np.array(arr.shape[:3][::-1])).all()):
        sub = arr[s[2]:s[2] + n[2] * f[2], s[1]:s[1] + n[1] * f[1], s[0]:s[0] + n[0] * f[0]]
        sub = sub.reshape((n[2], f[2], n[1], f[1], n[0], f[0]) + arr.shape[3:])
        return sub.mean(axis=(1, 3, 5), dtype=np.float64)
    idx = [np.clip(np.rint((org_t[a] + np.arange(n[a]) * sp_t[a] - org[a]) / sp[a]).astype(int), 0, arr.shape[2 - a] - 1)
           for a in range(3)]
    return arr[np.ix_(idx[2], idx[1], idx[0])].astype(np.float64)


def field_on_grid(vol, grid):
    """A vector field (array z,y,x,3; origin; spacing), or a volume (z,y,x), read
    trilinearly at the points of another grid (shape, origin, spacing), clamped at its
    edges (a stored field lies on a grid of its own over the volume's box, read as a
    planning system reads it; the tumour's volume is sampled finer than the voxels)."""
    arr, org, sp = vol
    shape, org_t, sp_t = grid
    if arr.shape[:3] == tuple(shape) and np.allclose(org, org_t) and np.allclose(sp, sp_t):
        return np.asarray(arr, dtype=np.float64)
    out = np.asarray(arr, dtype=np.float32)
    for a in range(3):  # x, y, z: one axis at a time (numpy axis 2 - a), each pass smaller
        ax = 2 - a
        m = out.shape[ax]
        c = np.clip((org_t[a] + np.arange(shape[ax]) * sp_t[a] - org[a]) / sp[a], 0, m - 1)
        i0 = np.minimum(np.floor(c).astype(int), max(m - 2, 0))
        f = c - i0 if m > 1 else np.zeros_like(c)
        i1 = np.minimum(i0 + 1, m - 1)
        w = f.reshape([-1 if d == ax else 1 for d in range(out.ndim)])
        out = np.take(out, i0, axis=ax) * (1 - w) + np.take(out, i1, axis=ax) * w
    return out.astype(np.float64)


def write_replacing(path, data):
    """`data` (bytes or text) into `path` through a temporary name beside it and a rename:
    a reader sees the old file or the whole new one, never half of it."""
    d, name = os.path.split(path)
    tmp = os.path.join(d, f".{name}.tmp-{os.getpid()}-0")
    with open(tmp, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data)
    os.replace(tmp, path)


def write_png(gray, path):
    """8-bit greyscale PNG."""
    h, w = gray.shape
    raw = b"".join(b"\x00" + gray[r].tobytes() for r in range(h))
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    write_replacing(path, png)


def plot(series, path, xlabel_max=None, points=False, w=560, h=260):
    """A plot without a plotting library: each (x, y) series as a line (or points) in its
    own grey on white, axes at the data's ranges (x from 0, y from 0). Returns the ranges."""
    xs = np.concatenate([np.asarray(x, float) for x, _ in series])
    ys = np.concatenate([np.asarray(y, float) for _, y in series])
    xmax = float(np.nanmax(xs)) if xlabel_max is None else xlabel_max
    ymax = float(np.nanmax(ys)) * 1.05
    xmax, ymax = (xmax if xmax > 0 else 1.0), (ymax if ymax > 0 else 1.0)
    img = np.full((h, w), 255, np.uint8)
    m = 12
    img[h - m, m:w - m] = 0
    img[m:h - m, m] = 0

    def px(x, y):
        return (m + (np.asarray(x) / xmax) * (w - 3 * m)).astype(int), (h - m - (np.asarray(y) / ymax) * (h - 3 * m)).astype(int)

    for i, (x, y) in enumerate(series):
        grey = int(200 * i / max(1, len(series) - 1)) if len(series) > 1 else 0
        x, y = np.asarray(x, float), np.asarray(y, float)
        if points:
            cx, cy = px(x, y)
            for a, b in zip(cx, cy):
                img[max(b - 2, 0):b + 3, max(a - 2, 0):a + 3] = grey
            continue
        for a in range(len(x) - 1):
            t = np.linspace(0, 1, 50)
            cx, cy = px(x[a] + t * (x[a + 1] - x[a]), y[a] + t * (y[a + 1] - y[a]))
            ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
            img[cy[ok], cx[ok]] = grey
            img[np.clip(cy[ok] + 1, 0, h - 1), cx[ok]] = grey
    write_png(img, path)
    return xmax, ymax


def circ(a, b):
    d = np.abs(np.asarray(a) - np.asarray(b)) % 1.0
    return np.minimum(d, 1.0 - d)


def to_png(arr, lo, hi, path):
    a = np.clip((arr - lo) / (hi - lo), 0, 1)
    scale = max(1, 512 // max(1, arr.shape[0]))
    a = np.repeat(np.repeat(a, scale, axis=0), scale, axis=1)
    write_png(np.ascontiguousarray((a * 255).astype(np.uint8)), path)


def main_run(out):
    """`ct4d run`'s layout: OUT/report.json names the work folder and the truth; the quality
    against the truth goes into report.json (key "quality"), beside REPORT.md and report.html."""
    rp = os.path.join(out, "report.json")
    rj = json.load(open(rp))
    if not rj.get("truth"):
        raise SystemExit(f"report: {rp} names no truth: nothing to compare")
    work = rj["work"]
    truth_phases = len(json.load(open(os.path.join(rj["truth"], "truth.json"))).get("phases", []))
    if truth_phases != rj["sorting"]["bins"]:
        print(f"report: the truth has {truth_phases} phases, the sorting {rj['sorting']['bins']} bins: no comparison")
        return
    timings = {k: v["seconds"] for k, v in rj["stages"].items()}
    for ph in rj["phases"]:
        timings[f"fdk_phase_{ph['bin']}"] = ph["fdk"]["seconds"]
        timings[f"restore_phase_{ph['bin']}"] = ph["restore"]["seconds"]
    timings["export"] = sum(ph["export"]["seconds"] + ph["deliver"]["seconds"] for ph in rj["phases"])
    timings["total"] = sum(timings.values())
    timings["wall"] = float(rj.get("wall_seconds", float("nan")))
    sort_png = os.path.relpath(os.path.join(work, "sorted", "sort.png"), out)
    q = report(out, rj["truth"], os.path.join(work, "sorted"), os.path.join(work, "recon"), timings, sort_png)
    q["data_residuals"] = rj["quality"].get("phases") if rj.get("quality", {}).get("kind") == "data residuals" else \
        rj["quality"].get("data_residuals")
    rj["quality"] = q
    write_replacing(rp, json.dumps(rj, indent=1) + "\n")
    write_html(out, rj)
    check(q)


def write_html(out, rj):
    """report.html, self-contained: the tables of report.json and the pictures inline."""
    import base64
    import html

    def img(path):
        if not os.path.exists(path):
            return ""
        return f'<img src="data:image/png;base64,{base64.b64encode(open(path, "rb").read()).decode()}" style="max-width:100%">'

    q = rj["quality"]
    h = ["<!doctype html><html><head><meta charset='utf-8'><title>ct4d report</title>",
         "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
         "padding:2px 6px;text-align:right}</style></head><body>",
         f"<h1>ct4d report</h1><p>{html.escape(rj['command'])}; device {html.escape(rj['device'])}"
         f"{'; workers ' + html.escape(', '.join(rj['workers'])) if len(rj.get('workers', [])) > 1 else ''}; "
         f"{rj['sorting']['views']} views, {rj['sorting']['bins']} phases; this invocation {rj['wall_seconds']:.1f} s.</p>",
         "<h2>Time per stage (s, as computed; 'reused' where this invocation took the earlier result)</h2><table>"
         "<tr><th>stage</th><th>s</th><th></th></tr>"]
    for k, v in rj["stages"].items():
        h.append(f"<tr><td>{k}</td><td>{v['seconds']:.2f}</td><td>{'run' if v['redone'] else 'reused'}</td></tr>")
    h.append("</table><h2>Per phase against its truth (inside the body)</h2><p>Prior against the time-averaged truth: "
             f"NCC {q['prior']['ncc']:.3f}, RMSE {q['prior']['rmse_hu']:.0f} HU.</p><table><tr><th>phase</th><th>FDK NCC</th>"
             "<th>FDK HU</th><th>prior NCC</th><th>prior HU</th><th>restored NCC</th><th>restored HU</th>"
             "<th>tumour COM mm</th><th>tumour volume %</th><th>field err mm</th><th>iterations</th><th>stop</th><th>FDK s</th><th>restore s</th></tr>")
    for p, ph in zip(q["phases"], rj["phases"]):
        s = ph["restore_summary"]
        h.append(f"<tr><td>{p['bin']}</td><td>{p['fdk']['ncc']:.3f}</td><td>{p['fdk']['rmse_hu']:.0f}</td>"
                 f"<td>{p['prior']['ncc']:.3f}</td><td>{p['prior']['rmse_hu']:.0f}</td><td><b>{p['restored']['ncc']:.3f}</b></td>"
                 f"<td><b>{p['restored']['rmse_hu']:.0f}</b></td><td>{p['restored']['tumour_com_mm']:.1f}</td>"
                 f"<td>{p['restored']['tumour_volume_pct']:+.1f}</td>"
                 f"<td>{p['field_error_mm']['mean']:.1f} / {p['field_error_mm']['p95']:.1f}</td><td>{s.get('iterations')}</td>"
                 f"<td>{html.escape(str(s.get('termination')))}</td><td>{ph['fdk']['seconds']:.2f}</td>"
                 f"<td>{ph['restore']['seconds']:.1f}</td></tr>")
    h.append("</table><h2>Breathing trace and bins</h2>" + img(os.path.join(rj["work"], "sorted", "sort.png")))
    h.append("<h2>Coronal slices through the tumour</h2><p>Truth, FDK and restored at end inhale (phase 0), the same at "
             "end exhale, and the full-scan prior.</p>" + img(os.path.join(out, "report_coronal.png")))
    h.append("<h2>Orthogonal slices through the tumour</h2><p>Rows axial, coronal, sagittal; left to right the FDK "
             "and the restored image of end inhale (phase 0), then of end exhale.</p>" + img(os.path.join(out, "report_slices.png")))
    h.append("<h2>Displacement</h2><p>Coronal: the restored end-inhale image and the magnitude of its displacement "
             "relative to end exhale (white: the largest).</p>" + img(os.path.join(out, "report_dvf.png")))
    h.append("<h2>Convergence</h2><p>Each phase's cost over its iterations (all levels in turn), relative to its first; "
             "x from 0 to the most iterations, y from 0 to 1.05.</p>" + img(os.path.join(out, "report_convergence.png")))
    h.append("<h2>Time against error</h2><p>Per phase: restore time (x, s, from 0) against the restored phase's RMSE "
             "(y, HU, from 0).</p>" + img(os.path.join(out, "report_time_error.png")))
    h.append("</body></html>")
    write_replacing(os.path.join(out, "report.html"), "\n".join(h) + "\n")


def report(out, truth_dir, sorted_dir, recon_dir, timings, sort_png):
    tj = json.load(open(os.path.join(truth_dir, "truth.json")))
    mu_w = tj.get("mu_water_per_mm", 0.0195)
    sort = json.load(open(os.path.join(sorted_dir, "sort.json")))

    # Sorting against the true phase of every view.
    true_phase = {}
    with open(os.path.join(truth_dir, "views.csv")) as f:
        for r in csv.DictReader(f):
            true_phase[int(r["index"])] = float(r["phase"])
    err = []
    with open(os.path.join(sorted_dir, "phases.csv")) as f:
        for r in csv.DictReader(f):
            if int(r["bin"]) >= 0:
                err.append(circ(float(r["phase"]), true_phase[int(r["index"])]))
    err = np.array(err)

    # Volumes against the truth (same grid), inside the body.
    rows = []
    bins = sort["bins"]
    truth0, org, sp = load(os.path.join(truth_dir, "phase_00.mha"))
    grid = (truth0.shape, org, sp)

    # The run's volumes and fields on the truth's grid (a finer reconstruction averaged
    # down), read on every CPU thread at once (numpy lets go of the GIL as it reduces).
    wanted = [os.path.join(recon_dir, n) for n in ["prior.mha", "prior_ct.mha", "prior_4dct.mha", "prior_mc.mha"]
              + [f"{w}_{k:02d}.mha" for k in range(bins) for w in ("phase", "restored")]
              + [os.path.join("first", f"restored_{k:02d}.mha") for k in range(bins)]]
    fields = [os.path.join(recon_dir, f"dvf_{k:02d}.mha") for k in range(bins)]
    with concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        on_truth = dict(zip(wanted, pool.map(lambda p: on_grid(load(p, native=True), grid) if os.path.exists(p) else None,
                                             wanted)))
        on_truth.update(zip(fields, pool.map(lambda p: field_on_grid(load(p, native=True), grid) if os.path.exists(p) else None,
                                             fields)))

    def rload(p):
        v = on_truth.get(p)
        return v if v is not None else on_grid(load(p, native=True), grid)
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

    # The tumour's volume, sampled finer than the voxels (a quarter of the finest spacing,
    # trilinear) so that it is not counted in whole voxels: at 4 mm one voxel is 1.5% of
    # a 20 mm tumour.
    step = 0.25 * float(np.min(np.abs(sp)))
    ball = np.arange(-18.0, 18.0 + 1e-9, step)
    bz, by, bx = np.meshgrid(ball, ball, ball, indexing="ij")
    inside = bx ** 2 + by ** 2 + bz ** 2 < 18.0 ** 2

    def tumour_volume(v, c):
        """Tumour volume (mm^3): the points within 18 mm of c (on a lattice of `step`)
        whose attenuation, trilinear between voxels, is above the level half way from lung
        to tissue (the level `centroid` weighs from)."""
        box = ((len(ball),) * 3, np.asarray(c, float) + ball[0], np.full(3, step))
        return float(np.count_nonzero(field_on_grid((v, org, sp), box)[inside] > 0.6 * mu_w)) * step ** 3

    def volume_pct(v, c, vt):
        """The tumour's volume against the truth's, the same way measured: percent difference."""
        return 100.0 * (tumour_volume(v, c) - vt) / max(vt, 1e-30)

    def tumour_fit(name, x, c, ct, vt):
        """Image x's tumour against the truth's (centre ct, volume vt): {name_com: centre
        error mm, name_vol: volume % difference}."""
        return {f"{name}_com": float(np.linalg.norm(centroid(x, c) - ct)), f"{name}_vol": volume_pct(x, c, vt)}

    def restore_summary(k):
        p = os.path.join(recon_dir, f"restored_{k:02d}.json")
        return json.load(open(p)) if os.path.exists(p) else None

    have_restore = restore_summary(0) is not None
    ex = min(range(bins), key=lambda k: tj["phases"][k]["mean_s"])
    # The prior the restores used (a summary names it: the full-scan FDK, the planning CT
    # aligned onto it under restore.prior planning-ct, or a phase of the planning 4D-CT
    # aligned onto it under planning-4dct).
    prior_path, prior_name = os.path.join(recon_dir, "prior.mha"), "the full-scan FDK prior"
    first = restore_summary(0) or {}
    used = os.path.basename(first.get("prior", ""))
    if used == "prior_ct.mha" and os.path.exists(os.path.join(recon_dir, used)):
        prior_path, prior_name = os.path.join(recon_dir, used), "the planning CT aligned onto the full-scan FDK"
    if used == "prior_4dct.mha" and os.path.exists(os.path.join(recon_dir, used)):
        prior_path = os.path.join(recon_dir, used)
        prior_name = first.get("prior_description", "a phase of the planning 4D-CT aligned onto the full-scan FDK")
    prior = rload(prior_path)
    mean_truth, _, _ = load(os.path.join(truth_dir, "mean_all_views.mha"))
    p_ncc, p_rmse = metrics(prior, mean_truth)
    dvf = {}
    if have_restore:
        for k in range(bins):
            dvf[k] = (rload(os.path.join(recon_dir, f"dvf_{k:02d}.mha")), load(os.path.join(truth_dir, f"dvf_phase_{k:02d}.mha"))[0])
    vols = {}
    for k in range(bins):
        t, _, _ = load(os.path.join(truth_dir, f"phase_{k:02d}.mha"))
        v = rload(os.path.join(recon_dir, f"phase_{k:02d}.mha"))
        c = tj["phases"][k].get("tumour0_centre_mm", [0, 0, 0])
        ct = centroid(t, c)
        vt = tumour_volume(t, c)
        rep = sort["bin_reports"][k]
        dropped = rep.get("dropped", None)
        views = f"{rep['views']} / {dropped}" if dropped is not None else f"{rep['views']}"
        row = {"k": k, "views": views, "gap": rep["largest_gap_deg"], "fdk": metrics(v, t), "prior": metrics(prior, t),
               "fdk_s": timings.get(f"fdk_phase_{k}", float("nan")), "tumour_mm3": vt,
               **tumour_fit("fdk", v, c, ct, vt), **tumour_fit("prior", prior, c, ct, vt)}
        cp = os.path.join(truth_dir, f"ceiling_phase_{k:02d}.mha")
        if os.path.exists(cp):  # the FDK of every view at this phase's state: the ceiling
            ceil = load(cp)[0]
            row.update({"ceil": metrics(ceil, t), **tumour_fit("ceil", ceil, c, ct, vt)})
        r = None
        if have_restore:
            r = rload(os.path.join(recon_dir, f"restored_{k:02d}.mha"))
            js = restore_summary(k)
            fp = os.path.join(recon_dir, "first", f"restored_{k:02d}.mha")
            if os.path.exists(fp):  # restore.prior mc-fdk: the first restore, from the full-scan FDK
                row["first"] = metrics(rload(fp), t)
                row["refinement"] = js.get("refinement", {})
            row.update({"rest": metrics(r, t), **tumour_fit("rest", r, c, ct, vt),
                        "rest_s": timings.get(f"restore_phase_{k}", float("nan")), "it": js["iterations"],
                        "term": js["termination"]})
            if "refine" in js:  # the image refinement after the warp (restore.refine_iterations)
                row["it"] = f"{js['iterations']} + {js['refine']['iterations']}"
                rf = js["refine"]
                if rf.get("skipped_short_arc"):
                    img = f"skipped, a {rf.get('arc_deg', 0):.0f}-degree arc"
                elif rf.get("kept", True):
                    img = rf["termination"]
                else:
                    img = f"{rf['termination']}, not kept (held-out views)"
                row["term"] = f"{js['termination']}; image: {img}"
            # The model the restore chose: its levels and, at the finest, the coefficients
            # free to move out of all (active control points, a target window).
            lv = js.get("levels", [])
            if lv:
                row["model"] = ("/".join(f"{l['control_spacing_mm']:g}" for l in lv) + " mm; "
                                f"{lv[-1].get('active_coefficients', 0)} / {lv[-1].get('coefficients', 0)}")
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
    if have_restore:
        pictures(out, tj, sort, vols, prior, dvf, rows, ex, org, sp, truth0.shape, lo, hi, recon_dir)

    total = timings.get("total", float("nan"))
    md = []
    md.append("# ct4d report\n")
    md.append(f"Synthetic acquisition: preset `{tj.get('preset')}`, seed {tj.get('seed')}; "
              f"{sort['views']} views. Stages: ingest, sort, FDK (prior and per phase), "
              + (f"restore of every phase from {prior_name}, DICOM export of the restored phases.\n" if have_restore else
                 "DICOM export of the per-phase FDKs (no restore ran).\n"))
    md.append("## Time per stage (as each stage took when it was computed)\n")
    md.append("| stage | s |\n|---|---|")
    for k in ("phantom", "ingest", "sort", "fdk_prior", "export"):
        if k in timings:
            md.append(f"| {k} | {timings[k]:.2f} |")
    md.append(f"| fdk, all {bins} phases | {sum(r['fdk_s'] for r in rows):.2f} |")
    if have_restore:
        md.append(f"| restore, all {bins} phases | {sum(r['rest_s'] for r in rows):.2f} |")
    md.append(f"| sum of the stages | {total:.2f} |")
    md.append(f"| wall of this invocation | {timings.get('wall', float('nan')):.2f} |\n")
    md.append("The stages overlap (the full-scan FDK runs beside the sort, and each phase's writing, export and "
              "delivery beside the next phase's compute; with several workers, phases beside phases), so their sum "
              "may exceed the wall; the wall is this invocation's own, which reused what an earlier one had done.\n")
    md.append("## Sorting\n")
    md.append(f"Signal `{sort['signal']}` (quality {sort['quality']:.3f}), median period {sort['median_period_s']:.2f} s, "
              f"{sort['irregular_cycles']} irregular cycles, {sort['excluded_views']} views excluded. "
              f"Phase error against the truth: median {100 * np.median(err):.2f}% of a cycle, "
              f"95th percentile {100 * np.percentile(err, 95):.2f}%.\n")
    md.append(f"![sorting]({sort_png})\n")
    md.append("## Volumes against the truth of each phase (inside the body)\n")
    md.append(f"The prior ({prior_name}) against the time-averaged truth: NCC {p_ncc:.3f}, RMSE {p_rmse:.0f} HU "
              f"(FDK {timings.get('fdk_prior', float('nan')):.2f} s). Per phase, against that phase's truth: NCC, RMSE (HU) and "
              "the tumour's centre-of-mass error (mm) of the phase FDK, of the prior itself and of the restored phase, and "
              "its volume's difference from the truth's (percent; both measured as the part within 18 mm of the tumour "
              "above the level half way from lung to tissue, sampled trilinear at a quarter voxel); "
              "the restored field's error against the true field, relative to the end-exhale phase (mean and 95th "
              "percentile, mm).\n")
    have_ceil = all("ceil" in r for r in rows)
    if have_ceil:
        md.append("The ceiling: the phantom wrote, for every phase, the FDK of all the scan's views with the "
                  "breathing frozen at that phase (same noise and scatter); no method working from these data is "
                  "expected to beat it by much without a prior or a regulariser (the restore has both: it "
                  "may beat an unregularised FDK's noise and streaks, not its resolution). Its NCC and RMSE "
                  "are the last columns, with the tumour's centre-of-mass error and volume difference in it.\n")
    if have_restore:
        md.append("| phase | views kept / dropped | gap (deg) | FDK NCC | FDK HU | FDK mm | prior NCC | prior HU | prior mm | restored NCC | "
                  "restored HU | restored mm | tumour volume % (FDK / prior / restored) | field err mm (mean / p95) | iterations | stop | restore s | model (levels; finest "
                  "level's moving / all coefficients) |" + (" ceiling NCC | ceiling HU | ceiling mm | ceiling volume % |" if have_ceil else ""))
        md.append("|" + "---|" * (22 if have_ceil else 18))
        for r in rows:
            md.append(f"| {r['k']} | {r['views']} | {r['gap']:.0f} | {r['fdk'][0]:.3f} | {r['fdk'][1]:.0f} | {r['fdk_com']:.1f} | "
                      f"{r['prior'][0]:.3f} | {r['prior'][1]:.0f} | {r['prior_com']:.1f} | **{r['rest'][0]:.3f}** | "
                      f"**{r['rest'][1]:.0f}** | **{r['rest_com']:.1f}** | {r['fdk_vol']:+.1f} / {r['prior_vol']:+.1f} / **{r['rest_vol']:+.1f}** | "
                      f"{r['dvf_err'][0]:.1f} / {r['dvf_err'][1]:.1f} | "
                      f"{r['it']} | {r['term']} | {r['rest_s']:.1f} | {r.get('model', '')} |" +
                      (f" {r['ceil'][0]:.3f} | {r['ceil'][1]:.0f} | {r['ceil_com']:.1f} | {r['ceil_vol']:+.1f} |" if have_ceil else ""))
    else:
        md.append("| phase | views kept / dropped | gap (deg) | FDK NCC | FDK HU | FDK mm | FDK time (s) |\n|---|---|---|---|---|---|---|")
        for r in rows:
            md.append(f"| {r['k']} | {r['views']} | {r['gap']:.0f} | {r['fdk'][0]:.3f} | {r['fdk'][1]:.0f} | {r['fdk_com']:.1f} | "
                      f"{r['fdk_s']:.2f} |")
    if have_restore and all("first" in r for r in rows):
        mc = os.path.join(recon_dir, "prior_mc.mha")
        mc_ncc = metrics(rload(mc), mean_truth)[0] if os.path.exists(mc) else float("nan")
        md.append("\nPrior refinement (restore.prior mc-fdk): every phase restored from the full-scan FDK first, then "
                  f"again from the motion-compensated FDK of all views through those fields (NCC {mc_ncc:.3f} against the "
                  "time-averaged truth; it is sharp, the truth's average is not). Per phase, restored NCC first -> kept, "
                  "the data term's gain of the second restore, and which was kept:\n")
        md.append("| phase | first NCC | kept NCC | data gain | kept |\n|---|---|---|---|---|")
        for r in rows:
            ref = r.get("refinement", {})
            md.append(f"| {r['k']} | {r['first'][0]:.3f} | {r['rest'][0]:.3f} | {100 * ref.get('gain', float('nan')):+.1f}% | "
                      f"{ref.get('kept', '?')} |")
    md.append("\nCoronal slices through the tumour, left to right: " +
              (f"truth, FDK and restored at end inhale (phase 0), the same at end exhale (phase {ex}), "
               if have_restore else f"truth and FDK at end inhale (phase 0), the same at end exhale (phase {ex}), ") +
              "and the full-scan prior (motion blurred).\n")
    md.append("![coronal](report_coronal.png)\n")
    if have_restore:
        md.append("Axial, coronal and sagittal slices (FDK and restored, end inhale then end exhale), the field's "
                  "magnitude relative to end exhale, each phase's convergence and restore time against RMSE:\n")
        md.append("![slices](report_slices.png) ![field](report_dvf.png)\n")
        md.append("![convergence](report_convergence.png) ![time against error](report_time_error.png)\n")
    md.append("DICOM: `dicom/phase_NN/` holds one CT series per " + ("restored " if have_restore else "") +
              "phase, all in one study and frame of reference (the planning CT's).\n")
    # The HU map every series was written under (ct4d export's export.json, phase 0's).
    ej = os.path.join(os.path.dirname(os.path.abspath(recon_dir)), "export", "phase_00", "export.json")
    hm = json.load(open(ej)).get("hu_map") if os.path.exists(ej) else None
    if hm:
        if hm["method"] == "data":
            md.append(f"HU map from the data ({hm['source']}): HU = {hm['slope_hu_mm']:.6g} mu {hm['intercept_hu']:+.1f} "
                      f"(air peak {hm['air_mu_per_mm']:.5f}/mm at -1000 HU, soft-tissue peak {hm['tissue_mu_per_mm']:.5f}/mm "
                      f"at {hm['tissue_hu']:+.0f} HU; the fixed constant would have put that tissue at "
                      f"{hm['fixed_map_tissue_hu']:+.1f} HU).\n")
        else:
            md.append(f"HU map fixed: HU = 1000 (mu - {hm['tissue_mu_per_mm']:.5f}) / {hm['tissue_mu_per_mm']:.5f}"
                      + (f" (the data map was not used: {hm['note']})" if hm.get("note") else "") + ".\n")
    write_replacing(os.path.join(out, "REPORT.md"), "\n".join(md) + "\n")
    worst = min(rows, key=lambda r: (r["rest"][0] - max(r["fdk"][0], r["prior"][0])) if have_restore else r["fdk"][0])
    line = (f"report: {os.path.join(out, 'REPORT.md')}: phase error median {100 * np.median(err):.2f}% p95 "
            f"{100 * np.percentile(err, 95):.2f}%; FDK NCC {min(r['fdk'][0] for r in rows):.3f}..{max(r['fdk'][0] for r in rows):.3f}; "
            f"prior NCC {p_ncc:.3f}")
    if have_restore:
        line += (f"; restored NCC {min(r['rest'][0] for r in rows):.3f}..{max(r['rest'][0] for r in rows):.3f}, "
                 f"RMSE {min(r['rest'][1] for r in rows):.0f}..{max(r['rest'][1] for r in rows):.0f} HU, tumour COM "
                 f"{max(r['rest_com'] for r in rows):.2f} mm at most, tumour volume "
                 f"{min(r['rest_vol'] for r in rows):+.1f}..{max(r['rest_vol'] for r in rows):+.1f}%")
    if have_ceil:
        gap = [(r["rest"][0] if have_restore else r["fdk"][0]) - r["ceil"][0] for r in rows]
        line += (f"; ceiling NCC {min(r['ceil'][0] for r in rows):.3f}..{max(r['ceil'][0] for r in rows):.3f} "
                 f"({'restored' if have_restore else 'FDK'} minus ceiling {min(gap):+.3f}..{max(gap):+.3f})")
    print(line)
    q = {"kind": "against the phantom's truth (inside the body)", "truth": truth_dir,
         "phase_error": {"median_cycle": float(np.median(err)), "p95_cycle": float(np.percentile(err, 95))},
         "prior": {"ncc": p_ncc, "rmse_hu": p_rmse, "name": prior_name}, "phases": []}
    for r in rows:
        e = {"bin": r["k"], "tumour_volume_mm3": r["tumour_mm3"],
             "fdk": {"ncc": r["fdk"][0], "rmse_hu": r["fdk"][1], "tumour_com_mm": r["fdk_com"],
                     "tumour_volume_pct": r["fdk_vol"]},
             "prior": {"ncc": r["prior"][0], "rmse_hu": r["prior"][1], "tumour_com_mm": r["prior_com"],
                       "tumour_volume_pct": r["prior_vol"]}}
        if have_restore:
            e["restored"] = {"ncc": r["rest"][0], "rmse_hu": r["rest"][1], "tumour_com_mm": r["rest_com"],
                             "tumour_volume_pct": r["rest_vol"], "model": r.get("model", "")}
            e["field_error_mm"] = {"mean": r["dvf_err"][0], "p95": r["dvf_err"][1]}
        if "ceil" in r:
            e["ceiling"] = {"ncc": r["ceil"][0], "rmse_hu": r["ceil"][1], "tumour_com_mm": r["ceil_com"],
                            "tumour_volume_pct": r["ceil_vol"]}
        if "first" in r:
            e["first_restore"] = {"ncc": r["first"][0], "rmse_hu": r["first"][1]}
            e["refinement"] = r.get("refinement", {})
        q["phases"].append(e)
    if have_restore:
        # Every restored phase beats both the prior and its FDK on NCC and RMSE, and the
        # prior on the tumour's centre of mass; against the FDK's centroid (noisy but
        # unbiased) it may trail by at most a quarter voxel.
        quarter = 0.25 * float(np.max(sp))
        bad = [r["k"] for r in rows if not (r["rest"][0] > max(r["fdk"][0], r["prior"][0]) and
                                           r["rest"][1] < min(r["fdk"][1], r["prior"][1]) and
                                           r["rest_com"] < r["prior_com"] and r["rest_com"] <= r["fdk_com"] + quarter)]
        q["restored_beats_prior_and_fdk"] = {"passed": not bad, "failed_phases": bad}
        if all("ceil" in r for r in rows):
            # Within 0.003 NCC of the ceiling (or above it), every phase.
            low = [r["k"] for r in rows if r["rest"][0] < r["ceil"][0] - 0.003]
            q["restored_at_ceiling"] = {"tolerance_ncc": 0.003, "passed": not low, "failed_phases": low}
        # The restore-quality targets for the tumour, reported (not a --check): its centre of
        # mass within 0.5 mm and its volume within 5% of the truth's, every phase.
        off = [r["k"] for r in rows if not (r["rest_com"] <= 0.5 and abs(r["rest_vol"]) <= 5.0)]
        q["restored_tumour_within_targets"] = {"com_mm": 0.5, "volume_pct": 5.0, "passed": not off, "failed_phases": off}
    return q


def pictures(out, tj, sort, vols, prior, dvf, rows, ex, org, sp, shape, lo, hi, recon_dir):
    """report_slices.png: axial, coronal and sagittal slices through the tumour of the FDK
    and the restored image of end inhale and end exhale, side by side; report_dvf.png: the
    displacement's magnitude relative to end exhale beside the restored image (coronal);
    report_convergence.png: each phase's cost over the iterations, relative to its first;
    report_time_error.png: restore time (s) against the restored phase's RMSE (HU)."""
    c = tj["phases"][0].get("tumour0_centre_mm", [0, 0, 0])
    i, j, k = (min(max(int(round((c[a] - org[a]) / sp[a])), 0), shape[2 - a] - 1) for a in range(3))
    views = {"axial": lambda v: v[k, :, :], "coronal": lambda v: np.flipud(v[:, j, :]), "sagittal": lambda v: np.flipud(v[:, :, i])}
    rows_img = []
    for name, cut in views.items():
        panels = []
        for b in (0, ex):
            panels += [cut(vols[b][0]), cut(vols[b][2])]
        row = np.concatenate(sum(([p_, np.full((p_.shape[0], 4), hi)] for p_ in panels), [])[:-1], axis=1)
        rows_img.append(row)
    width = max(r.shape[1] for r in rows_img)
    rows_img = [np.pad(r, ((0, 4), (0, width - r.shape[1])), constant_values=hi) for r in rows_img]
    to_png(np.concatenate(rows_img, axis=0), lo, hi, os.path.join(out, "report_slices.png"))
    mag = np.linalg.norm(dvf[0][0] - dvf[ex][0], axis=-1)
    d = np.flipud(mag[:, j, :])
    r0 = np.flipud(vols[0][2][:, j, :])
    top = float(max(d.max(), 1e-6))
    both = np.concatenate([(np.clip((r0 - lo) / (hi - lo), 0, 1)), np.ones((d.shape[0], 4)), d / top], axis=1)
    to_png(both, 0.0, 1.0, os.path.join(out, "report_dvf.png"))
    curves = []
    for b in range(len(rows)):
        js = json.load(open(os.path.join(recon_dir, f"restored_{b:02d}.json")))
        cost = [h_["cost"] for h_ in js["history"]]
        if cost and cost[0] > 0:
            curves.append((np.arange(len(cost)), np.array(cost) / cost[0]))
    if curves:
        plot(curves, os.path.join(out, "report_convergence.png"))
    pts = [(np.array([r["rest_s"] for r in rows]), np.array([r["rest"][1] for r in rows]))]
    plot(pts, os.path.join(out, "report_time_error.png"), points=True)
    return top


def check(q):
    """--check: every restored phase better than both its prior and its FDK, and within
    0.003 NCC of its ceiling where the phantom wrote one."""
    c = q.get("restored_beats_prior_and_fdk")
    if "--check" in sys.argv and c and not c["passed"]:
        raise SystemExit(f"report: restored phases {c['failed_phases']} do not beat both the prior and their FDK")
    c = q.get("restored_at_ceiling")
    if "--check" in sys.argv and c and not c["passed"]:
        raise SystemExit(f"report: restored phases {c['failed_phases']} trail their ceiling by more than 0.003 NCC")


def fdk_grid(path):
    """The `ct4d --set fdk.*` options that reconstruct on the grid of a (centred) volume."""
    arr, _, sp = load(path)
    nz, _, nx = arr.shape
    return (f"--set fdk.size_xy={nx} --set fdk.size_z={nz} --set fdk.spacing_xy_mm={sp[0]:g} "
            f"--set fdk.spacing_z_mm={sp[2]:g}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--fdk-grid":
        print(fdk_grid(sys.argv[2]))
    elif len(sys.argv) >= 3 and sys.argv[1] == "--run":
        main_run(sys.argv[2])
    else:
        raise SystemExit("usage: report.py --run OUT [--check] | report.py --fdk-grid VOLUME.mha")
