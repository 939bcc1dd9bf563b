#pragma once
/// @file dicom_test_util.hpp
/// DICOM test files: the image pixel module of an unsigned 16-bit MONOCHROME2 image.

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdatset.h>
#include <dcmtk/dcmdata/dcdeftag.h>

#include <vector>

namespace ct4d::ingest::test {

/// Rows, Columns, 16 bits allocated and stored, unsigned, one sample, MONOCHROME2, and
/// the pixels (rows x cols, row by row).
inline void put_mono16_pixels(DcmDataset* d, int rows, int cols, const std::vector<Uint16>& px) {
  d->putAndInsertUint16(DCM_Rows, static_cast<Uint16>(rows));
  d->putAndInsertUint16(DCM_Columns, static_cast<Uint16>(cols));
  d->putAndInsertUint16(DCM_BitsAllocated, 16);
  d->putAndInsertUint16(DCM_BitsStored, 16);
  d->putAndInsertUint16(DCM_HighBit, 15);
  d->putAndInsertUint16(DCM_PixelRepresentation, 0);
  d->putAndInsertUint16(DCM_SamplesPerPixel, 1);
  d->putAndInsertString(DCM_PhotometricInterpretation, "MONOCHROME2");
  d->putAndInsertUint16Array(DCM_PixelData, px.data(), static_cast<unsigned long>(px.size()));
}

}  // namespace ct4d::ingest::test
