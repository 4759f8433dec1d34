#include "interior_boxes.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <map>

#include "shadow_beams.h"

namespace tv {

namespace {

constexpr int kSeedStride = 2;

struct Aabb {
  double lo[3], hi[3];
};

Aabb face_box(const double* v) {
  Aabb b;
  for (int c = 0; c < 3; ++c) {
    b.lo[c] = std::min({v[c], v[3 + c], v[6 + c]});
    b.hi[c] = std::max({v[c], v[3 + c], v[6 + c]});
  }
  return b;
}

void enclose(Aabb& a, const Aabb& b) {
  for (int c = 0; c < 3; ++c) a.lo[c] = std::min(a.lo[c], b.lo[c]), a.hi[c] = std::max(a.hi[c], b.hi[c]);
}

// Closed comparison: boxes that touch meet.
bool meet(const Aabb& a, const Aabb& b) {
  for (int c = 0; c < 3; ++c)
    if (a.hi[c] < b.lo[c] || b.hi[c] < a.lo[c]) return false;
  return true;
}

// Solid angle of triangle v (seen from x) over 4 pi, signed by its winding
// (Van Oosterom and Strackee): the terms of the generalized winding number.
double winding_term(const double* v, const double* x) {
  double a[3], b[3], c[3];
  for (int k = 0; k < 3; ++k) a[k] = v[k] - x[k], b[k] = v[3 + k] - x[k], c[k] = v[6 + k] - x[k];
  const double la = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  const double lb = std::sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
  const double lc = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
  const double det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) +
                     a[2] * (b[0] * c[1] - b[1] * c[0]);
  const double ab = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const double bc = b[0] * c[0] + b[1] * c[1] + b[2] * c[2];
  const double ca = c[0] * a[0] + c[1] * a[1] + c[2] * a[2];
  const double den = la * lb * lc + ab * lc + bc * la + ca * lb;
  return std::atan2(det, den) / (2.0 * 3.14159265358979323846);
}

// The cells of one surface's bounding box and what is known of them.
class CellGrid {
 public:
  // `faces`: at least one face of the surface.
  CellGrid(const double* triangles, const std::vector<std::int64_t>& faces) : tri_(triangles), faces_(faces) {
    // Each face's box once: the bounds, the cells it occupies and every certificate read it.
    face_boxes_.reserve(faces.size());
    for (const std::int64_t f : faces) face_boxes_.push_back(face_box(triangles + 9 * f));
    bounds_ = face_boxes_[0];
    for (const Aabb& b : face_boxes_) enclose(bounds_, b);
    const Aabb& bounds = bounds_;
    double ext = 0.0;
    for (int c = 0; c < 3; ++c) ext = std::max(ext, bounds.hi[c] - bounds.lo[c]);
    h_ = ext / kCellsPerSide;
    if (!usable()) return;  // a surface of one point (not closed: it encloses no volume)
    for (int c = 0; c < 3; ++c) n_[c] = std::clamp(int(std::ceil((bounds.hi[c] - bounds.lo[c]) / h_)), 1, kCellsPerSide);
    inside_.assign(std::size_t(n_[0]) * n_[1] * n_[2], 0);
  }
  bool usable() const { return h_ > 0.0 && std::isfinite(h_); }
  const Aabb& bounds() const { return bounds_; }

