#include "track/grid_projection.hpp"

#include <algorithm>

namespace magtrack::track_detail {

namespace {

// Also compiled for AVX2 (4 lanes per instruction instead of SSE2's 2), chosen at load time on CPUs that
// have it; not under the sanitizers (their runtime starts after ifunc resolvers run). As in
// dipole_fit_single.cpp.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__) && \
    !defined(MAGTRACK_NO_TARGET_CLONES)
#define MAGTRACK_GRID_LOOP __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define MAGTRACK_GRID_LOOP
#endif

constexpr int kLanes = ProjectionPanels::kLanes;

// The panels' products: per panel the 3 x kLanes accumulators stay in registers over the columns.
MAGTRACK_GRID_LOOP void panel_squared_norms(const double* data, int columns, int panels, const double* b,
                                            double* z2) {
  for (int p = 0; p < panels; ++p) {
    double z[3][kLanes] = {};
    for (int c = 0; c < columns; ++c, data += 3 * kLanes) {
      const double bc = b[c];
      for (int r = 0; r < 3; ++r)
        for (int j = 0; j < kLanes; ++j) z[r][j] += data[r * kLanes + j] * bc;
    }
    for (int j = 0; j < kLanes; ++j) z2[j] = z[0][j] * z[0][j] + z[1][j] * z[1][j] + z[2][j] * z[2][j];
    z2 += kLanes;
  }
}

// P b for one row-major 3 x columns matrix: the three rows in one pass over b.
MAGTRACK_GRID_LOOP void row_products(const double* p, int columns, const double* b, double* z) {
  const double* p1 = p + columns;
  const double* p2 = p1 + columns;
  double z0 = 0.0, z1 = 0.0, z2 = 0.0;
#pragma omp simd reduction(+ : z0, z1, z2)
  for (int c = 0; c < columns; ++c) {
    z0 += p[c] * b[c];
    z1 += p1[c] * b[c];
    z2 += p2[c] * b[c];
  }
  z[0] = z0;
  z[1] = z1;
  z[2] = z2;
}

}  // namespace

void ProjectionPanels::reset(int slots, int columns) {
  columns_ = columns;
  panels_ = (std::max(slots, 0) + kLanes - 1) / kLanes;
  data_.assign(static_cast<std::size_t>(panels_) * static_cast<std::size_t>(columns_) * 3 * kLanes, 0.0);
  rows_.assign(data_.size(), 0.0);
}

void ProjectionPanels::set(int slot, const Eigen::Matrix3Xd& p) {
  const std::size_t row0 = static_cast<std::size_t>(slot) * 3 * static_cast<std::size_t>(columns_);
  for (int c = 0; c < columns_; ++c)
    for (int r = 0; r < 3; ++r) {
      data_[index(slot / kLanes, c, r, slot % kLanes)] = p(r, c);
      rows_[row0 + static_cast<std::size_t>(r * columns_ + c)] = p(r, c);
    }
}

void ProjectionPanels::copy(int slot, const ProjectionPanels& from, int from_slot) {
  const std::size_t n = 3 * static_cast<std::size_t>(columns_);
  set(slot, Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
                from.rows_.data() + static_cast<std::size_t>(from_slot) * n, 3, columns_));
}

void ProjectionPanels::squared_norms(int first_panel, int end_panel, const double* b, double* z2) const {
  if (end_panel <= first_panel) return;
  panel_squared_norms(data_.data() + index(first_panel, 0, 0, 0), columns_, end_panel - first_panel, b, z2);
}

Eigen::Vector3d ProjectionPanels::project(int slot, const double* b) const {
  Eigen::Vector3d z;
  row_products(rows_.data() + static_cast<std::size_t>(slot) * 3 * static_cast<std::size_t>(columns_), columns_, b,
               z.data());
  return z;
}

}  // namespace magtrack::track_detail
