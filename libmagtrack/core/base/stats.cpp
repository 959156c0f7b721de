#include "base/stats.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace magtrack::stats {

double upper_median(std::span<double> values) {
  if (values.empty()) return std::numeric_limits<double>::quiet_NaN();
  const auto mid = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), mid, values.end());
  return *mid;
}

double median(std::span<double> values) {
  const double upper = upper_median(values);
  if (values.size() % 2 == 1 || values.empty()) return upper;
  // nth_element left the lower half below the upper median: the lower middle is its largest.
  const auto mid = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  return 0.5 * (*std::max_element(values.begin(), mid) + upper);
}

double normal_upper_quantile(double p) {
  double lo = -40.0, hi = 40.0;
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    if (0.5 * std::erfc(mid / std::sqrt(2.0)) > p) lo = mid; else hi = mid;
  }
  return 0.5 * (lo + hi);
}

double chi2_upper_quantile(int dof, double z) {
  const double k = static_cast<double>(dof);
  const double a = 2.0 / (9.0 * k);
  const double t = std::max(1.0 - a + z * std::sqrt(a), 0.0);
  return k * t * t * t;
}

std::vector<double> chi2_per_dof_thresholds(std::size_t max_dof, double p) {
  const double z = normal_upper_quantile(p);
  std::vector<double> per_dof(max_dof + 1, std::numeric_limits<double>::infinity());
  for (std::size_t d = 1; d <= max_dof; ++d) {
    const int di = static_cast<int>(d);
    per_dof[d] = chi2_upper_quantile(di, z) / static_cast<double>(di);
  }
  return per_dof;
}

}  // namespace magtrack::stats
