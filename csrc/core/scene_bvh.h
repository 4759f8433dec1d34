// Scene BVH: a bounding volume hierarchy over the scene's 3D triangles, answering "which
// triangles meet this beam frustum?" (paper §4.1: a beam only processes the triangles
// inside its frustum; §5.2: shadow beams from shading points to area lights ask the same
// question with other origins and windows).
//
// Build: binned SAH (up to 16 bins on the longest centroid axis, branch-free partition)
// over float copies of the triangle boxes, O(N log N); ranges of <= 4 triangles become
// leaves directly, SAH may stop at <= 8. Nodes live in one flat array, children stored as
// adjacent pairs after their parent. Node boxes are then computed in float64 from the
// triangles by refit(), which optimisation loops also call when vertices move (topology
// kept, boxes updated, O(N)). Measured on the 100k dragon (benchmarks/bench_scene_bvh.py):
// ~7M triangles per CPU second for a build, ~6x that for a refit.
//
// Frustum (one beam): an origin o, a convex window of K >= 3 points w_0..w_{K-1},
// counter-clockwise as seen from o, an axis a (unit after normalisation), and optional
// near and far distances along a. The frustum is
//     { x : m_i . (x - o) >= 0 for every side i,  near <= a . (x - o) <= far },
// with inward side normals m_i = (w_{i+1} - w_i) x (w_i - o) (the plane through o, w_i,
// w_{i+1}); near = 0 means no near plane and far = +inf no far plane (near < 0 and
// far <= near are rejected).
//
// Guarantee (conservative): every triangle that meets the closed frustum is returned.
// Each plane is evaluated with an outward margin delta = 2^-32 R (R bounds |x - o| over
// the scene's bounding box), which dominates the rounding of plane construction and
// evaluation unless a window edge is seen almost edge-on from o. Nodes are culled only when
// their box lies beyond delta outside one plane; leaf triangles are clipped against the
// planes (Sutherland-Hodgman) with the same margin, which is an exact test of
// "triangle meets the frustum dilated by delta". The only false positives are triangles
// that miss the frustum by at most about delta (touching it within rounding).
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "select.h"

namespace tv {

// One node of the flat array. Children of an inner node are `first` and `first + 1`;
// a leaf holds triangles slots [first, first + count) of the BVH's triangle order.
struct SceneBvhNode {
  double lo[3], hi[3];  // box, float64, from the triangles of the subtree
  std::int32_t first;   // leaf: first slot; inner: left child
  std::int32_t count;   // leaf: number of triangles (>= 1); inner: 0
};

// The boxes of an inner node's two children side by side, [axis][child], so that the
// query tests both at once (two float64 lanes). Pair p holds nodes 2p + 1 and 2p + 2:
// children are allocated in pairs after the root.
struct SceneBvhChildBoxes {
  double lo[3][2], hi[3][2];
};

// A batch of beams in plain arrays (row-major, float64).
struct BeamBatch {
  const double* origins = nullptr;  // [B][3]
  const double* windows = nullptr;  // [B][K][3], counter-clockwise as seen from the origin
  const double* axes = nullptr;     // [B][3] or nullptr: the unit direction from origin to window centroid
  const double* near = nullptr;     // [B] or nullptr: distance along the axis, 0 means none
  const double* far = nullptr;      // [B] or nullptr: distance along the axis, +inf means none
  // [B][3] or nullptr: unit normals; the query then keeps only what reaches above the plane
  // through the origin with that normal (to the margin): a shading point's horizon.
  const double* horizons = nullptr;
  std::int64_t count = 0;           // B
  int k = 0;                        // corners per window, 3..kMaxWindowCorners
};

constexpr int kMaxWindowCorners = 62;  // side planes + near + far fit a 64-bit plane mask

// Result of a batch: beam b's triangles are indices[offsets[b] .. offsets[b + 1]),
// ascending original triangle indices.
struct FrustumHits {
  std::vector<std::int64_t> offsets;  // [B + 1]
  std::vector<std::int64_t> indices;  // [M]
};

// Leaves out of one query the faces of chosen closed meshes that the origin sees from
// behind (face_side.h): the far layer of a mesh lying between a shading point and a light
// (shadow_beams.h says when that is exact).
struct BehindCull {
  const std::int64_t* mesh = nullptr;  // [N] per triangle: +m (normals outward), -m (inward), 0: never left out
  // Whether mesh m >= 1 loses its faces seen from behind (asked only for such faces).
  bool (*drops)(const void* context, std::int64_t m) = nullptr;
  const void* context = nullptr;
};

// Lets one query settle whole subtrees (shadow_beams.cpp: the inside of an occluder's
// surface, which needs none of its triangles read). Asked for every node whose box meets
// the frustum, before its children or triangles: kDescend goes on as usual, kLeaveOut
// drops the subtree, kTake appends the node's index to `taken` instead of its triangles.
struct NodeFilter {
  enum Verdict { kDescend = 0, kLeaveOut = 1, kTake = 2 };
  Verdict (*classify)(void* context, std::int32_t node) = nullptr;
  void* context = nullptr;
  std::vector<std::int32_t>* taken = nullptr;
};

// Traversal scratch of one thread (query_one, segment_leaves).
struct SceneBvhScratch {
  std::vector<std::pair<std::int32_t, std::uint64_t>> stack;
};

// Whether the segment origin + t dir, 0 <= t <= tmax, meets the box [lo, hi] grown by
// `margin` on every side (slabs; a zero direction component needs the origin in that slab).
// The three slabs are intersected without an exit per axis: t0 only grows and t1 only
// shrinks, so one test at the end gives the same answer, and the box's place along the
// segment (data, in a tree walk) no longer steers branches.
inline bool segment_meets_box(const double* lo, const double* hi, double margin, const double* origin, const double* dir,
                       double tmax) {
  double t0 = 0.0, t1 = tmax;
  bool outside = false;
  for (int k = 0; k < 3; ++k) {
    const double l = lo[k] - margin - origin[k], h = hi[k] + margin - origin[k];
    if (dir[k] == 0.0) {  // the same for every box of one segment: predictable
      outside |= (l > 0.0) | (h < 0.0);
      continue;
    }
    const double inv = 1.0 / dir[k];
    const double a = l * inv, b = h * inv;
    const bool swap = a > b;
    const double near = swap ? b : a, far = swap ? a : b;
    t0 = max_of(t0, near), t1 = min_of(t1, far);
  }
  return !outside & !(t0 > t1);
}

class SceneBvh {
 public:
  // Build over n triangles ([n][3][3] float64, copied). Throws std::invalid_argument for
  // n < 1, too many triangles, or non-finite coordinates.
  void build(const double* triangles, std::int64_t n);
  // Same triangle count, new coordinates: keeps the topology, recomputes every box.
  void refit(const double* triangles, std::int64_t n);