  // Inside cells: free of every face's box, nonzero winding along a ray in x.
  void classify() {
    std::vector<std::uint8_t> occupied(inside_.size(), 0);
    // Faces by the (y, z) columns their boxes span, for the rays.
    std::vector<std::vector<std::int32_t>> columns(std::size_t(n_[1]) * n_[2]);
    for (std::size_t i = 0; i < faces_.size(); ++i) {
      const Aabb& b = face_boxes_[i];
      int lo[3], hi[3];
      // Widened by a hair: a face touching a cell's side occupies it (the certificate's
      // comparison is closed).
      for (int c = 0; c < 3; ++c) lo[c] = cell_of(c, b.lo[c] - 1e-9 * h_), hi[c] = cell_of(c, b.hi[c] + 1e-9 * h_);
      for (int x = lo[0]; x <= hi[0]; ++x)
        for (int y = lo[1]; y <= hi[1]; ++y)
          for (int z = lo[2]; z <= hi[2]; ++z) occupied[index(x, y, z)] = 1;
      for (int y = lo[1]; y <= hi[1]; ++y)
        for (int z = lo[2]; z <= hi[2]; ++z) columns[std::size_t(y) * n_[2] + z].push_back(std::int32_t(i));
    }
    std::vector<std::pair<double, int>> hits;
    for (int y = 0; y < n_[1]; ++y) {
      for (int z = 0; z < n_[2]; ++z) {
        const double yc = centre(1, y), zc = centre(2, z);
        hits.clear();
        for (const std::int32_t i : columns[std::size_t(y) * n_[2] + z]) {
          const double* v = tri_ + 9 * faces_[std::size_t(i)];
          // Barycentrics of (yc, zc) in the face's (y, z) projection.
          const double e0 = orient(v + 3, v + 6, yc, zc), e1 = orient(v + 6, v, yc, zc), e2 = orient(v, v + 3, yc, zc);
          const double sum = e0 + e1 + e2;
          if (sum == 0.0) continue;
          if (!((e0 > 0 && e1 > 0 && e2 > 0) || (e0 < 0 && e1 < 0 && e2 < 0))) continue;  // a guide: edges skipped
          const double x = (e0 * v[0] + e1 * v[3] + e2 * v[6]) / sum;
          hits.push_back({x, sum > 0 ? 1 : -1});
        }
        std::sort(hits.begin(), hits.end());
        std::size_t k = 0;
        int winding = 0;
        for (int x = 0; x < n_[0]; ++x) {
          const double xc = centre(0, x);
          while (k < hits.size() && hits[k].first < xc) winding += hits[k++].second;
          const std::size_t id = index(x, y, z);
          inside_[id] = !occupied[id] && winding != 0;
        }
      }
    }
  }

  // Up to kBoxesPerSurface boxes of inside cells, each covering the most cells the
  // earlier ones left, as [lo, hi) cell ranges.
  std::vector<std::array<int, 6>> boxes() const {
    const Prefix in(inside_, n_);
    std::vector<std::array<int, 6>> grown;
    // Seeds on every other cell along each axis: neighbouring seeds grow into nearly the
    // same boxes, and growth was most of the search.
    for (int x = 0; x < n_[0]; x += kSeedStride)
      for (int y = 0; y < n_[1]; y += kSeedStride)
        for (int z = 0; z < n_[2]; z += kSeedStride)
          if (inside_[index(x, y, z)]) grown.push_back(grow(in, {x, y, z, x + 1, y + 1, z + 1}));
    std::sort(grown.begin(), grown.end());
    grown.erase(std::unique(grown.begin(), grown.end()), grown.end());
    std::vector<std::uint8_t> uncovered = inside_;
    std::vector<std::array<int, 6>> kept;
    for (int round = 0; round < kBoxesPerSurface; ++round) {
      const Prefix left(uncovered, n_);
      std::int64_t best = 0;
      std::size_t pick = 0;
      for (std::size_t i = 0; i < grown.size(); ++i) {
        const std::int64_t c = left.count(grown[i]);
        if (c > best) best = c, pick = i;
      }
      if (best < 8) break;  // smaller boxes settle too few beams to pay their test
      const auto& g = grown[pick];
      kept.push_back(g);
      for (int x = g[0]; x < g[3]; ++x)
        for (int y = g[1]; y < g[4]; ++y)
          for (int z = g[2]; z < g[5]; ++z) uncovered[index(x, y, z)] = 0;
    }
    return kept;
  }

