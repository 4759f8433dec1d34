// Canonical line ids of the input triangles' edges: edges with the same two endpoints (a
// mesh edge seen from both of its faces) are one line, and an edge lying exactly on a
// window edge is that window edge's line. The engine uses them to recognise a cut along
// an edge a polygon already has, and faces that share an edge.
//
// Classes are found on first use, not for every edge up front: most triangles of a big
// beam are hidden before they are cut (two thirds of the dragon's), and hashing their
// edges was a tenth of a whole dragon run.
#pragma once

#include <cstdint>
#include <vector>

#include "big_vector.h"
#include "convex_polygon.h"
#include "fixed_point.h"

namespace tv {

class EdgeLines {
 public:
  // `tri` is [n][3][3] (x, y, depth); edge e of triangle t (from vertex e to vertex e+1)
  // has line id 3t + e, window edge w (from corner w to corner w+1) has line id 3n + w.
  // Both arrays must outlive the next reset. `box_window`: the window's box when the
  // window is that axis-aligned rectangle, else null.
  void reset(const double* tri, std::int64_t n, const std::vector<Point>& window, const Box* box_window);
  // Fetch what canonical() will read for the edges of triangle t (its table slots are
  // at random: a cache miss each).
  void prefetch(std::int64_t t) const;
  // The id every line of `line`'s class maps to: the first edge of the class asked for,
  // or the window edge it lies on. Only equality of ids means anything. Ids from 3n on
  // (window edges, the engine's own lines) are their own class.
  std::int32_t canonical(std::int32_t line) {
    if (line >= 3 * n_) return line;
    const std::int32_t c = canon_[std::size_t(line)];
    return c >= 0 ? c : classify(line);
  }

 private:
  std::int32_t classify(std::int32_t line);
  // Open addressing; a slot is live when its epoch is the current one, so that a reset
  // (one per beam: shadow beams are many and small) clears nothing.
  struct Slot {
    double x0, y0, x1, y1;  // the edge's endpoints in lexicographic order
    std::int32_t id;        // the class's id
    std::uint32_t epoch;
  };
  void grow();
  std::size_t find(const Slot& key) const;  // the key's slot, or the empty one it would take
  static Slot key_of(const double* p, const double* q, std::int32_t id, std::uint32_t epoch);

  const double* tri_ = nullptr;
  std::int64_t n_ = 0;
  const std::vector<Point>* window_ = nullptr;
  // The window is the axis-aligned rectangle window_box_: its edges' lines are
  // x = x0, x = x1, y = y0, y = y1, so a point strictly inside lies on none of them.
  bool window_is_box_ = false;
  Box window_box_{0, 0, 0, 0};
  BigVector<std::int32_t> canon_;  // [3n], -1 until asked for
  BigVector<Slot> slots_;
  std::size_t live_ = 0;
  std::uint32_t epoch_ = 0;
};

}  // namespace tv
