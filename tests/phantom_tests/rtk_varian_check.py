"""Reconstructs a phantom acquisition folder with RTK's own Varian OBI readers
(HndImageIO, VarianObiGeometryReader, DisplacedDetectorImageFilter, FDK) and prints the
correlation with the truth volume, as written and mirrored superior-inferior.
Usage: rtk_varian_check.py ACQ_DIR TRUTH_MHA NX NY NZ SPACING. Exit 77 without itk-rtk, 1 where
references are required (tests/common/reference.py)."""
import glob
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "common"))
import reference  # noqa: E402

np = reference.module("numpy")
itk, rtk = reference.rtk()

acq, truth_path = sys.argv[1], sys.argv[2]
nx, ny, nz, sp = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), float(sys.argv[6])
image = itk.Image[itk.F, 3]
files = sorted(glob.glob(acq + "/acquisition/*.hnd"))
reader = rtk.VarianObiGeometryReader.New()
reader.SetXMLFileName(acq + "/acquisition/ProjectionInfo.xml")
reader.SetProjectionsFileNames(files)
reader.UpdateOutputData()
geometry = reader.GetGeometry()
projections = rtk.ProjectionsReader[image].New()
projections.SetFileNames(files)
displaced = rtk.DisplacedDetectorImageFilter[image].New()
displaced.SetInput(projections.GetOutput())
displaced.SetGeometry(geometry)
# RTK reconstructs in its fixed frame (IEC): x = patient left, y = superior, z = anterior.
size = [nx, nz, ny]
source = rtk.ConstantImageSource[image].New()
source.SetOrigin([-(n - 1) * sp / 2 for n in size])
source.SetSpacing([sp] * 3)
source.SetSize(size)
fdk = rtk.FDKConeBeamReconstructionFilter[image].New()
fdk.SetInput(0, source.GetOutput())
fdk.SetInput(1, displaced.GetOutput())
fdk.SetGeometry(geometry)
fdk.Update()
iec = itk.array_from_image(fdk.GetOutput())  # [z_iec (anterior), y_iec (superior), x]
lps = np.transpose(iec[::-1, :, :], (1, 0, 2))  # [z_lps (superior), y_lps (posterior), x]
truth = itk.array_from_image(itk.imread(truth_path, itk.F))


def ncc(a, b):
    c = (slice(nz // 4, nz - nz // 4), slice(ny // 8, ny - ny // 8), slice(nx // 8, nx - nx // 8))
    a = a[c] - a[c].mean()
    b = b[c] - b[c].mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


print("offset_x_mm %.6f" % geometry.GetProjectionOffsetsX()[0])
print("ncc_as_written %.6f" % ncc(lps, truth))
print("ncc_rows_flipped %.6f" % ncc(lps[::-1], truth))
