// Hidden-surface removal in one beam (paper Algorithm 1): triangles are inserted in any
// order into a Visibility BVH of labelled convex polygons; what is left at the end is the
// exact visible partition of the window, with the provenance of every vertex.
//
// Plain structs and std containers only (no torch): the torch glue and the renderers
// drive it, and it can be tested on its own.
#pragma once

#include <cstdint>
#include <utility>
#include <vector>

#include "big_vector.h"
#include "convex_polygon.h"
#include "edge_lines.h"
#include "provenance.h"
#include "vbvh.h"

namespace tv {

struct VectorizeOptions {
  bool split_penetrating = true;  // split overlaps along the line where depth planes meet
  bool merge_convex = false;      // merge same-label, same-triangle neighbours whose union is convex
  bool depth_order = true;        // insert_all goes front to back (fast) instead of in index order
  // In big beams, split the uncovered window into the background grid's cells (along
  // CELL_X / CELL_Y lines, torchvec/provenance.py) so that its pieces stay short. For
  // callers that emit the engine's lines as they are; the pixel and shadow beams map
  // them into another frame, where a constant line of the beam has no record.
  bool split_uncovered = true;
};

// Ragged output, ready to be copied into tensors.
struct VectorizeOutput {
  BigVector<double> xy;              // [V, 2], window units
  BigVector<std::int64_t> offsets;   // [P + 1]
  BigVector<std::int64_t> labels;    // [P], -1 = uncovered window
  BigVector<std::int64_t> triangle;  // [P], -1 = none
  BigVector<std::int64_t> prov;      // [V, 7], torchvec/provenance.py
  void clear() { xy.clear(); offsets.assign(1, 0); labels.clear(); triangle.clear(); prov.clear(); }
};

class Vectorizer {
 public:
  // Window: convex counter-clockwise polygon inside [-1, 1]^2 (validated by the caller).
  // Triangles: [N][3][3] (x, y, depth), smaller depth nearer; labels [N] >= 0.
  void reset(const double* window, int num_corners, const double* triangles, const std::int64_t* labels,
             std::int64_t num_triangles, VectorizeOptions options);
  void insert(std::int64_t triangle);
  // Every triangle: front to back by nearest depth (the fastest order), or in index order
  // when options.depth_order is false. Any order gives the same visible areas.
  void insert_all();
  void emit(VectorizeOutput& out) const;
  // Visible polygons as rings with owner, for callers that post-process in fixed point.
  const Vbvh& tree() const { return tree_; }
  std::int64_t num_triangles() const { return n_; }
  LineRec line(std::int32_t id) const;
  ProvRec prov(std::int32_t id) const;
  // Line id of window edge w and provenance id of window corner w.
  std::int32_t window_line(int w) const { return std::int32_t(3 * n_ + w); }
  // Record a crossing of two lines and return its provenance id.
  std::int32_t add_crossing(std::int32_t line_a, std::int32_t line_b);
  std::int32_t add_line(LineRec l);

  // Subtraction, for shadow beams whose occluders all lie in front of a planar light
  // (csrc/core/shadow_beams.cpp checks that): once the light's faces are inserted, only
  // what is left of them matters. drop_uncovered() removes the uncovered window;
  // subtract(t) then cuts triangle t's outline out of every polygon left, with no depth
  // test, and removes what it covers, so hidden occluders find an emptier tree and a
  // fully occluded light ends with an empty one. Any order gives the same result.
  void drop_uncovered();
  // The light's faces without insertion: right after reset, hangs `count` triangles (at
  // most 8) in place of the uncovered window, each as its rounded polygon clipped to the
  // window, when no two of those overlap (exact separating edges): the polygons that
  // inserting them and drop_uncovered() would leave (a corner two faces share may name
  // the other face's corner there, at the same point), at a fraction of the cost (a
  // shadow beam's light is two triangles that share an edge). Returns false, changing
  // nothing, when two overlap or the tree holds more than the window (grid mode): the
  // caller inserts them.
  bool place_disjoint(const std::int64_t* triangles, std::size_t count);
  void subtract(std::int64_t triangle);
  // Cutting without removing (shadow beams whose occluders have a face-neighbour table):
  // splits every polygon left whose interior the segment of triangle t's edge e crosses
  // (between its rounded corners, e: corner e -> e + 1) along that edge's line, and
  // removes nothing. Once the outline of the occluders' union is cut in, every piece lies
  // wholly inside it or wholly outside, and the caller tells which by a point test. Both
  // corners must lie within the guard box (a corner outside is clipped, not rounded, by
  // subtract): returns false, cutting nothing, when they do not.
  bool cut_along(std::int64_t triangle, int edge);
  bool empty() const { return tree_.leaf_count() == 0; }

