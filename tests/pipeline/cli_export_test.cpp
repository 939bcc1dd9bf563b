// `ct4d export` names each series from the volume's own label and takes patient, study
// and frame of reference from the data (the ingested planning CT), as a user runs it.
#include <gtest/gtest.h>

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"
#include "volume_label.hpp"

using namespace ct4d;
using namespace ct4d::pipeline;
namespace fs = std::filesystem;

namespace {

struct Result {
  int code;
  std::string out;
};

Result run(const std::string& args) {
  const std::string cmd = std::string(CT4D_BIN) + " --device cpu " + args + " 2>&1";
  Result r{0, ""};
  FILE* p = popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  while (p && fgets(buf.data(), buf.size(), p)) r.out += buf.data();
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

fs::path fresh(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_cli_export_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

VolumeLabel patient_label(const std::string& kind, int bin) {
  VolumeLabel l;
  l.kind = kind;
  l.bin = bin;
  l.bins = kind == "prior" ? 0 : 10;
  l.mode = kind == "prior" ? "" : "phase";
  l.signal = "rpm";
  l.orientation = "FFS";
  l.orientation_source = "planning CT Patient Position (0018,5100)";
  l.identity.patient_id = "PID-7";
  l.identity.patient_name = "DOE^JANE";
  l.identity.study_instance_uid = "1.2.826.0.1.3680043.2.1125.77.1";
  l.identity.frame_of_reference_uid = "1.2.826.0.1.3680043.2.1125.77.2";
  l.identity.study_date = "20260102";
  return l;
}

std::string write(const fs::path& dir, const std::string& name, const VolumeLabel& l) {
  Volume v = Volume::centred(8, 6, 3, {2, 2, 3}, {0, 0, 0}, 0.0195f);
  const std::string p = (dir / name).string();
  write_volume(p, v, to_tags(l));
  return p;
}

std::string tag(const fs::path& series_dir, const DcmTagKey& t) {
  for (const auto& e : fs::directory_iterator(series_dir)) {
    DcmFileFormat ff;
    EXPECT_TRUE(ff.loadFile(e.path().string().c_str()).good());
    OFString s;
    ff.getDataset()->findAndGetOFStringArray(t, s);
    return s.c_str();
  }
  return "(no file)";
}

}  // namespace

TEST(CliExport, LabelsComeFromTheVolumesNotTheirOrder) {
  const fs::path d = fresh("labels");
  // Given in the order 5, 7, 2: bin 7 restored, the others per-phase FDKs.
  const std::string p5 = write(d, "a.mha", patient_label("fdk", 5));
  const std::string p7 = write(d, "b.mha", patient_label("restored", 7));
  const std::string p2 = write(d, "c.mha", patient_label("fdk", 2));
  const std::string prior = write(d, "prior.mha", patient_label("prior", -1));
  const Result r = run("export --out " + (d / "dicom").string() + " --prior " + prior + " " + p5 + " " + p7 + " " + p2);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(tag(d / "dicom" / "phase_05", DCM_SeriesDescription), "CT 50% FDK");
  EXPECT_EQ(tag(d / "dicom" / "phase_07", DCM_SeriesDescription), "CT 70%");
  EXPECT_EQ(tag(d / "dicom" / "phase_02", DCM_SeriesDescription), "CT 20% FDK");
  EXPECT_FALSE(fs::exists(d / "dicom" / "phase_00"));
  for (const char* s : {"phase_05", "phase_07", "phase_02", "prior"}) {
    const fs::path sd = d / "dicom" / s;
    EXPECT_EQ(tag(sd, DCM_PatientID), "PID-7") << s;
    EXPECT_EQ(tag(sd, DCM_PatientName), "DOE^JANE") << s;
    EXPECT_EQ(tag(sd, DCM_StudyInstanceUID), "1.2.826.0.1.3680043.2.1125.77.1") << s;
    EXPECT_EQ(tag(sd, DCM_FrameOfReferenceUID), "1.2.826.0.1.3680043.2.1125.77.2") << s;
    EXPECT_EQ(tag(sd, DCM_PatientPosition), "FFS") << s;
    EXPECT_EQ(tag(sd, DCM_StudyDate), "20260102") << s;
  }
  const auto j = nlohmann::json::parse(std::ifstream(d / "dicom" / "export.json"));
  EXPECT_EQ(j["series"][0]["bin"], 5);
  EXPECT_EQ(j["series"][0]["kind"], "fdk");
  // Exporting one phase alone keeps its label.
  const Result one = run("export --out " + (d / "one").string() + " " + p7);
  ASSERT_EQ(one.code, 0) << one.out;
  EXPECT_EQ(tag(d / "one" / "phase_07", DCM_SeriesDescription), "CT 70%");
  fs::remove_all(d);
}

TEST(CliExport, RefusesVolumesWithoutALabelOrWithOneBinTwice) {
  const fs::path d = fresh("nolabel");
  const std::string plain = (d / "plain.mha").string();
  write_volume(plain, Volume::centred(8, 6, 3, {2, 2, 3}));
  Result r = run("export --out " + (d / "x").string() + " " + plain);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_NE(r.out.find("ct4d_kind"), std::string::npos) << r.out;
  const std::string a = write(d, "a.mha", patient_label("fdk", 3)), b = write(d, "b.mha", patient_label("restored", 3));
  r = run("export --out " + (d / "x").string() + " " + a + " " + b);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_NE(r.out.find("ct4d_bin"), std::string::npos) << r.out;
  const std::string pr = write(d, "p.mha", patient_label("prior", -1));
  r = run("export --out " + (d / "x").string() + " " + pr);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_FALSE(fs::exists(d / "x"));
  fs::remove_all(d);
}

TEST(CliExport, NoIdentityNoExportOutsidePhantomMode) {
  const fs::path d = fresh("identity");
  VolumeLabel l = patient_label("fdk", 4);
  l.identity = {};
  l.orientation = "HFS";
  const std::string p = write(d, "p.mha", l);
  Result r = run("export --out " + (d / "x").string() + " " + p);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_NE(r.out.find("no patient identity"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(d / "x"));
  r = run("export --phantom --out " + (d / "ph").string() + " " + p);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(tag(d / "ph" / "phase_04", DCM_PatientID), "CT4D-PHANTOM");
  r = run("export --out " + (d / "given").string() +
          " --patient-id P1 --patient-name A^B --study-uid 1.2.3.4 --frame-of-reference-uid 1.2.3.5 " + p);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(tag(d / "given" / "phase_04", DCM_PatientID), "P1");
  EXPECT_EQ(tag(d / "given" / "phase_04", DCM_FrameOfReferenceUID), "1.2.3.5");
  // Options that contradict the data are an error, not an override.
  const std::string q = write(d, "q.mha", patient_label("fdk", 4));
  r = run("export --out " + (d / "y").string() + " --patient-id SOMEONE-ELSE " + q);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("--patient-id"), std::string::npos) << r.out;
  // Two patients in one export.
  VolumeLabel other = patient_label("fdk", 5);
  other.identity.patient_id = "PID-8";
  r = run("export --out " + (d / "z").string() + " " + q + " " + write(d, "o.mha", other));
  EXPECT_EQ(r.code, 3) << r.out;
  fs::remove_all(d);
}

TEST(CliExport, OrientationFromTheDataAndASettingThatDisagreesIsAnError) {
  const fs::path d = fresh("orient");
  const std::string p = write(d, "p.mha", patient_label("fdk", 1));  // FFS
  Result r = run("--set ingest.orientation=HFS export --out " + (d / "x").string() + " " + p);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("ingest.orientation"), std::string::npos) << r.out;
  r = run("--set ingest.orientation=FFS export --out " + (d / "y").string() + " " + p);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(tag(d / "y" / "phase_01", DCM_PatientPosition), "FFS");
  fs::remove_all(d);
}

TEST(CliExport, ANotUsableBinWarnsOrIsRefused) {
  const fs::path d = fresh("unusable");
  VolumeLabel l = patient_label("fdk", 6);
  l.bin_usable = false;
  l.bin_problem = "largest gap 63 deg > 40 deg";
  const std::string p = write(d, "p.mha", l);
  Result r = run("export --out " + (d / "x").string() + " " + p);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("NOT USABLE"), std::string::npos) << r.out;
  const auto j = nlohmann::json::parse(std::ifstream(d / "x" / "export.json"));
  ASSERT_EQ(j["warnings"].size(), 1u);
  EXPECT_NE(j["warnings"][0].get<std::string>().find("largest gap 63 deg"), std::string::npos);
  EXPECT_EQ(j["series"][0]["bin_usable"], false);
  r = run("--set sorting.unusable_bin=error export --out " + (d / "y").string() + " " + p);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_FALSE(fs::exists(d / "y"));
  // A restored phase of such a bin: the verdict is the FDK's; the warning says that the
  // restored image rests on the prior where the views leave gaps.
  VolumeLabel rl = patient_label("restored", 6);
  rl.bin_usable = false;
  rl.bin_problem = "largest gap 63 deg > 40 deg";
  const std::string rp = write(d, "r.mha", rl);
  r = run("export --out " + (d / "z").string() + " " + rp);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("NOT USABLE for an FDK"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("rests on the prior"), std::string::npos) << r.out;
  EXPECT_EQ(nlohmann::json::parse(std::ifstream(d / "z" / "export.json"))["series"][0]["bin_usable"], false);
  fs::remove_all(d);
}

