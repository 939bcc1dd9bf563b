#!/usr/bin/env python3
"""`ct4d bench`: speed against error on the built-in phantom, beside the peers.

Called by `ct4d bench --case NAME` (pipeline/cmd_bench.cpp), which passes its own
executable, the device, the commit of the build and the thread count. Each case:

- clinical path first: the 4D phantom sorted by `ct4d sort`; the FDK of one sorted phase
  bin (irregular angles), the full-scan prior, and `ct4d restore` of that bin swept over
  levels, iterations and mu; errors against the truth of that phase;
- the FDK swept over detector binning (one acquisition per binning of the phantom's
  1024 x 768 detector), voxel size and views (every k-th view of the turn) on the static
  phantom, errors against its truth (block averaged onto coarser grids);
- the peers, from the same raw HND files (a folder of the HND files and ProjectionInfo.xml
  only): ct4d (ingest + fdk), `plastimatch fdk`, RTK's FDK (bench/rtk_fdk.py), on the
  same detector and grid; the ratios are the peer's time over ct4d's (and, in the note,
  over ct4d's fdk alone from its ingested line integrals). A peer that cannot run gets a row saying why.

Every figure of size, spacing and views in the output is read back from the files
(projections.mha, the reconstructed volumes), never taken from the settings asked for.
Error: NCC and RMSE (HU) inside the body (truth > half of water), and RMSE after a
linear (gain, offset) fit, the figure that compares across programs of other intensity
scales (plastimatch's HND reader is not a logarithm); the plot shows it.

Writes OUT/bench.csv, OUT/bench.md, OUT/bench.png (time against error, the Pareto front
of each stage marked) and OUT/bench.json; --results FILE replaces the case's generated
block in FILE (bench/RESULTS.md), moving the previous one to the generated history.
Exit 0 on success, 2 on a usage error, 1 when something failed (the message says what)."""
import argparse
import csv
import datetime
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import time
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))

try:
    import numpy as np
except ImportError as e:
    print(f"ct4d bench: numpy is not importable by {sys.executable} ({e}); scripts/setup.sh installs it",
          file=sys.stderr)
    sys.exit(1)

# --- cases -----------------------------------------------------------------------------
# fdk: the static phantom, its truth grid (nx, nz, mm), the binnings, the reconstruction
# grids (nx, nz, mm; each a block of the truth grid), the view steps; peers on one
# (binning, grid). restore: the 4D phantom preset and its grid, the settings swept.
CASES = {
    "quick": {
        "about": "fits CI: tiny phantom (120 views, 1024 x 768 detector binned 8x8 and 4x4), grids of 2 and 4 mm; "
                 "restore of one sorted phase bin of the tiny 4D phantom",
        "fdk": {"preset": "tiny", "truth": (128, 96, 2.0), "binnings": [8, 4],
                "grids": [(64, 48, 4.0), (128, 96, 2.0)], "view_steps": [1, 2, 4],
                "peers": {"binning": 4, "grid": (64, 48, 4.0)}, "reps": 1, "peer_reps": 2},
        "restore": {"preset": "tiny", "grid": (64, 48, 4.0),
                    "sweep": [{"restore.levels": "60", "restore.max_iterations": "10"},
                              {"restore.levels": "60,30", "restore.max_iterations": "10"},
                              {"restore.levels": "60,30,15", "restore.max_iterations": "10"},
                              {"restore.levels": "60,30", "restore.max_iterations": "10", "restore.mu": "0.2"},
                              {"restore.levels": "60,30", "restore.max_iterations": "10", "restore.mu": "0.01"}]},
    },
    "cpu": {
        "about": "the larger CPU case: 360 views of the 1024 x 768 detector binned 4x4 (256 x 192 at 1.552 mm) and 2x2, "
                 "grids of 1, 2 and 4 mm (256 x 256 x 160 at 1 mm); restore of one sorted phase bin of the small 4D "
                 "phantom (680 views of 256 x 192, 128 x 128 x 96 at 2 mm)",
        "fdk": {"preset": "small", "sets": {"views": "360"}, "truth": (256, 160, 1.0), "binnings": [4, 2],
                "grids": [(64, 40, 4.0), (128, 80, 2.0), (256, 160, 1.0)], "view_steps": [1, 2, 4],
                "peers": {"binning": 4, "grid": (128, 80, 2.0)}, "reps": 1, "peer_reps": 3},
        "restore": {"preset": "small", "grid": (128, 96, 2.0),
                    "sweep": [{"restore.levels": "60", "restore.max_iterations": "10"},
                              {"restore.levels": "60,30", "restore.max_iterations": "10"},
                              {"restore.levels": "60,30,15", "restore.max_iterations": "10"}]},
    },
}

COLUMNS = ["stage", "path", "program", "variant", "input", "detector", "views", "grid", "wall_s", "compute_s",
           "ncc", "rmse_hu", "rmse_fit_hu", "pareto", "time_ratio", "note", "device", "commit", "date"]


class BenchError(Exception):
    pass


# --- files read back ---------------------------------------------------------------------
_MET = {"MET_FLOAT": "<f4", "MET_DOUBLE": "<f8", "MET_SHORT": "<i2", "MET_USHORT": "<u2", "MET_UCHAR": "u1",
        "MET_CHAR": "i1", "MET_INT": "<i4", "MET_UINT": "<u4"}


