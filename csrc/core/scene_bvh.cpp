// Scene BVH: binned-SAH build, O(N) refit, and conservative frustum queries (see
// scene_bvh.h for the frustum definition and the guarantee).
#include "scene_bvh.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>

#include "face_side.h"

#if defined(__SSE2__)
#include <immintrin.h>
#endif
#ifdef TORCHVEC_WITH_OPENMP
#include <omp.h>
#endif

namespace tv {

namespace {

constexpr int kBins = 16;
constexpr int kMaxLeaf = 8;        // SAH may stop splitting at or below this size
constexpr int kLeafDirect = 4;     // ranges this small become leaves without SAH
constexpr float kTraversal = 1.0f;  // node visit cost in units of one triangle test
constexpr int kMaxPlanes = kMaxWindowCorners + 2;
constexpr int kBeamChunk = 32;      // beams per parallel work item
// Below this many beams the query runs on the calling thread: waking an OpenMP team costs
// more than a few chunks of work on a loaded machine (measured ~16 ms for a tiny batch).
constexpr std::int64_t kSerialBelowBeams = 4 * kBeamChunk;
// Outward plane margin relative to R (header): ~2^20 times the rounding of a plane test.
constexpr double kMarginScale = 1.0 / 4294967296.0;  // 2^-32
// Relative tolerance (an angle) of the window convexity check, ~2^12 roundings.
constexpr double kConvexTolerance = 1.0 / 1099511627776.0;  // 2^-40

// Four floats with lane-wise min / max / add (SSE where available). Build-time boxes are
// floats: they only steer the split choice, the final boxes are float64 (refit).
#if defined(__SSE2__)
struct F4 {
  __m128 v;
};
inline F4 f4(float x, float y, float z, float w) { return {_mm_set_ps(w, z, y, x)}; }
inline F4 f4_min(F4 a, F4 b) { return {_mm_min_ps(a.v, b.v)}; }
inline F4 f4_max(F4 a, F4 b) { return {_mm_max_ps(a.v, b.v)}; }
inline F4 f4_add(F4 a, F4 b) { return {_mm_add_ps(a.v, b.v)}; }
inline F4 f4_sub(F4 a, F4 b) { return {_mm_sub_ps(a.v, b.v)}; }
inline float f4_lane(F4 a, int i) {
  alignas(16) float t[4];
  _mm_store_ps(t, a.v);
  return t[i];
}
#else
struct F4 {
  float v[4];
};
inline F4 f4(float x, float y, float z, float w) { return {{x, y, z, w}}; }
inline F4 f4_min(F4 a, F4 b) { return {{std::min(a.v[0], b.v[0]), std::min(a.v[1], b.v[1]), std::min(a.v[2], b.v[2]), std::min(a.v[3], b.v[3])}}; }
inline F4 f4_max(F4 a, F4 b) { return {{std::max(a.v[0], b.v[0]), std::max(a.v[1], b.v[1]), std::max(a.v[2], b.v[2]), std::max(a.v[3], b.v[3])}}; }
inline F4 f4_add(F4 a, F4 b) { return {{a.v[0] + b.v[0], a.v[1] + b.v[1], a.v[2] + b.v[2], a.v[3] + b.v[3]}}; }
inline F4 f4_sub(F4 a, F4 b) { return {{a.v[0] - b.v[0], a.v[1] - b.v[1], a.v[2] - b.v[2], a.v[3] - b.v[3]}}; }
inline float f4_lane(F4 a, int i) { return a.v[i]; }
#endif

constexpr float kInf = std::numeric_limits<float>::infinity();

// Build-time primitive: float box of one triangle; lane 3 is unused by the build.
struct PrimRef {
  F4 lo, hi;
};

struct Bounds {
  F4 lo = f4(kInf, kInf, kInf, kInf), hi = f4(-kInf, -kInf, -kInf, -kInf);
  void grow(F4 l, F4 h) { lo = f4_min(lo, l), hi = f4_max(hi, h); }
  void grow(const Bounds& b) { grow(b.lo, b.hi); }
  float half_area() const {
    const F4 d = f4_sub(hi, lo);
    const float x = f4_lane(d, 0), y = f4_lane(d, 1), z = f4_lane(d, 2);
    return x * y + y * z + z * x;
  }
};

struct Bin {
  Bounds box, cen;  // triangle boxes and centroids (as lo + hi) of the bin
  std::int32_t count = 0;
};

struct BuildTask {
  std::int32_t node, begin, end;
  Bounds cen;  // centroid bounds of refs[begin, end), as lo + hi
};

// Binned SAH (Wald 2007) on the longest axis of the centroid bounds. Returns the split
// position in (begin, end) with the children's centroid bounds, or begin for a leaf.
// `refs` and `ids` are permuted together; `bin` is scratch, one byte per primitive.
std::int32_t split_range(PrimRef* refs, std::int32_t* ids, std::uint8_t* bin,
                         const BuildTask& task, Bounds& left_cen, Bounds& right_cen) {
  const std::int32_t begin = task.begin, end = task.end, n = end - begin;
  const F4 ext4 = f4_sub(task.cen.hi, task.cen.lo);
  int axis = 0;
  float extent = f4_lane(ext4, 0);
  for (int k = 1; k < 3; ++k)
    if (f4_lane(ext4, k) > extent) axis = k, extent = f4_lane(ext4, k);
  if (!(extent > 0.0f)) {  // all centroids coincide: no SAH split exists
    left_cen = right_cen = task.cen;
    return n <= kMaxLeaf ? begin : begin + n / 2;
  }
  // Fewer bins for small nodes: most nodes are small, and their sweep would dominate.
  const int nb = std::min(kBins, std::max(4, n / 4 + 2));
  Bin bins[kBins];
  const float cmin = f4_lane(task.cen.lo, axis);
  const float scale = float(nb) * 0.99999f / extent;
  const float* raw = reinterpret_cast<const float*>(refs);
  for (std::int32_t i = begin; i < end; ++i) {
    const PrimRef& p = refs[i];
    const float c = raw[8 * i + axis] + raw[8 * i + 4 + axis];
    const int b = std::min(std::max(int((c - cmin) * scale), 0), nb - 1);
    bin[i] = std::uint8_t(b);
    Bin& bb = bins[b];
    bb.box.grow(p.lo, p.hi);
    const F4 cc = f4_add(p.lo, p.hi);
    bb.cen.grow(cc, cc);
    ++bb.count;
  }
  // Sweep: right-to-left suffix areas, then left-to-right prefix with the SAH cost.
  float right_area[kBins];
  std::int32_t right_count[kBins];
  Bounds acc;
  std::int32_t cnt = 0;
  for (int b = nb - 1; b > 0; --b) {
    acc.grow(bins[b].box);
    cnt += bins[b].count;
    right_area[b] = acc.half_area();
    right_count[b] = cnt;
  }
  acc.grow(bins[0].box);
  const float node_area = acc.half_area();
  Bounds left;
  cnt = 0;
  float best = std::numeric_limits<float>::infinity();
  int best_bin = -1;
  for (int b = 1; b < nb; ++b) {
    left.grow(bins[b - 1].box);
    cnt += bins[b - 1].count;
    if (cnt == 0 || right_count[b] == 0) continue;
    const float cost = left.half_area() * float(cnt) + right_area[b] * float(right_count[b]);
    if (cost < best) best = cost, best_bin = b;
  }
  if (best_bin < 0) {  // float rounding put every centroid in one bin
    left_cen = right_cen = task.cen;
    return n <= kMaxLeaf ? begin : begin + n / 2;
  }
  if (n <= kMaxLeaf && best + kTraversal * node_area >= node_area * float(n)) return begin;

  left_cen = Bounds();
  right_cen = Bounds();
  for (int b = 0; b < best_bin; ++b) left_cen.grow(bins[b].cen);
  for (int b = best_bin; b < nb; ++b) right_cen.grow(bins[b].cen);
  // Branch-free Lomuto partition: refs[begin, j) are left of the split, refs[j, i) right;
  // the unconditional swap is harmless when refs[i] goes right (both sides stay right),
  // and it avoids a misprediction on every primitive (the side is a coin flip).
  std::int32_t j = begin;
  for (std::int32_t i = begin; i < end; ++i) {
    const bool go_left = bin[i] < best_bin;
    std::swap(refs[i], refs[j]);
    std::swap(ids[i], ids[j]);
    std::swap(bin[i], bin[j]);
    j += go_left;
  }
  return j;
}

// Frustum planes of one beam, relative to the origin: inside iff n . (x - o) >= c, where
// c already includes the outward margin.
struct Frustum {
  double o[3];
  double n[kMaxPlanes][3];
  double c[kMaxPlanes];
  int planes = 0;
  // With a far plane, the box (relative to o, grown by the margin) around the corners of
  // the truncated pyramid: the planes alone pass boxes that lie beside a long, thin
  // frustum near its edges (each plane passes them, no single one culls them).
  bool bounded = false;
  double lo[3], hi[3];
};

inline void sub3(const double* a, const double* b, double* out) {
  out[0] = a[0] - b[0], out[1] = a[1] - b[1], out[2] = a[2] - b[2];
}
inline double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline void cross3(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}
inline bool finite3(const double* a) { return std::isfinite(a[0]) && std::isfinite(a[1]) && std::isfinite(a[2]); }

// The box of the frustum's corners: where the rays through the window corners (rel,
// relative to the origin) meet the near and far planes along the unit axis a (at near = 0
// the origin itself), grown by the margin. Left unbounded when a corner's ray
// does not go forward along a (then the side planes alone bound the frustum).
void bound_frustum(const double (*rel)[3], int k, const double* a, double near, double far, double margin, Frustum& f) {
  double lo[3], hi[3];
  for (int q = 0; q < 3; ++q) lo[q] = std::numeric_limits<double>::infinity(), hi[q] = -lo[q];
  for (int i = 0; i < k; ++i) {
    const double depth = dot3(a, rel[i]);
    if (!(depth > 0.0)) return;
    const double s_near = near / depth, s_far = far / depth;
    for (int q = 0; q < 3; ++q) {
      const double x0 = rel[i][q] * s_near, x1 = rel[i][q] * s_far;
      lo[q] = std::min(lo[q], std::min(x0, x1));
      hi[q] = std::max(hi[q], std::max(x0, x1));
    }
  }
  for (int q = 0; q < 3; ++q) f.lo[q] = lo[q] - margin, f.hi[q] = hi[q] + margin;
  f.bounded = true;
}

// Builds beam b's frustum; returns an error message, empty when the beam is valid.
std::string make_frustum(const BeamBatch& beams, std::int64_t b, const double scene_center[3],
                         double scene_radius, Frustum& f) {
  const int k = beams.k;
  const double* o = beams.origins + 3 * b;
  const double* w = beams.windows + 3 * k * b;
  if (!finite3(o)) return "origins contains NaN or infinite values";
  for (int i = 0; i < k; ++i)
    if (!finite3(w + 3 * i)) return "windows contains NaN or infinite values";
  std::memcpy(f.o, o, sizeof f.o);
  f.bounded = false;
  double rel[kMaxWindowCorners][3];
  for (int i = 0; i < k; ++i) sub3(w + 3 * i, o, rel[i]);

  double d[3];
  sub3(scene_center, o, d);
  const double margin = kMarginScale * (std::sqrt(dot3(d, d)) + scene_radius);

  // Side planes (paper §4.1: the beam is the pyramid from the origin through the window).
  // m_i = (w_{i+1} - w_i) x (w_i - o) avoids the cancellation of (w_i - o) x (w_{i+1} - o)
  // for tiny (pixel) beams whose corner directions are nearly parallel. The window must be
  // convex as seen from o: a reflex corner would make the planes' intersection smaller
  // than the cone through the window, and the query would no longer be conservative.
  // Corners on a neighbouring side's plane (collinear corners) only add a redundant plane.
  static const char* kNotConvex =
      "windows must be a convex polygon, counter-clockwise as seen from the origin, with distinct corners";
  double dist[kMaxWindowCorners];
  for (int i = 0; i < k; ++i) dist[i] = std::sqrt(dot3(rel[i], rel[i]));
  for (int i = 0; i < k; ++i) {
    const int j = (i + 1) % k;
    double e[3], m[3];
    sub3(w + 3 * j, w + 3 * i, e);
    cross3(e, rel[i], m);
    const double len = std::sqrt(dot3(m, m));
    if (!(len > 0.0)) return kNotConvex;
    for (int q = 0; q < 3; ++q) m[q] /= len;
    bool strictly_inside = false, reflex = false;
    for (int t = 0; t < k; ++t) {  // the corners off this side (masked, not skipped: no branch)
      const bool other = (t != i) & (t != j);
      const double s = dot3(m, rel[t]);
      reflex |= other & (s < -kConvexTolerance * dist[t]);
      strictly_inside |= other & (s > kConvexTolerance * dist[t]);
    }
    if (reflex) return kNotConvex;
    if (!strictly_inside) return kNotConvex;  // flat as seen from o: the cone has no interior
    std::memcpy(f.n[i], m, sizeof m);
    f.c[i] = -margin;
  }
  f.planes = k;

  const double near = beams.near ? beams.near[b] : 0.0;
  const double far = beams.far ? beams.far[b] : std::numeric_limits<double>::infinity();
  if (std::isnan(near) || std::isinf(near)) return "near contains NaN or infinite values";
  if (std::isnan(far) || far == -std::numeric_limits<double>::infinity()) return "far contains NaN or -inf";
  if (near < 0.0) return "near must be >= 0";
  if (!(far > near)) return "far must be greater than near";
  const bool has_near = near > 0.0, has_far = std::isfinite(far);
  if (has_near || has_far) {
    double a[3];
    if (beams.axes) {
      std::memcpy(a, beams.axes + 3 * b, sizeof a);
      if (!finite3(a)) return "axes contains NaN or infinite values";
    } else {
      a[0] = a[1] = a[2] = 0.0;
      for (int i = 0; i < k; ++i)
        for (int q = 0; q < 3; ++q) a[q] += rel[i][q];
    }
    const double len = std::sqrt(dot3(a, a));
    if (!(len > 0.0)) return "axes must be non-zero";
    for (int q = 0; q < 3; ++q) a[q] /= len;
    if (has_near) {
      std::memcpy(f.n[f.planes], a, sizeof a);
      f.c[f.planes++] = near - margin;
    }
    if (has_far) {
      for (int q = 0; q < 3; ++q) f.n[f.planes][q] = -a[q];
      f.c[f.planes++] = -far - margin;
      bound_frustum(rel, k, a, near, far, margin, f);
    }
  }
  // The horizon, where a plane is left (a window of 62 corners with near and far has
  // none: the query is then only looser).
  if (beams.horizons && f.planes < kMaxPlanes) {
    const double* n = beams.horizons + 3 * b;
    if (!finite3(n)) return "horizons contains NaN or infinite values";
    std::memcpy(f.n[f.planes], n, sizeof f.n[f.planes]);
    f.c[f.planes++] = -margin;
  }
  return std::string();
}

// Box against the planes in `mask`: false if it lies outside one of them; otherwise
// `mask` loses the planes the whole box is inside (they cannot cull anything below).
inline bool box_test(const SceneBvhNode& node, const Frustum& f, std::uint64_t& mask) {
  double lo[3], hi[3];
  sub3(node.lo, f.o, lo);
  sub3(node.hi, f.o, hi);
  if (f.bounded && (lo[0] > f.hi[0] || lo[1] > f.hi[1] || lo[2] > f.hi[2] || hi[0] < f.lo[0] || hi[1] < f.lo[1] ||
                    hi[2] < f.lo[2]))
    return false;
  std::uint64_t m = mask;
  while (m) {
    const int i = __builtin_ctzll(m);
    m &= m - 1;
    const double* n = f.n[i];
    const double a0 = n[0] * lo[0], b0 = n[0] * hi[0];
    const double a1 = n[1] * lo[1], b1 = n[1] * hi[1];
    const double a2 = n[2] * lo[2], b2 = n[2] * hi[2];
    const double smax = std::max(a0, b0) + std::max(a1, b1) + std::max(a2, b2);
    if (smax < f.c[i]) return false;
    const double smin = std::min(a0, b0) + std::min(a1, b1) + std::min(a2, b2);
    if (smin >= f.c[i]) mask &= ~(std::uint64_t(1) << i);
  }
  return true;
}

// Both children of an inner node against the planes in `mask`, as box_test tests each:
// bit k of the result is set when child k passes, and masks[k] then lacks the planes
// child k lies wholly inside. With SSE2 the two children are the two lanes of the same
// float64 operations, in box_test's order, so the answers are box_test's (max/min differ
// only in the sign of a zero, which no comparison sees): half the instructions.
#if defined(__SSE2__)
// The frustum with every value in both lanes, made once per query.
struct PairFrustum {
  __m128d o[3], lo[3], hi[3];
  __m128d n[kMaxPlanes][3], c[kMaxPlanes];
  bool bounded;
  explicit PairFrustum(const Frustum& f) : bounded(f.bounded) {
    for (int k = 0; k < 3; ++k) {
      o[k] = _mm_set1_pd(f.o[k]);
      lo[k] = _mm_set1_pd(f.lo[k]);
      hi[k] = _mm_set1_pd(f.hi[k]);
    }
    for (int i = 0; i < f.planes; ++i) {
      for (int k = 0; k < 3; ++k) n[i][k] = _mm_set1_pd(f.n[i][k]);
      c[i] = _mm_set1_pd(f.c[i]);
    }
  }
};

inline unsigned pair_test(const SceneBvhChildBoxes& p, const PairFrustum& f, std::uint64_t mask,
                          std::uint64_t masks[2]) {
  masks[0] = masks[1] = mask;
  __m128d lo[3], hi[3];
  for (int k = 0; k < 3; ++k) {
    lo[k] = _mm_sub_pd(_mm_loadu_pd(p.lo[k]), f.o[k]);
    hi[k] = _mm_sub_pd(_mm_loadu_pd(p.hi[k]), f.o[k]);
  }
  unsigned alive = 3;
  if (f.bounded) {
    __m128d beyond = _mm_setzero_pd();
    for (int k = 0; k < 3; ++k)
      beyond = _mm_or_pd(beyond, _mm_or_pd(_mm_cmpgt_pd(lo[k], f.hi[k]), _mm_cmplt_pd(hi[k], f.lo[k])));
    alive &= ~unsigned(_mm_movemask_pd(beyond));
    if (!alive) return 0;
  }
  std::uint64_t m = mask;
  while (m) {
    const int i = __builtin_ctzll(m);
    m &= m - 1;
    __m128d a[3], b[3];
    for (int k = 0; k < 3; ++k) {
      a[k] = _mm_mul_pd(f.n[i][k], lo[k]);
      b[k] = _mm_mul_pd(f.n[i][k], hi[k]);
    }
    const __m128d smax = _mm_add_pd(_mm_add_pd(_mm_max_pd(a[0], b[0]), _mm_max_pd(a[1], b[1])), _mm_max_pd(a[2], b[2]));
    alive &= ~unsigned(_mm_movemask_pd(_mm_cmplt_pd(smax, f.c[i])));
    if (!alive) return 0;
    const __m128d smin = _mm_add_pd(_mm_add_pd(_mm_min_pd(a[0], b[0]), _mm_min_pd(a[1], b[1])), _mm_min_pd(a[2], b[2]));
    const unsigned inside = unsigned(_mm_movemask_pd(_mm_cmpge_pd(smin, f.c[i])));
    const std::uint64_t keep = ~(std::uint64_t(1) << i);
    masks[0] &= (inside & 1) ? keep : ~std::uint64_t(0);
    masks[1] &= (inside & 2) ? keep : ~std::uint64_t(0);
  }
  return alive;
}
#else
struct PairFrustum {
  const Frustum& f;
  explicit PairFrustum(const Frustum& frustum) : f(frustum) {}
};

inline unsigned pair_test(const SceneBvhChildBoxes& p, const PairFrustum& pf, std::uint64_t mask,
                          std::uint64_t masks[2]) {
  unsigned alive = 0;
  for (int k = 0; k < 2; ++k) {
    SceneBvhNode child{};
    for (int q = 0; q < 3; ++q) child.lo[q] = p.lo[q][k], child.hi[q] = p.hi[q][k];
    masks[k] = mask;
    if (box_test(child, pf.f, masks[k])) alive |= 1u << k;
  }
  return alive;
}
#endif

// Exact (up to the margin) triangle-vs-frustum test: clip the triangle by every plane
// it straddles; it meets the frustum iff something is left.
bool triangle_test(const double* t, const Frustum& f, std::uint64_t mask) {
  double poly[3 + kMaxPlanes][3], next[3 + kMaxPlanes][3];
  for (int j = 0; j < 3; ++j) sub3(t + 3 * j, f.o, poly[j]);
  std::uint64_t straddle = 0;
  std::uint64_t m = mask;
  unsigned inside_all = 7;  // bit j: corner j is inside every plane so far
  bool outside = false;     // wholly outside some plane
  // Every plane, without an exit on the first that culls: most triangles tested pass
  // (they lie in a leaf the frustum meets), and the exit was a mispredicted branch.
  while (m) {
    const int i = __builtin_ctzll(m);
    m &= m - 1;
    const double c = f.c[i];
    const unsigned in = unsigned(dot3(f.n[i], poly[0]) >= c) | unsigned(dot3(f.n[i], poly[1]) >= c) << 1 |
                        unsigned(dot3(f.n[i], poly[2]) >= c) << 2;
    outside |= in == 0;
    straddle |= std::uint64_t(in != 7) << i;
    inside_all &= in;
  }
  if (outside) return false;
  // A corner inside every plane survives every clip below (each keeps the points with
  // n . p - c >= 0, the same test): the triangle meets the frustum.
  if (inside_all) return true;
  int count = 3;
  while (straddle) {
    const int i = __builtin_ctzll(straddle);
    straddle &= straddle - 1;
    const double* n = f.n[i];
    const double c = f.c[i];
    int out = 0;
    double sp = dot3(n, poly[count - 1]) - c;
    const double* p = poly[count - 1];
    for (int v = 0; v < count; ++v) {
      const double* q = poly[v];
      const double sq = dot3(n, q) - c;
      if ((sp >= 0.0) != (sq >= 0.0)) {
        const double u = sp / (sp - sq);
        for (int a = 0; a < 3; ++a) next[out][a] = p[a] + u * (q[a] - p[a]);
        ++out;
      }
      if (sq >= 0.0) {
        std::memcpy(next[out], q, sizeof next[out]);
        ++out;
      }
      p = q;
      sp = sq;
    }
    if (out == 0) return false;
    std::memcpy(poly, next, sizeof(double) * 3 * out);
    count = out;
  }
  return true;
}

// Appends the triangles meeting frustum f (less those `cull` leaves out) in traversal order.
// The stack holds nodes whose boxes passed (with the planes left to test below them):
// an inner node tests its two children together (pair_test) before pushing them. Depth
// first, left before right; the stack never holds more than the tree's depth + 1.
void traverse(const std::vector<SceneBvhNode>& nodes, const std::vector<SceneBvhChildBoxes>& child_boxes, int depth,
              const std::vector<std::int32_t>& prim, const std::vector<double>& tri, const Frustum& f,
              const BehindCull* cull, std::vector<std::int64_t>& hits, SceneBvhScratch& scratch,
              const NodeFilter* filter) {
  const bool culling = cull && cull->mesh && cull->drops;
  std::uint64_t root_mask = f.planes == 64 ? ~std::uint64_t(0) : (std::uint64_t(1) << f.planes) - 1;
  if (!box_test(nodes[0], f, root_mask)) return;
  const PairFrustum pf(f);
  // depth + 1 entries at most, and the pushes below write one past the top.
  if (scratch.stack.size() < std::size_t(depth) + 3) scratch.stack.resize(std::size_t(depth) + 3);
  std::pair<std::int32_t, std::uint64_t>* const stack = scratch.stack.data();
  std::size_t top = 0;
  stack[top++] = {0, root_mask};
  while (top > 0) {
    const auto [ni, mask] = stack[--top];
    const SceneBvhNode& node = nodes[ni];
    if (filter) {
      const NodeFilter::Verdict verdict = filter->classify(filter->context, ni);
      if (verdict == NodeFilter::kLeaveOut) continue;
      if (verdict == NodeFilter::kTake) {
        filter->taken->push_back(ni);
        continue;
      }
    }
    if (node.count == 0) {
      std::uint64_t masks[2];
      const unsigned pass = pair_test(child_boxes[std::size_t(node.first) >> 1], pf, mask, masks);
      // Stores and adds, not branches on the tests (data).
      stack[top] = {node.first + 1, masks[1]};
      top += (pass >> 1) & 1;
      stack[top] = {node.first, masks[0]};
      top += pass & 1;
      continue;
    }
    for (std::int32_t s = node.first; s < node.first + node.count; ++s) {
      const double* t = tri.data() + 9 * std::size_t(s);
      if (culling) {
        const std::int64_t m = cull->mesh[prim[s]];
        if (m != 0 && face_side(t, f.o) == (m > 0 ? -1 : 1) && cull->drops(cull->context, m < 0 ? -m : m)) continue;
      }
      if (!mask || triangle_test(t, f, mask)) hits.push_back(prim[s]);
    }
  }
}

}  // namespace

std::string SceneBvh::query_one(const BeamBatch& beam, const BehindCull* cull, std::vector<std::int64_t>& hits,
                                SceneBvhScratch& scratch, const NodeFilter* filter) const {
  if (beam.count != 1 || beam.k < 3 || beam.k > kMaxWindowCorners) return "query_one needs one beam of 3 to 62 corners";
  if (nodes_.empty()) return "query on a scene BVH that was never built";
  Frustum f;
  std::string err = make_frustum(beam, 0, center_, radius_, f);
  if (err.empty()) traverse(nodes_, child_boxes_, depth_, prim_, tri_, f, cull, hits, scratch, filter);
  return err;
}

bool SceneBvh::frustum_meets_box(const BeamBatch& beam, const double* lo, const double* hi) const {
  if (beam.count != 1 || beam.k < 3 || beam.k > kMaxWindowCorners || nodes_.empty()) return true;
  Frustum f;
  if (!make_frustum(beam, 0, center_, radius_, f).empty()) return true;
  SceneBvhNode box{};
  std::copy(lo, lo + 3, box.lo);
  std::copy(hi, hi + 3, box.hi);
  std::uint64_t mask = f.planes == 64 ? ~std::uint64_t(0) : (std::uint64_t(1) << f.planes) - 1;
  return box_test(box, f, mask);
}

void SceneBvh::segment_leaves(const double* origin, const double* dir, double tmax, double margin,
                              std::vector<std::int64_t>& out, SceneBvhScratch& scratch) const {
  if (nodes_.empty()) return;
  auto meets = [&](const SceneBvhNode& node) { return segment_meets_box(node.lo, node.hi, margin, origin, dir, tmax); };
  auto& stack = scratch.stack;
  stack.clear();
  stack.emplace_back(0, 0);
  while (!stack.empty()) {
    const std::int32_t ni = stack.back().first;
    stack.pop_back();
    const SceneBvhNode& node = nodes_[ni];
    if (!meets(node)) continue;
    if (node.count == 0) {
      stack.emplace_back(node.first + 1, 0);
      stack.emplace_back(node.first, 0);
      continue;
    }
    for (std::int32_t s = node.first; s < node.first + node.count; ++s) out.push_back(prim_[s]);
  }
}

void SceneBvh::build(const double* triangles, std::int64_t n) {
  if (n < 1) throw std::invalid_argument("triangles must not be empty");
  if (n > std::int64_t(std::numeric_limits<std::int32_t>::max() / 2))
    throw std::invalid_argument("too many triangles for the scene BVH");
  const std::int32_t count = std::int32_t(n);
  // Scratch left uninitialised (every entry is written below): no extra pass over memory.
  std::unique_ptr<PrimRef[]> refs(new PrimRef[count]);
  std::unique_ptr<std::uint8_t[]> bin(new std::uint8_t[count]);
  std::vector<std::int32_t> ids(count);
  BuildTask root{0, 0, count, Bounds()};
  double nan_probe = 0.0;
  for (std::int32_t t = 0; t < count; ++t) {
    const double* v = triangles + 9 * std::int64_t(t);
    float lo[3], hi[3];
    for (int k = 0; k < 3; ++k) {
      const double a = v[k], b = v[3 + k], c = v[6 + k];
      nan_probe += (a - a) + (b - b) + (c - c);  // NaN exactly when a value is NaN or inf
      lo[k] = float(std::min(a, std::min(b, c)));
      hi[k] = float(std::max(a, std::max(b, c)));
    }
    refs[t].lo = f4(lo[0], lo[1], lo[2], 0.0f);
    refs[t].hi = f4(hi[0], hi[1], hi[2], 0.0f);
    const F4 c = f4_add(refs[t].lo, refs[t].hi);
    root.cen.grow(c, c);
    ids[t] = t;
  }
  if (nan_probe != 0.0) throw std::invalid_argument("triangles contains NaN or infinite values");

  nodes_.clear();
  nodes_.reserve(std::size_t(2) * count);
  nodes_.push_back(SceneBvhNode{});
  std::vector<BuildTask> stack{root};
  while (!stack.empty()) {
    const BuildTask task = stack.back();
    stack.pop_back();
    Bounds lc, rc;
    const std::int32_t mid =
        task.end - task.begin > kLeafDirect ? split_range(refs.get(), ids.data(), bin.get(), task, lc, rc) : task.begin;
    if (mid == task.begin) {
      nodes_[task.node].first = task.begin;
      nodes_[task.node].count = task.end - task.begin;
      continue;
    }
    const std::int32_t left = std::int32_t(nodes_.size());
    nodes_.push_back(SceneBvhNode{});
    nodes_.push_back(SceneBvhNode{});
    nodes_[task.node].first = left;
    nodes_[task.node].count = 0;
    stack.push_back({left + 1, mid, task.end, rc});
    stack.push_back({left, task.begin, mid, lc});
  }
  prim_ = std::move(ids);
  tri_.resize(std::size_t(9) * count);
  depth_ = depth();
  refit(triangles, n);
}

void SceneBvh::refit(const double* triangles, std::int64_t n) {
  if (n != num_triangles())
    throw std::invalid_argument("refit needs as many triangles as the build (" + std::to_string(num_triangles()) +
                                "), got " + std::to_string(n));
  // Gather into slot order so that leaves read contiguous memory at query time; x - x is
  // NaN exactly for NaN and infinite x, so one accumulator checks finiteness.
  double nan_probe = 0.0;
  for (std::size_t s = 0; s < prim_.size(); ++s) {
    const double* src = triangles + 9 * std::int64_t(prim_[s]);
    double* dst = tri_.data() + 9 * s;
    for (int q = 0; q < 9; ++q) {
      dst[q] = src[q];
      nan_probe += src[q] - src[q];
    }
  }
  if (nan_probe != 0.0) throw std::invalid_argument("triangles contains NaN or infinite values");
  // Children follow their parents in the array, so one reverse sweep is bottom-up.
  for (std::size_t i = nodes_.size(); i-- > 0;) {
    SceneBvhNode& node = nodes_[i];
    if (node.count > 0) {
      const double* v = tri_.data() + 9 * std::size_t(node.first);
      for (int k = 0; k < 3; ++k) node.lo[k] = node.hi[k] = v[k];
      for (std::int32_t t = 0; t < node.count; ++t, v += 9)
        for (int j = 0; j < 3; ++j)
          for (int k = 0; k < 3; ++k) {
            node.lo[k] = std::min(node.lo[k], v[3 * j + k]);
            node.hi[k] = std::max(node.hi[k], v[3 * j + k]);
          }
    } else {
      const SceneBvhNode& a = nodes_[node.first];
      const SceneBvhNode& b = nodes_[node.first + 1];
      for (int k = 0; k < 3; ++k) {
        node.lo[k] = std::min(a.lo[k], b.lo[k]);
        node.hi[k] = std::max(a.hi[k], b.hi[k]);
      }
    }
  }
  child_boxes_.resize(nodes_.size() / 2);
  for (std::size_t p = 0; p < child_boxes_.size(); ++p)
    for (int c = 0; c < 2; ++c) {
      const SceneBvhNode& child = nodes_[2 * p + 1 + std::size_t(c)];
      for (int k = 0; k < 3; ++k) {
        child_boxes_[p].lo[k][c] = child.lo[k];
        child_boxes_[p].hi[k][c] = child.hi[k];
      }
    }
  double radius2 = 0.0;
  for (int k = 0; k < 3; ++k) {
    center_[k] = 0.5 * (nodes_[0].lo[k] + nodes_[0].hi[k]);
    const double h = 0.5 * (nodes_[0].hi[k] - nodes_[0].lo[k]);
    radius2 += h * h;
  }
  radius_ = std::sqrt(radius2);
}

int SceneBvh::depth() const {
  if (nodes_.empty()) return 0;
  std::vector<int> d(nodes_.size(), 1);
  int best = 1;
  for (std::size_t i = 0; i < nodes_.size(); ++i) {
    best = std::max(best, d[i]);
    if (nodes_[i].count == 0) d[nodes_[i].first] = d[nodes_[i].first + 1] = d[i] + 1;
  }
  return best;
}

void SceneBvh::query(const BeamBatch& beams, FrustumHits& out) const {
  if (beams.count < 0) throw std::invalid_argument("negative beam count");
  if (beams.k < 3 || beams.k > kMaxWindowCorners)
    throw std::invalid_argument("windows must have between 3 and " + std::to_string(kMaxWindowCorners) +
                                " corners, got " + std::to_string(beams.k));
  if (nodes_.empty()) throw std::invalid_argument("query on a scene BVH that was never built");

  const std::int64_t chunks = (beams.count + kBeamChunk - 1) / kBeamChunk;
  std::vector<std::vector<std::int64_t>> chunk_hits(chunks), chunk_counts(chunks);
  std::vector<std::string> chunk_error(chunks);
  std::vector<std::int64_t> chunk_bad(chunks, -1);

#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(dynamic, 1) if (beams.count >= kSerialBelowBeams)
#endif
  for (std::int64_t ch = 0; ch < chunks; ++ch) {
    SceneBvhScratch scratch;
    Frustum f;
    // Local vectors, moved out at the end: neighbouring chunks run on other threads, and
    // pushing into chunk_hits[ch] directly would write to a shared cache line.
    std::vector<std::int64_t> hits, counts;
    const std::int64_t b1 = std::min(beams.count, (ch + 1) * kBeamChunk);
    for (std::int64_t b = ch * kBeamChunk; b < b1; ++b) {
      std::string err = make_frustum(beams, b, center_, radius_, f);
      if (!err.empty()) {
        chunk_error[ch] = std::move(err);
        chunk_bad[ch] = b;
        break;
      }
      const std::size_t start = hits.size();
      traverse(nodes_, child_boxes_, depth_, prim_, tri_, f, nullptr, hits, scratch, nullptr);
      std::sort(hits.begin() + std::ptrdiff_t(start), hits.end());
      counts.push_back(std::int64_t(hits.size() - start));
    }
    chunk_hits[ch] = std::move(hits);
    chunk_counts[ch] = std::move(counts);
  }

  for (std::int64_t ch = 0; ch < chunks; ++ch)
    if (chunk_bad[ch] >= 0)
      throw std::invalid_argument("beam " + std::to_string(chunk_bad[ch]) + ": " + chunk_error[ch]);

  out.offsets.assign(1, 0);
  out.offsets.reserve(std::size_t(beams.count) + 1);
  std::size_t total = 0;
  for (const auto& h : chunk_hits) total += h.size();
  out.indices.clear();
  out.indices.reserve(total);
  for (std::int64_t ch = 0; ch < chunks; ++ch) {
    out.indices.insert(out.indices.end(), chunk_hits[ch].begin(), chunk_hits[ch].end());
    for (std::int64_t c : chunk_counts[ch]) out.offsets.push_back(out.offsets.back() + c);
  }
}

}  // namespace tv