TEST(VolumeLabel, TagsRoundTripAndDescriptions) {
  VolumeLabel l = patient_label("fdk", 3);
  l.bin_usable = false;
  l.bin_problem = "9 views < 10";
  l.views = 41;
  const VolumeLabel b = label_from_tags(to_tags(l), "x");
  EXPECT_EQ(b.kind, "fdk");
  EXPECT_EQ(b.bin, 3);
  EXPECT_EQ(b.bins, 10);
  EXPECT_FALSE(b.bin_usable);
  EXPECT_EQ(b.bin_problem, "9 views < 10");
  EXPECT_EQ(b.views, 41);
  EXPECT_EQ(b.identity.patient_id, "PID-7");
  EXPECT_EQ(b.orientation, "FFS");
  EXPECT_EQ(phase_series_description(b), "CT 30% FDK");
  l.kind = "restored";
  EXPECT_EQ(phase_series_description(l), "CT 30%");
  l.mode = "amplitude";
  l.bin = 0;
  EXPECT_EQ(phase_series_description(l), "CT EX 80-100%");
  l.bin = 5;
  EXPECT_EQ(phase_series_description(l), "CT IN 0-20%");
  auto t = to_tags(l);
  t["ct4d_kind"] = "planning";
  EXPECT_THROW(label_from_tags(t, "x"), InputError);
  t["ct4d_kind"] = "fdk";
  t["ct4d_bin"] = "10";
  EXPECT_THROW(label_from_tags(t, "x"), InputError);
}

