// Deformation fields as DICOM Deformable Spatial Registration objects (PS3.3 A.39.2).
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>

#include <cmath>
#include <ctime>
#include <filesystem>
#include <system_error>
#include <unistd.h>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/export.hpp"
#include "dicom_util.hpp"

namespace fs = std::filesystem;

namespace ct4d::exporter {

using namespace detail;

namespace {

DcmItem* new_item(DcmItem* parent, const DcmTagKey& seq, const std::string& file) {
  DcmItem* it = nullptr;
  const OFCondition c = parent->findOrCreateSequenceItem(seq, it, -2);
  if (c.bad() || !it) throw OutputError(file, std::string("cannot create a sequence item: ") + c.text());
  return it;
}

void identity_matrix(DcmItem* parent, const DcmTagKey& seq, const std::string& file) {
  DcmItem* m = new_item(parent, seq, file);
  put(m, DCM_FrameOfReferenceTransformationMatrixType, "RIGID", file);
  put(m, DCM_FrameOfReferenceTransformationMatrix, "1\\0\\0\\0\\0\\1\\0\\0\\0\\0\\1\\0\\0\\0\\0\\1", file);
}

bool valid_cs(const std::string& s) {
  if (s.empty() || s.size() > 16) return false;
  for (char c : s)
    if (!((c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' || c == ' ')) return false;
  return true;
}

}  // namespace

RegistrationResult write_deformable_registration(const Volume& grid, const std::vector<float>& dvf,
                                                 const std::string& path, const RegistrationOptions& opt) {
  const CtSeriesOptions& id = opt.identity;
  for (int a = 0; a < 3; ++a)  // the grid's geometry only: its voxels are the field's
    if (grid.size[a] <= 0 || !(grid.spacing_mm[a] > 0))
      throw InvalidArgument("registration: deformation grid size and spacing must be positive (axis " + std::to_string(a) + ")");
  if (dvf.size() != 3 * grid.voxel_count())
    throw InvalidArgument("registration: " + std::to_string(dvf.size()) + " field values for " +
                          std::to_string(grid.voxel_count()) + " voxels (3 a voxel)");
  for (std::size_t n = 0; n < dvf.size(); ++n)
    if (!std::isfinite(dvf[n]))
      throw InvalidArgument("registration: field value " + std::to_string(n) + " (voxel " + std::to_string(n / 3) +
                            ") is not finite");
  for (const auto* u : {&id.study_instance_uid, &id.frame_of_reference_uid, &opt.source_frame_of_reference_uid})
    if (!valid_uid(*u)) throw InvalidArgument("registration: '" + *u + "' is not a DICOM UID");
  if (!valid_cs(opt.content_label))
    throw InvalidArgument("registration: content label '" + opt.content_label + "' is not a CS of at most 16 characters");
  const Mat3& d = grid.direction;
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) {
      const double dot = d[a] * d[b] + d[3 + a] * d[3 + b] + d[6 + a] * d[6 + b];
      if (std::abs(dot - (a == b ? 1.0 : 0.0)) > 1e-6)
        throw InvalidArgument("registration: the grid's direction is not orthonormal");
    }
  // The grid's slice axis must be the cross product of row and column (PS3.3 C.20.3.1.1).
  const double det = d[0] * (d[4] * d[8] - d[5] * d[7]) - d[1] * (d[3] * d[8] - d[5] * d[6]) + d[2] * (d[3] * d[7] - d[4] * d[6]);
  if (det < 0) throw InvalidArgument("registration: the grid's axes are left-handed (z is not row x column)");

  RegistrationResult r;
  r.series_instance_uid = new_uid(id.uid_root);
  r.sop_instance_uid = new_uid(id.uid_root);
  const std::string tmp = path + ".partial-" + std::to_string(::getpid());
  DcmFileFormat ff;
  DcmDataset* x = ff.getDataset();
  std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char date[16], time[16];
  std::strftime(date, sizeof date, "%Y%m%d", &tm);
  std::strftime(time, sizeof time, "%H%M%S", &tm);
  put(x, DCM_SOPClassUID, UID_DeformableSpatialRegistrationStorage, tmp);
  put(x, DCM_SOPInstanceUID, r.sop_instance_uid, tmp);
  put(x, DCM_SpecificCharacterSet, "ISO_IR 100", tmp);
  // Patient, General Study
  put(x, DCM_PatientName, id.patient_name, tmp);
  put(x, DCM_PatientID, id.patient_id, tmp);
  put(x, DCM_PatientBirthDate, id.patient_birth_date, tmp);
  put(x, DCM_PatientSex, id.patient_sex, tmp);
  put(x, DCM_StudyInstanceUID, id.study_instance_uid, tmp);
  put(x, DCM_StudyDate, id.study_date, tmp);
  put(x, DCM_StudyTime, id.study_time, tmp);
  put(x, DCM_ReferringPhysicianName, "", tmp);
  put(x, DCM_StudyID, id.study_id, tmp);
  put(x, DCM_AccessionNumber, id.accession_number, tmp);
  if (!id.study_description.empty()) put(x, DCM_StudyDescription, id.study_description, tmp);
  // General Series, Spatial Registration Series
  put(x, DCM_Modality, "REG", tmp);
  put(x, DCM_SeriesInstanceUID, r.series_instance_uid, tmp);
  put(x, DCM_SeriesNumber, std::to_string(opt.series_number), tmp);
  put(x, DCM_SeriesDate, date, tmp);
  put(x, DCM_SeriesTime, time, tmp);
  if (!opt.series_description.empty()) put(x, DCM_SeriesDescription, opt.series_description, tmp);
  put(x, DCM_BodyPartExamined, id.body_part_examined, tmp);  // so that Laterality is not required
  // Frame of Reference: the registered RCS, the phase's
  put(x, DCM_FrameOfReferenceUID, id.frame_of_reference_uid, tmp);
  put(x, DCM_PositionReferenceIndicator, "", tmp);
  // General and Enhanced General Equipment
  put(x, DCM_Manufacturer, id.manufacturer, tmp);
  put(x, DCM_ManufacturerModelName, id.manufacturer_model.empty() ? std::string("ct4d") : id.manufacturer_model, tmp);
  put(x, DCM_DeviceSerialNumber, "0", tmp);
  put(x, DCM_SoftwareVersions, id.software_versions.empty() ? std::string("ct4d") : id.software_versions, tmp);
  // Deformable Spatial Registration: content identification, then the registration
  put(x, DCM_ContentDate, date, tmp);
  put(x, DCM_ContentTime, time, tmp);
  put(x, DCM_InstanceNumber, "1", tmp);
  put(x, DCM_ContentLabel, opt.content_label, tmp);
  put(x, DCM_ContentDescription, opt.content_description, tmp);
  put(x, DCM_ContentCreatorName, "", tmp);
  DcmItem* reg = new_item(x, DCM_DeformableRegistrationSequence, tmp);
  put(reg, DCM_SourceFrameOfReferenceUID, opt.source_frame_of_reference_uid, tmp);
  for (const auto& u : opt.source_sop_instance_uids) {
    DcmItem* ri = new_item(reg, DCM_ReferencedImageSequence, tmp);
    put(ri, DCM_ReferencedSOPClassUID, UID_CTImageStorage, tmp);
    put(ri, DCM_ReferencedSOPInstanceUID, u, tmp);
  }
  if (!opt.comment.empty()) put(reg, DCM_FrameOfReferenceTransformationComment, opt.comment, tmp);
  reg->insertEmptyElement(DCM_RegistrationTypeCodeSequence);
  identity_matrix(reg, DCM_PreDeformationMatrixRegistrationSequence, tmp);
  identity_matrix(reg, DCM_PostDeformationMatrixRegistrationSequence, tmp);
  DcmItem* g = new_item(reg, DCM_DeformableRegistrationGridSequence, tmp);
  const Vec3 p = grid.world(0, 0, 0);
  put(g, DCM_ImagePositionPatient, ds(p[0]) + "\\" + ds(p[1]) + "\\" + ds(p[2]), tmp);
  put(g, DCM_ImageOrientationPatient,
      ds(d[0]) + "\\" + ds(d[3]) + "\\" + ds(d[6]) + "\\" + ds(d[1]) + "\\" + ds(d[4]) + "\\" + ds(d[7]), tmp);
  const Uint32 dims[3] = {static_cast<Uint32>(grid.size[0]), static_cast<Uint32>(grid.size[1]),
                          static_cast<Uint32>(grid.size[2])};
  const Float64 res[3] = {grid.spacing_mm[0], grid.spacing_mm[1], grid.spacing_mm[2]};
  if (g->putAndInsertUint32Array(DCM_GridDimensions, dims, 3).bad() ||
      g->putAndInsertFloat64Array(DCM_GridResolution, res, 3).bad())
    throw OutputError(tmp, "cannot store the grid's dimensions and resolution");
  OFCondition c = g->putAndInsertFloat32Array(DCM_VectorGridData, dvf.data(), static_cast<unsigned long>(dvf.size()));
  if (c.bad()) throw OutputError(tmp, std::string("cannot store the vector grid: ") + c.text());
  // Common Instance Reference: every image referenced above, by series.
  auto ref_series = [&](const std::string& series, const std::vector<std::string>& sops) {
    if (series.empty() || sops.empty()) return;
    DcmItem* s = new_item(x, DCM_ReferencedSeriesSequence, tmp);
    put(s, DCM_SeriesInstanceUID, series, tmp);
    for (const auto& u : sops) {
      DcmItem* ri = new_item(s, DCM_ReferencedInstanceSequence, tmp);
      put(ri, DCM_ReferencedSOPClassUID, UID_CTImageStorage, tmp);
      put(ri, DCM_ReferencedSOPInstanceUID, u, tmp);
    }
  };
  // Only where the registration references images: the Common Instance Reference of a
  // registration whose source (the prior) was not exported in the same call (ct4d run
  // exports one phase at a time) would list images nothing in the object refers to.
  if (!opt.source_sop_instance_uids.empty()) {
    ref_series(opt.source_series_instance_uid, opt.source_sop_instance_uids);
    ref_series(opt.registered_series_instance_uid, opt.registered_sop_instance_uids);
  }

  c = ff.saveFile(tmp.c_str(), EXS_LittleEndianExplicit, EET_ExplicitLength);
  if (c.bad()) {
    std::error_code ec;
    fs::remove(tmp, ec);
    throw OutputError(tmp, std::string("cannot write DICOM: ") + c.text());
  }
  try {
    check_saved(ff, tmp);
  } catch (...) {
    std::error_code ec;
    fs::remove(tmp, ec);
    throw;
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) throw OutputError(path, "cannot rename " + tmp + " into place: " + ec.message());
  r.file = path;
  return r;
}

}  // namespace ct4d::exporter
