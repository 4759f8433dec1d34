// The uncovered window's polygons, binned on a uniform grid by the cells they touch, and
// a conservative depth bound per cell of the covered polygons.
//
// Why not in the Visibility BVH with the rest: the uncovered window is behind everything,
// so no depth bound prunes it, and its pieces are long slivers (each cut by a triangle
// edge runs across the whole piece it cuts) whose boxes are far larger than they are.
// In the BVH every subtree holding one had an infinite depth bound and a box inflated by
// it: at 1.6M triangles a query visited 213 nodes, 211 of them for such subtrees, to find
// 8 slivers' boxes of which one met the triangle. Here a sliver is listed only in the
// cells its polygon touches, so a query reads the few cells under the triangle. The
// single-beam engine goes further and starts the uncovered window as one piece per cell
// (Vectorizer::split_into_cells): its pieces then stay within a cell, one list each.
//
// A query returns exactly the polygons whose box overlaps the query box, among those
// that come within `kMargin` grid units of it. The others are farther than the rounding
// of any cut (a grid unit or two) from the triangle, so the engine would find them
// disjoint from it and leave them unchanged: skipping them changes nothing.
//
// The per-cell bound (the farthest depth of any covered polygon whose box, grown by the
// margin, meets the cell; it only grows until cleared) tells the caller when no covered
// polygon near a triangle reaches behind its nearest depth: then the tree, which holds
// only covered polygons, has nothing to return, and is not asked. Two thirds of the
// dragon's triangles are hidden, and are rejected so from a few cells.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "big_vector.h"

#include "convex_polygon.h"

namespace tv {

class BackgroundGrid {
 public:
  // Cells over `area` (which holds every polygon and query box): `cells` per side for
  // the lists, `cover_cells` per side for the depth bound.
  void reset(const Box& area, int cells, int cover_cells);
  // The side of a cell when `extent` is divided into `cells` (the last cell may be smaller).
  static i64 cell_size(i64 extent, int cells) { return std::max<i64>(1, (extent + cells - 1) / std::max(cells, 1)); }
  void add(std::int32_t id, const Ring& ring);
  void remove(std::int32_t id);
  // Appends the polygons whose box overlaps `box` (touching is not overlapping). Returns
  // true when the bound of the cells under `box` is in front of `zmin`: then no covered
  // polygon whose box overlaps `box` reaches back to `zmin`.
  bool query(const Box& box, double zmin, std::vector<std::int32_t>& out) const;
  // Whether a triangle with this box and nearest depth meets nothing: the bound of the
  // cells under `box` is in front of `zmin` (see query) and no polygon listed there has
  // a box overlapping `box`. The cheap test first, for a triangle not yet rounded or clipped.
  bool meets_nothing(const Box& box, double zmin) const;
  // A covered polygon with this box and farthest depth is (or was) in the tree.
  void cover(const Box& box, double zmax);
  // Forget the covered polygons' bounds (before covering the live ones again).
  void clear_cover();
  std::int64_t size() const { return count_; }

 private:
  static constexpr i64 kMargin = 16;
  struct Entry {
    std::int32_t id;
    std::uint32_t generation;  // stale once the polygon's generation moves on
  };
  // A square grid of n x n cells over `area`; coordinates outside clamp to the border.
  struct Cells {
    Box area{0, 0, 0, 0};
    int n = 1;
    i64 w = 1, h = 1;
    void set(const Box& a, int cells);
    // Inline: a query box's span is two divisions, called a few hundred thousand times
    // per big beam (as out-of-line calls they were 3.5% of a 25k-triangle beam).
    int column(i64 x) const { return x < area.x0 ? 0 : int(std::min<i64>((x - area.x0) / w, n - 1)); }
    int row(i64 y) const { return y < area.y0 ? 0 : int(std::min<i64>((y - area.y0) / h, n - 1)); }
    // The rows r0..r1 and columns c0..c1 of the cells that `b`, grown by kMargin, meets.
    struct Span {
      int r0, r1, c0, c1;
    };
    Span span(const Box& b) const {
      return Span{row(b.y0 - kMargin), row(b.y1 + kMargin), column(b.x0 - kMargin), column(b.x1 + kMargin)};
    }
  };
  // Whether the depth bound of every cell under `box` is in front of `zmin`.
  bool cover_in_front(const Box& box, double zmin) const;
  // Calls f(cell) for every list cell the ring, grown by kMargin, touches (a superset).
  template <class F>
  void for_each_cell(const Ring& ring, F&& f) const;

  Cells grid_, cover_grid_;
  // [row * cells + column] -> polygon entries. Removal only bumps the polygon's
  // generation; queries drop the stale entries of the cells they read.
  mutable std::vector<std::vector<Entry>> lists_;
  std::vector<double> cover_;                // [cover cell]
  // What a query reads of a listed polygon, by polygon id, in one record: in a big beam
  // the ids an entry names are at random, and three arrays (box, generation, last query)
  // were three cache misses per entry checked.
  struct alignas(32) Listed {
    // The polygon's box: the uncovered window lies inside the window, so inside
    // [-2^30, 2^30]^2 (fixed_point.h), and 32 bits hold it exactly.
    std::int32_t x0, y0, x1, y1;
    std::uint32_t generation;  // stale entries name an older one
    std::uint32_t seen;        // last query that met it (scratch)
    bool overlaps(const Box& b) const { return (x0 < b.x1) & (b.x0 < x1) & (y0 < b.y1) & (b.y0 < y1); }
  };
  mutable BigVector<Listed> listed_;  // by polygon id
  mutable std::uint32_t epoch_ = 0;
  std::int64_t count_ = 0;
};

}  // namespace tv
