// Settled nodes: scene-BVH subtrees that a subtraction shadow beam (shadow_beams.cpp, with
// face neighbours) can answer for without reading their faces.
//
// Why. The outline method (occluder_outline.h) cuts the light only along cut edges, and a
// regular occluder with no cut edge never reaches the engine: it serves only the point
// test, as a cover triangle. A face has no cut edge when it and its three edge neighbours
// are regular occluders wound the same way. Most faces of a closed occluder's near layer
// are like that, in whole subtrees, and projecting, classifying and bucketing them was
// most of a shadowed beam's time (spot cow: 14% of the beams are wholly shadowed, at 3x
// the mean cost).
//
// A node is settled for a beam when bounds kept per node prove, for every face of its
// subtree and every edge neighbour of those faces (the node's "ring"):
//  - the point sees all of them from one side, at least kFacingMargin (an angle) from
//    edge-on (a cone holding their normals and a box holding their corners);
//  - they lie wholly beyond the near plane (whole faces, not clipped) and wholly above
//    the point's horizon (a face below it is no candidate of the beam, shadow_beams.cpp's
//    below_horizon, so the union's outline along its far edges would never be cut);
//  - their projections lie within the engine's guard box;
//  - their projections keep an inradius of at least kMinInradiusUnits fixed-point units,
//    so rounding can neither flatten them nor flip their winding;
//  - none emits light, and every face of the subtree has three edge neighbours.
// Then every face of the subtree is a regular occluder wound as the side (+1: seen from
// the front, counter-clockwise), with a same-wound partner across each edge: no cut edge,
// and a partner for its neighbours outside the subtree. That the ring hides the light
// (lies on the point's side of the light's plane) the beam checks after its query,
// against the plane it derives there (ring_beyond).
//
// The point test then reads the settled subtrees' faces along the test point's ray only
// (covers), projected and rounded exactly as the beam would have: the same cover
// triangles, so the same answers. Faces of a settled subtree that miss the frustum count
// as partners and cover triangles too; they lie outside the window, where neither a cut
// nor a cover changes the light.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "fixed_point.h"
#include "scene_bvh.h"

namespace tv {

// A shadow beam's frame as the beam projects with it: engine x = (u.d / a.d - cx) / hx,
// y likewise with v, depth -1 / a.d, for d = corner - p.
struct BeamView {
  const double* p = nullptr;
  const double* u = nullptr;
  const double* v = nullptr;
  const double* a = nullptr;
  double cx = 0.0, cy = 0.0, hx = 1.0, hy = 1.0, inv_hx = 1.0, inv_hy = 1.0;
  double near = 0.0;
  const double* horizon = nullptr;  // the point's unit normal, or nullptr: no horizon
};

// The projection of a point d relative to the beam's point: engine x, y, and the
// reciprocal depth w = 1 / a.d. One division, reciprocals for the rest (divisions
// dominated the shadow beams' candidate loop); shadow_beams.cpp's pieces use this too,
// and a cover triangle must round exactly as theirs.
inline void project_point(const BeamView& b, const double* d, double& x, double& y, double& w) {
  w = 1.0 / (b.a[0] * d[0] + b.a[1] * d[1] + b.a[2] * d[2]);
  x = ((b.u[0] * d[0] + b.u[1] * d[1] + b.u[2] * d[2]) * w - b.cx) * b.inv_hx;
  y = ((b.v[0] * d[0] + b.v[1] * d[1] + b.v[2] * d[2]) * w - b.cy) * b.inv_hy;
}

// Corners d[j] (relative to the point) into xyz rows (x, y, depth -1 / a.d).
inline void project_corners(const BeamView& b, const double (*d)[3], double (*xyz)[3]) {
  for (int j = 0; j < 3; ++j) {
    double w;
    project_point(b, d[j], xyz[j][0], xyz[j][1], w);
    xyz[j][2] = -w;
  }
}

// A subtree a beam settled: its faces are the BVH slots [begin, end), wound `side`.
struct SettledNode {
  std::int32_t node, begin, end;
  int side;
  i64 x0, y0, x1, y1;  // a box (fixed point times 3) holding the faces' cover triangles
  double margin;       // the point test's world-space slack for the subtree's boxes
};

class SettledNodes {
 public:
  // Per-node bounds for `bvh` (built over `triangles`, [F][3][3]); neighbours [F][3] as
  // in ShadowInputs (-1: none), emitter [F] (>= 0: emits), closed [F] or nullptr.
  void build(const SceneBvh& bvh, const double* triangles, const std::int64_t* neighbors, const std::int64_t* emitter,
             const std::int64_t* closed);

  // The side from which b.p sees every face of the node's ring, at least kFacingMargin
  // from edge-on (+1 front, -1 behind), or 0; `min_cos` is then a lower bound of the
  // cosine between each face's normal and its direction towards (or away from) the point.
  int side(std::int32_t node, const BeamView& b, double& min_cos) const;
  // Whether the ring, seen from `side` with that bound, is whole, in the guard box and
  // wide enough after rounding (the header's conditions but the light's plane).
  bool settles(std::int32_t node, const BeamView& b, double min_cos) const;
  // The closed-mesh value (ShadowInputs::closed) shared by the node's faces, else 0.
  std::int64_t mesh(std::int32_t node) const { return info_[std::size_t(node)].mesh; }
  // Whether the ring lies wholly where side(x) = sign (normal . (x - p) - offset) > tol.
  bool ring_beyond(std::int32_t node, const double* p, const double* normal, double offset, double sign,
                   double tol) const;

  std::int32_t slot_of(std::int64_t face) const { return slot_of_[std::size_t(face)]; }
  SettledNode settled(std::int32_t node, int side, const BeamView& b) const;
  // The winding of face f in the settled list (sorted by begin), or 0 when it is in none.
  static int winding_of(const std::vector<SettledNode>& settled, std::int32_t slot);

  // Whether some face of the settled subtrees, projected and rounded as the beam's pieces
  // are, covers q (fixed point times 3, inside the window) as a cover triangle would.
  // `stack` is the caller's scratch.
  bool covers(const std::vector<SettledNode>& settled, const BeamView& b, const Point& q,
              std::vector<std::int32_t>& stack) const;

 private:
  struct Info {
    double lo[3], hi[3];  // box of the ring's corners
    double axis[3];       // unit axis of a cone holding the ring's unit normals
    double half_angle;    // of that cone, radians
    double cos_half, sin_half;
    double center[3], half_diag;  // of the box
    // Of the ring's corners x, relative to the centre: the range of axis . (x - centre),
    // and the largest distance of x - centre from the axis.
    double along_lo, along_hi, across;
    double min_inradius;  // smallest inradius of a ring face
    std::int64_t mesh;
    bool usable;
  };
  // The farthest a corner of the ring's box lies from p.
  static double ring_reach(const Info& in, const double* p) {
    const double w[3] = {p[0] - in.center[0], p[1] - in.center[1], p[2] - in.center[2]};
    return std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) + in.half_diag;
  }
  const SceneBvh* bvh_ = nullptr;
  const double* triangles_ = nullptr;
  std::vector<Info> info_;
  std::vector<std::int32_t> slot_of_;       // face -> BVH slot
  std::vector<std::int32_t> begin_, end_;   // node -> its slots
};

}  // namespace tv
