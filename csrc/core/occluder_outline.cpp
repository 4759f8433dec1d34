// Cut edges and cover triangles of a subtraction beam's occluders; see occluder_outline.h.
#include "occluder_outline.h"

#include <algorithm>
#include <cmath>

namespace tv {

int fixed_winding(const double* xyz, Point* corners) {
  // One test of the three corners, not an exit per corner (data: mispredicted).
  if (!(within_guard(xyz) & within_guard(xyz + 3) & within_guard(xyz + 6))) return 0;
  for (int j = 0; j < 3; ++j) corners[j] = rounded_corner(xyz + 3 * j);
  return orient(corners[0], corners[1], corners[2]);
}

CoverTriangle cover_triangle(const Point* corners, int winding) {
  CoverTriangle t;
  for (int j = 0; j < 3; ++j) t.c[j] = Point{3 * corners[j].x, 3 * corners[j].y};
  // Pairwise min / max (conditional moves), not the initializer-list forms (branches).
  t.x0 = std::min(t.c[0].x, std::min(t.c[1].x, t.c[2].x)), t.x1 = std::max(t.c[0].x, std::max(t.c[1].x, t.c[2].x));
  t.y0 = std::min(t.c[0].y, std::min(t.c[1].y, t.c[2].y)), t.y1 = std::max(t.c[0].y, std::max(t.c[1].y, t.c[2].y));
  t.winding = winding;
  return t;
}

void occluder_outline(const OutlineInput& in, OccluderOutline& out) {
  // face -> its regular piece in this beam, -1, or kMissesWindow.
  constexpr std::int32_t kMissesWindow = -2;
  std::vector<std::int32_t>& slot = out.slot;
  std::vector<signed char>& winding = out.winding;
  std::vector<Point>& corners = out.corners;
  if (std::int64_t(slot.size()) < in.num_faces) slot.assign(std::size_t(in.num_faces), -1);
  const std::size_t n = in.count;
  out.regular.assign(n, 0);
  out.cut_edges.assign(n, 0);
  out.cover.clear();
  winding.assign(n, 0);
  corners.resize(3 * n);
  for (std::size_t i = 0; i < n; ++i) {
    if (!in.whole_occluder[i]) continue;
    winding[i] = static_cast<signed char>(fixed_winding(in.xyz + 9 * i, &corners[3 * i]));
    if (winding[i] != 0) slot[std::size_t(in.face[i])] = std::int32_t(i);
  }
  if (in.missed)
    for (const std::int64_t f : *in.missed) slot[std::size_t(f)] = kMissesWindow;
  for (std::size_t i = 0; i < n; ++i) {
    if (winding[i] == 0) continue;
    out.regular[i] = 1;
    const std::int64_t* nb = in.neighbors + 3 * in.face[i];
    unsigned char cuts = 0;
    for (int j = 0; j < 3; ++j) {
      const std::int32_t g = nb[j] < 0 ? -1 : slot[std::size_t(nb[j])];
      const bool partner = g == kMissesWindow || (g >= 0 && winding[std::size_t(g)] == winding[i]) ||
                           (g == -1 && nb[j] >= 0 && in.settled && in.settled(in.settled_context, nb[j]) == winding[i]);
      if (!partner) cuts |= static_cast<unsigned char>(1u << j);
    }
    out.cut_edges[i] = cuts;
    out.cover.push_back(cover_triangle(&corners[3 * i], winding[i]));
  }
  for (std::size_t i = 0; i < n; ++i)
    if (winding[i] != 0) slot[std::size_t(in.face[i])] = -1;
  if (in.missed)
    for (const std::int64_t f : *in.missed) slot[std::size_t(f)] = -1;
}

// The centroid of a large triangle of its corners (the first corner, the corner farthest
// from it, the corner farthest from the line through those two). A rounded cut may leave
// a corner of the ring a rounding unit past the occluder it follows, so the point must
// keep away from the corners: a triangle of three neighbouring corners can be such a sliver.
bool interior_point3(const Ring& r, Point& q) {
  const std::size_t n = r.size();
  if (n < 3) return false;
  const Point& a = r[0].p;
  std::size_t ib = 1;
  i128 best = -1;
  for (std::size_t j = 1; j < n; ++j) {
    const i128 dx = r[j].p.x - a.x, dy = r[j].p.y - a.y;
    const i128 d2 = dx * dx + dy * dy;
    if (d2 > best) best = d2, ib = j;
  }
  const Point& b = r[ib].p;
  std::size_t ic = 0;
  best = 0;
  for (std::size_t j = 1; j < n; ++j) {
    const i128 h = cross(a, b, r[j].p);
    const i128 ah = h < 0 ? -h : h;
    if (ah > best) best = ah, ic = j;
  }
  if (best == 0) return false;
  const Point& c = r[ic].p;
  q = Point{a.x + b.x + c.x, a.y + b.y + c.y};
  return true;
}

void CoverGrid::build(const std::vector<CoverTriangle>& cover, i64 x0, i64 y0, i64 x1, i64 y1) {
  cover_ = &cover;
  // About 4 triangles per cell; a triangle over more than kMaxSpan cells (one close to the
  // point) goes to the list that every query reads instead.
  constexpr i64 kMaxSpan = 64;
  cells_ = int(std::clamp(std::sqrt(double(cover.size()) / 4.0), 1.0, 64.0));
  x0_ = x0, y0_ = y0;
  cell_w_ = std::max<i64>(1, (x1 - x0) / cells_ + 1);
  cell_h_ = std::max<i64>(1, (y1 - y0) / cells_ + 1);
  auto span = [&](const CoverTriangle& t, int& cx0, int& cy0, int& cx1, int& cy1) {
    auto cell = [&](i64 v, i64 lo, i64 w) { return int(std::clamp<i64>((v - lo) / w, 0, cells_ - 1)); };
    cx0 = cell(t.x0, x0_, cell_w_), cx1 = cell(t.x1, x0_, cell_w_);
    cy0 = cell(t.y0, y0_, cell_h_), cy1 = cell(t.y1, y0_, cell_h_);
  };
  const std::size_t total = std::size_t(cells_) * std::size_t(cells_);
  start_.assign(total + 1, 0);
  everywhere_.clear();
  // Each triangle's cell range, found once for both passes (four divisions each).
  spans_.resize(cover.size());
  for (std::size_t i = 0; i < cover.size(); ++i) {
    Span& sp = spans_[i];
    span(cover[i], sp.x0, sp.y0, sp.x1, sp.y1);
    if (i64(sp.x1 - sp.x0 + 1) * (sp.y1 - sp.y0 + 1) > kMaxSpan) {
      sp.x0 = -1;  // read by every query instead
      everywhere_.push_back(std::int32_t(i));
      continue;
    }
    for (int y = sp.y0; y <= sp.y1; ++y)
      for (int x = sp.x0; x <= sp.x1; ++x) ++start_[std::size_t(y * cells_ + x) + 1];
  }
  for (std::size_t k = 0; k < total; ++k) start_[k + 1] += start_[k];
  items_.resize(std::size_t(start_[total]));
  std::vector<std::int32_t>& fill = fill_;
  fill.assign(start_.begin(), start_.end() - 1);
  for (std::size_t i = 0; i < cover.size(); ++i) {
    const Span& sp = spans_[i];
    if (sp.x0 < 0) continue;
    for (int y = sp.y0; y <= sp.y1; ++y)
      for (int x = sp.x0; x <= sp.x1; ++x) items_[std::size_t(fill[std::size_t(y * cells_ + x)]++)] = std::int32_t(i);
  }
}

bool CoverGrid::covers(const Point& q) const {
  const std::vector<CoverTriangle>& cover = *cover_;
  for (const std::int32_t i : everywhere_)
    if (cover[std::size_t(i)].covers(q)) return true;
  // Cells clamp to the grid on both sides (build does the same), so a point outside the
  // box still meets every triangle that covers it.
  const int cx = int(std::clamp<i64>((q.x - x0_) / cell_w_, 0, cells_ - 1));
  const int cy = int(std::clamp<i64>((q.y - y0_) / cell_h_, 0, cells_ - 1));
  const std::size_t k = std::size_t(cy * cells_ + cx);
  for (std::int32_t j = start_[k]; j < start_[k + 1]; ++j)
    if (cover[std::size_t(items_[std::size_t(j)])].covers(q)) return true;
  return false;
}

}  // namespace tv
