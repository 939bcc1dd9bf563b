#!/usr/bin/env python3
"""Error of reconstructions against a truth volume on the same grid, after a linear
(gain, offset) fit of each to the truth, inside the central cylinder (r < 0.8 of the
half width, |z| < 0.6 of the half length). plastimatch's volume is written in its own
frame: every axis flip and x/y swap is tried and the best NCC kept (reported)."""
import itertools
import sys

import itk
import numpy as np

MU_WATER = 0.0195


def load(p):
    im = itk.imread(p, itk.F)
    return itk.array_from_image(im).astype(np.float64), np.array(itk.origin(im)), np.array(itk.spacing(im))


def main():
    truth, org, sp = load(sys.argv[1])
    nz, ny, nx = truth.shape
    z, y, x = np.meshgrid(*(org[a] + sp[a] * np.arange(n) for a, n in ((2, nz), (1, ny), (0, nx))), indexing="ij")
    hx, hz = 0.5 * nx * sp[0], 0.5 * nz * sp[2]
    roi = (x * x + y * y < (0.8 * hx) ** 2) & (np.abs(z) < 0.6 * hz)
    t = truth[roi]
    for p in sys.argv[2:]:
        v, _, _ = load(p)
        best = None
        cands = [("as written", v)]
        if "plastimatch" in p:
            cands = []
            for flips in itertools.product([False, True], repeat=3):
                for swap in (False, True):
                    a = v.transpose(0, 2, 1) if swap else v
                    for ax, f in enumerate(flips):
                        if f:
                            a = np.flip(a, axis=ax)
                    cands.append((f"flip zyx={flips} swap xy={swap}", a))
        for name, a in cands:
            if a.shape != truth.shape:
                continue
            r = a[roi]
            A = np.vstack([r, np.ones_like(r)]).T
            (g, o), *_ = np.linalg.lstsq(A, t, rcond=None)
            fit = g * r + o
            rmse = np.sqrt(np.mean((fit - t) ** 2)) / MU_WATER * 1000
            ncc = np.corrcoef(r, t)[0, 1]
            raw = np.sqrt(np.mean((r - t) ** 2)) / MU_WATER * 1000
            if best is None or ncc > best[1]:
                best = (rmse, ncc, g, o, name, raw)
        rmse, ncc, g, o, name, raw = best
        print(f"{p}: RMSE after linear fit {rmse:.1f} HU, NCC {ncc:.4f} (gain {g:.4g}, offset {o:.3g}; "
              f"before fit {raw:.1f} HU; frame: {name})")


if __name__ == "__main__":
    main()
