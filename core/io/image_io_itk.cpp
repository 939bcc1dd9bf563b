// The only translation unit of ct4d that includes ITK's image I/O headers.
#include <itkImage.h>
#include <itkImageFileReader.h>
#include <itkImageFileWriter.h>
#include <itkImageIOFactory.h>
#include <itkMetaDataObject.h>
#include <itkMetaImageIOFactory.h>
#include <itkNrrdImageIOFactory.h>
#include <itkVector.h>

#include <cctype>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/image_io.hpp"

namespace ct4d {

namespace {

using Image3 = itk::Image<float, 3>;
namespace fs = std::filesystem;

void register_factories() {
  static std::once_flag once;
  std::call_once(once, [] {
    itk::MetaImageIOFactory::RegisterOneFactory();
    itk::NrrdImageIOFactory::RegisterOneFactory();
  });
}

std::string lower_ext(const std::string& path) {
  std::string e = fs::path(path).extension().string();
  for (auto& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

/// Writes are single-file only (.mha, .nrrd), so one rename publishes the whole image.
void check_ext(const std::string& path) {
  const std::string e = lower_ext(path);
  if (e != ".mha" && e != ".nrrd")
    throw InvalidArgument("image_io: cannot write extension '" + e + "' for " + path + " (use .mha or .nrrd)");
}

/// Temporary sibling with the same extension (ITK picks the format by extension).
std::string temp_name(const std::string& path) { return temp_sibling(path, "part") + lower_ext(path); }

/// The size a complete, uncompressed .mha or .nrrd file of `data_bytes` must have: its
/// header (up to "ElementDataFile = LOCAL" or NRRD's blank line) plus the data. ITK does
/// not report every failed write (a full disk leaves a short file), so the size is checked.
std::uint64_t complete_size(const std::string& file, const std::string& ext, std::uint64_t data_bytes) {
  std::ifstream f(file, std::ios::binary);
  std::string head(1 << 16, '\0');
  f.read(&head[0], static_cast<std::streamsize>(head.size()));
  head.resize(static_cast<std::size_t>(f.gcount()));
  std::size_t end = std::string::npos;
  if (ext == ".mha") {
    const std::size_t k = head.find("ElementDataFile = LOCAL");
    if (k != std::string::npos) end = head.find('\n', k);
    if (end != std::string::npos) ++end;
  } else {
    end = head.find("\n\n");
    if (end != std::string::npos) end += 2;
  }
  if (end == std::string::npos) throw OutputError(file, "the written header is incomplete (disk full or I/O error)");
  return end + data_bytes;
}

template <typename ImageT>
void write_image(typename ImageT::Pointer img, const std::string& path) {
  register_factories();
  check_ext(path);
  const std::string target = temp_name(path);
  auto w = itk::ImageFileWriter<ImageT>::New();
  w->SetFileName(target);
  w->SetInput(img);
  w->SetUseCompression(false);
  try {
    w->Update();
    const auto n = static_cast<std::uint64_t>(img->GetLargestPossibleRegion().GetNumberOfPixels());
    check_file_size(target, complete_size(target, lower_ext(path), n * sizeof(typename ImageT::PixelType)));
    publish_file(target, path);
  } catch (const itk::ExceptionObject& ex) {
    std::error_code ec;
    fs::remove(target, ec);
    throw OutputError(path, ex.GetDescription());
  } catch (...) {
    std::error_code ec;
    fs::remove(target, ec);
    throw;
  }
}

/// An allocated image of type ImageT on the given grid (patient mm, LPS).
template <typename ImageT>
typename ImageT::Pointer make_grid_image(const std::array<std::int64_t, 3>& size, const Vec3& spacing, const Vec3& origin,
                                         const Mat3& dir) {
  auto img = ImageT::New();
  typename ImageT::RegionType region;
  typename ImageT::SizeType sz;
  for (int a = 0; a < 3; ++a) sz[a] = static_cast<itk::SizeValueType>(size[a]);
  region.SetSize(sz);
  img->SetRegions(region);
  typename ImageT::SpacingType sp;
  typename ImageT::PointType org;
  typename ImageT::DirectionType d;
  for (int a = 0; a < 3; ++a) {
    sp[a] = spacing[a];
    org[a] = origin[a];
    for (int b = 0; b < 3; ++b) d[a][b] = dir[3 * a + b];
  }
  img->SetSpacing(sp);
  img->SetOrigin(org);
  img->SetDirection(d);
  img->Allocate();
  return img;
}

/// An ITK image over the caller's floats (not a copy: a volume is written without a
/// second copy of it in memory). ITK only reads the buffer while writing.
Image3::Pointer make_image(const std::array<std::int64_t, 3>& size, const Vec3& spacing, const Vec3& origin,
                           const Mat3& dir, const float* data) {
  auto img = Image3::New();
  Image3::RegionType region;
  Image3::SizeType sz;
  for (int a = 0; a < 3; ++a) sz[a] = static_cast<itk::SizeValueType>(size[a]);
  region.SetSize(sz);
  img->SetRegions(region);
  Image3::SpacingType sp;
  Image3::PointType org;
  Image3::DirectionType d;
  for (int a = 0; a < 3; ++a) {
    sp[a] = spacing[a];
    org[a] = origin[a];
    for (int b = 0; b < 3; ++b) d[a][b] = dir[3 * a + b];
  }
  img->SetSpacing(sp);
  img->SetOrigin(org);
  img->SetDirection(d);
  const std::size_t n = static_cast<std::size_t>(size[0] * size[1] * size[2]);
  img->GetPixelContainer()->SetImportPointer(const_cast<float*>(data), n, false);
  return img;
}

Image3::Pointer read_image(const std::string& path) {
  register_factories();
  if (!fs::exists(path)) throw InputError(path, "file", path, "does not exist");
  auto io = itk::ImageIOFactory::CreateImageIO(path.c_str(), itk::IOFileModeEnum::ReadMode);
  if (!io) throw InputError(path, "format", lower_ext(path), "no reader for this file");
  try {
    io->SetFileName(path);
    io->ReadImageInformation();
  } catch (const itk::ExceptionObject& ex) {
    throw InputError(path, "header", "", ex.GetDescription());
  }
  if (io->GetNumberOfDimensions() != 3 && io->GetNumberOfDimensions() != 2)
    throw InputError(path, "NDims", std::to_string(io->GetNumberOfDimensions()), "expected a 3D image");
  if (io->GetNumberOfComponents() != 1)
    throw InputError(path, "ElementNumberOfChannels", std::to_string(io->GetNumberOfComponents()),
                     "expected a scalar image");
  // A header that claims more data than the file holds fails before any allocation.
  const auto claimed = static_cast<std::uint64_t>(io->GetImageSizeInBytes());
  std::uint64_t elements = 1;
  for (unsigned a = 0; a < io->GetNumberOfDimensions(); ++a) elements *= io->GetDimensions(a);
  constexpr std::uint64_t kMaxVoxels = 1ull << 33;  // 8 Gi voxels, 32 GiB as float
  if (elements > kMaxVoxels)
    throw InputError(path, "DimSize", std::to_string(elements) + " voxels", "larger than 2^33 voxels");
  {
    std::error_code ec;
    const std::string data_file = [&] {
      // MetaImage and NRRD with detached data name another file; check that one.
      const std::string e = lower_ext(path);
      if (e == ".mhd" || e == ".nhdr") {
        for (const char* x : {".raw", ".zraw", ".img"}) {
          fs::path p = fs::path(path).replace_extension(x);
          if (fs::exists(p)) return p.string();
        }
      }
      return path;
    }();
    const auto file_bytes = static_cast<std::uint64_t>(fs::file_size(data_file, ec));
    const bool compressed = io->GetUseCompression();
    if (!ec && !compressed && claimed > file_bytes)
      throw InputError(path, "DimSize", std::to_string(elements) + " voxels (" + std::to_string(claimed) + " bytes)",
                       "header claims more data than the file's " + std::to_string(file_bytes) + " bytes");
  }
  auto r = itk::ImageFileReader<Image3>::New();
  r->SetFileName(path);
  try {
    r->Update();
  } catch (const itk::ExceptionObject& ex) {
    throw InputError(path, "data", "", ex.GetDescription());
  } catch (const std::bad_alloc&) {
    throw InputError(path, "DimSize", std::to_string(elements) + " voxels", "cannot allocate");
  }
  return r->GetOutput();
}

}  // namespace

void write_volume(const std::string& path, const Volume& v) {
  v.validate(path.c_str());
  write_image<Image3>(make_image(v.size, v.spacing_mm, v.origin_mm, v.direction, v.data.data()), path);
}

void write_volume(const std::string& path, const Volume& v, const ImageTags& tags) {
  v.validate(path.c_str());
  auto img = make_image(v.size, v.spacing_mm, v.origin_mm, v.direction, v.data.data());
  auto& dict = img->GetMetaDataDictionary();
  for (const auto& [key, value] : tags) {
    bool ok_key = !key.empty() && !std::isdigit(static_cast<unsigned char>(key[0]));
    for (char c : key) ok_key = ok_key && (std::isalnum(static_cast<unsigned char>(c)) || c == '_');
    if (!ok_key) throw InvalidArgument("image_io: tag key '" + key + "' for " + path + " is not letters, digits and '_'");
    for (char c : value)
      if (!std::isprint(static_cast<unsigned char>(c)))
        throw InvalidArgument("image_io: tag " + key + " for " + path + " holds a character that is not printable");
    if (value.empty()) throw InvalidArgument("image_io: tag " + key + " for " + path + " is empty");
    itk::EncapsulateMetaData<std::string>(dict, key, value);
  }
  write_image<Image3>(img, path);
}

ImageTags read_image_tags(const std::string& path) {
  register_factories();
  if (!fs::exists(path)) throw InputError(path, "file", path, "does not exist");
  auto io = itk::ImageIOFactory::CreateImageIO(path.c_str(), itk::IOFileModeEnum::ReadMode);
  if (!io) throw InputError(path, "format", lower_ext(path), "no reader for this file");
  try {
    io->SetFileName(path);
    io->ReadImageInformation();
  } catch (const itk::ExceptionObject& ex) {
    throw InputError(path, "header", "", ex.GetDescription());
  }
  ImageTags out;
  const auto& dict = io->GetMetaDataDictionary();
  for (const auto& key : dict.GetKeys()) {
    std::string value;
    if (itk::ExposeMetaData<std::string>(dict, key, value)) out[key] = value;
  }
  return out;
}

Volume read_volume(const std::string& path) {
  auto img = read_image(path);
  Volume v;
  const auto sz = img->GetLargestPossibleRegion().GetSize();
  for (int a = 0; a < 3; ++a) {
    v.size[a] = static_cast<std::int64_t>(sz[a]);
    v.spacing_mm[a] = img->GetSpacing()[a];
    v.origin_mm[a] = img->GetOrigin()[a];
    for (int b = 0; b < 3; ++b) v.direction[3 * a + b] = img->GetDirection()[a][b];
  }
  v.data.assign(img->GetBufferPointer(), img->GetBufferPointer() + v.voxel_count());
  return v;
}

void write_projections(const std::string& path, const ProjectionStack& s) {
  s.validate(path.c_str());
  const auto& d = s.geometry.detector;
  write_image<Image3>(make_image({d.nu, d.nv, s.count()}, {d.spacing_u_mm, d.spacing_v_mm, 1.0},
                                 {d.origin_u_mm, d.origin_v_mm, 0.0}, kIdentity3, s.data.data()),
                      path);
}

ProjectionStack read_projections(const std::string& path) {
  const Volume v = read_volume(path);
  ProjectionStack s;
  auto& d = s.geometry.detector;
  d.nu = v.size[0];
  d.nv = v.size[1];
  d.spacing_u_mm = v.spacing_mm[0];
  d.spacing_v_mm = v.spacing_mm[1];
  d.origin_u_mm = v.origin_mm[0];
  d.origin_v_mm = v.origin_mm[1];
  s.geometry.views.resize(static_cast<std::size_t>(v.size[2]));
  s.data = v.data;
  return s;
}

void write_vector_field(const std::string& path, const Volume& grid, const std::vector<float>& xyz) {
  using VImage = itk::Image<itk::Vector<float, 3>, 3>;
  if (xyz.size() != 3 * grid.voxel_count())
    throw InvalidArgument("write_vector_field: " + std::to_string(xyz.size()) + " values for " +
                          std::to_string(grid.voxel_count()) + " voxels");
  auto img = make_grid_image<VImage>(grid.size, grid.spacing_mm, grid.origin_mm, grid.direction);
  auto* buf = img->GetBufferPointer();
  for (std::size_t i = 0; i < grid.voxel_count(); ++i)
    for (int c = 0; c < 3; ++c) buf[i][c] = xyz[3 * i + c];
  write_image<VImage>(img, path);
}

std::vector<float> read_vector_field(const std::string& path, Volume& grid) {
  using VImage = itk::Image<itk::Vector<float, 3>, 3>;
  register_factories();
  if (!fs::exists(path)) throw InputError(path, "file", path, "does not exist");
  auto io = itk::ImageIOFactory::CreateImageIO(path.c_str(), itk::IOFileModeEnum::ReadMode);
  if (!io) throw InputError(path, "format", lower_ext(path), "no reader for this file");
  try {
    io->SetFileName(path);
    io->ReadImageInformation();
  } catch (const itk::ExceptionObject& ex) {
    throw InputError(path, "header", "", ex.GetDescription());
  }
  if (io->GetNumberOfDimensions() != 3)
    throw InputError(path, "NDims", std::to_string(io->GetNumberOfDimensions()), "expected a 3D vector field");
  if (io->GetNumberOfComponents() != 3)
    throw InputError(path, "ElementNumberOfChannels", std::to_string(io->GetNumberOfComponents()),
                     "expected 3 components (dx, dy, dz)");
  std::uint64_t elements = 1;
  for (unsigned a = 0; a < 3; ++a) elements *= io->GetDimensions(a);
  if (elements > (1ull << 31)) throw InputError(path, "DimSize", std::to_string(elements) + " voxels", "larger than 2^31 voxels");
  std::error_code ec;
  const auto file_bytes = static_cast<std::uint64_t>(fs::file_size(path, ec));
  if (!ec && !io->GetUseCompression() && lower_ext(path) != ".mhd" && lower_ext(path) != ".nhdr" &&
      static_cast<std::uint64_t>(io->GetImageSizeInBytes()) > file_bytes)
    throw InputError(path, "DimSize", std::to_string(elements) + " voxels",
                     "header claims more data than the file's " + std::to_string(file_bytes) + " bytes");
  auto r = itk::ImageFileReader<VImage>::New();
  r->SetFileName(path);
  try {
    r->Update();
  } catch (const itk::ExceptionObject& ex) {
    throw InputError(path, "data", "", ex.GetDescription());
  }
  const auto img = r->GetOutput();
  grid = Volume();
  for (int a = 0; a < 3; ++a) {
    grid.size[a] = static_cast<std::int64_t>(img->GetLargestPossibleRegion().GetSize()[a]);
    grid.spacing_mm[a] = img->GetSpacing()[a];
    grid.origin_mm[a] = img->GetOrigin()[a];
    for (int b = 0; b < 3; ++b) grid.direction[3 * a + b] = img->GetDirection()[a][b];
  }
  std::vector<float> xyz(3 * static_cast<std::size_t>(elements));
  const auto* buf = img->GetBufferPointer();
  for (std::size_t i = 0; i < elements; ++i)
    for (int c = 0; c < 3; ++c) xyz[3 * i + c] = buf[i][c];
  return xyz;
}

}  // namespace ct4d
