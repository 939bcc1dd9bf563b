"""Checks ct4d's geometry against RTK's own: RTK reads the XML ct4d wrote; its source
positions must equal ours, its matrices must equal the ones we wrote, and our detector
pixel centres must project to their own (u, v). Skips (77) when itk-rtk is missing; fails
where references are required (tests/common/reference.py)."""
import subprocess
import sys
import tempfile
import os

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
import reference  # noqa: E402

np = reference.module("numpy")
itk, rtk = reference.rtk()

dump = sys.argv[1]
with tempfile.TemporaryDirectory() as d:
    xml = os.path.join(d, "g.xml")
    txt = os.path.join(d, "v.txt")
    subprocess.check_call([dump, xml, txt])
    r = rtk.ThreeDCircularProjectionGeometryXMLFileReader.New()
    r.SetFilename(xml)
    r.GenerateOutputInformation()
    g = r.GetOutputObject()
    ours = np.loadtxt(txt)
    n = g.GetGantryAngles().size() if hasattr(g.GetGantryAngles(), "size") else len(g.GetGantryAngles())
    assert n == len(ours), (n, len(ours))
    worst_src = worst_px = 0.0
    for i in range(n):
        src = np.array(g.GetSourcePosition(i))[:3]
        worst_src = max(worst_src, np.abs(src - ours[i, :3]).max())
        m = np.array(itk.array_from_matrix(g.GetMatrix(i)))
        h = m @ np.append(ours[i, 3:6], 1.0)
        worst_px = max(worst_px, np.abs(h[:2] / h[2] - ours[i, 6:8]).max())
    print(f"views {n}: max source difference {worst_src:.3g} mm, max detector mapping error {worst_px:.3g} mm")
    assert worst_src < 1e-6, worst_src
    assert worst_px < 1e-6, worst_px
print("ok")
