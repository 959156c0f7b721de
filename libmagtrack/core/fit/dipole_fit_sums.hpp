// The per-sensor sums of one point dipole that the variable-projection solvers need (the one-dipole
// solver, dipole_fit_single.cpp, and the N-dipole one, dipole_fit_varpro.cpp), in closed form, over the
// frame's active sensors held in contiguous per-coordinate arrays. Each loop is a scalar reduction the
// compiler vectorises (`omp simd`); the callers compile them into their own AVX2 + FMA clones
// (always_inline: the clone's target applies to the inlined loop). A caller that needs more per-sensor
// values than the sums (varpro's pair products) gets each sensor's terms through a callback, so that the
// closed forms exist once. Not installed.
#pragma once

// First: it configures Eigen (see there).
#include "dipole_fit_internal.hpp"

#include <cmath>
#include <vector>

// The solvers' per-sensor loops are also compiled for AVX2 + FMA (4 sensors per instruction instead of
// SSE2's 2), chosen at load time on CPUs that have it. Not under the sanitizers (their runtime starts after
// ifunc resolvers run).
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__) && \
    !defined(MAGTRACK_NO_TARGET_CLONES)
#define MAGTRACK_SENSOR_LOOP __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define MAGTRACK_SENSOR_LOOP
#endif

