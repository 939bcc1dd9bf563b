#include "ct4d/export.hpp"

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>

#include <algorithm>
#include <atomic>
#include <exception>
#include <thread>
#include <chrono>
#include <mutex>
#include <random>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <system_error>
#include <unistd.h>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/core/parallel.hpp"
#include "dicom_text.hpp"
#include "dicom_util.hpp"

namespace fs = std::filesystem;

namespace ct4d::exporter {

using namespace detail;


NonFinite find_non_finite(const Volume& v) {
  // Slices scanned on every thread; the first in index order (x fastest, then y, then z).
  const std::int64_t nz = v.size[2];
  std::vector<NonFinite> per(static_cast<std::size_t>(std::max<std::int64_t>(nz, 0)));
  parallel_for(nz, [&](std::int64_t k0, std::int64_t k1) {
    for (std::int64_t k = k0; k < k1; ++k) {
      NonFinite& r = per[static_cast<std::size_t>(k)];
      for (std::int64_t j = 0; j < v.size[1]; ++j)
        for (std::int64_t i = 0; i < v.size[0]; ++i)
          if (!std::isfinite(v.at(i, j, k))) {
            if (r.count == 0) r.first = {i, j, k};
            ++r.count;
          }
    }
  });
  NonFinite r;
  for (const NonFinite& q : per) {
    if (r.count == 0 && q.count > 0) r.first = q.first;
    r.count += q.count;
  }
  return r;
}

void check_uid_root(const std::string& root) {
  if (root.empty()) return;
  bool ok = root.size() <= 32 && root.front() != '.' && root.back() != '.' && root.find("..") == std::string::npos;
  for (char c : root) ok = ok && (c == '.' || (c >= '0' && c <= '9'));
  if (ok)  // no component with a leading zero (PS3.5 9.1)
    for (std::size_t p = 0; p < root.size(); p = root.find('.', p) == std::string::npos ? root.size() : root.find('.', p) + 1)
      if (root[p] == '0' && p + 1 < root.size() && root[p + 1] != '.') ok = false;
  if (!ok)
    throw InvalidArgument("UID root '" + root +
                          "' is not a DICOM UID root: digits and dots, no empty component, no leading zero, at most 32 "
                          "characters");
}

std::string new_uid(const std::string& root) {
  check_uid_root(root);
  char b[100];
  static std::mutex m;  // the series of a 4D CT are written by several threads
  std::lock_guard<std::mutex> lock(m);
  if (root.empty()) {
    dcmGenerateUniqueIdentifier(b, SITE_INSTANCE_UID_ROOT);
    return b;
  }
  // ROOT.R.TC: R a random 32-bit number drawn once per process, T the microseconds since
  // the epoch and C a counter (4 digits) that keeps UIDs of one microsecond apart. At most
  // 32 + 1 + 10 + 1 + 20 = 64 characters.
  static const std::uint32_t r = std::random_device{}();
  static std::uint64_t counter = 0;
  const auto us = std::chrono::duration_cast<std::chrono::microseconds>(
                      std::chrono::system_clock::now().time_since_epoch()).count();
  std::snprintf(b, sizeof b, "%s.%u.%lld%04u", root.c_str(), r, static_cast<long long>(us),
                static_cast<unsigned>(counter++ % 10000));
  return b;
}

Volume hu_from_mu(const Volume& mu, double mu_water) {
  if (!(mu_water > 0)) throw InvalidArgument("hu_from_mu: mu_water = " + std::to_string(mu_water) + " must be > 0");
  Volume out = mu;
  for (float& v : out.data) v = static_cast<float>(1000.0 * (v - mu_water) / mu_water);
  return out;
}

CtSeriesWriter::CtSeriesWriter(std::string out_dir, CtSeriesOptions opt) : out_dir_(std::move(out_dir)), opt_(std::move(opt)) {
  if (!valid_uid(opt_.study_instance_uid))
    throw InvalidArgument("CT series: study_instance_uid '" + opt_.study_instance_uid + "' is not a DICOM UID");
  if (!valid_uid(opt_.frame_of_reference_uid))
    throw InvalidArgument("CT series: frame_of_reference_uid '" + opt_.frame_of_reference_uid + "' is not a DICOM UID");
  check_uid_root(opt_.uid_root);
  if (opt_.derivation_description.size() > 1024)
    throw InvalidArgument("CT series: derivation_description has " + std::to_string(opt_.derivation_description.size()) +
                          " characters, more than the 1024 of an ST value");
  if (opt_.windows.empty()) throw InvalidArgument("CT series: no window preset");
  for (const auto& w : opt_.windows)
    if (!(w.width_hu >= 1)) throw InvalidArgument("CT series: window '" + w.name + "' width " + ds(w.width_hu) + " < 1");
  if (opt_.series_instance_uid.empty()) opt_.series_instance_uid = new_uid(opt_.uid_root);
  if (!valid_uid(opt_.series_instance_uid))
    throw InvalidArgument("CT series: series_instance_uid '" + opt_.series_instance_uid + "' is not a DICOM UID");
  if (!(opt_.rescale_slope > 0)) throw InvalidArgument("CT series: rescale_slope must be > 0");
  // Text from the planning CT or the settings, checked against its VR once.
  bool non_ascii = false;
  auto text = [&](std::string& v, Vr vr, const char* field) {
    TextValue t = dicom_text(v, vr, field);
    for (auto& c : t.changes) result_.text_changes.push_back(std::move(c));
    non_ascii = non_ascii || t.non_ascii;
    v = std::move(t.value);
  };
  text(opt_.patient_name, Vr::PN, "Patient's Name");
  text(opt_.patient_id, Vr::LO, "Patient ID");
  text(opt_.patient_birth_date, Vr::DA, "Patient's Birth Date");
  text(opt_.patient_sex, Vr::CS, "Patient's Sex");
  text(opt_.accession_number, Vr::SH, "Accession Number");
  text(opt_.study_description, Vr::LO, "Study Description");
  text(opt_.study_id, Vr::SH, "Study ID");
  text(opt_.series_description, Vr::LO, "Series Description");
  text(opt_.patient_position, Vr::CS, "Patient Position");
  text(opt_.body_part_examined, Vr::CS, "Body Part Examined");
  text(opt_.manufacturer, Vr::LO, "Manufacturer");
  text(opt_.manufacturer_model, Vr::LO, "Manufacturer's Model Name");
  text(opt_.derivation_description, Vr::ST, "Derivation Description");
  result_.character_set = non_ascii ? "ISO_IR 192" : "ISO_IR 100";
  std::error_code ec;
  if (fs::exists(out_dir_) && !(fs::is_directory(out_dir_) && fs::is_empty(out_dir_)))
    throw InvalidArgument("CT series: output folder '" + out_dir_ + "' exists and is not empty");
  const fs::path target(out_dir_);
  staging_ = (target.parent_path() / ("." + target.filename().string() + ".partial-" + std::to_string(::getpid()))).string();
  fs::remove_all(staging_, ec);
  fs::create_directories(staging_, ec);
  if (ec) throw InputError(staging_, "folder", "", "cannot create: " + ec.message());
  next_instance_ = opt_.instance_number_start;
  result_.series_instance_uid = opt_.series_instance_uid;
}

CtSeriesWriter::~CtSeriesWriter() {
  if (!committed_) {
    std::error_code ec;
    fs::remove_all(staging_, ec);
  }
}

void CtSeriesWriter::add(const Volume& hu, const std::vector<double>& times_in) {
  if (committed_) throw InvalidArgument("CT series: add() after commit()");
  hu.validate("CT series volume");
  if (const NonFinite nf = find_non_finite(hu); nf.count > 0)
    throw InvalidArgument("CT series: " + std::to_string(nf.count) + " voxels are NaN or infinite (the first at " +
                          std::to_string(nf.first[0]) + "," + std::to_string(nf.first[1]) + "," +
                          std::to_string(nf.first[2]) + "): nothing is written");
  if (hu.size[0] > 65535 || hu.size[1] > 65535) throw InvalidArgument("CT series: slice larger than 65535 pixels");
  const std::vector<double>& times = times_in.empty() ? opt_.acquisition_time_s : times_in;
  if (!times.empty() && static_cast<std::int64_t>(times.size()) != hu.size[2])
    throw InvalidArgument("CT series: " + std::to_string(times.size()) + " acquisition times for " +
                          std::to_string(hu.size[2]) + " slices");
  const std::int64_t nx = hu.size[0], ny = hu.size[1];
  const Mat3& d = hu.direction;
  // Row direction = index x axis, column direction = index y axis (direction columns).
  const std::string iop = ds(d[0]) + "\\" + ds(d[3]) + "\\" + ds(d[6]) + "\\" + ds(d[1]) + "\\" + ds(d[4]) + "\\" + ds(d[7]);
  const double thickness = opt_.slice_thickness_mm > 0 ? opt_.slice_thickness_mm : hu.spacing_mm[2];
  std::string wc, ww, wx;
  for (const auto& w : opt_.windows) {
    wc += (wc.empty() ? "" : "\\") + ds(w.center_hu);
    ww += (ww.empty() ? "" : "\\") + ds(w.width_hu);
    wx += (wx.empty() ? "" : "\\") + w.name;
  }
  // The slices on every CPU thread (each its own dataset and file), their results kept
  // in slice order.
  const std::int64_t nz = hu.size[2];
  const int first_instance = next_instance_;
  next_instance_ += static_cast<int>(nz);
  std::vector<std::string> paths(static_cast<std::size_t>(nz)), finals(paths.size()), uids(paths.size());
  std::atomic<std::int64_t> clamped_low{0}, clamped_high{0};
  parallel_for(nz, [&](std::int64_t k0, std::int64_t k1) {
    std::vector<Sint16> pix(static_cast<std::size_t>(nx * ny));
    std::int64_t low = 0, high = 0;
    for (std::int64_t k = k0; k < k1; ++k) {
      const int inst = first_instance + static_cast<int>(k);
      char name[64];
      std::snprintf(name, sizeof name, "%s_%05d.dcm", opt_.file_prefix.c_str(), inst);
      const std::string path = (fs::path(staging_) / name).string();
      const std::string final_path = (fs::path(out_dir_) / name).string();
      DcmFileFormat ff;
      DcmDataset* ds_ = ff.getDataset();
      const std::string sop_uid = new_uid(opt_.uid_root);
      put(ds_, DCM_SOPClassUID, UID_CTImageStorage, path);
      put(ds_, DCM_SOPInstanceUID, sop_uid, path);
      put(ds_, DCM_SpecificCharacterSet, result_.character_set, path);
      put(ds_, DCM_ImageType, opt_.image_type, path);
      put(ds_, DCM_StudyDate, opt_.study_date, path);
      put(ds_, DCM_SeriesDate, opt_.study_date, path);
      put(ds_, DCM_ContentDate, opt_.study_date, path);
      put(ds_, DCM_StudyTime, opt_.study_time, path);
      put(ds_, DCM_SeriesTime, opt_.study_time, path);
      put(ds_, DCM_ContentTime, opt_.study_time, path);
      if (!times.empty()) {
        put(ds_, DCM_AcquisitionDate, opt_.study_date, path);
        put(ds_, DCM_AcquisitionTime, tm_string(times[static_cast<std::size_t>(k)]), path);
      }
      put(ds_, DCM_AccessionNumber, opt_.accession_number, path);
      if (!opt_.study_description.empty()) put(ds_, DCM_StudyDescription, opt_.study_description, path);
      put(ds_, DCM_Modality, "CT", path);
      put(ds_, DCM_Manufacturer, opt_.manufacturer, path);
      if (!opt_.manufacturer_model.empty()) put(ds_, DCM_ManufacturerModelName, opt_.manufacturer_model, path);
      if (!opt_.software_versions.empty()) put(ds_, DCM_SoftwareVersions, opt_.software_versions, path);
      if (!opt_.derivation_description.empty()) put(ds_, DCM_DerivationDescription, opt_.derivation_description, path);
      put(ds_, DCM_ReferringPhysicianName, "", path);
      if (!opt_.series_description.empty()) put(ds_, DCM_SeriesDescription, opt_.series_description, path);
      put(ds_, DCM_PatientName, opt_.patient_name, path);
      put(ds_, DCM_PatientID, opt_.patient_id, path);
      put(ds_, DCM_PatientBirthDate, opt_.patient_birth_date, path);
      put(ds_, DCM_PatientSex, opt_.patient_sex, path);
      put(ds_, DCM_BodyPartExamined, opt_.body_part_examined, path);
      put(ds_, DCM_SliceThickness, ds(thickness), path);
      put(ds_, DCM_KVP, ds(opt_.kvp), path);
      put(ds_, DCM_PatientPosition, opt_.patient_position, path);
      put(ds_, DCM_StudyInstanceUID, opt_.study_instance_uid, path);
      put(ds_, DCM_SeriesInstanceUID, opt_.series_instance_uid, path);
      put(ds_, DCM_StudyID, opt_.study_id, path);
      put(ds_, DCM_SeriesNumber, std::to_string(opt_.series_number), path);
      put(ds_, DCM_AcquisitionNumber, std::to_string(opt_.acquisition_number), path);
      put(ds_, DCM_InstanceNumber, std::to_string(inst), path);
      const Vec3 p = hu.world(0, 0, static_cast<double>(k));
      put(ds_, DCM_ImagePositionPatient, ds(p[0]) + "\\" + ds(p[1]) + "\\" + ds(p[2]), path);
      put(ds_, DCM_ImageOrientationPatient, iop, path);
      put(ds_, DCM_FrameOfReferenceUID, opt_.frame_of_reference_uid, path);
      put(ds_, DCM_PositionReferenceIndicator, "", path);
      // Slice location: position along the slice normal (row x column).
      const Vec3 n{d[3] * d[7] - d[6] * d[4], d[6] * d[1] - d[0] * d[7], d[0] * d[4] - d[3] * d[1]};
      put(ds_, DCM_SliceLocation, ds(p[0] * n[0] + p[1] * n[1] + p[2] * n[2]), path);
      put(ds_, DCM_SamplesPerPixel, "1", path);
      put(ds_, DCM_PhotometricInterpretation, "MONOCHROME2", path);
      ds_->putAndInsertUint16(DCM_Rows, static_cast<Uint16>(ny));
      ds_->putAndInsertUint16(DCM_Columns, static_cast<Uint16>(nx));
      put(ds_, DCM_PixelSpacing, ds(hu.spacing_mm[1]) + "\\" + ds(hu.spacing_mm[0]), path);  // row spacing \ column spacing
      ds_->putAndInsertUint16(DCM_BitsAllocated, 16);
      ds_->putAndInsertUint16(DCM_BitsStored, 16);
      ds_->putAndInsertUint16(DCM_HighBit, 15);
      ds_->putAndInsertUint16(DCM_PixelRepresentation, 1);
      put(ds_, DCM_RescaleIntercept, ds(opt_.rescale_intercept), path);
      put(ds_, DCM_RescaleSlope, ds(opt_.rescale_slope), path);
      put(ds_, DCM_RescaleType, "HU", path);
      put(ds_, DCM_WindowCenter, wc, path);
      put(ds_, DCM_WindowWidth, ww, path);
      put(ds_, DCM_WindowCenterWidthExplanation, wx, path);
      for (std::int64_t j = 0; j < ny; ++j)
        for (std::int64_t i = 0; i < nx; ++i) {
          const double v = hu.at(i, j, k);
          double s = std::isfinite(v) ? std::round((v - opt_.rescale_intercept) / opt_.rescale_slope) : 0.0;
          if (s < -32768) {
            ++low;
            s = -32768;
          } else if (s > 32767) {
            ++high;
            s = 32767;
          }
          pix[static_cast<std::size_t>(i + nx * j)] = static_cast<Sint16>(s);
        }
      // Pixel Data is OW: the signed values go in as their 16-bit patterns.
      OFCondition c = ds_->putAndInsertUint16Array(DCM_PixelData, reinterpret_cast<const Uint16*>(pix.data()),
                                                   static_cast<unsigned long>(pix.size()));
      if (c.bad()) throw InputError(path, "PixelData", "", c.text());
      c = ff.saveFile(path.c_str(), EXS_LittleEndianExplicit);
      if (c.bad()) throw OutputError(path, std::string("cannot write DICOM: ") + c.text());
      // The size now; the fsync at commit(), when the kernel has written most of it back.
      check_file_size(path, ff.calcElementLength(EXS_LittleEndianExplicit, EET_ExplicitLength));
      paths[static_cast<std::size_t>(k)] = path;
      finals[static_cast<std::size_t>(k)] = final_path;
      uids[static_cast<std::size_t>(k)] = sop_uid;
    }
    clamped_low += low;
    clamped_high += high;
  });
  for (std::size_t k = 0; k < paths.size(); ++k) {
    unsynced_.push_back(paths[k]);
    result_.files.push_back(finals[k]);
    result_.sop_instance_uids.push_back(uids[k]);
  }
  result_.clamped_low += clamped_low;
  result_.clamped_high += clamped_high;
  result_.clamped_voxels += clamped_low + clamped_high;
}

CtSeriesResult CtSeriesWriter::commit() {
  if (committed_) return result_;
  std::error_code ec;
  parallel_for(static_cast<std::int64_t>(unsynced_.size()), [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t i = b; i < e; ++i) sync_path(unsynced_[static_cast<std::size_t>(i)]);
  });
  unsynced_.clear();
  sync_path(staging_);
  if (fs::exists(out_dir_)) fs::remove(out_dir_, ec);  // an empty folder (checked in the constructor)
  fs::create_directories(fs::path(out_dir_).parent_path(), ec);
  fs::rename(staging_, out_dir_, ec);
  if (ec) throw InputError(out_dir_, "folder", staging_, "cannot rename the finished series into place: " + ec.message());
  committed_ = true;
  sync_path(fs::path(out_dir_).has_parent_path() ? fs::path(out_dir_).parent_path().string() : std::string("."));
  result_.dir = out_dir_;
  return result_;
}