 private:
  // Cut lines of triangle t's clipped outline `tri` into w_.cut_a / w_.cut_b (see insert).
  void edge_cuts(std::int32_t t, const Ring& tri);
  // The order in which to cut `host` along the cut lines of edge_cuts, into w_.cut_order:
  // the line with the most of the host outside it first (see there why).
  void order_cuts(const Ring& host);
  // True when `host` and `tri` are apart along one of their edges.
  bool separated_from(const Ring& host, const Ring& tri) const;
  struct Plane {
    double a, b, c, lo, hi;  // z = a x + b y + c, clamped to the triangle's depth range
    double at(double x, double y) const {
      double z = a * x + b * y + c;
      return z < lo ? lo : (z > hi ? hi : z);
    }
  };
  bool fixed_point_polygon(std::int64_t t, Ring& out);
  // Whether triangle t surely meets nothing in the tree (see Vbvh::meets_nothing).
  bool hidden_before_clipping(std::int64_t t) const;
  void maybe_rebuild();
  // False when `poly` surely needed no clipping (it lies inside a rectangular window).
  bool clip_to_window(Ring& poly);
  // The window `win` cut along the background grid's cell boundaries (`cells` per side),
  // each piece clipped to the window, appended to `out`.
  void split_into_cells(const Ring& win, int cells, std::vector<Ring>& out);
  std::int32_t snap(std::int32_t prov, Point& p);
  std::int32_t add_crossing_raw(std::int32_t line_a, std::int32_t line_b);
  std::int32_t line_a_of_last_ = -1, line_b_of_last_ = -1;  // of the last add_crossing, for snap
  bool forced_corner_of_last_ = false;  // one of forced_: snap whatever the distance
  // Crossings of the last classify_against that are a shared corner (ideal_sides), read
  // by add_crossing while the host is split along that cut.
  struct Forced {
    std::int32_t line, corner;
  };
  static constexpr int kMaxForced = 8;
  Forced forced_[kMaxForced];
  int forced_count_ = 0;
  std::int32_t forced_cut_ = -1;
  const double* corner_of(std::int64_t t, int k) const { return tri_ + 9 * t + 3 * k; }
  // Corner k (0..2) of line_a's triangle that is an end of both edges (equal positions,
  // within the guard box), or -1. Both lines must be triangle edges.
  int shared_corner(std::int32_t line_a, std::int32_t line_b) const;
  bool share_edge(std::int32_t a, std::int32_t b);
  double depth_of(std::int32_t owner, const Point& p) const;
  double ring_zmax(std::int32_t owner, const Ring& r) const;
  std::int64_t label_of(std::int32_t owner) const { return owner < 0 ? -1 : labels_[owner]; }

  // A host that the triangle being inserted covers in part, wholly in front: its split
  // waits until the triangle is done (see insert).
  struct Pending {
    std::int32_t leaf, owner;
    Ring overlap;                // the triangle's piece over the host
    std::vector<Ring> residuals;  // what is left of the host
  };
  Pending& next_pending();
  // Appends `rings` (moved from) to `pieces` as polygons of `owner`.
  void append_pieces(std::vector<Ring>& rings, std::int32_t owner, std::vector<VisiblePolygon>& pieces) const;

  // Per-insertion scratch, reused so the hot loop does not allocate (one engine per thread).
  struct Scratch {
    std::vector<Pending> pending;  // the first pending_count are in use
    std::size_t pending_count = 0;
    Ring tri, cur, left, right, front, back;
    std::vector<int> s;
    std::vector<i128> c;
    std::vector<double> d;
    std::vector<std::int32_t> leaves, visible;
    std::vector<VisiblePolygon> pieces;
    std::vector<Ring> residuals;
    std::vector<Point> cut_a, cut_b;
    std::vector<double> cut_ux, cut_uy, cut_score;  // unit direction of each cut line (order_cuts)
    std::vector<std::int32_t> cut_order;
    std::vector<int> clip_s;  // clip_to_window's
    std::vector<i128> clip_c;
    Ring clip_left, clip_right;
    BigVector<std::uint64_t> order, order_tmp;  // insertion order of insert_all: (depth key, index)
    std::vector<std::uint32_t> radix_count;
  } w_;
  std::int64_t leaves_at_rebuild_ = 0;
  std::int64_t rebuild_growth_ = 2;  // rebuild the tree when its leaves have grown this much (0: never)

  VectorizeOptions opt_;
  const double* tri_ = nullptr;
  const std::int64_t* labels_ = nullptr;
  std::int64_t n_ = 0;
  int k_ = 0;
  double depth_tol_ = 0.0;
  std::int32_t guard_line_[4] = {-1, -1, -1, -1};
  std::vector<Point> window_;
  // The window is the axis-aligned rectangle window_box_ (the default square, pixel
  // tiles; not a shadow beam's light hull): a polygon inside that box needs no clipping.
  bool window_is_box_ = false;
  Box window_box_{0, 0, 0, 0};
  BigVector<Plane> planes_;
  // Canonical id of each line: edges with the same two endpoints (a mesh edge seen from
  // both faces), or lying exactly on a window edge, are one line.
  EdgeLines edge_lines_;
  std::int32_t canonical(std::int32_t line) { return edge_lines_.canonical(line); }
  int classify_against(const Ring& r, const Point& a, const Point& b, std::int32_t cut_line, std::vector<int>& s,
                       std::vector<i128>& c);
  // classify_against's repair of ends rounding put across a cut whose line meets theirs
  // at a shared corner only; true when it changed a side.
  bool ideal_sides(const Ring& r, const Point& a, const Point& b, std::int32_t cut_line, std::vector<int>& s,
                   std::vector<i128>& c);
  BigVector<LineRec> extra_lines_;  // ids from 3N + K on
  BigVector<ProvRec> extra_provs_;  // ids from 3N + K on
  Vbvh tree_;
};

// Merge adjacent polygons with the same owner whose union is convex (paper §4.1,
// "future exploration"); output rings stay convex and counter-clockwise.
void merge_convex_neighbours(std::vector<Ring>& rings, std::vector<std::int32_t>& owners);

}  // namespace tv
