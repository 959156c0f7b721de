// The few statistics the library needs in more than one place: the median, and the upper quantiles of
// the standard normal and chi-square distributions that turn a tail probability into a threshold.
// Internal (not installed). The quantiles run at construction, never per frame.
#pragma once

#include <cstddef>
#include <span>
#include <vector>

namespace magtrack::stats {

// The median of `values`: the middle one, or the mean of the two middle ones for an even count; NaN
// when empty. Reorders `values` (no allocation).
double median(std::span<double> values);
// The upper median: the element at n / 2 when sorted, always one of the values (so the median of counts
// is a count); NaN when empty. Reorders `values`.
double upper_median(std::span<double> values);

// z with P(Z > z) = p for a standard normal Z (bisection on erfc, to double precision); p in (0, 1).
double normal_upper_quantile(double p);

// x with P(X > x) = p for X chi-square with `dof` degrees of freedom, by the Wilson-Hilferty cube
// (within about 1 % of the exact quantile for dof >= 3); the normal quantile z of p precomputed.
double chi2_upper_quantile(int dof, double z);

// Per dof d = 0 .. max_dof, the chi-square test's threshold on chi2 / d at tail probability p
// (chi2_upper_quantile(d) / d; infinite at d = 0).
std::vector<double> chi2_per_dof_thresholds(std::size_t max_dof, double p);

}  // namespace magtrack::stats
