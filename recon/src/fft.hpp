#pragma once
/// @file fft.hpp
/// A radix-2 complex FFT for the CPU ramp filter. Written here rather than taken from a
/// library: the compute core may depend on no I/O or vision library (OpenCV is absent
/// from the core-only build) and FFTW is GPL. Rows are zero padded to a power of two,
/// so radix 2 is all the filter needs.

#include <complex>
#include <cstddef>
#include <vector>

namespace ct4d::recon::detail {

/// In-place FFT of length n (a power of two), precomputed twiddles and bit reversal.
template <typename T>
class Fft {
 public:
  explicit Fft(std::size_t n);
  std::size_t size() const { return n_; }
  /// X[k] = sum_n x[n] exp(-2 pi i k n / N).
  void forward(std::complex<T>* x) const { run(x, false); }
  /// x[n] = sum_k X[k] exp(+2 pi i k n / N) (no 1/N).
  void inverse(std::complex<T>* x) const { run(x, true); }

 private:
  void run(std::complex<T>* x, bool inverse) const;
  std::size_t n_;
  std::vector<std::size_t> rev_;
  std::vector<std::complex<T>> tw_;  ///< exp(-2 pi i k / N), k < N/2
};

/// True when n is a power of two (n >= 1).
inline bool is_pow2(std::size_t n) { return n && !(n & (n - 1)); }
inline std::size_t next_pow2(std::size_t n) {
  std::size_t p = 1;
  while (p < n) p <<= 1;
  return p;
}

}  // namespace ct4d::recon::detail