namespace {

std::string uid_of(const fs::path& series_dir) { return tag(series_dir, DCM_SeriesInstanceUID); }

/// dciodvfy on every DICOM file under `dir`: the errors (none expected) and the warnings.
std::string dciodvfy_all(const fs::path& dir, std::string& warnings) {
  std::string errors;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.path().extension() != ".dcm") continue;
    Result r{0, ""};
    FILE* p = popen(("dciodvfy " + e.path().string() + " 2>&1").c_str(), "r");
    std::array<char, 4096> buf;
    while (p && fgets(buf.data(), buf.size(), p)) {
      const std::string line = buf.data();
      if (line.find("Error") != std::string::npos) errors += e.path().string() + ": " + line;
      if (line.find("Warning") != std::string::npos) warnings += e.path().filename().string() + ": " + line;
    }
    if (p) pclose(p);
  }
  return errors;
}

bool have_program(const std::string& prog) {
  if (std::system(("command -v " + prog + " >/dev/null 2>&1").c_str()) == 0) return true;
  const char* ci = std::getenv("CI");
  if (ci && std::string(ci) == "true") ADD_FAILURE() << prog << " is missing and CI is true";
  return false;
}

}  // namespace

TEST(CliExport, DerivedSeriesWithTheMethodUidRootAndNewUidsOnARerun) {
  const fs::path d = fresh("derived");
  const std::string p = write(d, "r3.mha", patient_label("restored", 3));
  std::ofstream(d / "r3.json") << R"({"kind": "restored", "phase_bin": 3, "termination": "data floor", "iterations": 17,
    "levels": [{"control_spacing_mm": 60}, {"control_spacing_mm": 30}],
    "settings": {"mu": 0.05, "lambda": 1, "direction": "pr+"}, "intensity_map": {"mode": "scale-offset"}})";
  const std::string root = "1.2.826.0.1.3680043.10.99";
  Result r = run("--set export.uid_root=" + root + " export --out " + (d / "a").string() + " " + p);
  ASSERT_EQ(r.code, 0) << r.out;
  const fs::path s = d / "a" / "phase_03";
  EXPECT_EQ(tag(s, DCM_ImageType), "DERIVED\\SECONDARY\\AXIAL");
  const std::string deriv = tag(s, DCM_DerivationDescription);
  EXPECT_NE(deriv.find("bin 3 of 10"), std::string::npos) << deriv;
  EXPECT_NE(deriv.find("levels 60/30 mm"), std::string::npos) << deriv;
  EXPECT_NE(deriv.find("mu 0.05"), std::string::npos) << deriv;
  EXPECT_NE(deriv.find("data floor after 17 iterations"), std::string::npos) << deriv;
  EXPECT_EQ(tag(s, DCM_SoftwareVersions).rfind("ct4d ", 0), 0u);
  EXPECT_EQ(tag(s, DCM_Manufacturer), "ct4d");
  EXPECT_EQ(tag(s, DCM_WindowCenterWidthExplanation), "SOFT TISSUE\\LUNG\\BONE");
  const std::string first = uid_of(s);
  EXPECT_EQ(first.rfind(root + ".", 0), 0u) << first;
  // A rerun: new series UIDs in the same study; the older export is never overwritten.
  r = run("export --out " + (d / "b").string() + " " + p);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(uid_of(d / "b" / "phase_03"), first);
  EXPECT_EQ(tag(d / "b" / "phase_03", DCM_StudyInstanceUID), tag(s, DCM_StudyInstanceUID));
  r = run("export --out " + (d / "a").string() + " " + p);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_EQ(uid_of(s), first);
  r = run("--set export.uid_root=1.2.03 export --out " + (d / "c").string() + " " + p);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("export.uid_root"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(d / "c"));
  // Values past the int16 range are clamped and counted in the log and export.json.
  VolumeLabel hot = patient_label("fdk", 4);
  Volume v = Volume::centred(8, 6, 3, {2, 2, 3}, {0, 0, 0}, 0.0195f);
  v.at(1, 1, 1) = 0.0195f * 40;  // 39000 HU
  write_volume((d / "hot.mha").string(), v, to_tags(hot));
  r = run("export --out " + (d / "h").string() + " " + (d / "hot.mha").string());
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("1 voxels outside the storable range were clamped (0 below -32768 HU, 1 above"), std::string::npos)
      << r.out;
  const auto j = nlohmann::json::parse(std::ifstream(d / "h" / "export.json"));
  EXPECT_EQ(j["series"][0]["clamped_above"], 1);
  fs::remove_all(d);
}

