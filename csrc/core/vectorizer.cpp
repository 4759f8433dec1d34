// Algorithm 1 of the paper: insert triangles into the Visibility BVH, splitting visible
// polygons where the new triangle is in front, merging its pieces when it is wholly
// visible, and recording where every vertex came from.
#include "vectorizer.h"

#include "select.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <unordered_map>
#include <utility>
#include <vector>

namespace tv {

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();
// Depth differences within this fraction of the scene's depth scale count as equal:
// plane evaluation at a shared edge is only exact to a few ulps of that scale.
constexpr double kDepthTolerance = 1e-9;
}  // namespace

void Vectorizer::reset(const double* window, int num_corners, const double* triangles, const std::int64_t* labels,
                       std::int64_t num_triangles, VectorizeOptions options) {
  opt_ = options;
  tri_ = triangles;
  labels_ = labels;
  n_ = num_triangles;
  k_ = num_corners;
  extra_lines_.clear();
  extra_provs_.clear();
  extra_provs_.reserve(std::size_t(4 * n_ + 64));
  window_.resize(k_);
  for (int w = 0; w < k_; ++w) window_[w] = Point{to_fixed(window[2 * w]), to_fixed(window[2 * w + 1])};

  planes_.resize(n_);
  double zscale = 0.0;
  for (std::int64_t t = 0; t < n_; ++t) {
    const double* v = tri_ + 9 * t;
    const double e1x = v[3] - v[0], e1y = v[4] - v[1], e1z = v[5] - v[2];
    const double e2x = v[6] - v[0], e2y = v[7] - v[1], e2z = v[8] - v[2];
    const double nz = e1x * e2y - e1y * e2x;
    Plane& p = planes_[t];
    p.lo = std::min({v[2], v[5], v[8]});
    p.hi = std::max({v[2], v[5], v[8]});
    if (nz != 0.0) {
      const double nx = e1y * e2z - e1z * e2y;
      const double ny = e1z * e2x - e1x * e2z;
      p.a = -nx / nz;
      p.b = -ny / nz;
      p.c = v[2] - p.a * v[0] - p.b * v[1];
    } else {  // zero projected area: dropped before any depth is asked for
      p.a = p.b = 0.0;
      p.c = v[2];
    }
    zscale = std::max({zscale, std::fabs(p.lo), std::fabs(p.hi)});
  }
  depth_tol_ = kDepthTolerance * std::max(zscale, 1e-300);

  for (int g = 0; g < 4; ++g) guard_line_[g] = add_line(LineRec{kGuardSide, g, -1});

  Ring win(k_);
  for (int w = 0; w < k_; ++w) win[w] = Vertex{window_[w], std::int32_t(3 * n_ + w), window_line(w)};
  window_box_ = bounds(win);
  // Four corners, each a corner of the box, all different: the box itself (the window is
  // convex and counter-clockwise, checked by the caller).
  window_is_box_ = k_ == 4;
  for (int w = 0; w < k_ && window_is_box_; ++w) {
    const Point& p = window_[w];
    window_is_box_ = (p.x == window_box_.x0 || p.x == window_box_.x1) && (p.y == window_box_.y0 || p.y == window_box_.y1) &&
                     p != window_[(w + 1) % k_] && p != window_[(w + 2) % k_];
  }
  edge_lines_.reset(tri_, n_, window_, window_is_box_ ? &window_box_ : nullptr);
  // About 32 triangles per background cell (measured on the dragon from 25k to 1.6M
  // triangles; 16 and 64 within a few per cent): a beam's grid costs little next to the
  // beam, and a big beam's queries read a few short lists. The depth bound's cells are
  // twice as fine: it is one number per cell, and finer bounds skip more tree queries.
  // Beams of fewer than kGridFrom triangles keep the uncovered window in the tree: there
  // its slivers are few. Since the window starts split into cells, the grid pays from
  // about a thousand triangles (dragon in one beam, engine alone: 1.5k 1.06x, 3k 1.15x,
  // 6k-25k 1.2-1.3x faster than the tree; primary tiles and shadow beams unchanged).
  // Insertion in index order keeps the tree too (mesh or random order: the grid measured
  // 10-25% slower on the dragon): it covers the window evenly all along, so lists stay long.
  constexpr std::int64_t kGridFrom = 1 << 10;  // triangles
  const int cells = int(std::clamp(std::sqrt(double(n_) / 32.0), 1.0, 256.0));
  const bool grid = n_ >= kGridFrom && opt_.depth_order;
  if (grid && opt_.split_uncovered) {
    // The uncovered window starts as one piece per cell. Cut out triangle by triangle, a
    // piece otherwise leaves residuals that run across all of what is left (each cut
    // along a triangle's edge line crosses the whole piece): long slivers, listed in
    // every cell they pass and met by every triangle inserted along them. Kept within a
    // cell, they stay short. Dragon in one beam, this alone: 1.6M triangles 1.4x faster,
    // 400k 1.2x, 100k a few per cent; 4% more output polygons at 1.6M.
    std::vector<Ring>& pieces = w_.residuals;
    pieces.clear();
    split_into_cells(win, cells, pieces);
    tree_.reset(pieces, window_box_, kInf, cells, 2 * cells);
  } else {
    tree_.reset(std::move(win), kInf, grid ? cells : 0, 2 * cells);
  }
  leaves_at_rebuild_ = 1;
  // Front to back, hosts are found near where their leaves were hung. With the grid,
  // rebuilding at every doubling cost 6% of a 1.6M-triangle dragon for no faster
  // queries, and every 8x still cost instructions for none saved (dragon, callgrind:
  // 100k 0.6%, 25k 2.2%; 1.6M no slower). Small front-to-back beams gain nothing from
  // it either (callgrind: a 64^2 render's shadow beams 0.86% fewer instructions without,
  // 256^2 primary tiles of the 100k dragon 0.5%). So only index order rebuilds: there the
  // tree holds the uncovered window, covered evenly all along, and rebuilds pay (Vbvh).
  rebuild_growth_ = opt_.depth_order ? 0 : 2;
}

void Vectorizer::split_into_cells(const Ring& win, int cells, std::vector<Ring>& out) {
  const Box area = bounds(win);
  // Cell boundaries, as the background grid draws them.
  auto boundaries = [cells](i64 lo, i64 hi) {
    const i64 step = BackgroundGrid::cell_size(hi - lo, cells);
    std::vector<i64> at;
    for (i64 p = lo; p < hi; p += step) at.push_back(p);
    at.push_back(hi);
    return at;
  };
  const std::vector<i64> xs = boundaries(area.x0, area.x1), ys = boundaries(area.y0, area.y1);
  // A side of the box that a window edge lies along is that edge's line (so that its
  // vertices follow the window), the others constant lines.
  auto line_at = [&](int axis, i64 at, bool side) {
    if (side)
      for (int w = 0; w < k_; ++w) {
        const Point& p = window_[w];
        const Point& q = window_[(w + 1) % k_];
        if (axis == 0 ? (p.x == at && q.x == at) : (p.y == at && q.y == at)) return window_line(w);
      }
    return add_line(LineRec{axis == 0 ? kCellX : kCellY, at, -1});
  };
  std::vector<std::int32_t> lx(xs.size()), ly(ys.size());
  for (std::size_t i = 0; i < xs.size(); ++i) lx[i] = line_at(0, xs[i], i == 0 || i + 1 == xs.size());
  for (std::size_t i = 0; i < ys.size(); ++i) ly[i] = line_at(1, ys[i], i == 0 || i + 1 == ys.size());
  const std::size_t nx = xs.size(), ny = ys.size();
  std::vector<std::int32_t> corner(nx * ny);  // crossings, made once for the cells around them
  for (std::size_t r = 0; r < ny; ++r)
    for (std::size_t c = 0; c < nx; ++c) corner[r * nx + c] = add_crossing(lx[c], ly[r]);
  for (std::size_t r = 0; r + 1 < ny; ++r) {
    for (std::size_t c = 0; c + 1 < nx; ++c) {
      Ring cell(4);  // counter-clockwise; each vertex carries the line of the edge it starts
      cell[0] = Vertex{Point{xs[c], ys[r]}, corner[r * nx + c], ly[r]};
      cell[1] = Vertex{Point{xs[c + 1], ys[r]}, corner[r * nx + c + 1], lx[c + 1]};
      cell[2] = Vertex{Point{xs[c + 1], ys[r + 1]}, corner[(r + 1) * nx + c + 1], ly[r + 1]};
      cell[3] = Vertex{Point{xs[c], ys[r + 1]}, corner[(r + 1) * nx + c], lx[c]};
      clip_to_window(cell);  // nothing to do in a rectangular window (window_is_box_)
      if (cell.size() < 3) continue;
      out.push_back(std::move(cell));
    }
  }
}

