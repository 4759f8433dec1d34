// Binning of the uncovered window's polygons: each is listed in every cell its polygon
// (grown by a margin) touches, found row by row from where its edges cross the rows.
#include "background_grid.h"

#include <algorithm>
#include <cmath>

namespace tv {

void BackgroundGrid::Cells::set(const Box& a, int cells) {
  area = a;
  n = std::max(cells, 1);
  w = cell_size(a.x1 - a.x0, n);
  h = cell_size(a.y1 - a.y0, n);
}

void BackgroundGrid::reset(const Box& area, int cells, int cover_cells) {
  grid_.set(area, cells);
  cover_grid_.set(area, cover_cells);
  const std::size_t m = std::size_t(grid_.n) * grid_.n;
  // Keep the lists' storage: one engine serves many beams in turn.
  if (lists_.size() > m) lists_.resize(m);
  for (auto& l : lists_) l.clear();
  lists_.resize(m);
  cover_.assign(std::size_t(cover_grid_.n) * cover_grid_.n, -INFINITY);
  count_ = 0;
}

template <class F>
void BackgroundGrid::for_each_cell(const Ring& ring, F&& f) const {
  const Box b = bounds(ring);
  const Cells& g = grid_;
  const auto [r0, r1, c0, c1] = g.span(b);
  if (r0 == r1 || c0 == c1) {  // one row or column: the box's cells are the ring's
    for (int r = r0; r <= r1; ++r)
      for (int c = c0; c <= c1; ++c) f(r * g.n + c);
    return;
  }
  const std::size_t n = ring.size();
  for (int r = r0; r <= r1; ++r) {
    // The ring's extent in x within the row's band (grown by the margin): its vertices
    // inside the band and its edges' crossings of the band's two sides. Doubles are
    // exact enough: a few units off only shifts the extent within its margin.
    const double ylo = double(g.area.y0 + i64(r) * g.h - kMargin);
    const double yhi = double(g.area.y0 + i64(r + 1) * g.h + kMargin);
    double xlo = INFINITY, xhi = -INFINITY;
    for (std::size_t i = 0; i < n; ++i) {
      const Point& p = ring[i].p;
      const Point& q = ring[i + 1 == n ? 0 : i + 1].p;
      const double py = double(p.y), qy = double(q.y);
      if (py >= ylo && py <= yhi) {
        xlo = std::min(xlo, double(p.x));
        xhi = std::max(xhi, double(p.x));
      }
      for (const double yy : {ylo, yhi}) {
        if ((py < yy) != (qy < yy)) {
          const double x = double(p.x) + double(q.x - p.x) * ((yy - py) / (qy - py));
          xlo = std::min(xlo, x);
          xhi = std::max(xhi, x);
        }
      }
    }
    if (!(xlo <= xhi)) continue;
    const int a = std::max(c0, g.column(i64(std::floor(xlo)) - kMargin - 1));
    const int e = std::min(c1, g.column(i64(std::ceil(xhi)) + kMargin + 1));
    for (int c = a; c <= e; ++c) f(r * g.n + c);
  }
}

void BackgroundGrid::add(std::int32_t id, const Ring& ring) {
  if (std::size_t(id) >= listed_.size()) listed_.resize(std::size_t(id) + 1, Listed{0, 0, 0, 0, 0, 0});
  const Box b = bounds(ring);
  Listed& l = listed_[std::size_t(id)];
  l.x0 = std::int32_t(b.x0), l.y0 = std::int32_t(b.y0), l.x1 = std::int32_t(b.x1), l.y1 = std::int32_t(b.y1);
  l.seen = 0;
  const Entry e{id, ++l.generation};
  ++count_;
  // Within one cell (as every piece of a window split into cells is), one list is
  // enough: a box that overlaps the polygon holds one of its interior points, which lie
  // in that cell, so a query reads it (the margin only serves the others, which are
  // listed wherever they come within it).
  const int c = grid_.column(b.x0), r = grid_.row(b.y0);
  if (c == grid_.column(b.x1 - 1) && r == grid_.row(b.y1 - 1)) {
    lists_[std::size_t(r) * grid_.n + c].push_back(e);
    return;
  }
  for_each_cell(ring, [&](int cell) { lists_[cell].push_back(e); });
}

void BackgroundGrid::remove(std::int32_t id) {
  ++listed_[std::size_t(id)].generation;
  --count_;
}

void BackgroundGrid::cover(const Box& box, double zmax) {
  const Cells& g = cover_grid_;
  const auto [r0, r1, c0, c1] = g.span(box);
  for (int r = r0; r <= r1; ++r) {
    for (int c = c0; c <= c1; ++c) {
      double& z = cover_[std::size_t(r) * g.n + c];
      z = std::max(z, zmax);
    }
  }
}

void BackgroundGrid::clear_cover() { std::fill(cover_.begin(), cover_.end(), -INFINITY); }

bool BackgroundGrid::query(const Box& box, double zmin, std::vector<std::int32_t>& out) const {
  if (++epoch_ == 0) {  // wrapped: forget every earlier query
    for (Listed& l : listed_) l.seen = 0;
    epoch_ = 1;
  }
  const Cells& g = grid_;
  const auto [r0, r1, c0, c1] = g.span(box);
  const bool one_cell = r0 == r1 && c0 == c1;  // then no polygon is met twice
  for (int r = r0; r <= r1; ++r) {
    for (int c = c0; c <= c1; ++c) {
      std::vector<Entry>& l = lists_[std::size_t(r) * g.n + c];
      std::size_t keep = 0;
      for (const Entry e : l) {
        Listed& p = listed_[std::size_t(e.id)];
        if (p.generation != e.generation) continue;  // removed since: drop it
        l[keep++] = e;
        if (!one_cell) {
          if (p.seen == epoch_) continue;
          p.seen = epoch_;
        }
        if (p.overlaps(box)) out.push_back(e.id);
      }
      l.resize(keep);
    }
  }
  return cover_in_front(box, zmin);
}

bool BackgroundGrid::cover_in_front(const Box& box, double zmin) const {
  const Cells& h = cover_grid_;
  const auto [s0, s1, d0, d1] = h.span(box);
  for (int r = s0; r <= s1; ++r)
    for (int c = d0; c <= d1; ++c)
      if (!(cover_[std::size_t(r) * h.n + c] < zmin)) return false;
  return true;
}

bool BackgroundGrid::meets_nothing(const Box& box, double zmin) const {
  if (!cover_in_front(box, zmin)) return false;
  const Cells& g = grid_;
  const auto [r0, r1, c0, c1] = g.span(box);
  for (int r = r0; r <= r1; ++r) {
    for (int c = c0; c <= c1; ++c) {
      for (const Entry e : lists_[std::size_t(r) * g.n + c]) {
        const Listed& p = listed_[std::size_t(e.id)];
        if (p.generation == e.generation && p.overlaps(box)) return false;
      }
    }
  }
  return true;
}

}  // namespace tv
