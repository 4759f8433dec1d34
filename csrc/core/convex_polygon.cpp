// Convex polygon primitives: area, bounds, classification and the convex-invariant repair.
#include "convex_polygon.h"

#include <algorithm>
#include <cmath>

namespace tv {

namespace {

// Andrew's monotone chain, strict (collinear points dropped), counter-clockwise.
// Each hull edge u -> w takes the line of the ring edge it runs along: among the ring
// edges whose ends lie within a few grid steps of the line u -> w, the longest (a hull
// edge often replaces a long edge plus a cluster of rounded points around its end, whose
// order the hull may reverse). Failing that, the ring edge nearest to it.
void convex_hull(Ring& r) {
  const std::size_t n = r.size();
  thread_local std::vector<std::int32_t> order, hull;
  order.resize(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = std::int32_t(i);
  std::sort(order.begin(), order.end(), [&](std::int32_t a, std::int32_t b) { return r[a].p < r[b].p; });
  hull.assign(2 * n, 0);
  std::size_t k = 0;
  for (std::size_t i = 0; i < n; ++i) {
    while (k >= 2 && cross(r[hull[k - 2]].p, r[hull[k - 1]].p, r[order[i]].p) <= 0) --k;
    hull[k++] = order[i];
  }
  for (std::size_t i = n - 1, t = k + 1; i-- > 0;) {
    while (k >= t && cross(r[hull[k - 2]].p, r[hull[k - 1]].p, r[order[i]].p) <= 0) --k;
    hull[k++] = order[i];
  }
  const std::size_t h = k > 0 ? k - 1 : 0;
  Ring out(h);
  for (std::size_t j = 0; j < h; ++j) {
    const Point& u = r[hull[j]].p;
    const Point& w = r[hull[(j + 1) % h]].p;
    const double len = std::sqrt(double(w.x - u.x) * double(w.x - u.x) + double(w.y - u.y) * double(w.y - u.y));
    // The hull edge lies on the line of the longest input edge whose ends are within a few
    // units of it; failing that, on the line of the input edge that deviates least from it
    // relative to its own length. (Not the least in absolute terms: when a short edge's
    // end, a crossing rounded tens of units off, is dropped, the short edge and the long
    // one beside it deviate equally, and only the long one runs along the hull edge. Its
    // line was given to the short one once, a light-polygon vertex that no provenance
    // rebuilt.)
    std::size_t along = n, nearest = 0;
    double along_len = -1.0, nearest_rel = 1e300;
    for (std::size_t e = 0; e < n; ++e) {
      const Point& p = r[e].p;
      const Point& q = r[(e + 1) % n].p;
      const double dp = std::fabs(as_double(cross(u, w, p))) / len;
      const double dq = std::fabs(as_double(cross(u, w, q))) / len;
      const double d = std::max(dp, dq);
      const double l2 = double(q.x - p.x) * double(q.x - p.x) + double(q.y - p.y) * double(q.y - p.y);
      if (d <= 4.0 && l2 > along_len) {
        along = e;
        along_len = l2;
      }
      const double rel = l2 > 0.0 ? d / std::sqrt(l2) : 1e300;
      if (rel < nearest_rel) {
        nearest = e;
        nearest_rel = rel;
      }
    }
    out[j] = r[hull[j]];
    out[j].line = r[along < n ? along : nearest].line;
  }
  r.swap(out);
}

// Whether the direction of the edge p -> q (not zero) points into the upper half-turn of
// angles [0, pi): dy > 0, or dy = 0 and dx > 0.
// Bitwise operators, not || and &&: the edge directions of a polygon being cut are data,
// and the short-circuit branches on them were mispredicted (callgrind's branch model: 0.8M
// times in a 64^2 render's shadow beams).
inline bool points_up(const Point& p, const Point& q) { return (q.y > p.y) | ((q.y == p.y) & (q.x > p.x)); }

// The common case, in one pass: no repeated point, a strict left turn at every vertex,
// and one full turn round, so there is nothing to drop and no hull to take; false when
// the full repair below must decide. With left turns of less than pi each, the edge
// direction passes angle 0 (from the lower half-turn into the upper) once per full turn:
// once is a convex counter-clockwise polygon, whose area is positive; more is a ring
// wound round twice or more (a pentagram turns left at every vertex too), which is not one.
// Inlined into both calls: the first is every cut's fast path.
[[gnu::always_inline]] inline bool convex_as_is(const Ring& r) {
  const std::size_t n = r.size();
  if (n < 3) return false;
  int up = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const Point& a = r[i == 0 ? n - 1 : i - 1].p;
    const Point& b = r[i].p;
    const Point& c = r[i + 1 == n ? 0 : i + 1].p;
    if (a == b || cross(a, b, c) <= 0) return false;
    up += !points_up(a, b) & points_up(b, c);
  }
  return up == 1;
}
}  // namespace

bool make_convex(Ring& r) {
  if (convex_as_is(r)) return true;
  // Repeated points (a crossing rounded onto an endpoint, or snapped to a corner). The
  // kept vertex takes the outgoing line of the last copy, which is the edge that leaves
  // the point, and the smallest provenance id, which is an exact corner when there is one.
  std::size_t m = 0;
  for (std::size_t i = 0; i < r.size(); ++i) {
    if (m > 0 && r[m - 1].p == r[i].p) {
      r[m - 1].line = r[i].line;
      r[m - 1].prov = std::min(r[m - 1].prov, r[i].prov);
      continue;
    }
    r[m++] = r[i];
  }
  while (m > 1 && r[m - 1].p == r[0].p) {
    r[0].prov = std::min(r[0].prov, r[m - 1].prov);
    --m;
  }
  r.resize(m);
  if (r.size() < 3) return false;

  bool reflex = false;
  // Collinear vertices and spikes carry no area; drop them until none is left.
  for (bool changed = true; changed && r.size() >= 3;) {
    changed = false;
    reflex = false;
    std::size_t n = r.size();
    for (std::size_t i = 0; i < n && n >= 3;) {
      const Vertex& a = r[(i + n - 1) % n];
      const Vertex& b = r[i];
      const Vertex& c = r[(i + 1) % n];
      const i128 t = cross(a.p, b.p, c.p);
      if (t == 0) {
        // a -> c continues the longer of the two edges it replaces: at the fixed-point
        // scale a short edge can be collinear with a long one without being on its line.
        const i128 ab = i128(b.p.x - a.p.x) * (b.p.x - a.p.x) + i128(b.p.y - a.p.y) * (b.p.y - a.p.y);
        const i128 bc = i128(c.p.x - b.p.x) * (c.p.x - b.p.x) + i128(c.p.y - b.p.y) * (c.p.y - b.p.y);
        if (bc > ab) r[(i + n - 1) % n].line = b.line;
        r.erase(r.begin() + std::ptrdiff_t(i));
        --n;
        changed = true;
        continue;
      }
      reflex |= t < 0;
      ++i;
    }
  }
  if (r.size() < 3) return false;
  // No reflex vertex left, so every turn is strictly left: convex_as_is tells one turn
  // round from more, where the hull is the polygon the ring stands for.
  if (reflex || !convex_as_is(r)) {
    convex_hull(r);
    if (r.size() < 3) return false;
  }
  return twice_area(r) > 0;
}

}  // namespace tv