std::int32_t Vectorizer::add_line(LineRec l) {
  extra_lines_.push_back(l);
  return std::int32_t(3 * n_ + k_ + std::int64_t(extra_lines_.size()) - 1);
}

std::int32_t Vectorizer::add_crossing_raw(std::int32_t line_a, std::int32_t line_b) {
  extra_provs_.push_back(ProvRec{kCrossing, -1, -1, line_a, line_b});
  return std::int32_t(3 * n_ + k_ + std::int64_t(extra_provs_.size()) - 1);
}

std::int32_t Vectorizer::add_crossing(std::int32_t line_a, std::int32_t line_b) {
  line_a_of_last_ = line_a;
  line_b_of_last_ = line_b;
  forced_corner_of_last_ = false;
  // A crossing that ideal_sides found to be a shared corner between the edge's ends.
  if (line_b == forced_cut_)
    for (int f = 0; f < forced_count_; ++f)
      if (forced_[f].line == line_a) {
        forced_corner_of_last_ = true;
        return forced_[f].corner;
      }
  // Two edges of one triangle (or of the window) cross at their shared corner: record the
  // corner itself, which is exact, instead of a crossing of two lines that may be nearly
  // parallel (a sliver) and so badly conditioned to recompute.
  if (line_a < 3 * n_ && line_b < 3 * n_ && line_a / 3 == line_b / 3 && line_a != line_b) {
    const std::int32_t t = line_a / 3, ea = line_a % 3, eb = line_b % 3;
    const std::int32_t corner = (ea + 1) % 3 == eb ? eb : ea;  // edge e ends where edge e+1 starts
    return std::int32_t(3 * t + corner);
  }
  // Edges of two triangles with a corner in common (a mesh vertex: equal positions) cross
  // there too. Near it (snap's reach) the corner is the better answer; ideal_sides makes
  // sure of it where the two edges are nearly collinear (above). Corners past the guard
  // box are not on the engine's cut lines (see edge_cuts): no such claim there.
  if (line_a < 3 * n_ && line_b < 3 * n_ && line_a != line_b) {
    const int k = shared_corner(line_a, line_b);
    if (k >= 0) return std::int32_t(3 * (line_a / 3) + k);
  }
  const std::int64_t wa = line_a - 3 * n_, wb = line_b - 3 * n_;
  if (wa >= 0 && wa < k_ && wb >= 0 && wb < k_ && wa != wb) {
    const std::int64_t corner = (wa + 1) % k_ == wb ? wb : wa;
    if ((corner == wb && (wa + 1) % k_ == wb) || (corner == wa && (wb + 1) % k_ == wa))
      return std::int32_t(3 * n_ + corner);
  }
  extra_provs_.push_back(ProvRec{kCrossing, -1, -1, line_a, line_b});
  return std::int32_t(3 * n_ + k_ + std::int64_t(extra_provs_.size()) - 1);
}

std::int32_t Vectorizer::snap(std::int32_t prov, Point& p) {
  // A crossing that is really a corner takes the corner's exact fixed-point position. The
  // snap is only trusted near the corner: far from it the edge's line record is one that
  // rounding made approximate, and the constructed point is the better answer.
  Point corner;
  if (prov < 3 * n_) {
    const double* v = corner_of(prov / 3, prov % 3);
    if (!within_guard(v)) return prov;
    corner = rounded_corner(v);
  } else if (prov < 3 * n_ + k_) {
    corner = window_[prov - 3 * n_];
  } else {
    return prov;
  }
  constexpr i64 kSnapReach = 1 << 11;  // ~2e-6 of the window: sliver-crossing conditioning
  if (forced_corner_of_last_ ||
      (std::llabs(corner.x - p.x) <= kSnapReach && std::llabs(corner.y - p.y) <= kSnapReach)) {
    p = corner;
    return prov;
  }
  return add_crossing_raw(line_a_of_last_, line_b_of_last_);
}

LineRec Vectorizer::line(std::int32_t id) const {
  if (id < 3 * n_) return LineRec{kTriangleEdge, id / 3, id % 3};
  if (id < 3 * n_ + k_) return LineRec{kWindowEdge, id - 3 * n_, -1};
  return extra_lines_[id - 3 * n_ - k_];
}

ProvRec Vectorizer::prov(std::int32_t id) const {
  if (id < 3 * n_) return ProvRec{kTriangleVertex, id / 3, id % 3, -1, -1};
  if (id < 3 * n_ + k_) return ProvRec{kWindowCorner, id - 3 * n_, -1, -1, -1};
  return extra_provs_[id - 3 * n_ - k_];
}

bool Vectorizer::share_edge(std::int32_t a, std::int32_t b) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      if (canonical(3 * a + i) == canonical(3 * b + j)) return true;
  return false;
}

double Vectorizer::depth_of(std::int32_t owner, const Point& p) const {
  return planes_[owner].at(to_double(p.x), to_double(p.y));
}

double Vectorizer::ring_zmax(std::int32_t owner, const Ring& r) const {
  if (owner < 0) return kInf;
  double z = -kInf;
  for (const Vertex& v : r) z = max_of(z, depth_of(owner, v.p));
  return z;
}

namespace {
// Sutherland-Hodgman in double against one side of the guard box; only used for
// triangles reaching past it (huge coordinates), before anything is rounded.
struct DVert {
  double x, y;
  std::int32_t prov, line;
};
}  // namespace

bool Vectorizer::hidden_before_clipping(std::int64_t t) const {
  const double* v = tri_ + 9 * t;
  const double x0 = std::min({v[0], v[3], v[6]}), x1 = std::max({v[0], v[3], v[6]});
  const double y0 = std::min({v[1], v[4], v[7]}), y1 = std::max({v[1], v[4], v[7]});
  if (!(x0 >= -kGuard && x1 <= kGuard && y0 >= -kGuard && y1 <= kGuard)) return false;
  // Rounding is monotone: the box of the rounded corners is the rounded box. The clipped
  // polygon's crossings round to points between their edge's ends, but a crossing snapped
  // to a window corner may sit a unit or two outside: grow the box by a few units.
  constexpr i64 kSlack = 4;
  const Box b{to_fixed(x0) - kSlack, to_fixed(y0) - kSlack, to_fixed(x1) + kSlack, to_fixed(y1) + kSlack};
  return tree_.meets_nothing(b, planes_[t].lo - depth_tol_);
}