namespace magtrack::fit_detail {

// A dipole's geometry at every active sensor: d = sensor - magnet (mm), 1/r^2, cr3 = c/r^3, c5 = 3c/r^5.
struct DipoleGeometryArrays {
  double *dx, *dy, *dz, *i2, *cr3, *c5;
};

// Inputs of the sums: the active sensors' positions (mm), readings (uT) and squared weights.
struct SensorInputs {
  int n;
  const double *sx, *sy, *sz, *bx, *by, *bz, *ww;
};

// The frame's active sensors (weight > 0) in contiguous arrays: positions (mm), readings (uT, a fixed
// background subtracted) and squared weights, as both variable-projection solvers need them.
struct ActiveSensors {
  int n = 0;
  std::vector<double> sx, sy, sz, bx, by, bz, ww;
  void resize(std::size_t k) {
    for (auto* v : {&sx, &sy, &sz, &bx, &by, &bz, &ww}) v->assign(k, 0.0);
  }
  SensorInputs inputs() const { return {n, sx.data(), sy.data(), sz.data(), bx.data(), by.data(), bz.data(), ww.data()}; }
};

// Gathers `problem`'s active sensors into `a` (with a fixed background subtracted from the readings
// unless kFreeBackground); *wsum = sum w^2 and *bsum = sum w^2 b over them.
template <bool kFreeBackground>
void gather_active_sensors(const Problem& problem, ActiveSensors& a, double* wsum, Eigen::Vector3d* bsum) {
  // Sums in locals: the arrays' stores could alias *wsum and *bsum, which would keep them in memory.
  int n = 0;
  double w2sum = 0.0;
  Eigen::Vector3d b2sum = Eigen::Vector3d::Zero();
  for (int k = 0; k < problem.sensors; ++k) {
    const double w = problem.weight[k];
    if (w == 0.0) continue;
    const auto i = static_cast<std::size_t>(n++);
    Eigen::Vector3d b = problem.measured.col(k);
    if constexpr (!kFreeBackground) b -= problem.background_fixed;
    a.sx[i] = problem.sensor_mm(0, k);
    a.sy[i] = problem.sensor_mm(1, k);
    a.sz[i] = problem.sensor_mm(2, k);
    a.bx[i] = b.x();
    a.by[i] = b.y();
    a.bz[i] = b.z();
    a.ww[i] = w * w;
    w2sum += w * w;
    b2sum += (w * w) * b;
  }
  a.n = n;
  *wsum = w2sum;
  *bsum = b2sum;
}

// Number of values linear_sums writes, and jacobian_sums.
inline constexpr int kLinearSums = 17;
inline constexpr int kJacobianSums = 38;

// Sums of the linear stage of the dipole at (px, py, pz), in the order
//   S_mm (xx xy xz yy yz zz), tmm, S_mb (6), tmb, h (3):
// G_mm = S_mm + tmm I (= sum w^2 M^2 = sum w^2 cr3^2 (3 d d^T / r^2 + I)), G_mb = S_mb - tmb I
// (= sum w^2 M), h = sum w^2 M b, M = c5 d d^T - cr3 I the field per unit moment. Stores the geometry in g;
// per_sensor(i, cr3, c5, xx, xy, xz, yy, yz, zz) sees each sensor's terms (dd^T entries).
template <typename PerSensor>
[[gnu::always_inline]] inline void linear_sums(const SensorInputs& a, const DipoleGeometryArrays& g, double px,
                                               double py, double pz, double* out, PerSensor&& per_sensor) {
  constexpr double c = kScaledFieldConstant;
  double mxx = 0, mxy = 0, mxz = 0, myy = 0, myz = 0, mzz = 0, tmm = 0;
  double bxx = 0, bxy = 0, bxz = 0, byy = 0, byz = 0, bzz = 0, tmb = 0;
  double hx = 0, hy = 0, hz = 0;
  const int n = a.n;
  const double *sx = a.sx, *sy = a.sy, *sz = a.sz, *bx = a.bx, *by = a.by, *bz = a.bz, *ww = a.ww;
  double *dxo = g.dx, *dyo = g.dy, *dzo = g.dz, *i2o = g.i2, *cr3o = g.cr3, *c5o = g.c5;
#pragma omp simd reduction(+ : mxx, mxy, mxz, myy, myz, mzz, tmm, bxx, bxy, bxz, byy, byz, bzz, tmb, hx, hy, hz)
  for (int i = 0; i < n; ++i) {
    const double dx = sx[i] - px, dy = sy[i] - py, dz = sz[i] - pz;
    const double xx = dx * dx, xy = dx * dy, xz = dx * dz, yy = dy * dy, yz = dy * dz, zz = dz * dz;
    const double i2 = 1.0 / (xx + yy + zz);
    const double cr3 = c * i2 * std::sqrt(i2);
    const double c5 = 3.0 * cr3 * i2;
    dxo[i] = dx;
    dyo[i] = dy;
    dzo[i] = dz;
    i2o[i] = i2;
    cr3o[i] = cr3;
    c5o[i] = c5;
    per_sensor(i, cr3, c5, xx, xy, xz, yy, yz, zz);
    const double wc5 = ww[i] * c5, wcr3 = ww[i] * cr3;
    const double f = wcr3 * c5;
    mxx += f * xx;
    mxy += f * xy;
    mxz += f * xz;
    myy += f * yy;
    myz += f * yz;
    mzz += f * zz;
    tmm += wcr3 * cr3;
    bxx += wc5 * xx;
    bxy += wc5 * xy;
    bxz += wc5 * xz;
    byy += wc5 * yy;
    byz += wc5 * yz;
    bzz += wc5 * zz;
    tmb += wcr3;
    const double q = wc5 * (dx * bx[i] + dy * by[i] + dz * bz[i]);
    hx += q * dx - wcr3 * bx[i];
    hy += q * dy - wcr3 * by[i];
    hz += q * dz - wcr3 * bz[i];
  }
  out[0] = mxx; out[1] = mxy; out[2] = mxz; out[3] = myy; out[4] = myz; out[5] = mzz; out[6] = tmm; out[7] = bxx;
  out[8] = bxy; out[9] = bxz; out[10] = byy; out[11] = byz; out[12] = bzz; out[13] = tmb; out[14] = hx; out[15] = hy;
  out[16] = hz;
}

// Sums of the Jacobian stage of the dipole with moment m, from its geometry g and the residuals e of the
// last linear stage (of all dipoles). Per sensor,
//   D = dB/dp = -c5 Q,  Q = d m^T + m d^T + s I - t d d^T,  s = m.d,  t = 5 s / r^2,
// and with Q d = r^2 m - 3 s d the products the blocks need have closed forms:
//   Q^2 = r^2 m m^T - 2 s (d m^T + m d^T) + (|m|^2 + s t) d d^T + s^2 I,  Q M = c5 (Q d) d^T - cr3 Q.
// Summed over sensors with m fixed they reduce to scalar, vector and symmetric (f d d^T) accumulators:
//   Hpp  = a1 m m^T - (v1 m^T + m v1^T) + S1 + a2 I    (a1 = sum W r^2, v1 = sum 2 W s d, a2 = sum W s^2,
//                                                       S1 = sum W (|m|^2 + s t) d d^T, W = w^2 c5^2)
//   Hpm  = -m v2^T + v3 m^T + m v3^T + a3 I + S2       (v2 = sum W r^2 d, v3 = sum w^2 c5 cr3 d,
//                                                       a3 = sum w^2 c5 cr3 s, S2 = sum (3 W s - w^2 c5 cr3 t) d d^T)
//   HpB0 = -(v4 m^T + m v4^T) - a4 I + S3              (v4 = sum w^2 c5 d, a4 = sum w^2 c5 s, S3 = sum w^2 c5 t d d^T)
//   g    = -(gv + gm m)                                (gv = sum w^2 c5 ((m.e - t d.e) d + s e), gm = sum w^2 c5 d.e)
// Output order: a1 a2 a3 a4 gm, v1 v2 v3 v4 gv (3 each), S1 S2 S3 (xx xy xz yy yz zz each) (see
// jacobian_blocks). per_sensor(i, c5, s, t, dx, dy, dz, xx, xy, xz, yy, yz, zz) sees each sensor's terms.
template <typename PerSensor>
[[gnu::always_inline]] inline void jacobian_sums(int n, const double* ww, const DipoleGeometryArrays& g,
                                                 const double* exa, const double* eya, const double* eza,
                                                 const double* mv, double* out, PerSensor&& per_sensor) {
  const double mx = mv[0], my = mv[1], mz = mv[2];
  const double m2 = mx * mx + my * my + mz * mz;
  double a1 = 0, a2 = 0, a3 = 0, a4 = 0, gm = 0;
  double v1x = 0, v1y = 0, v1z = 0, v2x = 0, v2y = 0, v2z = 0, v3x = 0, v3y = 0, v3z = 0;
  double v4x = 0, v4y = 0, v4z = 0, gvx = 0, gvy = 0, gvz = 0;
  double s1xx = 0, s1xy = 0, s1xz = 0, s1yy = 0, s1yz = 0, s1zz = 0;
  double s2xx = 0, s2xy = 0, s2xz = 0, s2yy = 0, s2yz = 0, s2zz = 0;
  double s3xx = 0, s3xy = 0, s3xz = 0, s3yy = 0, s3yz = 0, s3zz = 0;
  const double *dxa = g.dx, *dya = g.dy, *dza = g.dz, *i2a = g.i2, *cr3a = g.cr3, *c5a = g.c5;
#pragma omp simd reduction(+ : a1, a2, a3, a4, gm, v1x, v1y, v1z, v2x, v2y, v2z, v3x, v3y, v3z, v4x, v4y, v4z, gvx, \
                               gvy, gvz, s1xx, s1xy, s1xz, s1yy, s1yz, s1zz, s2xx, s2xy, s2xz, s2yy, s2yz, s2zz, s3xx, \
                               s3xy, s3xz, s3yy, s3yz, s3zz)
  for (int i = 0; i < n; ++i) {
    const double dx = dxa[i], dy = dya[i], dz = dza[i];
    const double ex = exa[i], ey = eya[i], ez = eza[i];
    const double xx = dx * dx, xy = dx * dy, xz = dx * dz, yy = dy * dy, yz = dy * dz, zz = dz * dz;
    const double r2 = xx + yy + zz;
    const double s = mx * dx + my * dy + mz * dz;
    const double t = 5.0 * s * i2a[i];
    const double wc5 = ww[i] * c5a[i];
    const double wq = wc5 * c5a[i];
    const double wx = wc5 * cr3a[i];
    per_sensor(i, c5a[i], s, t, dx, dy, dz, xx, xy, xz, yy, yz, zz);
    a1 += wq * r2;
    a2 += wq * s * s;
    a3 += wx * s;
    a4 += wc5 * s;
    const double f1 = 2.0 * wq * s, f2 = wq * r2;
    v1x += f1 * dx;
    v1y += f1 * dy;
    v1z += f1 * dz;
    v2x += f2 * dx;
    v2y += f2 * dy;
    v2z += f2 * dz;
    v3x += wx * dx;
    v3y += wx * dy;
    v3z += wx * dz;
    v4x += wc5 * dx;
    v4y += wc5 * dy;
    v4z += wc5 * dz;
    const double g1 = wq * (m2 + s * t), g2 = 3.0 * wq * s - wx * t, g3 = wc5 * t;
    s1xx += g1 * xx;
    s1xy += g1 * xy;
    s1xz += g1 * xz;
    s1yy += g1 * yy;
    s1yz += g1 * yz;
    s1zz += g1 * zz;
    s2xx += g2 * xx;
    s2xy += g2 * xy;
    s2xz += g2 * xz;
    s2yy += g2 * yy;
    s2yz += g2 * yz;
    s2zz += g2 * zz;
    s3xx += g3 * xx;
    s3xy += g3 * xy;
    s3xz += g3 * xz;
    s3yy += g3 * yy;
    s3yz += g3 * yz;
    s3zz += g3 * zz;
    const double de = dx * ex + dy * ey + dz * ez;
    const double me = mx * ex + my * ey + mz * ez;
    const double fd = wc5 * (me - t * de), fe = wc5 * s;
    gvx += fd * dx + fe * ex;
    gvy += fd * dy + fe * ey;
    gvz += fd * dz + fe * ez;
    gm += wc5 * de;
  }
  // Written one by one: through a local array, GCC copies them out with rep movs (a tenth of the
  // sums' time at 16 sensors).
  out[0] = a1; out[1] = a2; out[2] = a3; out[3] = a4; out[4] = gm; out[5] = v1x; out[6] = v1y; out[7] = v1z;
  out[8] = v2x; out[9] = v2y; out[10] = v2z; out[11] = v3x; out[12] = v3y; out[13] = v3z; out[14] = v4x;
  out[15] = v4y; out[16] = v4z; out[17] = gvx; out[18] = gvy; out[19] = gvz; out[20] = s1xx; out[21] = s1xy;
  out[22] = s1xz; out[23] = s1yy; out[24] = s1yz; out[25] = s1zz; out[26] = s2xx; out[27] = s2xy; out[28] = s2xz;
  out[29] = s2yy; out[30] = s2yz; out[31] = s2zz; out[32] = s3xx; out[33] = s3xy; out[34] = s3xz; out[35] = s3yy;
  out[36] = s3yz; out[37] = s3zz;
}