CtSeriesResult write_ct_series(const Volume& hu, const std::string& out_dir, const CtSeriesOptions& opt) {
  CtSeriesWriter w(out_dir, opt);
  w.add(hu);
  return w.commit();
}

std::vector<CtSeriesResult> write_phase_series(const std::vector<PhaseSeries>& phases, const std::string& out_root,
                                               const CtSeriesOptions& base) {
  if (phases.empty()) throw InvalidArgument("write_phase_series: no phases");
  std::vector<bool> seen(100, false);
  for (const auto& p : phases) {
    if (!p.hu) throw InvalidArgument("write_phase_series: a phase without a volume");
    if (p.bin < 0 || p.bin > 99) throw InvalidArgument("write_phase_series: bin " + std::to_string(p.bin) + " is not 0..99");
    if (seen[static_cast<std::size_t>(p.bin)])
      throw InvalidArgument("write_phase_series: two volumes of bin " + std::to_string(p.bin));
    seen[static_cast<std::size_t>(p.bin)] = true;
  }
  // One phase a worker, as many workers as cores (the encoding and the fsyncs overlap).
  std::vector<CtSeriesResult> out(phases.size());
  std::vector<std::exception_ptr> errors(phases.size());
  std::atomic<std::size_t> next{0};
  auto work = [&] {
    for (std::size_t k; (k = next++) < phases.size();) {
      const PhaseSeries& p = phases[k];
      try {
        CtSeriesOptions o = base;
        o.series_instance_uid.clear();
        o.series_number = base.series_number + p.bin;
        o.series_description = p.description;
        if (!p.derivation_description.empty()) o.derivation_description = p.derivation_description;
        char name[32];
        std::snprintf(name, sizeof name, "phase_%02d", p.bin);
        out[k] = write_ct_series(*p.hu, (fs::path(out_root) / name).string(), o);
      } catch (...) {
        errors[k] = std::current_exception();
        next = phases.size();  // no new phase once one failed
      }
    }
  };
  const std::size_t n = std::min<std::size_t>(phases.size(), std::max(1u, std::thread::hardware_concurrency()));
  std::vector<std::thread> pool;
  for (std::size_t t = 1; t < n; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
  return out;
}

}  // namespace ct4d::exporter
