#include "fft.hpp"

#include <cmath>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/geometry.hpp"

namespace ct4d::recon::detail {

template <typename T>
Fft<T>::Fft(std::size_t n) : n_(n) {
  if (!is_pow2(n)) throw InvalidArgument("Fft: length " + std::to_string(n) + " is not a power of two");
  rev_.resize(n);
  int bits = 0;
  while ((std::size_t{1} << bits) < n) ++bits;
  for (std::size_t i = 0; i < n; ++i) {
    std::size_t r = 0;
    for (int b = 0; b < bits; ++b)
      if (i & (std::size_t{1} << b)) r |= std::size_t{1} << (bits - 1 - b);
    rev_[i] = r;
  }
  tw_.resize(n / 2 + 1);
  const double pi = kPi;
  for (std::size_t k = 0; k < tw_.size(); ++k) {
    const double a = -2.0 * pi * static_cast<double>(k) / static_cast<double>(n);
    tw_[k] = std::complex<T>(static_cast<T>(std::cos(a)), static_cast<T>(std::sin(a)));
  }
}

template <typename T>
void Fft<T>::run(std::complex<T>* x, bool inverse) const {
  const std::size_t n = n_;
  for (std::size_t i = 0; i < n; ++i)
    if (i < rev_[i]) std::swap(x[i], x[rev_[i]]);
  for (std::size_t len = 2; len <= n; len <<= 1) {
    const std::size_t half = len / 2, stride = n / len;
    for (std::size_t s = 0; s < n; s += len) {
      for (std::size_t k = 0; k < half; ++k) {
        // Written out: std::complex's operator* carries NaN/Inf recovery that is slow.
        const T wr = tw_[k * stride].real(), wi = inverse ? -tw_[k * stride].imag() : tw_[k * stride].imag();
        const T ar = x[s + k].real(), ai = x[s + k].imag();
        const T cr = x[s + k + half].real(), ci = x[s + k + half].imag();
        const T br = cr * wr - ci * wi, bi = cr * wi + ci * wr;
        x[s + k] = std::complex<T>(ar + br, ai + bi);
        x[s + k + half] = std::complex<T>(ar - br, ai - bi);
      }
    }
  }
}

template class Fft<float>;
template class Fft<double>;

}  // namespace ct4d::recon::detail
