// The cold-start grid's precomputed linear stage (cold_start.cpp): per grid point g a 3 x n matrix P_g
// (n = 3 K readings) with chi2_g = c(b) - |P_g b|^2. Stored in panels of kLanes points, structure of
// arrays, so that |P_g b|^2 for a panel is a few vector multiply-adds per reading instead of one
// short dot product per row (the row-major matrix-vector product was a third of a cold start); and,
// for single points, each P_g also row-major. Not installed.
#pragma once

#include <Eigen/Core>

#include <cstddef>
#include <vector>

namespace magtrack::track_detail {

class ProjectionPanels {
 public:
  static constexpr int kLanes = 8;  // points per panel: 2 AVX2 registers per row, 4 SSE2 ones

  // Empty storage for `slots` points (rounded up to whole panels) of `columns` readings; every entry 0.
  void reset(int slots, int columns);
  // P (3 x columns) of the point in `slot`.
  void set(int slot, const Eigen::Matrix3Xd& p);
  // Copies the matrix of `from_slot` in `from` into `slot` (same number of columns).
  void copy(int slot, const ProjectionPanels& from, int from_slot);

  // |P_g b|^2 of the points in slots [first_panel, end_panel) * kLanes into z2[0 ..), one per slot
  // (0 for slots without a matrix). b: `columns()` readings.
  void squared_norms(int first_panel, int end_panel, const double* b, double* z2) const;
  // P_g b of the point in `slot`.
  Eigen::Vector3d project(int slot, const double* b) const;

  int columns() const { return columns_; }
  int panels() const { return panels_; }
  bool empty() const { return panels_ == 0; }

 private:
  // Entry (row r, column c) of lane j of panel p.
  std::size_t index(int p, int c, int r, int j) const {
    return ((static_cast<std::size_t>(p) * static_cast<std::size_t>(columns_) + static_cast<std::size_t>(c)) * 3 +
            static_cast<std::size_t>(r)) * kLanes + static_cast<std::size_t>(j);
  }

  int columns_ = 0;
  int panels_ = 0;
  std::vector<double> data_;
  std::vector<double> rows_;  // per slot, P_g row-major
};

}  // namespace magtrack::track_detail
