// Fixed-point coordinates and the exact orientation predicate (paper §4.3).
//
// Convention (stated once, used everywhere): a beam's window lies in [-1, 1]^2 and a
// coordinate u is stored as the integer round(u * kScale). orient(a, b, c) > 0 means
// a -> b -> c turns counter-clockwise (c lies left of the directed line a -> b), as in
// Shewchuk's orient2d.
//
// Why 2^30 and not the paper's 2^20: coordinates inside the engine are bounded by the
// guard box [-8, 8]^2, i.e. |x| <= 2^33. Differences are then <= 2^34, cross products
// <= 2^69 and the numerator of an edge crossing <= 2^34 * 2^69 = 2^103: all exact in
// __int128. So a 1000x finer grid costs nothing and makes every rounding artefact
// (hull fall-backs, T-junction slivers) a million times smaller in area.
#pragma once

#include <cmath>
#include <cstdint>

namespace tv {

using i64 = std::int64_t;
using i128 = __int128;

constexpr int kFractionBits = 30;
constexpr double kScale = double(i64(1) << kFractionBits);
constexpr double kInvScale = 1.0 / kScale;
// Input geometry is first clipped in double to this box (in window units), so that
// every integer in the exact stages is bounded by kGuard * kScale = 2^33. Wide rather
// than tight: a shadow beam's occluder with a corner outside it cannot be a regular
// occluder (occluder_outline.h) and is cut out instead, and faces near the shading point
// project far past the light's window. With [-2, 2]^2 that was 0.63 cut-outs per beam of
// a 256^2 cow render; 79% of those faces reach no farther than 8 (98% no farther than
// 64, which bought nothing more: callgrind counts the same instructions).
constexpr double kGuard = 8.0;
// The largest |x| of a fixed-point coordinate inside the guard box.
constexpr double kGuardUnits = kGuard * kScale;

struct Point {
  i64 x, y;
  bool operator==(const Point& o) const { return x == o.x && y == o.y; }
  bool operator!=(const Point& o) const { return !(*this == o); }
  bool operator<(const Point& o) const { return x < o.x || (x == o.x && y < o.y); }
};

// round(u * kScale), halves away from zero: llround, inlined for the values the engine
// meets (a libm call per coordinate showed in profiles); the library takes the rest.
// Whether the point (v[0], v[1]) lies in the guard box, where it is rounded, not clipped.
inline bool within_guard(const double* v) { return (std::fabs(v[0]) <= kGuard) & (std::fabs(v[1]) <= kGuard); }

// Within the guard box (|u| <= kGuard, so |u * kScale| <= 2^33), without the range test.
inline i64 to_fixed_in_guard(double u) {
  const double x = u * kScale;
  const i64 t = i64(x);            // toward zero
  const double f = x - double(t);  // exact: |x| < 2^52
  return t + (f >= 0.5) - (f <= -0.5);
}
inline i64 to_fixed(double u) {
  // One compare (NaN fails it too), not two branches.
  if (!(std::fabs(u * kScale) < 0x1p52)) return i64(__builtin_llround(u * kScale));
  return to_fixed_in_guard(u);
}
inline double to_double(i64 u) { return double(u) * kInvScale; }

// The fixed-point point of a corner (v[0], v[1]) that within_guard(v) has admitted.
inline Point rounded_corner(const double* v) { return Point{to_fixed_in_guard(v[0]), to_fixed_in_guard(v[1])}; }

// Twice the signed area of triangle (a, b, c); exact.
inline i128 cross(const Point& a, const Point& b, const Point& c) {
  return i128(b.x - a.x) * i128(c.y - a.y) - i128(b.y - a.y) * i128(c.x - a.x);
}

// double(v), rounded as the plain conversion rounds, without its libgcc call
// (__floattidf, 0.6% of a shadow-beam pass) when v fits in 64 bits, as the cross
// products of nearby points nearly always do.
inline double as_double(i128 v) {
  const i64 low = i64(v);
  return i128(low) == v ? double(low) : double(v);
}

inline int sign(i128 v) { return (v > 0) - (v < 0); }
inline int orient(const Point& a, const Point& b, const Point& c) { return sign(cross(a, b, c)); }

// round(num / den) to nearest, halves away from zero; den != 0.
inline i64 round_div(i128 num, i128 den) {
  if (den < 0) {
    num = -num;
    den = -den;
  }
  i128 half = den / 2;
  i128 q = num >= 0 ? (num + half) / den : -((-num + half) / den);
  return i64(q);
}

// The point where segment p -> q crosses a line, given the exact cross products
// cp = cross(A, B, p) and cq = cross(A, B, q) of opposite signs. The endpoints are taken
// in lexicographic order so that both polygons sharing the segment construct the very
// same integer point: neighbours then split at identical vertices and tile without cracks.
inline Point crossing_point(Point p, Point q, i128 cp, i128 cq) {
  if (q < p) {
    Point t = p; p = q; q = t;
    i128 c = cp; cp = cq; cq = c;
  }
  i128 den = cp - cq;
  return Point{p.x + round_div(i128(q.x - p.x) * cp, den), p.y + round_div(i128(q.y - p.y) * cp, den)};
}

}  // namespace tv