bool Vectorizer::fixed_point_polygon(std::int64_t t, Ring& out) {
  const double* v = tri_ + 9 * t;
  out.clear();
  bool inside_guard = true;
  for (int k = 0; k < 3; ++k) inside_guard &= within_guard(v + 3 * k);
  if (inside_guard) {
    for (int k = 0; k < 3; ++k) {
      out.push_back(Vertex{rounded_corner(v + 3 * k), std::int32_t(3 * t + k), std::int32_t(3 * t + k)});
    }
  } else {
    std::vector<DVert> poly, next;
    for (int k = 0; k < 3; ++k) poly.push_back(DVert{v[3 * k], v[3 * k + 1], std::int32_t(3 * t + k), std::int32_t(3 * t + k)});
    for (int g = 0; g < 4 && !poly.empty(); ++g) {
      // side g: x <= G, y <= G, x >= -G, y >= -G as f(p) = G - (+-coord) >= 0
      auto f = [g](const DVert& p) {
        return g == 0 ? kGuard - p.x : g == 1 ? kGuard - p.y : g == 2 ? kGuard + p.x : kGuard + p.y;
      };
      next.clear();
      const std::size_t n = poly.size();
      for (std::size_t i = 0; i < n; ++i) {
        const DVert& a = poly[i];
        const DVert& b = poly[(i + 1) % n];
        const double fa = f(a), fb = f(b);
        if (fa >= 0) next.push_back(a);
        if ((fa >= 0) != (fb >= 0)) {
          // The crossing with side g is solved on the edge's own line, written as
          // A x + B y + C = 0 from the input vertices with exact products (fma), not
          // interpolated between endpoints: with coordinates like 1e17 the latter loses
          // every digit that matters inside the window.
          DVert x{0.0, 0.0, add_crossing(a.line, guard_line_[g]), a.line};
          const double side_value = (g == 0 || g == 1) ? kGuard : -kGuard;
          double A, B, C;
          if (a.line < 3 * n_) {
            const double* p = tri_ + 9 * (a.line / 3) + 3 * (a.line % 3);
            const double* q = tri_ + 9 * (a.line / 3) + 3 * ((a.line % 3 + 1) % 3);
            A = p[1] - q[1];
            B = q[0] - p[0];
            const double m1 = p[0] * q[1], e1 = std::fma(p[0], q[1], -m1);
            const double m2 = q[0] * p[1], e2 = std::fma(q[0], p[1], -m2);
            C = (m1 - m2) + (e1 - e2);
          } else {  // an edge along an earlier guard side: this crossing is a box corner
            A = B = C = 0.0;
          }
          if (g == 0 || g == 2) {
            x.x = side_value;
            x.y = B != 0.0 ? -(A * side_value + C) / B : a.y;
            if (A == 0.0 && B == 0.0) x.y = std::fabs(a.y) >= kGuard ? a.y : b.y;
          } else {
            x.y = side_value;
            x.x = A != 0.0 ? -(B * side_value + C) / A : a.x;
            if (A == 0.0 && B == 0.0) x.x = std::fabs(a.x) >= kGuard ? a.x : b.x;
          }
          x.x = std::min(std::max(x.x, -1e300), 1e300);
          x.y = std::min(std::max(x.y, -1e300), 1e300);
          if (fa >= 0) {
            x.line = guard_line_[g];  // inside -> outside: the polygon continues along the guard side
            next.back().line = a.line;
          }
          next.push_back(x);
        }
      }
      poly.swap(next);
    }
    for (const DVert& d : poly) out.push_back(Vertex{Point{to_fixed(d.x), to_fixed(d.y)}, d.prov, d.line});
  }
  if (out.size() < 3) return false;
  const i128 a2 = twice_area(out);
  if (a2 == 0) return false;
  if (a2 < 0) {
    // Flipped winding: reverse; the edge next -> u lies on the line that u -> next had.
    const std::size_t n = out.size();
    Ring rev(n);
    for (std::size_t k = 0; k < n; ++k) {
      rev[k] = out[n - 1 - k];
      rev[k].line = out[(2 * n - 2 - k) % n].line;
    }
    out.swap(rev);
  }
  if (!make_convex(out)) return false;
  if (!clip_to_window(out)) return true;
  return out.size() >= 3 && make_convex(out);
}

int Vectorizer::classify_against(const Ring& r, const Point& a, const Point& b, std::int32_t cut_line,
                                 std::vector<int>& s, std::vector<i128>& c) {
  int side = classify(r, a, b, s, c);
  forced_count_ = 0;
  forced_cut_ = cut_line;
  // Wholly on the left: putting the ends of an edge on the cut (below) leaves nothing
  // on the right, so the answer stands, and callers read s and c only when it is 0.
  if (side > 0) return side;
  // An edge that lies on the cutting line itself (rounding left its ends a unit off)
  // must not be cut: its ends count as on the line. Cutting it would make a "crossing"
  // of a line with itself, which no provenance can rebuild.
  const std::int32_t cut = canonical(cut_line);
  const std::size_t n = r.size();
  bool touched = false;
  for (std::size_t i = 0; i < n; ++i) {
    if (canonical(r[i].line) != cut) continue;
    const std::size_t j = (i + 1 == n) ? 0 : i + 1;
    s[i] = s[j] = 0;
    c[i] = c[j] = 0;
    touched = true;
  }
  if (side == 0 && cut_line < 3 * n_) touched |= ideal_sides(r, a, b, cut_line, s, c);
  if (!touched) return side;
  bool any_left = false, any_right = false;
  for (std::size_t i = 0; i < n; ++i) {
    any_left |= s[i] > 0;
    any_right |= s[i] < 0;
  }
  if (any_left && any_right) return 0;
  return any_right ? -1 : 1;
}

int Vectorizer::shared_corner(std::int32_t line_a, std::int32_t line_b) const {
  const std::int32_t ta = line_a / 3, ea = line_a % 3, tb = line_b / 3, eb = line_b % 3;
  for (const int i : {ea, (ea + 1) % 3}) {
    const double* u = corner_of(ta, i);
    if (!within_guard(u)) continue;
    for (const int j : {eb, (eb + 1) % 3}) {
      const double* w = corner_of(tb, j);
      if (u[0] == w[0] && u[1] == w[1]) return i;
    }
  }
  return -1;
}

