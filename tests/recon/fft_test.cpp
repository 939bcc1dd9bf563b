// The CPU FFT and the ramp filter's frequency response.
#include <gtest/gtest.h>

#include <complex>

#include "ct4d/core/errors.hpp"
#include "fft.hpp"
#include "recon_internal.hpp"
#include "recon_test_util.hpp"

namespace ct4d::recon::test {
namespace {

// Against a direct DFT in double: 1e-5 relative (float butterflies, 64 to 2048 points:
// the padded rows of every detector width the project meets).
TEST(Fft, MatchesDirectDft) {
  for (std::size_t n : {std::size_t(64), std::size_t(512), std::size_t(1024), std::size_t(2048)}) {
    std::vector<float> re(n), im(n);
    fill_random(re, 5);
    fill_random(im, 6);
    std::vector<std::complex<float>> x(n);
    for (std::size_t i = 0; i < n; ++i) x[i] = {re[i], im[i]};
    detail::Fft<float> f(n);
    std::vector<std::complex<float>> y = x;
    f.forward(y.data());
    double err = 0, nrm = 0;
    for (std::size_t k = 0; k < n; ++k) {
      std::complex<double> s = 0;
      for (std::size_t t = 0; t < n; ++t) s += std::complex<double>(x[t]) * std::polar(1.0, -2 * kPi * double(k * t % n) / double(n));
      err += std::norm(std::complex<double>(y[k]) - s);
      nrm += std::norm(s);
    }
    EXPECT_LT(std::sqrt(err / nrm), 1e-5) << n;
    f.inverse(y.data());
    for (std::size_t i = 0; i < n; ++i) EXPECT_NEAR(y[i].real() / double(n), x[i].real(), 1e-5);
  }
  EXPECT_THROW(detail::Fft<float>(48), InvalidArgument);
}

// Ram-Lak response is |f| (cycles/mm) below Nyquist: 1% from an eighth of Nyquist up;
// Hann reaches 0 at the cutoff; nothing passes above the cutoff.
TEST(RampFilter, FrequencyResponse) {
  ProjectionStack p = make_scan(8, 360, 100, 4, 0.8);
  FdkOptions o;
  auto prep = detail::prepare_fdk(p, o);
  const auto n = prep.n_fft;
  ASSERT_EQ(n, 256);
  for (std::int64_t k = n / 16; k <= n / 2; ++k) {
    const double f = double(k) / (double(n) * 0.8);
    EXPECT_NEAR(prep.ramp[k] * double(n), f, 0.01 * f) << k;
  }
  o.window = RampWindow::Hann;
  o.cutoff = 0.5;
  prep = detail::prepare_fdk(p, o);
  EXPECT_NEAR(prep.ramp[n / 4], 0.0, 1e-9);
  for (std::int64_t k = n / 4; k <= n / 2; ++k) EXPECT_EQ(prep.ramp[k], 0.f);
  EXPECT_GT(prep.ramp[n / 8], 0.f);
  EXPECT_EQ(parse_ramp_window(to_string(RampWindow::SheppLogan)), RampWindow::SheppLogan);
  EXPECT_THROW(parse_ramp_window("hamming-ish"), ConfigError);
}

}  // namespace
}  // namespace ct4d::recon::test
