// Convex polygons in fixed point with per-vertex provenance, and the two operations the
// engine is built from: splitting by a line, and restoring the convex invariant.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "fixed_point.h"
#include "ring.h"

namespace tv {

// A polygon vertex. `prov` indexes the engine's provenance table; `line` is the line that
// the edge from this vertex to the next one lies on (a line-table index).
struct Vertex {
  Point p;
  std::int32_t prov;
  std::int32_t line;
};

// Counter-clockwise convex polygon, no repeated or collinear consecutive vertices. Eight
// vertices fit inline (ring.h): a triangle cut by a few edges rarely has more.
using Ring = SmallVector<Vertex, 8>;

struct Box {
  i64 x0, y0, x1, y1;
  bool overlaps(const Box& o) const { return x0 < o.x1 && o.x0 < x1 && y0 < o.y1 && o.y0 < y1; }
};

// twice_area, bounds and classify are inline (below): small, and called from every file
// of the engine, hundreds of thousands of times per big beam.
i128 twice_area(const Ring& r);
Box bounds(const Ring& r);

// Restore the invariant after rounding (paper §4.3): drop repeated points, collinear
// vertices and spikes; replace a polygon that rounding made non-convex by its convex
// hull. Returns false when nothing with positive area is left.
bool make_convex(Ring& r);

// Which side of the directed line a -> b the polygon lies on: +1 all left (touching
// allowed), -1 all right, 0 the line cuts its interior. `s` receives per-vertex signs and
// `c` the exact cross products cross(a, b, vertex), in their first r.size() entries.
int classify(const Ring& r, const Point& a, const Point& b, std::vector<int>& s, std::vector<i128>& c);

// Split `in` (cut by a -> b, see classify) into its left and right parts. `cut_line` is
// the line id of a -> b; new crossing vertices get provenance ids from
// `new_crossing(edge_line, point)`, called with the cut polygon edge's line id and the
// constructed point, which it may snap to a known exact point (a shared corner). Each crossing is constructed once and
// shared by both parts, so the parts tile `in` exactly.
template <class NewCrossing>
void split_exact(const Ring& in, const std::vector<int>& s, const std::vector<i128>& c, std::int32_t cut_line,
                 Ring& left, Ring& right, NewCrossing&& new_crossing);

// Same split for a line known only in floating point (the meeting line of two depth
// planes): `d` holds the signed value at each vertex, |d| <= tol counts as on the line.
template <class NewCrossing>
void split_inexact(const Ring& in, const std::vector<double>& d, double tol, std::int32_t cut_line, Ring& neg,
                   Ring& pos, NewCrossing&& new_crossing);

// ---------------------------------------------------------------------------------------
// Implementation of the inline functions and the templates.

inline i128 twice_area(const Ring& r) {
  i128 a = 0;
  const std::size_t n = r.size();
  for (std::size_t i = 0; i < n; ++i) {
    const Point& p = r[i].p;
    const Point& q = r[i + 1 == n ? 0 : i + 1].p;
    a += i128(p.x) * q.y - i128(q.x) * p.y;
  }
  return a;
}

inline Box bounds(const Ring& r) {
  Box b{r[0].p.x, r[0].p.y, r[0].p.x, r[0].p.y};
  for (const Vertex& v : r) {
    b.x0 = std::min(b.x0, v.p.x);
    b.y0 = std::min(b.y0, v.p.y);
    b.x1 = std::max(b.x1, v.p.x);
    b.y1 = std::max(b.y1, v.p.y);
  }
  return b;
}

inline int classify(const Ring& r, const Point& a, const Point& b, std::vector<int>& s, std::vector<i128>& c) {
  const std::size_t n = r.size();
  // Only the first n entries are read: grown, never shrunk (resizing to each ring's size
  // zero-filled the growth, 1.6% of a big beam's instructions).
  if (s.size() < n) s.resize(n);
  if (c.size() < n) c.resize(n);
  bool any_left = false, any_right = false;
  for (std::size_t i = 0; i < n; ++i) {
    c[i] = cross(a, b, r[i].p);
    s[i] = sign(c[i]);
    any_left |= s[i] > 0;
    any_right |= s[i] < 0;
  }
  if (any_left && any_right) return 0;
  return any_right ? -1 : 1;
}

namespace detail {
struct Cut {
  Vertex v;
  std::int32_t source_edge;  // the input edge this vertex starts (for its outgoing line)
  bool on_line;
};
// Outgoing line of each vertex: an edge joining two points on the cut lies on the cut
// (the input was convex and was cut, so no input edge lies on the line); any other edge
// is part of the input edge its first vertex starts.
inline void assign_lines(const std::vector<Cut>& cuts, const Ring& in, std::int32_t cut_line, Ring& out) {
  out.clear();
  const std::size_t m = cuts.size();
  for (std::size_t k = 0; k < m; ++k) {
    const Cut& u = cuts[k];
    const Cut& w = cuts[(k + 1) % m];
    Vertex v = u.v;
    v.line = (u.on_line && w.on_line) ? cut_line : in[u.source_edge].line;
    out.push_back(v);
  }
}
}  // namespace detail

namespace detail {
// Which vertices of a part being built lie on the cut: bits of a word for the usual
// polygon, a vector for a longer one. (They were thread_local vectors: in a shared
// library every such access is a call, and this runs for every cut.)
class OnCutFlags {
 public:
  explicit OnCutFlags(std::size_t capacity) : wide_(capacity > 64) {}
  void push(std::size_t k, bool on) {
    if (wide_) {
      flags_.push_back(on);
    } else if (on) {
      bits_ |= std::uint64_t(1) << k;
    }
  }
  bool operator[](std::size_t k) const { return wide_ ? flags_[k] != 0 : ((bits_ >> k) & 1) != 0; }