bool Vectorizer::ideal_sides(const Ring& r, const Point& a, const Point& b, std::int32_t cut_line, std::vector<int>& s,
                             std::vector<i128>& c) {
  // An edge of r to be crossed whose line is a triangle edge with a corner M in common with
  // the cut's edge: exactly, the two lines meet at M only, so a point X of that line lies on
  // the side sign(t) * side(A) of the cut, with A the line's other corner and t the place
  // of X along M -> A. Rounding may put an end of the edge on the other side (the two lines
  // nearly collinear: the halves of a split mesh edge, or a row of a grid); then the edge
  // would be crossed far from M, at a grazing angle, by a vertex that no provenance
  // rebuilds (parallel lines: NaN). Such an end lies between the two rounded lines: it
  // counts as on the cut.
  const std::int32_t tc = cut_line / 3, ec = cut_line % 3;
  const double* c0 = corner_of(tc, ec);
  const double* c1 = corner_of(tc, (ec + 1) % 3);
  // Past the guard box the lines are not through the rounded corners (see edge_cuts).
  if (!within_guard(c0) || !within_guard(c1)) return false;
  // A shared corner M (below) is a corner of the cut's edge, so these are its only places.
  const Point m0 = rounded_corner(c0), m1 = rounded_corner(c1);
  // Distances to the cut, in fixed-point units (cross products over |b - a|): a line whose
  // corners lie within kCollinearUnits of the cut is the cut's line up to rounding; an end
  // is moved onto the cut only within kMoveUnits (two lines that agree at their corners to
  // a unit drift apart along a short edge's lever; past that, the end is left alone).
  constexpr double kCollinearUnits = 16.0, kMoveUnits = 64.0;
  // |b - a|, computed on first use: most calls cross no triangle edge and need none.
  double unit = -1.0;
  auto near_cut_cross = [&](i128 cross_ab, double units) {
    if (unit < 0.0) {
      const double dx = double(b.x - a.x), dy = double(b.y - a.y);
      unit = std::sqrt(dx * dx + dy * dy);
    }
    return std::fabs(as_double(cross_ab)) <= units * unit;
  };
  auto near_cut = [&](const Point& x, double units) { return near_cut_cross(cross(a, b, x), units); };
  // A vertex v of r whose side is still its own: c[v] is its cross product with the cut
  // (classify's), so it need not be computed again.
  auto vertex_near_cut = [&](std::size_t v, double units) { return near_cut_cross(c[v], units); };
  const std::size_t n = r.size();
  bool touched = false;
  for (std::size_t i = 0; i < n; ++i) {
    const std::size_t j = (i + 1 == n) ? 0 : i + 1;
    const std::int32_t l = r[i].line;
    if (s[i] * s[j] >= 0 || l >= 3 * n_) continue;  // not crossed, or not a triangle edge
    // Below, a side is changed only for an end near the cut, and a corner is forced only
    // where the edge's box holds M: without either, nothing is to be done, and the edge's
    // triangle (a cache miss, at random) is not read.
    constexpr i64 kSlack = 4;
    const Point& p = r[i].p;
    const Point& q = r[j].p;
    const i64 bx0 = std::min(p.x, q.x) - kSlack, bx1 = std::max(p.x, q.x) + kSlack;
    const i64 by0 = std::min(p.y, q.y) - kSlack, by1 = std::max(p.y, q.y) + kSlack;
    auto in_box = [&](const Point& m) { return m.x >= bx0 && m.x <= bx1 && m.y >= by0 && m.y <= by1; };
    if (!in_box(m0) && !in_box(m1) && !vertex_near_cut(i, kMoveUnits) && !vertex_near_cut(j, kMoveUnits)) continue;
    const std::int32_t th = l / 3, eh = l % 3;
    const double* h0 = corner_of(th, eh);
    const double* h1 = corner_of(th, (eh + 1) % 3);
    if (!within_guard(h0) || !within_guard(h1)) continue;
    // Both corners of the edge's line within rounding of the cut: one line (a row of a
    // grid), which no crossing of the two can rebuild. Its ends count as on the cut.
    const Point q0 = rounded_corner(h0), q1 = rounded_corner(h1);
    if (near_cut(q0, kCollinearUnits) && near_cut(q1, kCollinearUnits) && vertex_near_cut(i, kMoveUnits) &&
        vertex_near_cut(j, kMoveUnits)) {
      s[i] = s[j] = 0;
      c[i] = c[j] = 0;
      touched = true;
      continue;
    }
    const int k = shared_corner(l, cut_line);  // corner M of the edge's triangle, on the cut's edge
    if (k < 0) continue;
    const double* m = corner_of(th, k);
    const double* far = k == eh ? h1 : h0;
    const Point pm = rounded_corner(m), pf = rounded_corner(far);  // corners of the edge h0 -> h1
    const int side_far = orient(a, b, pf);
    for (const std::size_t v : {i, j}) {
      const i128 t = i128(r[v].p.x - pm.x) * (pf.x - pm.x) + i128(r[v].p.y - pm.y) * (pf.y - pm.y);
      const int ideal = t > 0 ? side_far : (t < 0 ? -side_far : 0);
      if (s[v] != 0 && s[v] != ideal && vertex_near_cut(v, kMoveUnits)) {
        s[v] = 0;
        c[v] = 0;
        touched = true;
      }
    }
    // Still crossed, with the corner between the ends: the crossing is the corner itself
    // (add_crossing names it and snap puts it there, however far rounding put the
    // constructed point).
    if (s[i] * s[j] < 0 && forced_count_ < kMaxForced && in_box(pm))
      forced_[forced_count_++] = Forced{l, std::int32_t(3 * th + k)};
  }
  return touched;
}

bool Vectorizer::clip_to_window(Ring& poly) {
  // Inside a rectangular window, every vertex is on or inside each window edge: the
  // classification below would leave the polygon as it is (a tenth of the dragon's
  // instructions in one beam went to finding that out, window edge by window edge).
  if (window_is_box_ && !poly.empty()) {
    const Box b = bounds(poly);
    if (b.x0 >= window_box_.x0 && b.x1 <= window_box_.x1 && b.y0 >= window_box_.y0 && b.y1 <= window_box_.y1)
      return false;
  }
  // The engine's own scratch, not thread_local: in a shared library every thread_local
  // access is a call (__tls_get_addr), 2% of a shadow beam's time at 4 per triangle.
  std::vector<int>& s = w_.clip_s;
  std::vector<i128>& c = w_.clip_c;
  Ring &left = w_.clip_left, &right = w_.clip_right;
  for (int w = 0; w < k_ && !poly.empty(); ++w) {
    const int side = classify_against(poly, window_[w], window_[(w + 1) % k_], window_line(w), s, c);
    if (side > 0) continue;
    if (side < 0) {
      poly.clear();
      return true;
    }
    const std::int32_t cut = window_line(w);
    split_exact(poly, s, c, cut, left, right, [&](std::int32_t edge, Point& p) { return snap(add_crossing(edge, cut), p); });
    poly.swap(left);
    if (!make_convex(poly)) poly.clear();
  }
  return true;
}

void Vectorizer::insert_all() {
  if (!opt_.depth_order) {
    for (std::int64_t t = 0; t < n_; ++t) insert(t);
    return;
  }
  // Front to back by nearest depth. The result does not depend on the order (paper §6),
  // but the work does: a triangle inserted behind what is already there is pruned by the
  // depth bounds near the root, while back to front (or mesh order) makes every triangle
  // split the polygons it covers into residuals that later triangles must cut again. On
  // the dragon this visits 3 leaves per triangle instead of 17.
  //
  // Any order is correct, so the key is the nearest depth to 32 bits (its top bits in an
  // order-preserving integer form: about 6 significant digits), and the sort two stable
  // radix passes over (key, index) words, a third of the cost of std::sort (which
  // small beams, like the primary renderer's tiles, keep: the passes clear 2^16 counts).
  BigVector<std::uint64_t>& order = w_.order;
  BigVector<std::uint64_t>& tmp = w_.order_tmp;
  order.resize(std::size_t(n_));
  tmp.resize(std::size_t(n_));
  for (std::int64_t t = 0; t < n_; ++t) {
    std::uint64_t bits;
    std::memcpy(&bits, &planes_[t].lo, sizeof bits);
    bits = (bits >> 63) ? ~bits : bits | (std::uint64_t(1) << 63);
    order[std::size_t(t)] = (bits & 0xffffffff00000000ull) | std::uint64_t(t);
  }
  if (n_ < (1 << 14)) {
    std::sort(order.begin(), order.end());
  } else {
    std::vector<std::uint32_t>& count = w_.radix_count;
    for (int shift = 32; shift < 64; shift += 16) {
      count.assign((1 << 16) + 1, 0);
      for (const std::uint64_t o : order) ++count[((o >> shift) & 0xffff) + 1];
      for (std::size_t d = 0; d < (1 << 16); ++d) count[d + 1] += count[d];
      for (const std::uint64_t o : order) tmp[count[(o >> shift) & 0xffff]++] = o;
      order.swap(tmp);
    }
  }
  auto index = [&](std::size_t i) { return std::int64_t(order[i] & 0xffffffffull); };
  // Depth order visits the per-triangle arrays at random: fetch a few triangles ahead, or
  // a quarter of the time goes to waiting for their first cache lines.
  constexpr std::size_t kAhead = 8;
  for (std::size_t i = 0; i < order.size(); ++i) {
    if (i + kAhead < order.size()) {
      const std::int64_t next = index(i + kAhead);
      __builtin_prefetch(tri_ + 9 * next);
      __builtin_prefetch(tri_ + 9 * next + 8);
      // A plane is 40 bytes: it may straddle two cache lines.
      __builtin_prefetch(&planes_[std::size_t(next)].a);
      __builtin_prefetch(&planes_[std::size_t(next)].hi);
      __builtin_prefetch(labels_ + next);
    }
    insert(index(i));
  }
}

