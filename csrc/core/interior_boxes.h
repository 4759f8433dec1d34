// Interior boxes: axis-aligned boxes proved to lie inside closed surfaces, and the proof
// they give that a point sees none of a light.
//
// Why. Under a closed occluder most shadow beams are wholly dark (spot cow: 14% of the
// beams), and they were the dearest: about 3x the mean beam, spent cutting the light along
// the occluder's outline to find that nothing is left. A box inside the solid settles
// many of them before any beam is made.
//
// The proof. Let B be a box inside closed surface m (winding number w.r.t. m nonzero all
// over B) and L a light whose faces all lie outside m's bounding box (winding 0). If the
// segment from point p to every corner q_j of L meets B, then so does the segment to
// every point q of L: the points reached through B from p (p + t (b - p), b in B, t >= 1)
// form a convex set, and it holds the corners, so their hull. Along the segment from B to
// q the winding drops to 0, so it crosses a face of m there: every ray from p to the
// light is blocked. The crossing lies beyond B; B keeps a distance of at least
// kNearRatio |q_j - p| from p, so the crossing is at least that fraction of the way to q,
// ten times the beam's near plane (kNearFraction, shadow_beams.h): the beam would have
// seen the blocking face. So the beam's light would be empty (up to sets of measure
// zero: rays along a face's plane), and no beam is made. The argument holds for any
// convex part of the light, so a light face that no one box hides is split at its edge
// midpoints into four, each to be hidden by some box (to depth kLightSplits): near the
// umbra's edge the body's boxes hide different parts of a light.
//
// Finding the boxes (find_interior_boxes): the surface's bounding box is cut into cubic
// cells (kCellsPerSide along its longest side); a cell is free when no face's bounding
// box meets it, and inside when free and a ray along x from its centre crosses the
// surface with nonzero winding. Boxes grow from every other inside cell over inside
// cells, and the ones covering the most cells not yet covered are kept. That
// classification is only a guide: each kept box is then certified on its own, exactly
// as the proof needs it, by no face's bounding box meeting the box (closed comparison)
// and the generalized winding number (sum of the faces' solid angles over 4 pi; an
// integer for a closed surface, so 0.5 from either) at its centre. A box failing either
// is dropped. The box kept is shrunk by kShrink of a cell, far beyond the rounding of
// the segment tests.
#pragma once

#include <cstdint>
#include <vector>

namespace tv {

struct ShadowInputs;

// Row layout of a box table ([M][kInteriorBoxWidth] doubles): the box's lower and upper
// corners, then its surface's bounding box (lower, upper).
constexpr int kInteriorBoxWidth = 12;

// Cells along the longest side of a surface's bounding box, boxes kept per surface, and
// the fewest faces for which a surface gets boxes (a small mesh makes cheap beams).
constexpr int kCellsPerSide = 48;
constexpr int kBoxesPerSurface = 16;
constexpr std::int64_t kMinFacesForBoxes = 64;
constexpr double kShrink = 1e-6;
// Least distance from the point to a box, as a fraction of the distance to the farthest
// light corner.
constexpr double kNearRatio = 1e-3;
// A light face no single box hides is split in four, to this depth, for boxes to hide
// each part (each part is convex, so the proof holds part by part).
constexpr int kLightSplits = 3;

// Boxes for every closed surface (`closed` as in ShadowInputs: +-m for the faces of
// surface m >= 1, 0 for others) of at least kMinFacesForBoxes faces, appended to `out`
// in rows of kInteriorBoxWidth.
void find_interior_boxes(const double* triangles, const std::int64_t* closed, std::int64_t num_faces,
                         std::vector<double>& out);

// The proof above, for the lights of `in` (its emitter faces) and a box table.
class HiddenLights {
 public:
  // `boxes`: [num_boxes][kInteriorBoxWidth]; `by_light`: the faces of each light.
  void build(const ShadowInputs& in, const std::vector<std::vector<std::int64_t>>& by_light, const double* boxes,
             std::int64_t num_boxes);
  // True when a box proves that point p sees no part of light l.
  bool hides(const double* p, std::int64_t l) const;
  // The boxes that may prove anything for p and light l: inside a surface the light's
  // faces stay clear of, and at least kNearRatio of the farthest light corner away.
  void near_boxes(const double* p, std::int64_t l, std::vector<std::int32_t>& out) const;
  // Whether the rays from p through a and through b both pass one of `boxes` (from
  // near_boxes(p, l)): then so does every ray through the segment ab, and each of those
  // that reaches light l is blocked (the proof above). An occluder edge there lies
  // inside the occluders' union wherever the light is: the outline method need not cut
  // along it (shadow_beams.cpp), since no piece of light it would split is lit.
  bool shades(const double* p, const std::vector<std::int32_t>& boxes, const double* a, const double* b) const;
  bool empty() const { return boxes_.empty(); }

 private:
  struct Box {
    double lo[3], hi[3];
  };
  // Whether boxes hide triangle abc from p: one box all of it, or else (to depth
  // kLightSplits) each quarter of it.
  bool hides_triangle(const double* p, const double* a, const double* b, const double* c,
                      const std::vector<std::int32_t>& near_enough, int depth) const;
  std::vector<Box> boxes_;
  std::vector<std::vector<std::int32_t>> usable_;  // per light: boxes whose surface its faces stay clear of
  std::vector<std::vector<double>> corners_;       // per light: its faces' corners, xyz
};

}  // namespace tv