  // Triangles meeting each beam (see the header comment). Beams run in parallel
  // (OpenMP); the result does not depend on the thread count. Throws
  // std::invalid_argument naming the beam for a non-convex or clockwise window (reflex
  // beyond a 2^-40 angle, repeated corners, or flat as seen from the origin), a zero
  // axis, near < 0 or far <= near, or non-finite values.
  void query(const BeamBatch& beams, FrustumHits& out) const;

  // Beam 0 of `beam` alone, on the calling thread, for callers that run their own loop
  // over beams: its triangles are appended to `hits` in traversal order (not sorted),
  // less those `cull` leaves out (nullptr: none). Returns the error query() would throw
  // for this beam, or an empty string. `filter` (nullptr: none) may settle subtrees.
  std::string query_one(const BeamBatch& beam, const BehindCull* cull, std::vector<std::int64_t>& hits,
                        SceneBvhScratch& scratch, const NodeFilter* filter = nullptr) const;

  // Whether the box [lo, hi] passes the frustum test of beam 0 of `beam` as a node's box
  // would in query_one (planes with the query's margin): when it does not, no triangle
  // inside the box is among that query's hits. A beam query_one refuses meets every box.
  bool frustum_meets_box(const BeamBatch& beam, const double* lo, const double* hi) const;

  // Appends the triangles of every leaf whose box, grown by `margin` on every side, meets
  // the segment origin + t dir, 0 <= t <= tmax: every triangle that passes within `margin`
  // of the segment, and others (callers test them exactly).
  void segment_leaves(const double* origin, const double* dir, double tmax, double margin,
                      std::vector<std::int64_t>& out, SceneBvhScratch& scratch) const;

  // Radius of a ball around the scene's box centre that holds the whole scene.
  double scene_radius() const { return radius_; }
  const double* scene_center() const { return center_; }

  std::int64_t num_triangles() const { return std::int64_t(prim_.size()); }
  const std::vector<SceneBvhNode>& nodes() const { return nodes_; }
  // Original triangle index of every slot.
  const std::vector<std::int32_t>& order() const { return prim_; }
  int depth() const;

 private:
  std::vector<SceneBvhNode> nodes_;
  std::vector<SceneBvhChildBoxes> child_boxes_;  // refit() fills it from nodes_
  int depth_ = 0;                               // depth(), kept from the build
  std::vector<std::int32_t> prim_;  // slot -> original triangle index
  std::vector<double> tri_;         // [n][9] triangles in slot order
  double center_[3] = {0.0, 0.0, 0.0}, radius_ = 0.0;  // of the root box (refit)
};

}  // namespace tv
