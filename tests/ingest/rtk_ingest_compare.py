#!/usr/bin/env python3
"""The ingest against RTK's own Varian OBI readers on the same half-fan folder.

rtk_dump writes HND files and a ProjectionInfo.xml and dumps what our ingest made.
RTK (itk-rtk from PyPI) reads the same folder with VarianObiGeometryReader and
ProjectionsReader (HND IO + VarianObiRawImageFilter, I0 = 139000). Checked:
- per view: gantry angle (RTK takes dCTProjectionAngle), SID, SDD, the half-fan offset
  (side and size) and offset y (negated: our rows are flipped);
- the line integrals: ours[v][u] == RTK's[nv-1-v][u] (columns as RTK reads them, rows
  flipped so that row index increases toward superior).
Exit 77 (skip) without itk-rtk, 1 where references are required (tests/common/reference.py).
"""
import glob
import math
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
import reference  # noqa: E402

np = reference.module("numpy")
itk, rtk = reference.rtk()


def main():
    dump = sys.argv[1]
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([dump, d], check=True)
        acq = os.path.join(d, "acquisition")
        files = sorted(glob.glob(os.path.join(acq, "*.hnd")))
        g = rtk.VarianObiGeometryReader.New()
        g.SetXMLFileName(os.path.join(acq, "ProjectionInfo.xml"))
        g.SetProjectionsFileNames(files)
        g.UpdateOutputData()
        theirs = g.GetGeometry()
        rd = rtk.ThreeDCircularProjectionGeometryXMLFileReader.New()
        rd.SetFilename(os.path.join(d, "geometry.xml"))
        rd.GenerateOutputInformation()
        ours = rd.GetOutputObject()
        n = len(files)
        assert len(ours.GetGantryAngles()) == n, "view count"
        worst = 0.0
        for k in range(n):
            da = math.remainder(ours.GetGantryAngles()[k] - theirs.GetGantryAngles()[k], 2 * math.pi)
            checks = [
                ("gantry angle (rad)", da, 1e-9),
                ("SID", ours.GetSourceToIsocenterDistances()[k] - theirs.GetSourceToIsocenterDistances()[k], 1e-9),
                ("SDD", ours.GetSourceToDetectorDistances()[k] - theirs.GetSourceToDetectorDistances()[k], 1e-9),
                ("offset x (half fan)", ours.GetProjectionOffsetsX()[k] - theirs.GetProjectionOffsetsX()[k], 1e-9),
                ("offset y (rows flipped)", ours.GetProjectionOffsetsY()[k] + theirs.GetProjectionOffsetsY()[k], 1e-9),
            ]
            for name, err, tol in checks:
                if abs(err) > tol:
                    print(f"FAIL view {k}: {name} differs by {err}")
                    return 1
        print("geometry: %d views agree (angle, SID, SDD, half-fan offset %.3f mm, offset y)"
              % (n, theirs.GetProjectionOffsetsX()[0]))
        ImageType = itk.Image[itk.F, 3]
        pr = rtk.ProjectionsReader[ImageType].New()
        pr.SetFileNames(files)
        pr.Update()
        rt = itk.array_from_image(pr.GetOutput())  # P x nv x nu, RTK's row order
        nu, nv, P = [int(x) for x in open(os.path.join(d, "info.txt")).read().split()[:3]]
        mine = np.fromfile(os.path.join(d, "proj.raw"), dtype=np.float32).reshape(P, nv, nu)
        if rt.shape != mine.shape:
            print("FAIL: shapes", rt.shape, mine.shape)
            return 1
        err = np.abs(mine - rt[:, ::-1, :]).max()
        mirror_u = np.abs(mine - rt[:, ::-1, ::-1]).max()
        same_rows = np.abs(mine - rt).max()
        print("line integrals: max |ours - RTK rows flipped| = %.2e (columns also flipped: %.2e, rows not flipped: %.2e)"
              % (err, mirror_u, same_rows))
        if not (err < 1e-4 and mirror_u > 0.1 and same_rows > 0.1):
            print("FAIL: line integrals")
            return 1
        worst = max(worst, err)

        # TrueBeam XIM with VarianProBeamGeometryReader.
        tb = os.path.join(d, "truebeam")
        xf = sorted(glob.glob(os.path.join(tb, "*.xim")))
        g = rtk.VarianProBeamGeometryReader.New()
        g.SetXMLFileName(os.path.join(tb, "Scan.xml"))
        g.SetProjectionsFileNames(xf)
        g.UpdateOutputData()
        theirs = g.GetGeometry()
        rd = rtk.ThreeDCircularProjectionGeometryXMLFileReader.New()
        rd.SetFilename(os.path.join(d, "geometry_xim.xml"))
        rd.GenerateOutputInformation()
        ours = rd.GetOutputObject()
        for k in range(len(xf)):
            da = math.remainder(ours.GetGantryAngles()[k] - theirs.GetGantryAngles()[k], 2 * math.pi)
            for name, err in [("XIM gantry angle", da),
                              ("XIM SID", ours.GetSourceToIsocenterDistances()[k] - theirs.GetSourceToIsocenterDistances()[k]),
                              ("XIM SDD", ours.GetSourceToDetectorDistances()[k] - theirs.GetSourceToDetectorDistances()[k]),
                              ("XIM offset x", ours.GetProjectionOffsetsX()[k] - theirs.GetProjectionOffsetsX()[k]),
                              ("XIM offset y", ours.GetProjectionOffsetsY()[k] + theirs.GetProjectionOffsetsY()[k])]:
                if abs(err) > 1e-9:
                    print(f"FAIL XIM view {k}: {name} differs by {err}")
                    return 1
        print("XIM geometry: %d views agree (angle 180 - KVSourceRtn, offsets %.3f, %.3f mm)"
              % (len(xf), theirs.GetProjectionOffsetsX()[0], theirs.GetProjectionOffsetsY()[0]))
        pr = rtk.ProjectionsReader[ImageType].New()
        pr.SetFileNames(xf)
        pr.Update()
        rt = itk.array_from_image(pr.GetOutput())
        mine = np.fromfile(os.path.join(d, "proj_xim.raw"), dtype=np.float32).reshape(rt.shape)
        err = np.abs(mine - rt[:, ::-1, :]).max()
        print("XIM line integrals: max |ours - RTK rows flipped| = %.2e" % err)
        if not err < 1e-4:
            print("FAIL: XIM line integrals")
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
