// Which side of a triangle's plane a point lies on, with faces seen edge-on set apart.
// Shared by the shadow beams (which faces hide the light) and the scene BVH's query (which
// may leave out the faces of a closed mesh seen from behind): both must agree exactly.
#pragma once

#include <cmath>

namespace tv {

// A face whose plane passes within this fraction of (distance + face size) of the point
// is seen edge-on: it covers no solid angle, and rounding decides which side it is on.
constexpr double kEdgeOnRelative = 1e-9;

// +1: the point p is in front of the face v [3][3] (its normal (v1 - v0) x (v2 - v0)
// points to p), -1: behind, 0: edge-on (|dist| <= kEdgeOnRelative (|p - v0| + |e1| + |e2|))
// or degenerate face.
inline int face_side(const double* v, const double* p) {
  const double e1[3] = {v[3] - v[0], v[4] - v[1], v[5] - v[2]};
  const double e2[3] = {v[6] - v[0], v[7] - v[1], v[8] - v[2]};
  const double d[3] = {p[0] - v[0], p[1] - v[1], p[2] - v[2]};
  const double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]};
  const double nd = n[0] * d[0] + n[1] * d[1] + n[2] * d[2];
  const double nn = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
  const double dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
  const double s1 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2];
  const double s2 = e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2];
  // Without square roots where the answer is clear: (|d| + |e1| + |e2|)^2 <= 3 (dd + s1 + s2),
  // so a distance beyond that bound (with 2x to spare for rounding) is not edge-on. Only
  // faces near the bound take the exact test below, which gives the same answer as ever.
  constexpr double kClear = 6.0 * kEdgeOnRelative * kEdgeOnRelative;
  if (nd * nd > kClear * nn * (dd + s1 + s2) && nn > 0.0) return nd > 0.0 ? 1 : -1;
  const double len = std::sqrt(nn);
  if (!(len > 0.0)) return 0;
  const double dist = nd / len;
  const double scale = std::sqrt(dd) + std::sqrt(s1) + std::sqrt(s2);
  if (std::fabs(dist) <= kEdgeOnRelative * scale) return 0;
  return dist > 0.0 ? 1 : -1;
}

}  // namespace tv