 private:
  bool wide_;
  std::uint64_t bits_ = 0;
  std::vector<char> flags_;
};
}  // namespace detail

template <class NewCrossing>
void split_exact(const Ring& in, const std::vector<int>& s, const std::vector<i128>& c, std::int32_t cut_line,
                 Ring& left, Ring& right, NewCrossing&& new_crossing) {
  // Written straight into the parts (this runs for every cut, the pixel cells' too):
  // each vertex first takes the line of the input edge it starts, as in assign_lines, and
  // a second pass gives the cut's line to the edges joining two points on the cut.
  const std::size_t n = in.size();
  detail::OnCutFlags l_on(n + 2), r_on(n + 2);  // a part has at most n + 2 vertices
  left.clear();
  right.clear();
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t j = (i + 1 == n) ? 0 : i + 1;
    const Vertex& v = in[i];
    if (s[i] >= 0) l_on.push(left.size(), s[i] == 0), left.push_back(v);
    if (s[i] <= 0) r_on.push(right.size(), s[i] == 0), right.push_back(v);
    if (s[i] * s[j] < 0) {
      Vertex x{crossing_point(v.p, in[j].p, c[i], c[j]), -1, v.line};
      x.prov = new_crossing(v.line, x.p);
      l_on.push(left.size(), true), left.push_back(x);
      r_on.push(right.size(), true), right.push_back(x);
    }
  }
  for (std::size_t k = 0, m = left.size(); k < m; ++k)
    if (l_on[k] && l_on[k + 1 == m ? 0 : k + 1]) left[k].line = cut_line;
  for (std::size_t k = 0, m = right.size(); k < m; ++k)
    if (r_on[k] && r_on[k + 1 == m ? 0 : k + 1]) right[k].line = cut_line;
}

template <class NewCrossing>
void split_inexact(const Ring& in, const std::vector<double>& d, double tol, std::int32_t cut_line, Ring& neg,
                   Ring& pos, NewCrossing&& new_crossing) {
  thread_local std::vector<detail::Cut> nc, pc;
  nc.clear();
  pc.clear();
  const std::size_t n = in.size();
  auto sgn = [&](std::size_t i) { return d[i] > tol ? 1 : (d[i] < -tol ? -1 : 0); };
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t j = (i + 1 == n) ? 0 : i + 1;
    const Vertex& v = in[i];
    const int si = sgn(i), sj = sgn(j);
    if (si <= 0) nc.push_back({v, std::int32_t(i), si == 0});
    if (si >= 0) pc.push_back({v, std::int32_t(i), si == 0});
    if (si * sj < 0) {
      const double t = d[i] / (d[i] - d[j]);
      const Point& a = v.p;
      const Point& b = in[j].p;
      Point p{a.x + i64(__builtin_llround(t * double(b.x - a.x))), a.y + i64(__builtin_llround(t * double(b.y - a.y)))};
      Vertex x{p, -1, -1};
      x.prov = new_crossing(v.line, x.p);
      nc.push_back({x, std::int32_t(i), true});
      pc.push_back({x, std::int32_t(i), true});
    }
  }
  detail::assign_lines(nc, in, cut_line, neg);
  detail::assign_lines(pc, in, cut_line, pos);
}

}  // namespace tv