def mha_header(path):
    """The key = value header of a MetaImage (.mha) file, and the offset of its data."""
    try:
        with open(path, "rb") as f:
            data = f.read(1 << 16)
    except OSError as e:
        raise BenchError(f"{path}: cannot read: {e}")
    h, pos = {}, 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise BenchError(f"{path}: field ElementDataFile: not found in the first 64 KiB (not a MetaImage?)")
        k, _, v = data[pos:end].decode("latin-1").partition("=")
        h[k.strip()] = v.strip()
        pos = end + 1
        if k.strip() == "ElementDataFile":
            return h, pos


def mha_geometry(path):
    """(dims x y z, spacing, offset, header) read back from the file."""
    h, _ = mha_header(path)
    try:
        dims = [int(x) for x in h["DimSize"].split()]
        sp = [float(x) for x in h["ElementSpacing"].split()]
        org = [float(x) for x in h["Offset"].split()]
    except (KeyError, ValueError) as e:
        raise BenchError(f"{path}: field DimSize/ElementSpacing/Offset: missing or not numbers ({e})")
    return dims, sp, org, h


def load(path):
    """A single-file uncompressed MetaImage (any orientation kept as written) as (z, y, x)."""
    h, pos = mha_header(path)
    if h.get("ElementDataFile") != "LOCAL":
        raise BenchError(f"{path}: field ElementDataFile = {h.get('ElementDataFile')}: only LOCAL is read")
    if h.get("CompressedData", "False") == "True":
        raise BenchError(f"{path}: field CompressedData = True: only uncompressed MetaImage is read")
    if h.get("ElementType") not in _MET:
        raise BenchError(f"{path}: field ElementType = {h.get('ElementType')}: not a supported type")
    dims, sp, org, _ = mha_geometry(path)
    with open(path, "rb") as f:
        f.seek(pos)
        a = np.fromfile(f, dtype=_MET[h["ElementType"]], count=int(np.prod(dims)))
    if a.size != int(np.prod(dims)):
        raise BenchError(f"{path}: field DimSize = {h['DimSize']}: the file holds only {a.size} values")
    return a.reshape(dims[::-1]).astype(np.float64), np.array(org), np.array(sp)


def grid_text(dims, sp):
    return f"{dims[0]}x{dims[1]}x{dims[2]} @ {sp[0]:g}x{sp[1]:g}x{sp[2]:g} mm"


def detector_text(path):
    """Detector size, pixel and view count of an ingested projections.mha."""
    dims, sp, _, _ = mha_geometry(path)
    return f"{dims[0]}x{dims[1]} @ {sp[0]:.4g} mm", dims[2]