void Vectorizer::maybe_rebuild() {
  const std::int64_t leaves = tree_.tree_leaf_count();
  if (rebuild_growth_ > 0 && leaves >= 64 && leaves > rebuild_growth_ * leaves_at_rebuild_) {
    tree_.rebuild();
    leaves_at_rebuild_ = leaves;
  }
}

void Vectorizer::insert(std::int64_t t64) {
  const std::int32_t t = std::int32_t(t64);
  Ring &tri = w_.tri, &cur = w_.cur, &left = w_.left, &right = w_.right, &front = w_.front, &back = w_.back;
  std::vector<int>& s = w_.s;
  std::vector<i128>& c = w_.c;
  std::vector<double>& d = w_.d;
  std::vector<std::int32_t>&leaves = w_.leaves, &visible = w_.visible;
  std::vector<VisiblePolygon>& pieces = w_.pieces;
  std::vector<Ring>& residuals = w_.residuals;

  maybe_rebuild();
  // Most triangles of a big mesh are hidden (two thirds of the dragon's): reject those
  // from the box of their rounded corners, before clipping and cutting anything. The
  // clipped polygon lies inside that box grown by a few units (hidden_before_clipping),
  // so the test is conservative.
  if (hidden_before_clipping(t)) return;
  edge_lines_.prefetch(t);  // read once the hosts are found and cut
  if (!fixed_point_polygon(t, tri)) return;
  const Box box = bounds(tri);
  const std::int64_t label = labels_[t];
  tree_.query(box, planes_[t].lo - depth_tol_, leaves);

  visible.clear();
  bool blocked = false;
  i128 visible_area = 0;
  const std::size_t nt = tri.size();

  edge_cuts(t, tri);
  std::vector<Point>&cut_a = w_.cut_a, &cut_b = w_.cut_b;

  for (const std::int32_t leaf : leaves) {
    const VisiblePolygon& host = tree_.poly(leaf);
    const std::int32_t old = host.owner;
    // Separating axes first, on the host as it is: most leaves a triangle's box meets
    // are disjoint from it, and are rejected here without copying or cutting anything.
    const bool separated = separated_from(host.ring, tri);
    if (separated) continue;
    // Crossings made while cutting a host that ends up unchanged are never referenced:
    // forget them, so the provenance table grows with the output, not with the work.
    const std::size_t prov_mark = extra_provs_.size(), line_mark = extra_lines_.size();
    auto discard = [&] {
      extra_provs_.resize(prov_mark);
      extra_lines_.resize(line_mark);
    };
    // Intersect (paper Algo. 1 line 7): cut the host by each edge of the triangle; the
    // parts outside an edge are the residual's convex pieces (at most one per edge).
    cur = host.ring;
    residuals.clear();
    bool overlap = true;
    order_cuts(host.ring);
    for (std::size_t k = 0; k < nt && overlap; ++k) {
      const std::size_t j = w_.cut_order[k];
      const Vertex& a = tri[j];
      const int side = classify_against(cur, cut_a[j], cut_b[j], a.line, s, c);
      if (side > 0) continue;
      if (side < 0) {
        overlap = false;
        break;
      }
      split_exact(
          cur, s, c, a.line, left, right, [&](std::int32_t edge, Point& p) { return snap(add_crossing(edge, a.line), p); });
      if (make_convex(right)) residuals.push_back(std::move(right));
      cur.swap(left);
      overlap = make_convex(cur);
    }
    if (!overlap) {
      discard();
      continue;
    }

    // Label (Algo. 1 line 9): which surface is nearer on the overlap.
    enum { kBehind, kFront, kPenetrating } order;
    double tol = depth_tol_;
    if (old < 0) {
      order = kFront;
    } else {
      d.resize(cur.size());
      double dmin = kInf, dmax = -kInf, dsum = 0.0;
      for (std::size_t k = 0; k < cur.size(); ++k) {
        d[k] = depth_of(t, cur[k].p) - depth_of(old, cur[k].p);
        dmin = std::min(dmin, d[k]);
        dmax = std::max(dmax, d[k]);
        dsum += d[k];
      }
      // The vertices of `cur` are rounded, so the depth difference is only known to within
      // its slope times a few grid steps; and two faces that share an edge meet only there.
      const Plane& pt = planes_[t];
      const Plane& po = planes_[old];
      const double slope = std::fabs(pt.a - po.a) + std::fabs(pt.b - po.b);
      tol = depth_tol_ + slope * 8.0 * kInvScale;
      if (dmax > tol && dmin < -tol && share_edge(t, old)) {
        order = dsum < 0 ? kFront : kBehind;
      } else if (dmax <= depth_tol_ && dmin >= -depth_tol_) {
        order = t < old ? kFront : kBehind;  // coincident: the lower index wins, in any order
      } else if (dmin >= -tol) {
        order = dsum < 0 ? kFront : kBehind;
      } else if (dmax <= tol) {
        order = dsum < 0 ? kFront : kBehind;
      } else if (opt_.split_penetrating) {
        order = kPenetrating;
      } else {
        order = dsum < 0 ? kFront : kBehind;  // the paper's no-penetration assumption
      }
    }

    if (order == kBehind) {
      discard();
      blocked = true;
      continue;
    }
    if (old >= 0 && labels_[old] == label) {
      // Shared label: never split. Take the host over only when the triangle covers it
      // whole and is nearer everywhere, so that its depth stays the front-most one.
      if (order == kFront && residuals.empty()) {
        VisiblePolygon p{cur, t, -1, ring_zmax(t, cur)};
        visible_area += twice_area(cur);
        tree_.set_leaf(leaf, std::move(p));
        visible.push_back(leaf);
      } else {
        discard();
        blocked = true;
      }
      continue;
    }

    pieces.clear();
    bool whole = order == kFront;
    if (order == kPenetrating) {
      // Beyond the paper (§8): cut the overlap where the two depth planes meet.
      const std::int32_t pen = add_line(LineRec{kPenetration, t, old});
      split_inexact(cur, d, tol, pen, front, back, [&](std::int32_t edge, Point& p) { return snap(add_crossing(edge, pen), p); });
      const bool has_front = make_convex(front);
      const bool has_back = make_convex(back);
      if (!has_front) {
        discard();
        blocked = true;
        continue;
      }
      if (has_back) {
        pieces.push_back(VisiblePolygon{front, t, -1, ring_zmax(t, front)});
        pieces.push_back(VisiblePolygon{back, old, -1, ring_zmax(old, back)});
        blocked = true;
      } else {
        whole = true;
      }
    }
    if (whole) {
      // Split (Algo. 1 lines 10-15) later, once it is known whether the triangle's
      // pieces merge: the host is then replaced by its residuals alone, and the pieces
      // that would have been made only to be removed again are never made.
      visible_area += twice_area(cur);
      Pending& p = next_pending();
      p.leaf = leaf;
      p.owner = old;
      p.overlap = cur;
      p.residuals.clear();
      for (Ring& r : residuals) p.residuals.push_back(std::move(r));
      continue;
    }
    append_pieces(residuals, old, pieces);
    // Split (Algo. 1 lines 10-15): the host's leaf becomes a subtree of the pieces.
    tree_.replace(leaf, pieces);
  }

  // Merge (Algo. 1 lines 18-25): the triangle is wholly visible, so its pieces become one
  // leaf. The area test also covers parts of the triangle hidden in subtrees the depth
  // bound pruned; its slack is the rounding of the crossings.
  const std::size_t num_pending = w_.pending_count, num_pieces = visible.size() + num_pending;
  w_.pending_count = 0;
  bool merge = !blocked && num_pieces >= 2;
  if (merge) {
    i128 perimeter = 0;
    for (std::size_t j = 0; j < nt; ++j) {
      const Point& a = tri[j].p;
      const Point& b = tri[j + 1 == nt ? 0 : j + 1].p;
      perimeter += i128(std::llabs(b.x - a.x) + std::llabs(b.y - a.y));
    }
    const i128 slack = 4 * i128(num_pieces + 1) * (perimeter + 1);
    merge = visible_area + slack >= twice_area(tri);
  }
  if (!merge) {  // each host becomes the triangle's piece and the host's residuals
    for (std::size_t k = 0; k < num_pending; ++k) {
      Pending& p = w_.pending[k];
      pieces.clear();
      const double zmax = ring_zmax(t, p.overlap);  // before the ring is moved from
      pieces.push_back(VisiblePolygon{std::move(p.overlap), t, -1, zmax});
      append_pieces(p.residuals, p.owner, pieces);
      tree_.replace(p.leaf, pieces);
    }
    return;
  }
  // The whole triangle takes the place of one piece: a host taken over whole (no tree
  // change but the refit), else a host left with residuals. The paper keeps the piece
  // closest to the root; the tree is kept balanced (Vbvh rotates), so the pieces' depths
  // differ little, and finding them walked a dozen parent links per triangle, in cache
  // misses, for no measurable gain in the queries (32.6 nodes per query either way at
  // 400k triangles).
  VisiblePolygon whole_triangle{tri, t, -1, ring_zmax(t, tri)};
  bool placed = false;
  auto take_or_remove = [&](std::int32_t leaf) {  // a leaf the triangle covers whole
    if (placed) {
      tree_.remove(leaf);
    } else {
      tree_.set_leaf(leaf, std::move(whole_triangle));
      placed = true;
    }
  };
  for (const std::int32_t leaf : visible) take_or_remove(leaf);
  for (std::size_t k = 0; k < num_pending; ++k)
    if (w_.pending[k].residuals.empty()) take_or_remove(w_.pending[k].leaf);
  for (std::size_t k = 0; k < num_pending; ++k) {
    Pending& p = w_.pending[k];
    if (p.residuals.empty()) continue;
    pieces.clear();
    append_pieces(p.residuals, p.owner, pieces);
    if (!placed) {
      pieces.push_back(std::move(whole_triangle));
      placed = true;
    }
    tree_.replace(p.leaf, pieces);
  }
}

