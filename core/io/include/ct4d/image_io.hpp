#pragma once
/// @file image_io.hpp
/// Volumes and projection stacks to and from MetaImage (.mha/.mhd) and NRRD (.nrrd,
/// .nhdr) through ITK, at the pipeline's boundary. Writes go to a temporary name in the
/// same folder and are renamed into place, so no reader sees half a file.

#include <map>
#include <string>
#include <vector>

#include "ct4d/core/projections.hpp"
#include "ct4d/core/volume.hpp"

namespace ct4d {

/// Text fields kept in an image's own header (MetaImage or NRRD key = value lines):
/// what a volume is, recorded with it (see pipeline/volume_label.hpp). Keys are
/// letters, digits and '_'; values one line of printable text.
using ImageTags = std::map<std::string, std::string>;

/// Writes a float32 volume; the format follows the extension (.mha, .mhd, .nrrd, .nhdr).
void write_volume(const std::string& path, const Volume& v);
/// The same, with `tags` in the header. Throws InvalidArgument on a key or value the
/// header cannot hold.
void write_volume(const std::string& path, const Volume& v, const ImageTags& tags);
/// The text fields of an image's header that the reader reports besides the grid
/// (those written by write_volume with tags among them). Reads the header only.
ImageTags read_image_tags(const std::string& path);
/// Reads a scalar 3D image (any pixel type ITK reads) as float32 in patient LPS mm.
/// Throws InputError naming the file when it is missing, not 3D or not scalar.
Volume read_volume(const std::string& path);

/// Writes the projection data as a 3D image nu x nv x P (spacing su, sv, 1; origin
/// origin_u, origin_v, 0). The geometry goes separately (write_rtk_geometry).
void write_projections(const std::string& path, const ProjectionStack& s);
/// Reads projection data written by write_projections; fills data and the detector
/// grid, and leaves `views` with P default records for the caller to replace from the
/// geometry file.
ProjectionStack read_projections(const std::string& path);

/// Writes a 3-component float32 vector field (dx, dy, dz per voxel, mm) on v's grid.
void write_vector_field(const std::string& path, const Volume& grid, const std::vector<float>& xyz);
/// Reads a 3-component vector field written by write_vector_field: its grid (with no
/// voxel data) into `grid` and the (dx, dy, dz) per voxel, interleaved. Throws InputError
/// naming the file when it is not a 3D, 3-component image.
std::vector<float> read_vector_field(const std::string& path, Volume& grid);

}  // namespace ct4d