# --- running things -------------------------------------------------------------------
def run(cmd, log, cwd=None, env=None):
    """Runs cmd, its output to log; (wall seconds, output). A failure raises, naming the log."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t0
    with open(log, "w") as f:
        f.write(" ".join(cmd) + "\n" + r.stdout)
    if r.returncode != 0:
        tail = "\n".join(r.stdout.strip().splitlines()[-8:])
        raise BenchError(f"{' '.join(cmd[:3])} ... exited {r.returncode} (log {log}):\n{tail}")
    return wall, r.stdout


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def device_name(ct4d, device):
    cores = os.cpu_count() or 0
    if device == "cpu":
        return f"CPU {cpu_model()} ({cores} threads)"
    try:  # `ct4d devices`: {"name": ..., "device_count": ...} of the device ct4d drives
        js = json.loads(subprocess.run([ct4d, "devices"], capture_output=True, text=True).stdout)
        if js.get("name"):
            return f"GPU {js['name']} (host CPU {cpu_model()})"
        why = js.get("reason", "no name reported")
    except (ValueError, OSError, AttributeError) as e:
        why = f"ct4d devices unreadable: {e}"
    return f"{device} ({why}; host CPU {cpu_model()})"


# --- error against the truth -----------------------------------------------------------
def truth_on(truth, t_org, t_sp, dims, sp, org, what):
    """The truth block averaged onto a grid that is an integer coarsening of it."""
    f = [sp[a] / t_sp[a] for a in range(3)]
    fi = [int(round(x)) for x in f]
    if any(abs(f[a] - fi[a]) > 1e-6 or fi[a] < 1 for a in range(3)):
        raise BenchError(f"{what}: spacing {sp} is not an integer multiple of the truth's {list(t_sp)}")
    tz, ty, tx = truth.shape
    if [dims[0] * fi[0], dims[1] * fi[1], dims[2] * fi[2]] != [tx, ty, tz]:
        raise BenchError(f"{what}: grid {dims} x factor {fi} does not cover the truth's {tx}x{ty}x{tz}")
    want = [t_org[a] + 0.5 * (fi[a] - 1) * t_sp[a] for a in range(3)]
    if max(abs(want[a] - org[a]) for a in range(3)) > 1e-3 * max(sp):
        raise BenchError(f"{what}: origin {list(org)} is not the truth's block origin {want}")
    return truth.reshape(dims[2], fi[2], dims[1], fi[1], dims[0], fi[0]).mean(axis=(1, 3, 5))


def metrics(v, t, mu_w):
    """NCC, RMSE (HU) and RMSE after a linear fit (HU) inside the body (t > mu_w / 2)."""
    body = t > 0.5 * mu_w
    a, b = v[body], t[body]
    ncc = float(np.corrcoef(a, b)[0, 1])
    rmse = float(np.sqrt(np.mean((a - b) ** 2)) / mu_w * 1000)
    A = np.vstack([a, np.ones_like(a)]).T
    (g, o), *_ = np.linalg.lstsq(A, b, rcond=None)
    fit = float(np.sqrt(np.mean((g * a + o - b) ** 2)) / mu_w * 1000)
    return ncc, rmse, fit


def best_frame(v, t, mu_w):
    """A peer's volume in its own frame: each axis flip (and x/y swap) tried, the best NCC
    kept: (metrics, the frame's name, the volume in the truth's frame)."""
    best = None
    for swap in (False, True):
        a0 = v.transpose(0, 2, 1) if swap else v
        if a0.shape != t.shape:
            continue
        for fz in (False, True):
            for fy in (False, True):
                for fx in (False, True):
                    a = a0[::-1 if fz else 1, ::-1 if fy else 1, ::-1 if fx else 1]
                    m = metrics(a, t, mu_w)
                    name = "".join(c for c, on in (("z", fz), ("y", fy), ("x", fx)) if on)
                    name = (f"flipped {name}" if name else "as written") + (", x/y swapped" if swap else "")
                    if best is None or m[0] > best[0][0]:
                        best = (m, name, a)
    if best is None:
        raise BenchError(f"peer volume of shape {v.shape} matches no orientation of the truth {t.shape}")
    return best


# --- the stages -------------------------------------------------------------------------
class Bench:
    def __init__(self, a):
        self.a = a
        self.ct4d = a.ct4d
        self.out = a.out
        self.work = os.path.join(a.out, "work")
        self.logs = os.path.join(a.out, "logs")
        self.rows = []
        self.device = device_name(a.ct4d, a.device)
        self.date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        self.glob = ["--device", a.device, "--threads", str(a.threads)]

    def log(self, name):
        return os.path.join(self.logs, name + ".log")

    def c4(self, args, name):
        return run([self.ct4d, *self.glob, *args], self.log(name))

    def row(self, **kw):
        r = {c: "" for c in COLUMNS}
        r.update({"device": self.device, "commit": self.a.commit, "date": self.date})
        r.update(kw)
        self.rows.append(r)
        print("bench: " + ", ".join(f"{k} {r[k]}" for k in ("stage", "path", "program", "variant", "views", "grid",
                                                               "wall_s", "ncc", "rmse_hu", "note") if r[k] != ""),
              flush=True)
        return r

    def phantom(self, name, preset, sets):
        acq = os.path.join(self.work, name)
        args = ["phantom", "--preset", preset, "--out", acq]
        for k, v in sets.items():
            args += ["--set", f"{k}={v}"]
        self.c4(args, "phantom_" + name)
        return acq

    @staticmethod
    def grid_sets(nxy, nz, mm):
        return ["--set", f"fdk.size_xy={nxy}", "--set", f"fdk.size_z={nz}", "--set", f"fdk.spacing_xy_mm={mm:g}",
                "--set", f"fdk.spacing_z_mm={mm:g}"]

    @staticmethod
    def compute_seconds(text):
        m = re.search(r" in ([0-9.]+) s \(", text)
        return float(m.group(1)) if m else float("nan")

    # clinical path ------------------------------------------------------------------------
    def clinical(self, c):
        nxy, nz, mm = c["grid"]
        acq = self.phantom("acq4d", c["preset"], {"truth_nx": nxy, "truth_ny": nxy, "truth_nz": nz,
                                                   "truth_spacing_mm": f"{mm:g}"})
        ing, srt = os.path.join(self.work, "ing4d"), os.path.join(self.work, "sorted4d")
        self.c4(["ingest", acq, "--out", ing], "ingest_4d")
        self.c4(["sort", ing, "--out", srt], "sort_4d")
        det, nviews = detector_text(os.path.join(ing, "projections.mha"))
        sort = json.load(open(os.path.join(srt, "sort.json")))
        reps = sort.get("bin_reports", [])
        if not reps:
            raise BenchError(f"{srt}/sort.json: field bin_reports: empty")
        best = max(reps, key=lambda b: (bool(b.get("usable")), -float(b.get("largest_gap_deg", 360))))
        k = int(best["bin"])
        tj = json.load(open(os.path.join(acq, "truth", "truth.json")))
        mu_w = float(tj["mu_water_per_mm"])
        truth, t_org, t_sp = load(os.path.join(acq, "truth", f"phase_{k:02d}.mha"))
        phases = os.path.join(srt, "phases.csv")
        grid = self.grid_sets(nxy, nz, mm)
        path = f"clinical: sorted phase bin {k} (irregular angles, largest gap {float(best['largest_gap_deg']):.0f} deg)"

        def score(vol, what):
            v, org, sp = load(vol)
            dims = list(v.shape[::-1])
            t = truth_on(truth, t_org, t_sp, dims, sp, org, vol)
            _, _, _, h = mha_geometry(vol)
            return metrics(v, t, mu_w), grid_text(dims, sp), h.get("ct4d_views", "?")

        out = os.path.join(self.work, f"fdk_phase_{k:02d}.mha")
        wall, txt = self.c4([*grid, "fdk", ing, "--phases", phases, "--phase", str(k), "--out", out], "fdk_phase")
        (ncc, rmse, fit), g, views = score(out, "fdk phase")
        self.row(stage="fdk", path=path, program="ct4d fdk", variant="hann (default window)", input="ingested line integrals",
                 detector=det, views=views, grid=g, wall_s=f"{wall:.3f}", compute_s=f"{self.compute_seconds(txt):.3f}",
                 ncc=f"{ncc:.4f}", rmse_hu=f"{rmse:.1f}", rmse_fit_hu=f"{fit:.1f}")
        prior = os.path.join(self.work, "prior.mha")
        wall, txt = self.c4([*grid, "fdk", ing, "--out", prior], "fdk_prior")
        (ncc, rmse, fit), g, views = score(prior, "prior")
        self.row(stage="restore", path=path, program="ct4d fdk (the prior: full scan)", variant="no restore",
                 input="ingested line integrals", detector=det, views=views, grid=g, wall_s=f"{wall:.3f}",
                 compute_s=f"{self.compute_seconds(txt):.3f}", ncc=f"{ncc:.4f}", rmse_hu=f"{rmse:.1f}",
                 rmse_fit_hu=f"{fit:.1f}", note="baseline: the prior against the phase's truth")
        for i, sets in enumerate(c["sweep"]):
            out = os.path.join(self.work, f"restored_{i}.mha")
            args = [*grid]
            for kk, vv in sets.items():
                args += ["--set", f"{kk}={vv}"]
            wall, txt = self.c4([*args, "restore", ing, "--phases", phases, "--phase", str(k), "--prior", prior,
                                 "--out", out], f"restore_{i}")
            (ncc, rmse, fit), g, views = score(out, f"restore {i}")
            js = json.load(open(os.path.splitext(out)[0] + ".json"))
            variant = " ".join(f"{kk.split('.', 1)[1]}={vv}" for kk, vv in sets.items())
            self.row(stage="restore", path=path, program="ct4d restore", variant=variant, input="ingested line integrals",
                     detector=det, views=views, grid=g, wall_s=f"{wall:.3f}", compute_s=f"{self.compute_seconds(txt):.3f}",
                     ncc=f"{ncc:.4f}", rmse_hu=f"{rmse:.1f}", rmse_fit_hu=f"{fit:.1f}",
                     note=f"{js.get('iterations', '?')} iterations, {js.get('termination', '?')}")
        return nviews

    # the FDK sweep and the peers ------------------------------------------------------------
    def fdk_sweep(self, c):
        tnx, tnz, tmm = c["truth"]
        mu_w = None
        truth = None
        acqs = {}
        for b in c["binnings"]:
            sets = dict(c.get("sets", {}))
            sets.update({"static": "true", "binning": b, "truth_nx": tnx, "truth_ny": tnx, "truth_nz": tnz,
                         "truth_spacing_mm": f"{tmm:g}"})
            acq = self.phantom(f"static_bin{b}", c["preset"], sets)
            ing = os.path.join(self.work, f"ing_bin{b}")
            wall_ing, _ = self.c4(["ingest", acq, "--out", ing], f"ingest_bin{b}")
            acqs[b] = (acq, ing, wall_ing)
            if truth is None:
                tj = json.load(open(os.path.join(acq, "truth", "truth.json")))
                mu_w = float(tj["mu_water_per_mm"])
                truth, t_org, t_sp = load(os.path.join(acq, "truth", "mean_all_views.mha"))
        path = "static phantom, equally spaced full turn"
        reps = int(c.get("reps", 1))
        for b, (acq, ing, _) in acqs.items():
            det, nviews = detector_text(os.path.join(ing, "projections.mha"))
            for step in c["view_steps"]:
                phases = None
                if step > 1:
                    # A phase table of two "bins": every step-th view, the others (with the
                    # sort.json that `ct4d fdk --phase` reads beside it).
                    d = os.path.join(self.work, f"every_{step}_bin{b}")
                    os.makedirs(d)
                    phases = os.path.join(d, "phases.csv")
                    with open(phases, "w") as f:
                        f.write("index,bin\n" + "".join(f"{i},{0 if i % step == 0 else 1}\n" for i in range(nviews)))
                    with open(os.path.join(d, "sort.json"), "w") as f:
                        json.dump({"bins": 2, "mode": f"every {step} views", "bin_reports": [
                            {"bin": 0, "usable": True}, {"bin": 1, "usable": True}]}, f)
                for nxy, nz, mm in c["grids"]:
                    out = os.path.join(self.work, f"fdk_bin{b}_step{step}_{mm:g}mm.mha")
                    args = [*self.grid_sets(nxy, nz, mm), "fdk", ing, "--out", out, "--force"]
                    if phases:
                        args += ["--phases", phases, "--phase", "0"]
                    best = None
                    for r in range(reps):
                        wall, txt = self.c4(args, f"fdk_bin{b}_step{step}_{mm:g}mm")
                        if best is None or wall < best[0]:
                            best = (wall, self.compute_seconds(txt))
                    v, org, sp = load(out)
                    dims = list(v.shape[::-1])
                    t = truth_on(truth, t_org, t_sp, dims, sp, org, out)
                    ncc, rmse, fit = metrics(v, t, mu_w)
                    views = mha_geometry(out)[3].get("ct4d_views", "?")
                    self.row(stage="fdk", path=path, program="ct4d fdk", variant=f"hann, binning {b}, every {step} view"
                             + ("s" if step > 1 else ""), input="ingested line integrals", detector=det, views=views,
                             grid=grid_text(dims, sp), wall_s=f"{best[0]:.3f}", compute_s=f"{best[1]:.3f}",
                             ncc=f"{ncc:.4f}", rmse_hu=f"{rmse:.1f}", rmse_fit_hu=f"{fit:.1f}")
        self.peers(c, acqs, truth, t_org, t_sp, mu_w)

    def peers(self, c, acqs, truth, t_org, t_sp, mu_w):
        b = c["peers"]["binning"]
        nxy, nz, mm = c["peers"]["grid"]
        acq, ing, _ = acqs[b]
        # The same input for all three: a folder of the acquisition's HND files and
        # ProjectionInfo.xml only (hard links), so that ct4d ingest reads no more than the
        # peers do (no planning CT, cine CT or RPM trace).
        peer_acq = os.path.join(self.work, "peer_input")
        hnd = os.path.join(peer_acq, "acquisition")
        os.makedirs(hnd)
        for name in sorted(os.listdir(os.path.join(acq, "acquisition"))):
            if name.lower().endswith(".hnd") or name == "ProjectionInfo.xml":
                os.link(os.path.join(acq, "acquisition", name), os.path.join(hnd, name))
        det, nviews = detector_text(os.path.join(ing, "projections.mha"))
        path = "peers: the same raw HND files (and ProjectionInfo.xml, nothing else), the same grid, the plain ramp"
        reps = int(c.get("peer_reps", 1))
        runs = {"ct4d": [], "plastimatch": [], "rtk": []}
        why = {}
        outs = {"ct4d": os.path.join(self.work, "peer_ct4d.mha"), "plastimatch": os.path.join(self.work, "peer_plastimatch.mha"),
                "rtk": os.path.join(self.work, "peer_rtk.mha")}
        ing_peer = os.path.join(self.work, "ing_peer")
        fdk_walls = []
        pl = shutil.which("plastimatch")
        if not pl:
            why["plastimatch"] = "not run: plastimatch is not on PATH (Debian: apt-get install plastimatch)"
        for r in range(reps):  # alternating, the machine may be shared
            w1, _ = self.c4(["ingest", peer_acq, "--out", ing_peer, "--force"], "peer_ct4d_ingest")
            w2, txt = self.c4([*self.grid_sets(nxy, nz, mm), "--set", "fdk.window=ram-lak", "fdk", ing_peer, "--out",
                               outs["ct4d"], "--force"], "peer_ct4d_fdk")
            runs["ct4d"].append((w1 + w2, self.compute_seconds(txt)))
            fdk_walls.append(w2)
            if "plastimatch" not in why:
                try:
                    w, _ = run([pl, "fdk", "-I", hnd, "-O", outs["plastimatch"], "-r", f"{nxy} {nxy} {nz}", "-z",
                                f"{nxy * mm:g} {nxy * mm:g} {nz * mm:g}", "-f", "ramp"], self.log("peer_plastimatch"))
                    runs["plastimatch"].append((w, float("nan")))
                except BenchError as e:
                    why["plastimatch"] = f"failed: {e}".replace("\n", " ")
            if "rtk" not in why:
                cmd = [sys.executable, os.path.join(HERE, "rtk_fdk.py"), hnd, outs["rtk"], str(nxy), str(nxy), str(nz),
                       f"{mm:g}", f"{mm:g}", str(self.a.threads)]
                t0 = time.perf_counter()
                p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                w = time.perf_counter() - t0
                with open(self.log("peer_rtk"), "w") as f:
                    f.write(" ".join(cmd) + "\n" + p.stdout)
                if p.returncode == 77:
                    why["rtk"] = "not run: " + p.stdout.strip().splitlines()[-1] + " (pip install itk-rtk)"
                elif p.returncode != 0:
                    why["rtk"] = f"failed: exit {p.returncode}: " + " ".join(p.stdout.strip().splitlines()[-3:])
                else:
                    m = re.search(r"rtk_seconds ([0-9.]+)", p.stdout)
                    runs["rtk"].append((float(m.group(1)) if m else w, w))
        names = {"ct4d": "ct4d ingest + fdk", "plastimatch": "plastimatch fdk", "rtk": "RTK FDKConeBeamReconstructionFilter"}
        variants = {"ct4d": "ram-lak, HND read by ct4d ingest", "plastimatch": "ramp (-f ramp), HND read by plastimatch",
                    "rtk": "ramp (Hann cut 0), HND read by rtk.ProjectionsReader"}
        ct4d_best = min(t for t, _ in runs["ct4d"])
        fdk_alone = min(fdk_walls)
        for p in ("ct4d", "plastimatch", "rtk"):
            if p in why or not runs[p]:
                self.row(stage="fdk", path=path, program=names[p], variant=variants[p], input="raw HND files",
                         detector=det, views=str(nviews), note=why.get(p, "not run"))
                continue
            best = min(runs[p])
            v, org, sp = load(outs[p])
            t = truth_on(truth, t_org, t_sp, [nxy, nxy, nz], [mm, mm, mm], [t_org[a] + 0.5 * (mm / t_sp[a] - 1) * t_sp[a]
                                                                             for a in range(3)], outs[p])
            (ncc, rmse, fit), frame, in_frame = best_frame(v, t, mu_w)
            if p == "ct4d":
                ct4d_image = in_frame
            dims = list(v.shape[::-1])
            note = f"frame {frame}; wall of all {len(runs[p])} runs: " + " ".join(f"{x[0]:.2f}" for x in runs[p])
            rmse_text = f"{rmse:.1f}"
            if not 0.5 < np.median(v[t > 0.5 * mu_w]) / np.median(t[t > 0.5 * mu_w]) < 2:
                rmse_text = ""  # not in 1/mm: only the NCC and the RMSE after the fit compare
                note = (f"values {v.min():.4g} to {v.max():.4g}, not 1/mm: no RMSE before the fit (its HND reader maps "
                        f"intensity as exp(max(0, 1 - I/139000)) - 1, not a logarithm); ") + note
            if p == "rtk":
                note += " s (read + FDK + write inside the process, without importing itk; whole process " + \
                        " ".join(f"{x[1]:.2f}" for x in runs[p]) + " s)"
            elif p == "ct4d":
                note += f" s (ingest + fdk; the fdk's own compute {best[1]:.3f} s)"
            else:
                note += " s"
            if p != "ct4d":
                body = t > 0.5 * mu_w
                note += f"; NCC to ct4d's image {np.corrcoef(in_frame[body], ct4d_image[body])[0, 1]:.4f} in the body"
            note += f"; {best[0] / fdk_alone:.2f}x ct4d fdk alone (from the ingested line integrals, {fdk_alone:.3f} s)"
            self.row(stage="fdk", path=path, program=names[p], variant=variants[p], input="raw HND files",
                     detector=det if p != "plastimatch" else det + " (plastimatch assumes a 400 x 300 mm imager)",
                     views=str(nviews), grid=grid_text(dims, sp), wall_s=f"{best[0]:.3f}", ncc=f"{ncc:.4f}",
                     rmse_hu=rmse_text, rmse_fit_hu=f"{fit:.1f}", time_ratio=f"{best[0] / ct4d_best:.2f}", note=note)


# --- Pareto front, table, plot -----------------------------------------------------------
def group(r):
    """The rows whose times and errors compare: one stage, one path (clinical, static, peers)."""
    return r["stage"] + ": " + r["path"].split(":")[0].split(",")[0]


def mark_pareto(rows):
    """Per group, among rows with a time and an error: not beaten on both time and error."""
    for g in {group(r) for r in rows}:
        pts = [r for r in rows if group(r) == g and r["wall_s"] and r["rmse_fit_hu"]]
        for r in pts:
            t, e = float(r["wall_s"]), float(r["rmse_fit_hu"])
            dominated = any(float(q["wall_s"]) <= t and float(q["rmse_fit_hu"]) <= e and
                            (float(q["wall_s"]) < t or float(q["rmse_fit_hu"]) < e) for q in pts)
            r["pareto"] = "no" if dominated else "yes"


def summary(rows):
    """The figures a reader wants first: the clinical phase, then the peers."""
    out = []
    num = lambda r, k: float(r[k]) if r.get(k) else None  # noqa: E731
    ph = [r for r in rows if r["stage"] == "fdk" and r["path"].startswith("clinical")]
    pr = [r for r in rows if r["stage"] == "restore" and "prior" in r["program"]]
    rs = [r for r in rows if r["program"] == "ct4d restore" and r["rmse_hu"]]
    if ph and pr and rs:
        b = min(rs, key=lambda r: num(r, "rmse_hu"))
        out.append(f"- Clinical path ({ph[0]['path'].split(': ', 1)[1]}): its FDK from {ph[0]['views']} views NCC "
                   f"{ph[0]['ncc']} / {ph[0]['rmse_hu']} HU in {ph[0]['wall_s']} s; the prior {pr[0]['ncc']} / "
                   f"{pr[0]['rmse_hu']} HU; the best restore ({b['variant']}) {b['ncc']} / {b['rmse_hu']} HU in "
                   f"{b['wall_s']} s.")
    peers = [r for r in rows if r["path"].startswith("peers")]
    if peers:
        parts = []
        for r in peers:
            if r["wall_s"]:
                parts.append(f"{r['program']} {r['wall_s']} s ({r['time_ratio']}x ct4d), NCC {r['ncc']}, "
                             f"{r['rmse_fit_hu']} HU after the fit")
            else:
                parts.append(f"{r['program']}: {r['note']}")
        out.append(f"- Peers from the raw HND files ({peers[0]['detector'].split(' (')[0]}, {peers[0]['views']} views, "
                   f"{peers[0]['grid'] or 'the same grid'}): " + "; ".join(parts) + ".")
    return out


def write_markdown(path, case, about, rows, device, commit, date, seconds):
    lines = [f"### `ct4d bench --case {case}`: {date}, commit {commit}, {device}", "", *summary(rows), "",
             f"{about}. Whole case {seconds:.0f} s. Sizes, spacings and views read back from the files. Error inside "
             "the body (truth > half of water) against the phantom's truth; RMSE fit: after a linear (gain, offset) "
             "fit; time: wall of the command (min of the runs); ratio: the peer's time over ct4d's; * = on the Pareto "
             "front of its group (stage and path: clinical, static sweep, peers; time against RMSE fit).", "",
             "| stage | path | program | variant | input | detector | views | grid | wall s | NCC | RMSE HU | RMSE fit HU "
             "| ratio | note |", "|" + "---|" * 14]
    for r in rows:
        star = " *" if r["pareto"] == "yes" else ""
        lines.append("| " + " | ".join([r["stage"], r["path"], r["program"], r["variant"], r["input"], r["detector"],
                                        r["views"], r["grid"], r["wall_s"] + star, r["ncc"], r["rmse_hu"],
                                        r["rmse_fit_hu"], r["time_ratio"], r["note"]]) + " |")
    text = "\n".join(lines) + "\n"
    with open(path, "w") as f:
        f.write(text)
    return text


# A 3 x 5 pixel font for the axis figures.
_FONT = {"0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
         "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001001001001",
         "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", " ": "000000000000000",
         "s": "000011110011110", "f": "011100110100100", "d": "001001111101111", "k": "100101110101101",
         "r": "000101110100100", "e": "111100111100111", "t": "010111010010011", "o": "000111101101111", "H": "101101111101101", "U": "101101101101111", "-": "000000111000000"}


def draw_text(img, x, y, text, colour, scale=2):
    for ch in text:
        g = _FONT.get(ch, _FONT[" "])
        for i, bit in enumerate(g):
            if bit == "1":
                r, c = y + (i // 3) * scale, x + (i % 3) * scale
                img[r:r + scale, c:c + scale] = colour
        x += 4 * scale


def write_png_rgb(img, path):
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)


def plot(rows, path):
    """One panel per stage: wall time (log axis) against RMSE after fit (HU). ct4d points
    blue, peers red crosses, the prior grey; each group's Pareto front (clinical, static
    sweep, peers) joined in black, its points ringed. Axis ends labelled with their values."""
    stages = [s for s in ("fdk", "restore") if any(r["stage"] == s and r["wall_s"] for r in rows)]
    pw, ph, m = 420, 300, 40
    img = np.full((ph, pw * max(1, len(stages)), 3), 255, np.uint8)
    for si, stage in enumerate(stages):
        pts = [r for r in rows if r["stage"] == stage and r["wall_s"] and r["rmse_fit_hu"]]
        t = np.array([float(r["wall_s"]) for r in pts])
        e = np.array([float(r["rmse_fit_hu"]) for r in pts])
        lt0, lt1 = np.log10(t.min()) - 0.1, np.log10(t.max()) + 0.1
        e1 = e.max() * 1.1
        x0 = si * pw

        def px(tt, ee):
            return (x0 + m + (np.log10(tt) - lt0) / (lt1 - lt0) * (pw - 2 * m)).astype(int), \
                   (ph - m - ee / e1 * (ph - 2 * m)).astype(int)
        img[ph - m, x0 + m:x0 + pw - m] = 0
        img[m:ph - m, x0 + m] = 0
        draw_text(img, x0 + m, ph - m + 6, f"{10 ** lt0:.2g}s", (0, 0, 0))
        draw_text(img, x0 + pw - m - 60, ph - m + 6, f"{10 ** lt1:.3g}s", (0, 0, 0))
        draw_text(img, x0 + 2, m - 14, f"{e1:.0f}HU", (0, 0, 0))
        draw_text(img, x0 + 2, ph - m - 10, "0", (0, 0, 0))
        draw_text(img, x0 + pw // 2 - 30, 8, "fdk" if stage == "fdk" else "restore", (0, 0, 0))
        for g in sorted({group(r) for r in pts}):
            front = sorted([(float(r["wall_s"]), float(r["rmse_fit_hu"])) for r in pts
                            if r["pareto"] == "yes" and group(r) == g])
            for (ta, ea), (tb, eb) in zip(front, front[1:]):
                s = np.linspace(0, 1, 200)
                cx, cy = px(ta * (tb / ta) ** s, ea + s * (eb - ea))
                img[cy, cx] = 0
        for r, tt, ee in zip(pts, t, e):
            cxa, cya = px(np.array([tt]), np.array([ee]))
            cx, cy = int(cxa[0]), int(cya[0])
            peer = r["program"].startswith(("plastimatch", "RTK"))
            prior = "prior" in r["program"]
            col = (200, 0, 0) if peer else (140, 140, 140) if prior else (0, 60, 220)
            if peer:
                for d in range(-4, 5):
                    img[np.clip(cy + d, 0, ph - 1), np.clip(cx + d, 0, img.shape[1] - 1)] = col
                    img[np.clip(cy - d, 0, ph - 1), np.clip(cx + d, 0, img.shape[1] - 1)] = col
            else:
                img[max(cy - 2, 0):cy + 3, max(cx - 2, 0):cx + 3] = col
            if r["pareto"] == "yes":
                for a in np.linspace(0, 2 * np.pi, 40):
                    img[int(np.clip(cy + 6 * np.sin(a), 0, ph - 1)), int(np.clip(cx + 6 * np.cos(a), 0, img.shape[1] - 1))] = 0
    write_png_rgb(img, path)


# --- RESULTS.md ----------------------------------------------------------------------------
def update_results(path, case, block):
    """Replaces the case's generated block in RESULTS.md (between its markers, at the top:
    the current table) and moves the old block to the top of the generated history."""
    begin, end = f"<!-- ct4d bench {case}: current (generated) -->", f"<!-- ct4d bench {case}: end -->"
    hb, he = "<!-- ct4d bench history (generated) -->", "<!-- ct4d bench history: end -->"
    text = open(path).read() if os.path.exists(path) else ""
    old = ""
    if begin in text and end in text:
        i, j = text.index(begin), text.index(end) + len(end)
        old = text[i + len(begin):j - len(end)].strip()
        text = text[:i] + begin + "\n" + block + end + text[j:]
    else:
        head = ("# ct4d bench: current tables (generated by `ct4d bench --case NAME --results bench/RESULTS.md`; "
                "the clinical path first)\n\n")
        if not text.startswith(head.split("(")[0]):
            text = head + hb + "\n## ct4d bench: earlier generated tables\n\n" + he + "\n\n" + text
        k = text.index(hb)
        text = text[:k] + begin + "\n" + block + end + "\n\n" + text[k:]
    if old:
        k = text.index(hb) + len(hb)
        k = text.index("\n\n", k) + 2  # after the history's heading
        text = text[:k] + old.replace("### `ct4d bench", "#### `ct4d bench", 1) + "\n\n" + text[k:]
    with open(path + ".partial", "w") as f:
        f.write(text)
    os.replace(path + ".partial", path)


# --- main --------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ct4d", help="the ct4d executable (ct4d bench passes itself)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--commit", default="unknown")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--case")
    ap.add_argument("--out")
    ap.add_argument("--results")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--table-from", help="rewrite bench.md (and --results) from an earlier run's bench.json")
    a = ap.parse_args()
    if a.table_from:
        js = json.load(open(a.table_from))
        if js.get("case") not in CASES:
            print(f"ct4d bench: {a.table_from}: field case = {js.get('case')}: unknown case", file=sys.stderr)
            return 2
        block = write_markdown(os.path.join(os.path.dirname(os.path.abspath(a.table_from)), "bench.md"), js["case"],
                               CASES[js["case"]]["about"], js["rows"], js["device"], js["commit"], js["date"],
                               js["seconds"])
        if a.results:
            update_results(a.results, js["case"], block)
        return 0
    if not a.list and not a.ct4d:
        print("ct4d bench: --ct4d: the ct4d executable is required (run `ct4d bench`, not this script)", file=sys.stderr)
        return 2
    if a.list:
        for k, v in CASES.items():
            print(f"{k}: {v['about']}")
        return 0
    if a.case not in CASES:
        print(f"ct4d bench: --case {a.case}: unknown case; expected one of {', '.join(CASES)}", file=sys.stderr)
        return 2
    if os.path.exists(a.out):
        if not a.force:
            print(f"ct4d bench: --out {a.out}: exists (--force replaces it)", file=sys.stderr)
            return 2
        if not os.path.isfile(os.path.join(a.out, "bench.csv")) and os.listdir(a.out):
            print(f"ct4d bench: --out {a.out}: not a bench folder (no bench.csv): not replaced", file=sys.stderr)
            return 2
        shutil.rmtree(a.out)
    b = Bench(a)
    os.makedirs(b.work)
    os.makedirs(b.logs)
    c = CASES[a.case]
    t0 = time.perf_counter()
    try:
        b.clinical(c["restore"])
        b.fdk_sweep(c["fdk"])
    except BenchError as e:
        print(f"ct4d bench: {e}", file=sys.stderr)
        return 1
    seconds = time.perf_counter() - t0
    mark_pareto(b.rows)
    with open(os.path.join(a.out, "bench.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(b.rows)
    block = write_markdown(os.path.join(a.out, "bench.md"), a.case, c["about"], b.rows, b.device, a.commit, b.date, seconds)
    plot(b.rows, os.path.join(a.out, "bench.png"))
    with open(os.path.join(a.out, "bench.json"), "w") as f:
        json.dump({"case": a.case, "device": b.device, "commit": a.commit, "date": b.date, "seconds": seconds,
                   "rows": b.rows}, f, indent=1)
    if a.results:
        update_results(a.results, a.case, block)
    shutil.rmtree(b.work)  # the volumes (logs/ stays)
    print(f"ct4d bench: case {a.case} in {seconds:.0f} s: {a.out}/bench.csv, bench.md, bench.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