void Vectorizer::append_pieces(std::vector<Ring>& rings, std::int32_t owner, std::vector<VisiblePolygon>& pieces) const {
  for (Ring& r : rings) {
    const double zmax = ring_zmax(owner, r);  // before the ring is moved from
    pieces.push_back(VisiblePolygon{std::move(r), owner, -1, zmax});
  }
}

Vectorizer::Pending& Vectorizer::next_pending() {
  if (w_.pending_count == w_.pending.size()) w_.pending.emplace_back();
  return w_.pending[w_.pending_count++];
}

void Vectorizer::emit(VectorizeOutput& out) const {
  out.clear();
  std::vector<Ring> merged;
  std::vector<const Ring*> rings;
  std::vector<std::int32_t> owners;
  for (const VisiblePolygon& p : tree_.polygons()) {
    if (p.node < 0) continue;
    rings.push_back(&p.ring);
    owners.push_back(p.owner);
  }
  if (opt_.merge_convex) {
    merged.reserve(rings.size());
    for (const Ring* r : rings) merged.push_back(*r);
    merge_convex_neighbours(merged, owners);
    rings.clear();
    for (const Ring& r : merged) rings.push_back(&r);
  }
  std::size_t vertices = 0;
  for (const Ring* r : rings) vertices += r->size();
  out.xy.reserve(2 * vertices);
  out.prov.reserve(7 * vertices);
  out.offsets.reserve(rings.size() + 1);
  out.labels.reserve(rings.size());
  out.triangle.reserve(rings.size());
  for (std::size_t k = 0; k < rings.size(); ++k) {
    for (const Vertex& v : *rings[k]) {
      out.xy.push_back(to_double(v.p.x));
      out.xy.push_back(to_double(v.p.y));
      const ProvRec pr = prov(v.prov);
      std::int64_t row[7] = {pr.kind, -1, -1, -1, -1, -1, -1};
      if (pr.kind == kCrossing) {
        const LineRec la = line(pr.line_a), lb = line(pr.line_b);
        row[1] = la.type, row[2] = la.a, row[3] = la.b;
        row[4] = lb.type, row[5] = lb.a, row[6] = lb.b;
      } else {
        row[1] = pr.a, row[2] = pr.b;
      }
      out.prov.insert(out.prov.end(), row, row + 7);
    }
    out.offsets.push_back(std::int64_t(out.xy.size() / 2));
    out.labels.push_back(label_of(owners[k]));
    out.triangle.push_back(owners[k]);
  }
}

namespace {
struct EdgeKey {
  Point a, b;
  bool operator==(const EdgeKey& o) const { return a == o.a && b == o.b; }
};
struct EdgeHash {
  std::size_t operator()(const EdgeKey& k) const {
    std::uint64_t h = std::uint64_t(k.a.x) * 0x9E3779B97F4A7C15ull;
    h ^= std::uint64_t(k.a.y) + 0x7F4A7C159E3779B9ull + (h << 6) + (h >> 2);
    h ^= std::uint64_t(k.b.x) + 0x94D049BB133111EBull + (h << 6) + (h >> 2);
    h ^= std::uint64_t(k.b.y) + 0xBF58476D1CE4E5B9ull + (h << 6) + (h >> 2);
    return std::size_t(h);
  }
};
}  // namespace