  // The world box of cell range g, if it passes the certificate (see the header).
  bool certify(const std::array<int, 6>& g, Aabb& out) const {
    Aabb b;
    for (int c = 0; c < 3; ++c) {
      b.lo[c] = bounds_.lo[c] + g[c] * h_;
      b.hi[c] = std::min(bounds_.lo[c] + g[3 + c] * h_, bounds_.hi[c]);
      if (!(b.lo[c] < b.hi[c])) return false;
    }
    double w = 0.0;
    const double centre[3] = {0.5 * (b.lo[0] + b.hi[0]), 0.5 * (b.lo[1] + b.hi[1]), 0.5 * (b.lo[2] + b.hi[2])};
    for (std::size_t i = 0; i < faces_.size(); ++i) {
      if (meet(face_boxes_[i], b)) return false;
      w += winding_term(tri_ + 9 * faces_[i], centre);
    }
    if (!(std::fabs(w) > 0.5)) return false;
    const double shrink = kShrink * h_;
    for (int c = 0; c < 3; ++c) b.lo[c] += shrink, b.hi[c] -= shrink;
    out = b;
    return true;
  }

 private:
  // Inclusive prefix counts of a cell mask, for box sums in O(1).
  struct Prefix {
    std::vector<std::int32_t> s;
    int m[3];
    Prefix(const std::vector<std::uint8_t>& mask, const int* n) : m{n[0] + 1, n[1] + 1, n[2] + 1} {
      s.assign(std::size_t(m[0]) * m[1] * m[2], 0);
      for (int x = 1; x < m[0]; ++x)
        for (int y = 1; y < m[1]; ++y)
          for (int z = 1; z < m[2]; ++z)
            s[at(x, y, z)] = mask[(std::size_t(x - 1) * n[1] + (y - 1)) * n[2] + (z - 1)] + s[at(x - 1, y, z)] +
                             s[at(x, y - 1, z)] + s[at(x, y, z - 1)] - s[at(x - 1, y - 1, z)] -
                             s[at(x - 1, y, z - 1)] - s[at(x, y - 1, z - 1)] + s[at(x - 1, y - 1, z - 1)];
    }
    std::size_t at(int x, int y, int z) const { return (std::size_t(x) * m[1] + y) * m[2] + z; }
    std::int64_t count(const std::array<int, 6>& g) const {
      const int x0 = g[0], y0 = g[1], z0 = g[2], x1 = g[3], y1 = g[4], z1 = g[5];
      return std::int64_t(s[at(x1, y1, z1)]) - s[at(x0, y1, z1)] - s[at(x1, y0, z1)] - s[at(x1, y1, z0)] +
             s[at(x0, y0, z1)] + s[at(x0, y1, z0)] + s[at(x1, y0, z0)] - s[at(x0, y0, z0)];
    }
  };

  // Grow a box one layer at a time, in turn along the six directions, while the new layer
  // is all inside cells.
  std::array<int, 6> grow(const Prefix& in, std::array<int, 6> g) const {
    for (bool grew = true; grew;) {
      grew = false;
      for (int d = 0; d < 6; ++d) {
        const int axis = d % 3;
        std::array<int, 6> layer = g;
        if (d < 3) {
          if (g[axis] == 0) continue;
          layer[axis] = g[axis] - 1, layer[3 + axis] = g[axis];
        } else {
          if (g[3 + axis] == n_[axis]) continue;
          layer[axis] = g[3 + axis], layer[3 + axis] = g[3 + axis] + 1;
        }
        const std::int64_t volume =
            std::int64_t(layer[3] - layer[0]) * (layer[4] - layer[1]) * (layer[5] - layer[2]);
        if (in.count(layer) != volume) continue;
        if (d < 3) --g[axis]; else ++g[3 + axis];
        grew = true;
      }
    }
    return g;
  }

