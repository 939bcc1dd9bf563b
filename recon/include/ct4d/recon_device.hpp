#pragma once
/// @file recon_device.hpp
/// The projector pair on device-resident buffers, for iterative solvers (the restore):
/// the ray geometry of one scan and grid is uploaded once into device memory owned by the
/// handle, and every call works on the caller's device buffers on the caller's stream,
/// so an iteration moves no volume and no view across the bus. The same arithmetic as
/// Projector's exact CUDA path (ray-driven trilinear, exact adjoint). Free of CUDA
/// types: device pointers are float*, the stream a cudaStream_t passed as void*.
/// Holds no process-wide state: two handles on two threads, or on two devices, run
/// independently.

#include <cstddef>
#include <memory>

#include "ct4d/core/projections.hpp"
#include "ct4d/core/volume.hpp"

namespace ct4d::recon {

class DeviceProjector {
 public:
  /// Uploads the rays of `scan` for `grid` (size, spacing, origin, orthonormal direction)
  /// to device `device`; `step_fraction` the sampling step of each ray as a fraction of a
  /// voxel along the index axis the ray crosses fastest, (0, 4] (as
  /// ProjectorOptions::step_fraction). `reproducible`: back()
  /// sums in 32-bit fixed point scaled to the geometry's bound max P^T 1, found here by
  /// one back projection of ones (the same views give the same volume, bit for bit; one
  /// more buffer of 4 bytes a voxel, and 12 more while the bound is found; a cell's sum
  /// exact to 2^-29 of max |y| max P^T 1, where float sums keep 2^-24 of each cell's
  /// own); false: float atomics. Throws
  /// DeviceError, DeviceOutOfMemory, InvalidArgument (no CUDA in this build: DeviceError).
  DeviceProjector(const ScanGeometry& scan, const Volume& grid, double step_fraction, int device = 0, bool reproducible = true);
  ~DeviceProjector();
  DeviceProjector(const DeviceProjector&) = delete;
  DeviceProjector& operator=(const DeviceProjector&) = delete;

  /// y = P x. x: nx*ny*nz floats, y: nu*nv*views floats, both on this device.
  void forward(const float* x, float* y, void* stream) const;
  /// y = wm (P x - ym), the weighted residual of views ym (wm, ym: pixels() floats on this
  /// device), in the forward's own pass where it can (the tiled kernel): bit for bit
  /// forward() followed by y = wm (y - ym), except that a pixel of weight 0 is left out
  /// (0, its ray not traced: the restore's views left out cost no time).
  void forward_residual(const float* x, const float* ym, const float* wm, float* y, void* stream) const;
  /// x = P^T y (x overwritten).
  void back(const float* y, float* x, void* stream) const;
  std::size_t voxels() const;
  std::size_t pixels() const;
  int device() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace ct4d::recon