void merge_convex_neighbours(std::vector<Ring>& rings, std::vector<std::int32_t>& owners) {
  std::vector<char> alive(rings.size(), 1);
  for (bool changed = true; changed;) {
    changed = false;
    std::unordered_map<EdgeKey, std::pair<std::int32_t, std::int32_t>, EdgeHash> edges;
    for (std::size_t r = 0; r < rings.size(); ++r) {
      if (!alive[r]) continue;
      const std::size_t n = rings[r].size();
      for (std::size_t i = 0; i < n; ++i)
        edges[EdgeKey{rings[r][i].p, rings[r][(i + 1) % n].p}] = {std::int32_t(r), std::int32_t(i)};
    }
    std::vector<char> touched(rings.size(), 0);
    for (std::size_t r = 0; r < rings.size(); ++r) {
      if (!alive[r] || touched[r]) continue;
      const std::size_t n = rings[r].size();
      for (std::size_t i = 0; i < n; ++i) {
        const Point p = rings[r][i].p, q = rings[r][(i + 1) % n].p;
        auto it = edges.find(EdgeKey{q, p});
        if (it == edges.end()) continue;
        const std::int32_t o = it->second.first, j = it->second.second;
        if (o == std::int32_t(r) || !alive[o] || touched[o] || owners[o] != owners[r]) continue;
        const Ring& R = rings[r];
        const Ring& S = rings[o];
        const std::size_t m = S.size();
        // R = [.., p, q, ..] and S = [.., q, p, ..]: the union is R from q round to just
        // before p, then S from p round to just before q; it is convex iff both joints turn left.
        const Point& r_before_p = R[(i + n - 1) % n].p;
        const Point& r_after_q = R[(i + 2) % n].p;
        const Point& s_before_q = S[(j + m - 1) % m].p;
        const Point& s_after_p = S[(j + 2) % m].p;
        if (cross(r_before_p, p, s_after_p) < 0 || cross(s_before_q, q, r_after_q) < 0) continue;
        Ring u;
        for (std::size_t k = 0; k + 1 < n; ++k) u.push_back(R[(i + 1 + k) % n]);
        for (std::size_t k = 0; k + 1 < m; ++k) u.push_back(S[(j + 1 + k) % m]);
        if (!make_convex(u)) continue;
        rings[r] = std::move(u);
        alive[o] = 0;
        touched[r] = touched[o] = 1;
        changed = true;
        break;
      }
    }
  }
  std::size_t w = 0;
  for (std::size_t r = 0; r < rings.size(); ++r) {
    if (!alive[r]) continue;
    if (w != r) {  // a self-move would empty the ring
      rings[w] = std::move(rings[r]);
      owners[w] = owners[r];
    }
    ++w;
  }
  rings.resize(w);
  owners.resize(w);
}

// --- subtraction (shadow beams with a planar light; see vectorizer.h) -----------------

void Vectorizer::edge_cuts(std::int32_t t, const Ring& tri) {
  // Cut along the input edges themselves (through the rounded input vertices), not
  // through the window-clipped polygon's rounded corners, which may be close together
  // and tilt the line by their rounding over a long lever.
  const std::size_t nt = tri.size();
  w_.cut_a.resize(nt);
  w_.cut_b.resize(nt);
  const double* v = tri_ + 9 * std::int64_t(t);
  for (std::size_t j = 0; j < nt; ++j) {
    const Point& ra = tri[j].p;
    const Point& rb = tri[j + 1 == nt ? 0 : j + 1].p;
    w_.cut_a[j] = ra;
    w_.cut_b[j] = rb;
    const std::int32_t l = tri[j].line;
    if (l >= 3 * n_ || l / 3 != t) continue;
    const int e = l % 3;
    const double* p = v + 3 * e;
    const double* q = v + 3 * ((e + 1) % 3);
    if (!within_guard(p) || !within_guard(q)) continue;
    Point pa = rounded_corner(p), pb = rounded_corner(q);
    if (i128(pb.x - pa.x) * (rb.x - ra.x) + i128(pb.y - pa.y) * (rb.y - ra.y) < 0) std::swap(pa, pb);
    w_.cut_a[j] = pa;
    w_.cut_b[j] = pb;
  }
  w_.cut_ux.resize(nt);
  w_.cut_uy.resize(nt);
  for (std::size_t j = 0; j < nt; ++j) {
    const double dx = double(w_.cut_b[j].x - w_.cut_a[j].x), dy = double(w_.cut_b[j].y - w_.cut_a[j].y);
    const double len = std::sqrt(dx * dx + dy * dy);
    w_.cut_ux[j] = len > 0.0 ? dx / len : 0.0;
    w_.cut_uy[j] = len > 0.0 ? dy / len : 0.0;
  }
}

void Vectorizer::order_cuts(const Ring& host) {
  // Cutting a host by the triangle's edges in turn leaves, outside each edge, a residual
  // bounded by the lines cut before it: the first cut's residual runs along its whole line
  // across the host, the last one's is fenced in by all the others. Cutting first along
  // the line with the most of the host outside it (the sum of its vertices' distances
  // beyond the line, in double: only the order depends on it) gives that largest part one
  // fat residual, where edge order sliced it into slivers along every later line. Those
  // slivers are what later triangles meet and cut again: on the dragon in one beam this
  // makes 17% fewer hosts to cut and 10% fewer output polygons (exact outside areas
  // instead of distance sums: 1.5% fewer hosts again, for more work than that saves).
  const std::size_t nt = w_.cut_a.size();
  std::vector<double>& score = w_.cut_score;
  std::vector<std::int32_t>& order = w_.cut_order;
  score.resize(nt);
  order.resize(nt);
  for (std::size_t j = 0; j < nt; ++j) {
    const Point& a = w_.cut_a[j];
    const double ux = w_.cut_ux[j], uy = w_.cut_uy[j];
    double outside = 0.0;
    for (const Vertex& v : host) {
      const double d = ux * double(v.p.y - a.y) - uy * double(v.p.x - a.x);
      outside += max_of(-d, 0.0);  // d < 0 ? -d : 0 (-0.0 for d = 0 adds nothing), without a branch
    }
    score[j] = outside;
    // Insertion sort, most outside first; ties keep edge order.
    std::size_t k = j;
    for (; k > 0 && score[order[k - 1]] < outside; --k) order[k] = order[k - 1];
    order[k] = std::int32_t(j);
  }
}

namespace {
// Some edge of the convex counter-clockwise ring r has all of ring o on its outer side or
// on its line.
bool some_edge_separates(const Ring& r, const Ring& o) {
  const std::size_t n = r.size();
  for (std::size_t i = 0; i < n; ++i) {
    const Point& a = r[i].p;
    const Point& b = r[i + 1 == n ? 0 : i + 1].p;
    bool all_out = true;
    for (std::size_t j = 0; j < o.size() && all_out; ++j) all_out = cross(a, b, o[j].p) <= 0;
    if (all_out) return true;
  }
  return false;
}

// Convex counter-clockwise rings a and b share no interior.
bool rings_apart(const Ring& a, const Ring& b) { return some_edge_separates(a, b) || some_edge_separates(b, a); }
}  // namespace

bool Vectorizer::separated_from(const Ring& host, const Ring& tri) const {
  // The triangle's cut lines first, then the host's own edges: a host near a corner of
  // the triangle is often cut off by none of the triangle's edges alone.
  const std::size_t nt = tri.size();
  for (std::size_t j = 0; j < nt; ++j) {
    bool all_right = true;
    for (const Vertex& v : host) {
      if (cross(w_.cut_a[j], w_.cut_b[j], v.p) > 0) {
        all_right = false;
        break;
      }
    }
    if (all_right) return true;
  }
  return some_edge_separates(host, tri);
}

void Vectorizer::drop_uncovered() {
  std::vector<std::int32_t>& ids = w_.leaves;
  ids.clear();
  const BigVector<VisiblePolygon>& polys = tree_.polygons();
  for (std::size_t i = 0; i < polys.size(); ++i)
    if (polys[i].node >= 0 && polys[i].owner < 0) ids.push_back(std::int32_t(i));
  for (const std::int32_t id : ids) tree_.remove(id);
}