  int cell_of(int c, double x) const { return std::clamp(int(std::floor((x - bounds_.lo[c]) / h_)), 0, n_[c] - 1); }
  double centre(int c, int i) const { return bounds_.lo[c] + (i + 0.5) * h_; }
  std::size_t index(int x, int y, int z) const { return (std::size_t(x) * n_[1] + y) * n_[2] + z; }
  // Twice the signed area of (a, b, (y, z)) in the (y, z) plane.
  static double orient(const double* a, const double* b, double y, double z) {
    return (b[1] - a[1]) * (z - a[2]) - (b[2] - a[2]) * (y - a[1]);
  }

  const double* tri_;
  const std::vector<std::int64_t>& faces_;
  std::vector<Aabb> face_boxes_;  // [i]: of faces_[i]
  Aabb bounds_;
  double h_ = 0.0;
  int n_[3] = {1, 1, 1};
  std::vector<std::uint8_t> inside_;
};

}  // namespace

void find_interior_boxes(const double* triangles, const std::int64_t* closed, std::int64_t num_faces,
                         std::vector<double>& out) {
  std::map<std::int64_t, std::vector<std::int64_t>> surfaces;
  for (std::int64_t f = 0; f < num_faces; ++f)
    if (closed[f] != 0) surfaces[std::llabs(closed[f])].push_back(f);
  for (const auto& [id, faces] : surfaces) {
    if (std::int64_t(faces.size()) < kMinFacesForBoxes) continue;
    CellGrid grid(triangles, faces);
    if (!grid.usable()) continue;
    const Aabb& bounds = grid.bounds();
    grid.classify();
    for (const auto& g : grid.boxes()) {
      Aabb b;
      if (!grid.certify(g, b)) continue;
      out.insert(out.end(), b.lo, b.lo + 3);
      out.insert(out.end(), b.hi, b.hi + 3);
      out.insert(out.end(), bounds.lo, bounds.lo + 3);
      out.insert(out.end(), bounds.hi, bounds.hi + 3);
    }
  }
}

void HiddenLights::build(const ShadowInputs& in, const std::vector<std::vector<std::int64_t>>& by_light,
                         const double* boxes, std::int64_t num_boxes) {
  boxes_.clear();
  usable_.assign(by_light.size(), {});
  corners_.assign(by_light.size(), {});
  if (num_boxes <= 0) return;
  for (std::int64_t i = 0; i < num_boxes; ++i) {
    const double* r = boxes + kInteriorBoxWidth * i;
    boxes_.push_back(Box{{r[0], r[1], r[2]}, {r[3], r[4], r[5]}});
  }
  for (std::size_t l = 0; l < by_light.size(); ++l) {
    if (by_light[l].empty()) continue;
    Aabb light = face_box(in.triangles + 9 * by_light[l][0]);
    for (const std::int64_t f : by_light[l]) {
      const double* v = in.triangles + 9 * f;
      corners_[l].insert(corners_[l].end(), v, v + 9);
      enclose(light, face_box(v));
    }
    for (std::int64_t i = 0; i < num_boxes; ++i) {
      const double* r = boxes + kInteriorBoxWidth * i;
      const Aabb surface{{r[6], r[7], r[8]}, {r[9], r[10], r[11]}};
      if (!meet(light, surface)) usable_[l].push_back(std::int32_t(i));
    }
  }
}

namespace {

// Whether p + t (q - p), 0 <= t <= t_max, passes through the box's interior (slab test):
// t_max 1 for the segment p -> q, infinity for the ray from p through q.
bool line_meets(const double* p, const double* q, const double* lo, const double* hi, double t_max) {
  double t0 = 0.0, t1 = t_max;
  for (int c = 0; c < 3; ++c) {
    const double d = q[c] - p[c];
    if (d == 0.0) {
      if (!(p[c] > lo[c] && p[c] < hi[c])) return false;
      continue;
    }
    double ta = (lo[c] - p[c]) / d, tb = (hi[c] - p[c]) / d;
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta), t1 = std::min(t1, tb);
    if (!(t0 < t1)) return false;
  }
  return true;
}

bool segment_meets(const double* p, const double* q, const double* lo, const double* hi) {
  return line_meets(p, q, lo, hi, 1.0);
}

