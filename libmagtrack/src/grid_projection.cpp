#include "grid_projection.hpp"

#include <algorithm>

namespace magtrack::tracker_detail {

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

}  // namespace

void ProjectionPanels::reset(int slots, int columns) {
  columns_ = columns;
  panels_ = (std::max(slots, 0) + kLanes - 1) / kLanes;
  data_.assign(static_cast<std::size_t>(panels_) * static_cast<std::size_t>(columns_) * 3 * kLanes, 0.0);
}

void ProjectionPanels::set(int slot, const Eigen::Matrix3Xd& p) {
  for (int c = 0; c < columns_; ++c)
    for (int r = 0; r < 3; ++r) data_[index(slot / kLanes, c, r, slot % kLanes)] = p(r, c);
}

void ProjectionPanels::copy(int slot, const ProjectionPanels& from, int from_slot) {
  for (int c = 0; c < columns_; ++c)
    for (int r = 0; r < 3; ++r)
      data_[index(slot / kLanes, c, r, slot % kLanes)] =
          from.data_[from.index(from_slot / kLanes, c, r, from_slot % kLanes)];
}

void ProjectionPanels::squared_norms(int first_panel, int end_panel, const double* b, double* z2) const {
  if (end_panel <= first_panel) return;
  panel_squared_norms(data_.data() + index(first_panel, 0, 0, 0), columns_, end_panel - first_panel, b, z2);
}

}  // namespace magtrack::tracker_detail
