#!/usr/bin/env python3
"""Our FDK against RTK's on the same projections and geometry (itk-rtk from PyPI).

Runs the dump program for full fan, half fan and short scan, reconstructs with RTK
(FDKConeBeamReconstructionFilter, plus DisplacedDetectorImageFilter or
ParkerShortScanImageFilter), maps RTK's fixed frame to LPS (HFS: Xf = x, Yf = z,
Zf = -y) and compares inside the central cylinder. Exit 77 (skip) without itk-rtk,
1 where references are required (tests/common/reference.py).
"""
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
import reference  # noqa: E402

np = reference.module("numpy")
itk, rtk = reference.rtk()

# Bounds: RMS difference between the two reconstructions / mu_water, and ratio of
# their means (scale) in the central cylinder.
BOUNDS = {"full": 2e-3, "half": 2e-3, "short": 2e-3}
MU_WATER = 0.0195


def rtk_fdk(d, case):
    nu, nv, P, su, sv, ou, ov = open(os.path.join(d, "info.txt")).readline().split()
    nu, nv, P = int(nu), int(nv), int(P)
    line2 = open(os.path.join(d, "info.txt")).read().split("\n")[1].split()
    n, sp, org = int(line2[0]), float(line2[1]), float(line2[2])
    proj = np.fromfile(os.path.join(d, "proj.raw"), dtype=np.float32).reshape(P, nv, nu)
    img = itk.image_from_array(np.ascontiguousarray(proj))
    img.SetSpacing([float(su), float(sv), 1.0])
    img.SetOrigin([float(ou), float(ov), 0.0])
    reader = rtk.ThreeDCircularProjectionGeometryXMLFileReader.New()
    reader.SetFilename(os.path.join(d, "geometry.xml"))
    reader.GenerateOutputInformation()
    geo = reader.GetOutputObject()
    T = itk.Image[itk.F, 3]
    src = img
    if case == "half":
        dd = rtk.DisplacedDetectorImageFilter[T].New()
        dd.SetInput(src)
        dd.SetGeometry(geo)
        dd.Update()
        src = dd.GetOutput()
    if case == "short":
        try:
            pk = rtk.ParkerShortScanImageFilter[T].New()
        except Exception:  # noqa: BLE001
            pk = rtk.ParkerShortScanImageFilter[T, T].New()
        pk.SetInput(src)
        pk.SetGeometry(geo)
        pk.Update()
        src = pk.GetOutput()
    const = rtk.ConstantImageSource[T].New()
    const.SetOrigin([org] * 3)
    const.SetSpacing([sp] * 3)
    const.SetSize([n] * 3)
    const.SetConstant(0.0)
    fdk = rtk.FDKConeBeamReconstructionFilter[T].New()
    fdk.SetInput(0, const.GetOutput())
    fdk.SetInput(1, src)
    fdk.SetGeometry(geo)
    fdk.GetRampFilter().SetTruncationCorrection(0.0)
    fdk.GetRampFilter().SetHannCutFrequency(0.0)
    fdk.Update()
    a = itk.array_from_image(fdk.GetOutput())  # [Zf, Yf, Xf]
    # ours[k (z), j (y), i (x)] = rtk[Zf = -y -> n-1-j, Yf = z -> k, Xf = x -> i]
    return np.ascontiguousarray(a[::-1, :, :].transpose(1, 0, 2)), n, sp, org


def main():
    exe = sys.argv[1]
    worst = 0
    for case in ("full", "half", "short"):
        with tempfile.TemporaryDirectory() as d:
            subprocess.run([exe, d, case], check=True)
            r, n, sp, org = rtk_fdk(d, case)
            ours = np.fromfile(os.path.join(d, "ours.raw"), dtype=np.float32).reshape(n, n, n)
            truth = np.fromfile(os.path.join(d, "truth.raw"), dtype=np.float32).reshape(n, n, n)
        c = org + sp * np.arange(n)
        z, y, x = np.meshgrid(c, c, c, indexing="ij")
        roi = (x * x + y * y < 26.0 ** 2) & (np.abs(z) < 16.0)
        diff = np.sqrt(np.mean((ours[roi] - r[roi]) ** 2)) / MU_WATER
        e_ours = np.sqrt(np.mean((ours[roi] - truth[roi]) ** 2)) / MU_WATER
        e_rtk = np.sqrt(np.mean((r[roi] - truth[roi]) ** 2)) / MU_WATER
        scale = ours[roi].mean() / r[roi].mean()
        ok = diff < BOUNDS[case] and abs(scale - 1) < 1e-3
        print(f"{case}: ours-rtk rms {diff:.2e} of water (bound {BOUNDS[case]}), mean ratio {scale:.6f}; "
              f"vs truth: ours {e_ours:.4f}, rtk {e_rtk:.4f} {'ok' if ok else 'FAIL'}")
        worst = worst or (0 if ok else 1)
    sys.exit(worst)


if __name__ == "__main__":
    main()
