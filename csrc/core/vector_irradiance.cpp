#include "vector_irradiance.h"

#include <cfloat>
#include <cmath>

namespace tv {

namespace {

constexpr double kInvTwoPi = 0.15915494309189533577;
// The torch version's constants (polygon_irradiance.py): series below these angles.
constexpr double kGSeriesBelow = 1e-3;
constexpr double kKSeriesBelow = 0.1;

inline void cross(const double* a, const double* b, double* c) {
  c[0] = a[1] * b[2] - a[2] * b[1];
  c[1] = a[2] * b[0] - a[0] * b[2];
  c[2] = a[0] * b[1] - a[1] * b[0];
}

inline double dot(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// Edge a -> b: unit ends, c = â x b̂, and the angle terms.
struct Edge {
  double la, lb, ua[3], ub[3], c[3], sin, cos, theta, sin_safe, t2, g;
  Edge(const double* a, const double* b) {
    static const double kMinLength = std::pow(DBL_MIN, 0.25), kMinSin = std::cbrt(DBL_MIN);
    la = std::fmax(std::sqrt(dot(a, a)), kMinLength);
    lb = std::fmax(std::sqrt(dot(b, b)), kMinLength);
    for (int i = 0; i < 3; ++i) ua[i] = a[i] / la, ub[i] = b[i] / lb;
    cross(ua, ub, c);
    sin = std::sqrt(dot(c, c));
    cos = dot(ua, ub);
    theta = std::atan2(sin, cos);
    sin_safe = std::fmax(sin, kMinSin);
    t2 = theta * theta;
    g = theta < kGSeriesBelow ? 1.0 + t2 * (1.0 / 6.0 + t2 * (7.0 / 360.0)) : theta / sin_safe;
  }
  double k() const {
    return theta < kKSeriesBelow ? 1.0 / 3.0 + t2 * (2.0 / 15.0 + t2 * (2.0 / 63.0 + t2 * (4.0 / 675.0)))
                                 : (sin - theta * cos) / (sin_safe * sin_safe * sin_safe);
  }
};

}  // namespace

void vector_irradiance(const double* v, const std::int64_t* offsets, std::int64_t num_polygons, double* out) {
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static) if (num_polygons >= 4096)
#endif
  for (std::int64_t k = 0; k < num_polygons; ++k) {
    double f[3] = {0.0, 0.0, 0.0};
    const std::int64_t lo = offsets[k], hi = offsets[k + 1];
    for (std::int64_t j = lo; j < hi; ++j) {
      const Edge e(v + 3 * j, v + 3 * (j + 1 == hi ? lo : j + 1));
      for (int i = 0; i < 3; ++i) f[i] += e.c[i] * e.g;
    }
    for (int i = 0; i < 3; ++i) out[3 * k + i] = f[i] * kInvTwoPi;
  }
}

void vector_irradiance_backward(const double* v, const std::int64_t* offsets, std::int64_t num_polygons,
                                const double* grad_out, double* grad) {
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static) if (num_polygons >= 4096)
#endif
  for (std::int64_t k = 0; k < num_polygons; ++k) {
    const std::int64_t lo = offsets[k], hi = offsets[k + 1];
    for (std::int64_t j = lo; j < hi; ++j) grad[3 * j] = grad[3 * j + 1] = grad[3 * j + 2] = 0.0;
    const double e[3] = {grad_out[3 * k] * kInvTwoPi, grad_out[3 * k + 1] * kInvTwoPi, grad_out[3 * k + 2] * kInvTwoPi};
    for (std::int64_t j = lo; j < hi; ++j) {
      const std::int64_t n = j + 1 == hi ? lo : j + 1;
      const Edge s(v + 3 * j, v + 3 * n);
      const double kk = s.k(), ce = dot(s.c, e);
      double ub_e[3], e_ua[3], c_ua[3], c_ub[3];
      cross(s.ub, e, ub_e);
      cross(e, s.ua, e_ua);
      cross(s.c, s.ua, c_ua);
      cross(s.c, s.ub, c_ub);
      // df/da = (g (b̂ x e) - (c.e)(k (c x â) + g â)) / |a|, df/db = (g (e x â) + (c.e)(k (c x b̂) - g b̂)) / |b|
      for (int i = 0; i < 3; ++i) {
        grad[3 * j + i] += (s.g * ub_e[i] - ce * (kk * c_ua[i] + s.g * s.ua[i])) / s.la;
        grad[3 * n + i] += (s.g * e_ua[i] + ce * (kk * c_ub[i] - s.g * s.ub[i])) / s.lb;
      }
    }
  }
}

}  // namespace tv
