#!/usr/bin/env python3
"""What a planning-CT prior can reach on a phantom, per phase, inside the body against
the phase's truth (NCC, RMSE in HU):
  ct       the ingested planning CT resampled (trilinear) onto the truth's grid, as it is
  aligned  the CT as the restore takes it (`ct4d align`'s prior_ct.mha: rigidly moved
           onto the motion-averaged full-scan FDK and resampled)
  exact    the truth at the planning state warped by the phase's true field with the
           restore's own trilinear warp: what an exact field gives from an exact CT
"exact" is a reference for the planning-CT prior, as the FDK of every view frozen at the
phase is for the FDK prior, not a bound: the warp of a voxelised image does not follow the
partial volumes of compressed and sliding tissue, and a field fitted to the views (with
the image step after it) can come out above it at the phases far from the CT's state.
  ct_prior_ceiling.py ACQUISITION WORK
(ACQUISITION: `ct4d phantom`'s folder, with truth/; WORK: the run's work folder, with
ingested/planning_ct.mha and, after a run with restore.prior planning-ct,
recon/prior_ct.mha.)"""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scripts"))
from report import load, on_grid  # noqa: E402


def trilinear(v, ci):
    """v (z, y, x) at continuous indices ci = (z, y, x) arrays, clamped at the borders."""
    c = [np.clip(x, 0, v.shape[a] - 1) for a, x in enumerate(ci)]
    i0 = [np.clip(np.floor(x).astype(int), 0, max(v.shape[a] - 2, 0)) for a, x in enumerate(c)]
    f = [x - i for x, i in zip(c, i0)]
    out = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (f[0] if dz else 1 - f[0]) * (f[1] if dy else 1 - f[1]) * (f[2] if dx else 1 - f[2])
                out = out + w * v[np.minimum(i0[0] + dz, v.shape[0] - 1), np.minimum(i0[1] + dy, v.shape[1] - 1),
                                  np.minimum(i0[2] + dx, v.shape[2] - 1)]
    return out


def resample(vol, grid):
    """(array, origin, spacing) at the centres of grid's voxels, trilinear (axis-aligned)."""
    arr, org, sp = vol
    shape, org_t, sp_t = grid
    axes = [org_t[a] + np.arange(shape[2 - a]) * sp_t[a] for a in range(3)]  # x, y, z
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return trilinear(arr, [(zz - org[2]) / sp[2], (yy - org[1]) / sp[1], (xx - org[0]) / sp[0]])


def scores(a, t, mu):
    m = t > 0.5 * mu
    x, y = a[m] - a[m].mean(), t[m] - t[m].mean()
    return (x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum()), 1000 * np.sqrt(((a[m] - t[m]) ** 2).mean()) / mu


def main():
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    acq, work = sys.argv[1:]
    tdir = os.path.join(acq, "truth")
    tj = json.load(open(os.path.join(tdir, "truth.json")))
    mu = tj["mu_water_per_mm"]
    ps = load(os.path.join(tdir, "planning_state.mha"))
    grid = (ps[0].shape, ps[1], ps[2])
    ct = resample(load(os.path.join(work, "ingested", "planning_ct.mha")), grid)
    al_path = os.path.join(work, "recon", "prior_ct.mha")
    al = on_grid(load(al_path), grid) if os.path.exists(al_path) else None
    P = ps[0]
    Z, Y, X = np.meshgrid(*[np.arange(n) for n in P.shape], indexing="ij")
    print("planning state s %s; CT %s at %s mm; truth %s at %s mm" % (
        tj.get("prior_state", {}).get("s"), load(os.path.join(work, "ingested", "planning_ct.mha"))[0].shape[::-1],
        load(os.path.join(work, "ingested", "planning_ct.mha"))[2], P.shape[::-1], ps[2]))
    print("| phase | ct NCC / HU | aligned NCC / HU | exact (exact CT, exact field) NCC / HU |")
    print("|---|---|---|---|")
    rows = [("planning state", P, None)] + [("%d" % p["bin"], load(os.path.join(tdir, "phase_%02d.mha" % p["bin"]))[0],
                                              p["bin"]) for p in tj["phases"]]
    for name, t, k in rows:
        c = scores(ct, t, mu)
        a = scores(al, t, mu) if al is not None else (float("nan"), float("nan"))
        if k is None:
            w = P
        else:
            D = load(os.path.join(tdir, "dvf_phase_%02d.mha" % k))[0]  # z, y, x, 3 (x, y, z components, mm)
            w = trilinear(P, [Z + D[..., 2] / ps[2][2], Y + D[..., 1] / ps[2][1], X + D[..., 0] / ps[2][0]])
        e = scores(w, t, mu)
        print("| %s | %.4f / %.1f | %.4f / %.1f | %.4f / %.1f |" % (name, c[0], c[1], a[0], a[1], e[0], e[1]))


if __name__ == "__main__":
    main()
