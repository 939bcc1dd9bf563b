#!/usr/bin/env python3
"""ASTRA Toolbox's FDK_CUDA beside ct4d's GPU FDK, on the cases of bench_recon_gpu.

The same geometry as bench_recon_gpu: 512 x 384 pixels of 0.776 mm, SID 1000 mm, SDD
1500 mm, a 512^3 volume of 0.5 mm; first the clinical path (one sorted phase bin of the
680-view turn: the views in the first tenth of each 4 s breath over 60 s, irregular
angles jittered by up to 0.1 degree), then the full turn of 680 views. ASTRA's data are
its own forward projection (FP3D_CUDA) of the voxelised body of ellipsoids; ct4d's
(bench_recon_gpu) are the analytic line integrals of the same shapes, so the times
compare and the errors are each tool's own against the phantom. Times are host to host
(numpy in, numpy out: ASTRA keeps its data in host memory), the median of `reps` runs
after a warm-up. Run on the GPU machine by bench/run_gpu_peers.sh:
  astra_peer.py [reps]
"""
import math
import sys
import time

import numpy as np

try:
    import astra
except Exception as e:  # the row says why
    print(f"| ASTRA FDK_CUDA | not run: import failed: {e!r} |")
    sys.exit(0)

NX = NY = NZ = 512
VOX = 0.5
NU, NV, PIX = 512, 384, 0.776
SID, SDD = 1000.0, 1500.0

# (centre mm, semi-axes mm, mu per mm): a body, two lungs, a dense part, a nodule
# (bench_recon_gpu's body(): the same kind of asymmetric ellipsoid body).
SHAPES = [
    ((0, 0, 0), (110, 90, 100), 0.0195),
    ((-45, 5, 10), (35, 45, 60), -0.0156),
    ((45, 5, 10), (32, 42, 55), -0.0156),
    ((0, -40, -20), (20, 25, 30), 0.01),
    ((-40, 10, 20), (6, 6, 6), 0.0156),
]


def phantom():
    """Voxel centres at (i - (n - 1) / 2) * VOX mm; ASTRA's order (z, y, x)."""
    f = np.zeros((NZ, NY, NX), np.float32)
    ax = (np.arange(NX) - (NX - 1) / 2) * VOX
    y2d, x2d = np.meshgrid(ax, ax, indexing="ij")
    for k in range(NZ):
        z = (k - (NZ - 1) / 2) * VOX
        sl = f[k]
        for (cx, cy, cz), (a, b, c), mu in SHAPES:
            q = ((x2d - cx) / a) ** 2 + ((y2d - cy) / b) ** 2 + ((z - cz) / c) ** 2
            sl[q <= 1] += mu
    return f


def geometry(angles):
    # ASTRA's cone geometry in units of the voxel.
    return astra.create_proj_geom("cone", PIX / VOX, PIX / VOX, NV, NU, angles, SID / VOX, (SDD - SID) / VOX)


def fdk_host_to_host(vol_geom, proj_geom, proj):
    t0 = time.perf_counter()
    pid = astra.data3d.create("-proj3d", proj_geom, proj)
    rid = astra.data3d.create("-vol", vol_geom, 0)
    cfg = astra.astra_dict("FDK_CUDA")
    cfg["ProjectionDataId"] = pid
    cfg["ReconstructionDataId"] = rid
    alg = astra.algorithm.create(cfg)
    astra.algorithm.run(alg)
    rec = astra.data3d.get(rid)
    t = time.perf_counter() - t0
    astra.algorithm.delete(alg)
    astra.data3d.delete([pid, rid])
    return rec, t


def scores(rec, truth):
    """NCC and RMSE (1/mm, and HU with water 0.0195) inside a central cylinder."""
    zz, yy, xx = np.ogrid[:NZ, :NY, :NX]
    c = (NX - 1) / 2
    m = ((xx - c) ** 2 + (yy - c) ** 2 < 150**2) & (np.abs(zz - c) < 56)
    a, b = rec[m].astype(np.float64), truth[m].astype(np.float64)
    ncc = float(np.corrcoef(a, b)[0, 1])
    rmse = float(np.sqrt(np.mean((a - b) ** 2)))
    return ncc, rmse, rmse / 0.0195 * 1000


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    print(f"astra {astra.__version__}; GPU: {astra.get_gpu_info()}")
    t0 = time.perf_counter()
    truth = phantom()
    print(f"phantom 512^3 voxelised in {time.perf_counter() - t0:.1f} s (host)")
    vol_geom = astra.create_vol_geom(NY, NX, NZ)
    full = 2 * math.pi * np.arange(680) / 680
    idx = [k for k in range(680) if math.fmod(60.0 * k / 680 / 4.0, 1.0) < 0.1]
    rng = np.random.default_rng(7)
    bin_angles = full[idx] + rng.uniform(-0.1, 0.1, len(idx)) * math.pi / 180
    print("| case | views | ASTRA FDK_CUDA host to host ms (median) | NCC | RMSE HU |")
    print("|---|---|---|---|---|")
    for name, angles in (("clinical: a sorted phase bin (irregular)", bin_angles), ("full turn", full)):
        pg = geometry(angles)
        t0 = time.perf_counter()
        sid, proj = astra.create_sino3d_gpu(truth, pg, vol_geom)
        astra.data3d.delete(sid)
        t_fp = time.perf_counter() - t0
        rec, _ = fdk_host_to_host(vol_geom, pg, proj)  # warm-up
        times = []
        for _ in range(reps):
            rec, t = fdk_host_to_host(vol_geom, pg, proj)
            times.append(t * 1e3)
        times.sort()
        ncc, rmse, hu = scores(rec, truth)
        print(f"| {name} | {len(angles)} | {times[len(times) // 2]:.1f} (all: {', '.join(f'{t:.1f}' for t in times)}) "
              f"| {ncc:.4f} | {hu:.1f} |  (its data: FP3D_CUDA in {t_fp:.1f} s)")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