bool ray_meets(const double* p, const double* q, const double* lo, const double* hi) {
  return line_meets(p, q, lo, hi, std::numeric_limits<double>::infinity());
}

}  // namespace

bool HiddenLights::hides_triangle(const double* p, const double* a, const double* b, const double* c,
                                  const std::vector<std::int32_t>& near_enough, int depth) const {
  for (const std::int32_t i : near_enough) {
    const Box& box = boxes_[std::size_t(i)];
    if (segment_meets(p, a, box.lo, box.hi) && segment_meets(p, b, box.lo, box.hi) &&
        segment_meets(p, c, box.lo, box.hi))
      return true;
  }
  if (depth == kLightSplits) return false;
  // Different boxes may hide different parts: split at the midpoints, each part convex.
  double ab[3], bc[3], ca[3];
  for (int k = 0; k < 3; ++k) ab[k] = 0.5 * (a[k] + b[k]), bc[k] = 0.5 * (b[k] + c[k]), ca[k] = 0.5 * (c[k] + a[k]);
  return hides_triangle(p, a, ab, ca, near_enough, depth + 1) && hides_triangle(p, ab, b, bc, near_enough, depth + 1) &&
         hides_triangle(p, ca, bc, c, near_enough, depth + 1) && hides_triangle(p, ab, bc, ca, near_enough, depth + 1);
}

void HiddenLights::near_boxes(const double* p, std::int64_t l, std::vector<std::int32_t>& out) const {
  out.clear();
  if (l < 0 || std::size_t(l) >= usable_.size() || usable_[l].empty()) return;
  const std::vector<double>& q = corners_[l];
  double reach2 = 0.0;  // squared distance to the farthest corner
  for (std::size_t k = 0; k < q.size(); k += 3) {
    const double dx = q[k] - p[0], dy = q[k + 1] - p[1], dz = q[k + 2] - p[2];
    reach2 = std::max(reach2, dx * dx + dy * dy + dz * dz);
  }
  for (const std::int32_t i : usable_[l]) {
    const Box& b = boxes_[std::size_t(i)];
    double gap2 = 0.0;  // squared distance from p to the box
    for (int c = 0; c < 3; ++c) {
      const double g = std::max({b.lo[c] - p[c], 0.0, p[c] - b.hi[c]});
      gap2 += g * g;
    }
    if (gap2 >= kNearRatio * kNearRatio * reach2) out.push_back(i);
  }
}

bool HiddenLights::shades(const double* p, const std::vector<std::int32_t>& boxes, const double* a,
                          const double* b) const {
  for (const std::int32_t i : boxes) {
    const Box& box = boxes_[std::size_t(i)];
    if (ray_meets(p, a, box.lo, box.hi) && ray_meets(p, b, box.lo, box.hi)) return true;
  }
  return false;
}

bool HiddenLights::hides(const double* p, std::int64_t l) const {
  thread_local std::vector<std::int32_t> near_enough;  // (setup_shadow_beams calls this from several threads)
  near_boxes(p, l, near_enough);
  if (near_enough.empty()) return false;
  const std::vector<double>& q = corners_[l];
  // Every point of a hidden light is behind some box: first one point, the centre of its
  // first face, which settles most lit points at one test per box.
  const double centre[3] = {(q[0] + q[3] + q[6]) / 3.0, (q[1] + q[4] + q[7]) / 3.0, (q[2] + q[5] + q[8]) / 3.0};
  bool behind = false;
  for (std::size_t k = 0; k < near_enough.size() && !behind; ++k) {
    const Box& b = boxes_[std::size_t(near_enough[k])];
    behind = segment_meets(p, centre, b.lo, b.hi);
  }
  if (!behind) return false;
  for (std::size_t k = 0; k < q.size(); k += 9)
    if (!hides_triangle(p, &q[k], &q[k + 3], &q[k + 6], near_enough, 0)) return false;
  return true;
}

}  // namespace tv
