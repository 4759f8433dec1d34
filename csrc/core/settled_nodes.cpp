// Per-node bounds of settled subtrees and their point test; see settled_nodes.h.
#include "settled_nodes.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "occluder_outline.h"

namespace tv {

namespace {

// Rings whose normals spread wider than this (radians) are never settled: their cone
// would leave too few points that see them all from one side.
constexpr double kMaxHalfAngle = 1.2;
// How far from edge-on (radians) every ring face must be seen. Far above the rounding of
// the bounds and of face_side, whose edge-on band is 1e-9 of the distance.
constexpr double kFacingMargin = 1e-3;
// Smallest projected inradius (fixed-point units) of a ring face: rounding moves each
// corner by under one unit, so neither the winding nor add_piece's area test can change.
constexpr double kMinInradiusUnits = 256.0;
// Relative slack of the near-plane, guard-box and light-plane tests (of the ring's
// distance): far above their rounding, far below anything a scene depends on.
constexpr double kRelativeSlack = 1e-9;
// Angular slack (fixed-point units) of the point test's ray: a cover triangle's rounded
// corners lie within a unit of the face's projection.
constexpr double kRaySlackUnits = 4.0;
// Leaves of more faces are not settled (the scene BVH makes leaves of at most 8).
constexpr int kMaxLeafFaces = 16;

inline double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline void sub3(const double* a, const double* b, double* out) {
  out[0] = a[0] - b[0], out[1] = a[1] - b[1], out[2] = a[2] - b[2];
}
inline double norm3(const double* a) { return std::sqrt(dot3(a, a)); }

// Centre distance from p and half diagonal of a box.
inline void box_reach(const double* lo, const double* hi, const double* p, double& dist, double& half_diag) {
  double w[3], h2 = 0.0;
  for (int k = 0; k < 3; ++k) {
    w[k] = p[k] - 0.5 * (lo[k] + hi[k]);
    const double h = 0.5 * (hi[k] - lo[k]);
    h2 += h * h;
  }
  dist = norm3(w);
  half_diag = std::sqrt(h2);
}

// Corner c (bits: x, y, z at their high end) of the box [lo, hi].
inline void box_corner(const double* lo, const double* hi, int c, double* x) {
  x[0] = (c & 1) ? hi[0] : lo[0], x[1] = (c & 2) ? hi[1] : lo[1], x[2] = (c & 4) ? hi[2] : lo[2];
}

// Unit normal and inradius of face f; false when it is degenerate.
bool face_shape(const double* t, double* n, double& inradius) {
  double e1[3], e2[3], e3[3];
  sub3(t + 3, t, e1);
  sub3(t + 6, t, e2);
  sub3(t + 6, t + 3, e3);
  n[0] = e1[1] * e2[2] - e1[2] * e2[1];
  n[1] = e1[2] * e2[0] - e1[0] * e2[2];
  n[2] = e1[0] * e2[1] - e1[1] * e2[0];
  const double twice_area = norm3(n);
  const double perimeter = norm3(e1) + norm3(e2) + norm3(e3);
  if (!(twice_area > 0.0) || !(perimeter > 0.0)) return false;
  for (int k = 0; k < 3; ++k) n[k] /= twice_area;
  inradius = twice_area / perimeter;
  return true;
}

}  // namespace

void SettledNodes::build(const SceneBvh& bvh, const double* triangles, const std::int64_t* neighbors,
                         const std::int64_t* emitter, const std::int64_t* closed) {
  bvh_ = &bvh;
  triangles_ = triangles;
  const std::vector<SceneBvhNode>& nodes = bvh.nodes();
  const std::vector<std::int32_t>& order = bvh.order();
  slot_of_.resize(order.size());
  for (std::size_t s = 0; s < order.size(); ++s) slot_of_[std::size_t(order[s])] = std::int32_t(s);
  info_.assign(nodes.size(), Info{});
  begin_.resize(nodes.size());
  end_.resize(nodes.size());
  // Each face's unit normal and inradius once (a face is in up to four rings), NaN
  // inradius for a degenerate face.
  const std::size_t num_faces = order.size();
  std::vector<double> normal(3 * num_faces), inradius(num_faces);
  for (std::size_t f = 0; f < num_faces; ++f)
    if (!face_shape(triangles + 9 * f, &normal[3 * f], inradius[f])) inradius[f] = std::numeric_limits<double>::quiet_NaN();
  // Children follow their parents in the array: one reverse sweep is bottom-up.
  for (std::size_t i = nodes.size(); i-- > 0;) {
    const SceneBvhNode& node = nodes[i];
    Info& in = info_[i];
    if (node.count > 0) {
      begin_[i] = node.first, end_[i] = node.first + node.count;
      in.usable = true;
      in.mesh = closed ? closed[order[std::size_t(node.first)]] : 0;
      // The ring: each face and its three neighbours (a face may be listed twice).
      std::int64_t ring[4 * kMaxLeafFaces];
      int size = 0;
      for (std::int32_t s = node.first; s < node.first + node.count && in.usable; ++s) {
        const std::int64_t f = order[std::size_t(s)];
        if (closed && closed[f] != in.mesh) in.mesh = 0;
        const std::int64_t faces[4] = {f, neighbors[3 * f], neighbors[3 * f + 1], neighbors[3 * f + 2]};
        for (const std::int64_t g : faces) {
          // A boundary, an emitter, a degenerate face, or a leaf too big to list.
          if (g < 0 || emitter[g] >= 0 || !(inradius[std::size_t(g)] > 0.0) || size == 4 * kMaxLeafFaces) {
            in.usable = false;
            break;
          }
          ring[size++] = g;
        }
      }
      if (!in.usable) continue;
      // In locals: stores through `in` would alias the triangles for the compiler.
      double lo[3], hi[3], axis[3] = {0.0, 0.0, 0.0}, min_r = std::numeric_limits<double>::infinity();
      for (int k = 0; k < 3; ++k) lo[k] = std::numeric_limits<double>::infinity(), hi[k] = -lo[k];
      for (int r = 0; r < size; ++r) {
        const std::size_t g = std::size_t(ring[r]);
        min_r = std::min(min_r, inradius[g]);
        for (int k = 0; k < 3; ++k) axis[k] += normal[3 * g + k];
        const double* t = triangles + 9 * g;
        for (int j = 0; j < 3; ++j)
          for (int k = 0; k < 3; ++k) lo[k] = std::min(lo[k], t[3 * j + k]), hi[k] = std::max(hi[k], t[3 * j + k]);
      }
      in.min_inradius = min_r;
      for (int k = 0; k < 3; ++k) in.lo[k] = lo[k], in.hi[k] = hi[k], in.axis[k] = axis[k];
      const double len = norm3(in.axis);
      if (!(len > 1e-6 * size)) {
        in.usable = false;
        continue;
      }
      for (int k = 0; k < 3; ++k) in.axis[k] /= len;
      double min_dot = 1.0;
      for (int r = 0; r < size; ++r) min_dot = std::min(min_dot, dot3(in.axis, &normal[3 * std::size_t(ring[r])]));
      in.half_angle = std::acos(std::clamp(min_dot, -1.0, 1.0)) + 1e-9;  // the rounding of acos and the normals
    } else {
      const Info& a = info_[std::size_t(node.first)];
      const Info& b = info_[std::size_t(node.first) + 1];
      begin_[i] = begin_[std::size_t(node.first)], end_[i] = end_[std::size_t(node.first) + 1];
      in.usable = a.usable && b.usable;
      in.mesh = a.mesh == b.mesh ? a.mesh : 0;
      if (!in.usable) continue;
      for (int k = 0; k < 3; ++k) in.lo[k] = std::min(a.lo[k], b.lo[k]), in.hi[k] = std::max(a.hi[k], b.hi[k]);
      in.min_inradius = std::min(a.min_inradius, b.min_inradius);
      // The smallest cone around both (rotate a's axis towards b's).
      const double theta = std::acos(std::clamp(dot3(a.axis, b.axis), -1.0, 1.0));
      if (theta + b.half_angle <= a.half_angle) {
        std::copy(a.axis, a.axis + 3, in.axis), in.half_angle = a.half_angle;
      } else if (theta + a.half_angle <= b.half_angle) {
        std::copy(b.axis, b.axis + 3, in.axis), in.half_angle = b.half_angle;
      } else {
        in.half_angle = 0.5 * (theta + a.half_angle + b.half_angle) + 1e-9;
        const double t = in.half_angle - a.half_angle, st = std::sin(theta);
        if (!(st > 1e-9)) {
          in.usable = false;
          continue;
        }
        const double wa = std::sin(theta - t) / st, wb = std::sin(t) / st;
        for (int k = 0; k < 3; ++k) in.axis[k] = wa * a.axis[k] + wb * b.axis[k];
        const double len = norm3(in.axis);
        for (int k = 0; k < 3; ++k) in.axis[k] /= len;
      }
    }
    if (in.half_angle > kMaxHalfAngle) in.usable = false;
    in.cos_half = std::cos(in.half_angle), in.sin_half = std::sin(in.half_angle);
    double h2 = 0.0;
    for (int k = 0; k < 3; ++k) {
      in.center[k] = 0.5 * (in.lo[k] + in.hi[k]);
      const double h = 0.5 * (in.hi[k] - in.lo[k]);
      h2 += h * h;
    }
    in.half_diag = std::sqrt(h2);
    // The ring's slab along the axis and its reach across it: from the corners of its
    // faces in a leaf, from the corners of its box above (conservative, and cheap).
    in.along_lo = std::numeric_limits<double>::infinity(), in.along_hi = -in.along_lo, in.across = 0.0;
    auto extend = [&](const double* x) {
      double r[3];
      sub3(x, in.center, r);
      const double h = dot3(in.axis, r);
      double q[3];
      for (int k = 0; k < 3; ++k) q[k] = r[k] - h * in.axis[k];
      in.along_lo = std::min(in.along_lo, h), in.along_hi = std::max(in.along_hi, h);
      in.across = std::max(in.across, norm3(q));
    };
    if (node.count > 0) {
      for (std::int32_t s = node.first; s < node.first + node.count; ++s) {
        const std::int64_t f = order[std::size_t(s)];
        const std::int64_t faces[4] = {f, neighbors[3 * f], neighbors[3 * f + 1], neighbors[3 * f + 2]};
        for (const std::int64_t g : faces)
          for (int j = 0; j < 3; ++j) extend(triangles + 9 * g + 3 * j);
      }
    } else {
      for (int c = 0; c < 8; ++c) {
        double x[3];
        box_corner(in.lo, in.hi, c, x);
        extend(x);
      }
    }
    // Rounding of the bounds themselves: far below kFacingMargin of any distance.
    const double slack = 1e-12 * (in.half_diag + norm3(in.center));
    in.along_lo -= slack, in.along_hi += slack, in.across += slack;
  }
}

int SettledNodes::side(std::int32_t node, const BeamView& b, double& min_cos) const {
  const Info& in = info_[std::size_t(node)];
  if (!in.usable) return 0;
  // For a unit normal n within half_angle of the axis c and w = p - x with c . w = h >= 0
  // and l = |w across c|: n . w >= h cos(half_angle) - l sin(half_angle) (smallest at
  // the cone's rim). Over the ring's corners x (and so over its faces), h >= c . (p -
  // centre) - along_hi and l <= |(p - centre) across c| + across. Seen from behind, the
  // same with -c and along_lo.
  double w[3];
  sub3(b.p, in.center, w);
  const double h = dot3(in.axis, w);
  double q[3];
  for (int k = 0; k < 3; ++k) q[k] = w[k] - h * in.axis[k];
  const double across = norm3(q) + in.across;
  const double front = (h - in.along_hi) * in.cos_half - across * in.sin_half;
  const double back = (in.along_lo - h) * in.cos_half - across * in.sin_half;
  const double bound = std::max(front, back);
  if (!(bound > 0.0)) return 0;
  // The cosine between a face's normal and its direction to the point is at least the
  // bound over the farthest reach of the ring.
  const double cosine = bound / (norm3(w) + in.half_diag);
  static const double kMinCos = std::sin(kFacingMargin);
  if (!(cosine > kMinCos)) return 0;
  min_cos = cosine;
  return front > 0.0 ? 1 : -1;
}

bool SettledNodes::settles(std::int32_t node, const BeamView& b, double min_cos) const {
  const Info& in = info_[std::size_t(node)];
  const double reach = ring_reach(in, b.p);
  const double guard = kGuard * (1.0 - kRelativeSlack);
  // The projection of a box wholly in front of the point lies in the hull of its corners'.
  for (int c = 0; c < 8; ++c) {
    double x[3], d[3], px, py, w;
    box_corner(in.lo, in.hi, c, x);
    sub3(x, b.p, d);
    if (!(dot3(b.a, d) > b.near + kRelativeSlack * reach)) return false;
    if (b.horizon && !(dot3(b.horizon, d) > kRelativeSlack * reach)) return false;
    project_point(b, d, px, py, w);
    if (!(std::fabs(px) < guard && std::fabs(py) < guard)) return false;
  }
  // A disc of radius r seen at distance <= reach, tilted to cosine >= min_cos, projects
  // to an ellipse of minor half-axis >= r min_cos / reach (image units, at distance 1);
  // half of it is kept for the perspective's curvature over a face.
  const double units = 0.5 * in.min_inradius * min_cos / reach / std::max(b.hx, b.hy) * double(kScale);
  return units >= kMinInradiusUnits;
}

bool SettledNodes::ring_beyond(std::int32_t node, const double* p, const double* normal, double offset, double sign,
                               double tol) const {
  const Info& in = info_[std::size_t(node)];
  const double need = tol + kRelativeSlack * ring_reach(in, p);
  for (int c = 0; c < 8; ++c) {
    double x[3], d[3];
    box_corner(in.lo, in.hi, c, x);
    sub3(x, p, d);
    if (!(sign * (dot3(normal, d) - offset) > need)) return false;
  }
  return true;
}

SettledNode SettledNodes::settled(std::int32_t node, int side, const BeamView& b) const {
  SettledNode sn{node, begin_[std::size_t(node)], end_[std::size_t(node)], side, 0, 0, 0, 0, 0.0};
  // The subtree's box lies in front of the point (settles), so its projection lies in the
  // hull of its corners' projections, and its faces' rounded corners within a unit of it.
  const SceneBvhNode& box = bvh_->nodes()[std::size_t(node)];
  double x0 = std::numeric_limits<double>::infinity(), y0 = x0, x1 = -x0, y1 = -x0;
  for (int c = 0; c < 8; ++c) {
    double x[3], d[3], px, py, w;
    box_corner(box.lo, box.hi, c, x);
    sub3(x, b.p, d);
    project_point(b, d, px, py, w);
    x0 = std::min(x0, px), x1 = std::max(x1, px), y0 = std::min(y0, py), y1 = std::max(y1, py);
  }
  // Within the guard box (settles): these fit i64 with room to spare.
  const double slack = kRaySlackUnits / double(kScale);
  auto fixed3 = [](double t) { return 3 * i64(std::floor(t * double(kScale))); };
  sn.x0 = fixed3(x0 - slack) - 3, sn.y0 = fixed3(y0 - slack) - 3;
  sn.x1 = fixed3(x1 + slack) + 6, sn.y1 = fixed3(y1 + slack) + 6;
  double dist, half_diag;
  box_reach(box.lo, box.hi, b.p, dist, half_diag);
  sn.margin = kRaySlackUnits * std::max(b.hx, b.hy) / double(kScale) * (dist + half_diag);
  return sn;
}

int SettledNodes::winding_of(const std::vector<SettledNode>& settled, std::int32_t slot) {
  auto it = std::upper_bound(settled.begin(), settled.end(), slot,
                             [](std::int32_t s, const SettledNode& n) { return s < n.begin; });
  if (it == settled.begin()) return 0;
  --it;
  return slot < it->end ? it->side : 0;
}

bool SettledNodes::covers(const std::vector<SettledNode>& settled, const BeamView& b, const Point& q,
                          std::vector<std::int32_t>& stack) const {
  const double X = b.cx + b.hx * (double(q.x) / (3.0 * double(kScale)));
  const double Y = b.cy + b.hy * (double(q.y) / (3.0 * double(kScale)));
  double dir[3];
  for (int k = 0; k < 3; ++k) dir[k] = b.a[k] + X * b.u[k] + Y * b.v[k];
  const std::vector<SceneBvhNode>& nodes = bvh_->nodes();
  const std::vector<std::int32_t>& order = bvh_->order();
  // The ray p + t dir meets the box grown by `margin` (image distances bound angles: the
  // image plane lies at distance >= 1 from the point; the subtree lies within the reach
  // its top node's margin was computed for).
  auto meets = [&](const SceneBvhNode& node, double margin) {
    return segment_meets_box(node.lo, node.hi, margin, b.p, dir, std::numeric_limits<double>::infinity());
  };
  for (const SettledNode& sn : settled) {
    if ((q.x < sn.x0) | (q.x > sn.x1) | (q.y < sn.y0) | (q.y > sn.y1)) continue;
    stack.assign(1, sn.node);
    while (!stack.empty()) {
      const SceneBvhNode& node = nodes[std::size_t(stack.back())];
      stack.pop_back();
      if (!meets(node, sn.margin)) continue;
      if (node.count == 0) {
        stack.push_back(node.first + 1);
        stack.push_back(node.first);
        continue;
      }
      for (std::int32_t s = node.first; s < node.first + node.count; ++s) {
        const double* t = triangles_ + 9 * std::int64_t(order[std::size_t(s)]);
        double d[3][3], xyz[3][3];
        for (int j = 0; j < 3; ++j) sub3(t + 3 * j, b.p, d[j]);
        project_corners(b, d, xyz);
        Point corners[3];
        const int winding = fixed_winding(&xyz[0][0], corners);
        if (winding != 0 && cover_triangle(corners, winding).covers(q)) return true;
      }
    }
  }
  return false;
}

}  // namespace tv