bool Vectorizer::place_disjoint(const std::int64_t* ids, std::size_t count) {
  constexpr std::size_t kMaxPlaced = 8;
  const BigVector<VisiblePolygon>& polys = tree_.polygons();
  if (count == 0 || count > kMaxPlaced || polys.size() != 1 || polys[0].owner >= 0 ||
      polys[0].node != Vbvh::kTreeRoot)
    return false;
  std::vector<VisiblePolygon>& pieces = w_.pieces;
  pieces.clear();
  // Clipping to the window records crossings: forget them if the faces are inserted instead.
  const std::size_t prov_mark = extra_provs_.size(), line_mark = extra_lines_.size();
  for (std::size_t i = 0; i < count; ++i) {
    Ring& r = w_.tri;
    // Degenerate after rounding: insert would drop it too.
    if (!fixed_point_polygon(ids[i], r)) continue;
    for (const VisiblePolygon& other : pieces) {
      if (!rings_apart(r, other.ring)) {
        extra_provs_.resize(prov_mark);
        extra_lines_.resize(line_mark);
        return false;
      }
    }
    const std::int32_t t = std::int32_t(ids[i]);
    const double zmax = ring_zmax(t, r);
    pieces.push_back(VisiblePolygon{std::move(r), t, -1, zmax});
  }
  if (pieces.empty()) {
    tree_.remove(0);
  } else {
    tree_.replace(0, pieces);
  }
  return true;
}

void Vectorizer::subtract(std::int64_t t64) {
  if (empty()) return;
  const std::int32_t t = std::int32_t(t64);
  Ring &tri = w_.tri, &cur = w_.cur, &left = w_.left, &right = w_.right;
  std::vector<int>& s = w_.s;
  std::vector<i128>& c = w_.c;
  std::vector<std::int32_t>& leaves = w_.leaves;
  std::vector<VisiblePolygon>& pieces = w_.pieces;
  std::vector<Ring>& residuals = w_.residuals;

  maybe_rebuild();
  if (!fixed_point_polygon(t, tri)) return;
  tree_.query(bounds(tri), -kInf, leaves);
  if (leaves.empty()) return;
  edge_cuts(t, tri);
  const std::size_t nt = tri.size();
  for (const std::int32_t leaf : leaves) {
    const VisiblePolygon& host = tree_.poly(leaf);
    if (separated_from(host.ring, tri)) continue;
    const std::int32_t owner = host.owner;
    const std::size_t prov_mark = extra_provs_.size(), line_mark = extra_lines_.size();
    // What lies outside the triangle stays, as at most one convex piece per edge.
    cur = host.ring;
    residuals.clear();
    bool overlap = true;
    order_cuts(host.ring);
    for (std::size_t k = 0; k < nt && overlap; ++k) {
      const std::size_t j = w_.cut_order[k];
      const std::int32_t line = tri[j].line;
      // An edge along the window's border (where the window clipped the triangle) cuts
      // nothing: all that is left lies inside the window. Only rounding could make it cut,
      // and a light edge running just inside the border would then cross it at a sliver
      // angle, a vertex no provenance rebuilds well.
      if (line >= 3 * n_ && line < 3 * n_ + k_) continue;
      const int side = classify_against(cur, w_.cut_a[j], w_.cut_b[j], line, s, c);
      if (side > 0) continue;
      if (side < 0) {
        overlap = false;
        break;
      }
      split_exact(cur, s, c, line, left, right, [&](std::int32_t edge, Point& p) { return snap(add_crossing(edge, line), p); });
      if (make_convex(right)) residuals.push_back(std::move(right));
      cur.swap(left);
      overlap = make_convex(cur);
    }
    if (!overlap) {  // untouched: forget the crossings made while finding out
      extra_provs_.resize(prov_mark);
      extra_lines_.resize(line_mark);
      continue;
    }
    if (residuals.empty()) {
      tree_.remove(leaf);
      continue;
    }
    pieces.clear();
    append_pieces(residuals, owner, pieces);
    tree_.replace(leaf, pieces);
  }
}

bool Vectorizer::cut_along(std::int64_t t64, int e) {
  const double* v = tri_ + 9 * t64;
  const double* p = v + 3 * e;
  const double* q = v + 3 * ((e + 1) % 3);
  if (!within_guard(p) || !within_guard(q)) return false;
  if (empty()) return true;
  const Point a = rounded_corner(p), b = rounded_corner(q);
  if (a == b) return true;
  const std::int32_t line = std::int32_t(3 * t64 + e);
  std::vector<std::int32_t>& leaves = w_.leaves;

  maybe_rebuild();
  // A segment along an axis has a box of zero width: the tree's strict overlap test
  // still finds every polygon whose interior it crosses (those reach past it on both sides).
  tree_.query(Box{std::min(a.x, b.x), std::min(a.y, b.y), std::max(a.x, b.x), std::max(a.y, b.y)}, -kInf, leaves);
  for (const std::int32_t leaf : leaves) {
    const VisiblePolygon& host = tree_.poly(leaf);
    // The segment crosses the host when its line does and its ends do not both lie on the
    // outer side of one host edge (touching is not crossing): with the line's own test,
    // these are the separating axes of a convex polygon and a segment. The host's edges
    // go first: they are a few integer products, the line's test reads edge classes and
    // exact sides, and 70% of the hosts a shadow beam's cut meets (under the spot cow)
    // are apart from the segment though its line crosses them.
    // A segment that enters by at most kGrazeUnits counts as apart too: it runs along
    // that host edge, which an earlier cut along a nearly collinear edge made (a mesh edge
    // split at its midpoint, seen along a silhouette). Cutting there only splits off a
    // sliver along the segment (ideal_sides keeps its vertices sound): under the
    // subdivided cow, 18% more light vertices without this test. Not cutting leaves the
    // host a sliver kGrazeUnits wide along the segment on the wrong side.
    constexpr double kGrazeUnits = 4.0;
    const std::size_t nh = host.ring.size();
    bool apart = false;
    // Both ends on the outer side (ca, cb <= 0) is within the reach too (reach >= 0, and
    // as_double keeps signs), so one comparison per edge decides, with no branch on it.
    for (std::size_t i = 0; i < nh && !apart; ++i) {
      const Point& h0 = host.ring[i].p;
      const Point& h1 = host.ring[i + 1 == nh ? 0 : i + 1].p;
      const i128 ca = cross(h0, h1, a), cb = cross(h0, h1, b);
      const double dx = double(h1.x - h0.x), dy = double(h1.y - h0.y);
      const double reach = kGrazeUnits * std::sqrt(dx * dx + dy * dy);  // hypot's care for overflow is not needed
      apart = max_of(as_double(ca), as_double(cb)) <= reach;
    }
    if (apart || classify_against(host.ring, a, b, line, w_.s, w_.c) != 0) continue;
    const std::int32_t owner = host.owner;
    split_exact(host.ring, w_.s, w_.c, line, w_.left, w_.right,
                [&](std::int32_t edge, Point& x) { return snap(add_crossing(edge, line), x); });
    w_.residuals.clear();
    if (make_convex(w_.left)) w_.residuals.push_back(std::move(w_.left));
    if (make_convex(w_.right)) w_.residuals.push_back(std::move(w_.right));
    w_.pieces.clear();
    append_pieces(w_.residuals, owner, w_.pieces);
    if (w_.pieces.empty())
      tree_.remove(leaf);
    else
      tree_.replace(leaf, w_.pieces);
  }
  return true;
}

}  // namespace tv