TEST(CliExport, DeformationFieldsAsRegistrationObjectsBesideTheMha) {
  const fs::path d = fresh("dvf");
  const std::string p3 = write(d, "r3.mha", patient_label("restored", 3));
  const std::string p5 = write(d, "r5.mha", patient_label("restored", 5));
  const std::string prior = write(d, "prior.mha", patient_label("prior", -1));
  const Volume grid = Volume::centred(8, 6, 3, {2, 2, 3}, {0, 0, 0});
  std::vector<float> xyz(3 * grid.voxel_count());
  for (std::size_t n = 0; n < xyz.size(); ++n) xyz[n] = 0.25f * static_cast<float>(n % 11) - 1.0f;
  write_vector_field((d / "dvf3.mha").string(), grid, xyz);
  Result r = run("export --out " + (d / "x").string() + " --prior " + prior + " --dvf 3=" + (d / "dvf3.mha").string() +
                 " " + p3 + " " + p5);
  ASSERT_EQ(r.code, 0) << r.out;
  const fs::path reg = d / "x" / "reg" / "REG_03.dcm";
  ASSERT_TRUE(fs::exists(reg));
  Volume g;
  EXPECT_EQ(read_vector_field((d / "x" / "reg" / "dvf_03.mha").string(), g), xyz);
  DcmFileFormat ff;
  ASSERT_TRUE(ff.loadFile(reg.string().c_str()).good());
  DcmDataset* ds = ff.getDataset();
  OFString modality, fr, src, study;
  ds->findAndGetOFString(DCM_Modality, modality);
  ds->findAndGetOFString(DCM_FrameOfReferenceUID, fr);
  ds->findAndGetOFString(DCM_StudyInstanceUID, study);
  DcmItem* item = nullptr;
  ASSERT_TRUE(ds->findAndGetSequenceItem(DCM_DeformableRegistrationSequence, item, 0).good());
  item->findAndGetOFString(DCM_SourceFrameOfReferenceUID, src);
  EXPECT_EQ(std::string(modality.c_str()), "REG");
  EXPECT_EQ(std::string(fr.c_str()), "1.2.826.0.1.3680043.2.1125.77.2");
  EXPECT_EQ(std::string(src.c_str()), std::string(fr.c_str()));
  EXPECT_EQ(std::string(study.c_str()), "1.2.826.0.1.3680043.2.1125.77.1");
  DcmItem* refd = nullptr;
  EXPECT_TRUE(ds->findAndGetSequenceItem(DCM_ReferencedSeriesSequence, refd, 1).good());  // prior and phase
  const auto j = nlohmann::json::parse(std::ifstream(d / "x" / "export.json"));
  ASSERT_EQ(j["registrations"].size(), 1u);
  EXPECT_EQ(j["registrations"][0]["bin"], 3);
  if (have_program("dciodvfy")) {
    std::string warnings;
    const std::string errors = dciodvfy_all(d / "x", warnings);
    EXPECT_TRUE(errors.empty()) << errors;
    std::cout << "dciodvfy warnings over the whole export:\n" << (warnings.empty() ? "  none\n" : warnings);
  }
  // A field for a bin that is not exported, or on another grid, is refused before anything is written.
  r = run("export --out " + (d / "y").string() + " --dvf 4=" + (d / "dvf3.mha").string() + " " + p3);
  EXPECT_EQ(r.code, 2) << r.out;
  write_vector_field((d / "small.mha").string(), Volume::centred(4, 6, 3, {2, 2, 3}), std::vector<float>(3 * 72, 0.f));
  r = run("export --out " + (d / "y").string() + " --dvf 3=" + (d / "small.mha").string() + " " + p3);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_FALSE(fs::exists(d / "y"));
  // A stored field on a coarser grid over the same box (restore.field_spacing_mm): its own
  // grid in the registration object and the MHA. One whose far corner differs is refused.
  Volume coarse = grid;
  coarse.size = {3, 3, 2};
  coarse.spacing_mm = {7, 5, 6};
  coarse.data = FloatBuffer();
  std::vector<float> cxyz(3 * coarse.voxel_count());
  for (std::size_t n = 0; n < cxyz.size(); ++n) cxyz[n] = 0.5f * static_cast<float>(n % 7) - 1.5f;
  write_vector_field((d / "coarse3.mha").string(), coarse, cxyz);
  r = run("export --out " + (d / "c").string() + " --dvf 3=" + (d / "coarse3.mha").string() + " " + p3);
  ASSERT_EQ(r.code, 0) << r.out;
  Volume cg;
  EXPECT_EQ(read_vector_field((d / "c" / "reg" / "dvf_03.mha").string(), cg), cxyz);
  EXPECT_TRUE(cg.same_grid(coarse));
  DcmFileFormat cf;
  ASSERT_TRUE(cf.loadFile((d / "c" / "reg" / "REG_03.dcm").string().c_str()).good());
  DcmItem* creg = nullptr;
  ASSERT_TRUE(cf.getDataset()->findAndGetSequenceItem(DCM_DeformableRegistrationSequence, creg, 0).good());
  DcmItem* cgrid = nullptr;
  ASSERT_TRUE(creg->findAndGetSequenceItem(DCM_DeformableRegistrationGridSequence, cgrid, 0).good());
  Uint32 dims[3] = {0, 0, 0};
  for (unsigned long a = 0; a < 3; ++a) cgrid->findAndGetUint32(DCM_GridDimensions, dims[a], a);
  Float64 res0 = 0, res1 = 0;
  cgrid->findAndGetFloat64(DCM_GridResolution, res0, 0);
  cgrid->findAndGetFloat64(DCM_GridResolution, res1, 1);
  EXPECT_EQ(dims[0], 3u);
  EXPECT_EQ(dims[1], 3u);
  EXPECT_EQ(dims[2], 2u);
  EXPECT_DOUBLE_EQ(res0, 7.0);
  EXPECT_DOUBLE_EQ(res1, 5.0);
  if (have_program("dciodvfy")) {
    std::string warnings;
    EXPECT_TRUE(dciodvfy_all(d / "c", warnings).empty());
  }
  coarse.spacing_mm = {7, 5, 5};  // z ends at 5 mm, the volume at 6
  write_vector_field((d / "short.mha").string(), coarse, cxyz);
  r = run("export --out " + (d / "z").string() + " --dvf 3=" + (d / "short.mha").string() + " " + p3);
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_NE(r.out.find("same box"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(d / "z"));
  fs::remove_all(d);
}

TEST(CliExport, SendNeedsAConfiguredNode) {
  const fs::path d = fresh("send");
  const std::string p = write(d, "r3.mha", patient_label("restored", 3));
  Result r = run("--set send.nodes=tps=TPS@127.0.0.1:1 export --out " + (d / "x").string() + " --send pacs " + p);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("not a configured node"), std::string::npos) << r.out;
  r = run("--set send.nodes=tps=TPS@127.0.0.1:99999 export --out " + (d / "x").string() + " --send tps " + p);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("send.nodes"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(d / "x"));
  r = run("send-status " + (d / "nothing").string());
  EXPECT_EQ(r.code, 3) << r.out;
  fs::remove_all(d);
}
