#!/usr/bin/env python3
"""RTK's FDK (itk-rtk from PyPI) of a Varian OBI acquisition folder, from its raw HND
files: rtk.ProjectionsReader (HND to line integrals), rtk.VarianObiGeometryReader
(ProjectionInfo.xml), FDKConeBeamReconstructionFilter with the plain ramp (no Hann, no
truncation correction), onto a grid centred on the isocentre. The volume is mapped from
RTK's fixed frame to LPS for a head-first supine patient (Xf = x, Yf = z, Zf = -y) and
written as MetaImage; the seconds of the read, the FDK and the write (not the import of
itk) are printed as "rtk_seconds S".

Usage: rtk_fdk.py ACQUISITION_DIR OUT.mha NX NY NZ SPACING_XY_MM SPACING_Z_MM [THREADS]
Exit 77 where itk-rtk cannot be imported (the message says why)."""
import glob
import os
import sys
import time


def main():
    if len(sys.argv) not in (8, 9):
        raise SystemExit(__doc__)
    acq, out = sys.argv[1], sys.argv[2]
    nx, ny, nz = (int(a) for a in sys.argv[3:6])
    sxy, sz = float(sys.argv[6]), float(sys.argv[7])
    try:
        import itk
        import numpy as np
        from itk import RTK as rtk
    except Exception as e:  # noqa: BLE001
        print(f"rtk_fdk: itk-rtk is not importable by {sys.executable}: {e}", file=sys.stderr)
        sys.exit(77)
    if len(sys.argv) == 9 and int(sys.argv[8]) > 0:
        itk.MultiThreaderBase.SetGlobalDefaultNumberOfThreads(int(sys.argv[8]))
    files = sorted(glob.glob(os.path.join(acq, "*.hnd")))
    xml = os.path.join(acq, "ProjectionInfo.xml")
    if not files or not os.path.isfile(xml):
        raise SystemExit(f"rtk_fdk: {acq}: no HND files or no ProjectionInfo.xml")
    t0 = time.perf_counter()
    T = itk.Image[itk.F, 3]
    g = rtk.VarianObiGeometryReader.New()
    g.SetXMLFileName(xml)
    g.SetProjectionsFileNames(files)
    g.UpdateOutputData()
    geo = g.GetGeometry()
    pr = rtk.ProjectionsReader[T].New()
    pr.SetFileNames(files)
    pr.Update()
    # The grid in RTK's fixed frame: Xf = x, Yf = z (superior), Zf = -y.
    size = [nx, nz, ny]
    spacing = [sxy, sz, sxy]
    const = rtk.ConstantImageSource[T].New()
    const.SetSize(size)
    const.SetSpacing(spacing)
    const.SetOrigin([-0.5 * (n - 1) * s for n, s in zip(size, spacing)])
    const.SetConstant(0.0)
    fdk = rtk.FDKConeBeamReconstructionFilter[T].New()
    fdk.SetInput(0, const.GetOutput())
    fdk.SetInput(1, pr.GetOutput())
    fdk.SetGeometry(geo)
    fdk.GetRampFilter().SetTruncationCorrection(0.0)
    fdk.GetRampFilter().SetHannCutFrequency(0.0)
    fdk.Update()
    a = itk.array_from_image(fdk.GetOutput())  # [Zf, Yf, Xf] = [-y, z, x]
    lps = np.ascontiguousarray(a[::-1, :, :].transpose(1, 0, 2))  # [z, y, x]
    img = itk.image_from_array(lps)
    img.SetSpacing([sxy, sxy, sz])
    img.SetOrigin([-0.5 * (nx - 1) * sxy, -0.5 * (ny - 1) * sxy, -0.5 * (nz - 1) * sz])
    itk.imwrite(img, out)
    print(f"rtk_seconds {time.perf_counter() - t0:.4f}")
    print(f"rtk_views {len(files)} detector {a.shape}")


if __name__ == "__main__":
    main()