// A symmetric 3x3 matrix from (xx xy xz yy yz zz).
inline Eigen::Matrix3d sym3(const double* s) {
  Eigen::Matrix3d m;
  m << s[0], s[1], s[2], s[1], s[3], s[4], s[2], s[4], s[5];
  return m;
}

// One dipole's blocks of the full J^T J and its gradient, from jacobian_sums' output q at moment m.
struct DipoleJacobianBlocks {
  Eigen::Matrix3d hpp, hpm, hpb;  // position-position, position-moment, position-background
  Eigen::Vector3d grad;
};
template <bool kWithBackground>
inline void jacobian_blocks(const double* q, const Eigen::Vector3d& m, DipoleJacobianBlocks* out) {
  const double a1 = q[0], a2 = q[1], a3 = q[2], a4 = q[3], gm = q[4];
  const Eigen::Vector3d v1(q[5], q[6], q[7]), v2(q[8], q[9], q[10]), v3(q[11], q[12], q[13]);
  const Eigen::Vector3d v4(q[14], q[15], q[16]), gv(q[17], q[18], q[19]);
  // Hpp = a1 m m^T - (v1 m^T + m v1^T) + S1 + a2 I
  out->hpp = (a1 * m) * m.transpose() - v1 * m.transpose() - m * v1.transpose() + sym3(q + 20);
  out->hpp.diagonal().array() += a2;
  // Hpm = -m v2^T + v3 m^T + m v3^T + S2 + a3 I
  out->hpm = -m * v2.transpose() + v3 * m.transpose() + m * v3.transpose() + sym3(q + 26);
  out->hpm.diagonal().array() += a3;
  if constexpr (kWithBackground) {
    // HpB0 = S3 - (v4 m^T + m v4^T) - a4 I
    out->hpb = sym3(q + 32) - v4 * m.transpose() - m * v4.transpose();
    out->hpb.diagonal().array() -= a4;
  }
  // g = -(gv + gm m)
  out->grad = -(gv + gm * m);
}

}  // namespace magtrack::fit_detail
