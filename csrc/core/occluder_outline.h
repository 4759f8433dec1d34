// The outline of a subtraction beam's occluders (csrc/core/shadow_beams.cpp): which of
// their edges can bound the occluders' union, and the point test that tells, for a piece
// of light whose interior no such edge crosses, whether the union covers it.
//
// Why it is exact. Take the occluders that are whole faces (not clipped by the near
// plane) with corners inside the guard box and a nonzero winding after rounding: the
// "regular" ones. A point inside an edge whose two faces are regular occluders projected
// with the same winding is covered on both sides (the two triangles lie on opposite sides
// of their shared edge, and shared corners round to the same fixed-point corner: equal
// positions give equal projections). A corner all of whose edges are such is covered all
// round: consecutive faces of its fan turn the same way, and the fan closes, so it sweeps
// a whole number (>= 1) of turns. So every point of the regular occluders' union lies,
// if on its boundary, on an edge that has no such partner ("cut edge"): a boundary,
// non-manifold or inconsistently wound edge (neighbour -1), a partner that is not a
// regular occluder of this beam (clipped by the near plane, the light, behind it, seen
// edge-on, outside the guard box), or one wound the other way (the outline seen from the
// point). A partner whose projection misses the window is harmless: the shared edge then
// lies outside the window, and the light lies strictly inside it.
// Cut along every cut edge (Vectorizer::cut_along) and no piece of light has the union's
// boundary inside it: it lies wholly inside the union, and then some regular occluder
// covers any point inside it (a closed triangle: the point may lie on an inner edge), or
// wholly outside. The other occluders are cut out as usual (Vectorizer::subtract). The
// engine rounds its cuts, so the classification of a piece a rounding unit wide is only
// as good as the cut itself.
#pragma once

#include <cstdint>
#include <vector>

#include "fixed_point.h"
#include "convex_polygon.h"

namespace tv {

// A regular occluder in fixed point times 3 (so that the centroid of three ring corners,
// times 3, is an integer point too), with its bounding box and winding.
struct CoverTriangle {
  Point c[3];
  i64 x0, y0, x1, y1;
  int winding;
  // Closed triangle: a point on its edge counts.
  // Bitwise operators, not branches: which triangles hold a point is data (the box test's
  // || was the shadow beams' most mispredicted branch, a million times in a 64^2 render).
  bool covers(const Point& q) const {
    if ((q.x < x0) | (q.x > x1) | (q.y < y0) | (q.y > y1)) return false;
    return !((winding * orient(c[0], c[1], q) < 0) | (winding * orient(c[1], c[2], q) < 0) |
             (winding * orient(c[2], c[0], q) < 0));
  }
};

// The cover triangle of rounded corners with their (nonzero) winding.
CoverTriangle cover_triangle(const Point* corners, int winding);

// Winding (+1 / -1) of a projected triangle (x, y, depth rows) with its corners rounded as
// the engine rounds them (`corners`), or 0: degenerate after rounding, or reaching past the
// guard box (the engine clips it in double first, so its corners are not these).
int fixed_winding(const double* xyz, Point* corners);

// The beam's pieces as occluder_outline sees them.
struct OutlineInput {
  std::int64_t num_faces = 0;
  const std::int64_t* neighbors = nullptr;   // [F][3]: the face across edge j (corner j -> j + 1), or -1
  const std::int64_t* face = nullptr;        // [n]: the face each piece comes from
  const char* whole_occluder = nullptr;      // [n]: an occluder piece that is its whole face
  const double* xyz = nullptr;               // [n][3][3]: projected corners (x, y, depth)
  std::size_t count = 0;                     // n
  const std::vector<std::int64_t>* missed = nullptr;  // whole faces whose projection misses the window
  // Faces that are regular occluders of the beam without being pieces (settled_nodes.h):
  // settled(context, face) is their winding, 0 for other faces; nullptr: none.
  int (*settled)(const void* context, std::int64_t face) = nullptr;
  const void* settled_context = nullptr;
};

struct OccluderOutline {
  std::vector<char> regular;               // [n]: a regular occluder (in `cover`)
  std::vector<unsigned char> cut_edges;    // [n]: bit e set: edge e is a cut edge (regular pieces only)
  std::vector<CoverTriangle> cover;        // every regular occluder
  // Scratch of occluder_outline, kept with its output (one per thread) and not in
  // thread_locals: in a shared library every use of one was a call to find it (2M calls
  // on a 64^2 render's beams; binding a reference once did not stop the compiler).
  std::vector<std::int32_t> slot;  // [faces]: face -> its regular piece, -1 outside calls
  std::vector<signed char> winding;
  std::vector<Point> corners;
};

void occluder_outline(const OutlineInput& in, OccluderOutline& out);

// Three times a point well inside a convex counter-clockwise ring of positive area (see
// the .cpp); false if the corners lie on one line.
bool interior_point3(const Ring& r, Point& q);

// The cover triangles bucketed by a grid of cells over a box (fixed point times 3), for
// many point tests per beam: a piece of light left is tested against the triangles of
// its point's cell only.
class CoverGrid {
 public:
  void build(const std::vector<CoverTriangle>& cover, i64 x0, i64 y0, i64 x1, i64 y1);
  bool covers(const Point& q) const;

 private:
  const std::vector<CoverTriangle>* cover_ = nullptr;
  i64 x0_ = 0, y0_ = 0, cell_w_ = 1, cell_h_ = 1;
  int cells_ = 1;
  std::vector<std::int32_t> start_, items_;  // CSR: the triangles of cell k are items_[start_[k] .. start_[k + 1])
  std::vector<std::int32_t> everywhere_;     // triangles spanning so many cells that every query reads them
  struct Span {
    int x0, y0, x1, y1;  // cell range; x0 < 0: in everywhere_
  };
  std::vector<Span> spans_;                  // build's scratch
  std::vector<std::int32_t> fill_;           // build's scratch
};

}  // namespace tv
