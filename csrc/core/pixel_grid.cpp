// Tiled primary visibility: bin triangles to tiles, vectorize each tile, cut the visible
// polygons along pixel lines, and translate provenance from tile to image terms.
#include "pixel_grid.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#ifdef TORCHVEC_WITH_OPENMP
#include <omp.h>
#endif

namespace tv {

namespace {

struct TileResult {
  PixelPolygonsOutput out;  // offsets relative to this tile
};

// Cut `ring` by the vertical (axis 0) or horizontal (axis 1) line at fixed-point `pos`;
// `left` gets the part with smaller coordinate.
void cut_axis(Vectorizer& engine, const Ring& ring, int axis, i64 pos, std::int32_t line, Ring& low, Ring& high) {
  thread_local std::vector<int> s;
  thread_local std::vector<i128> c;
  // Directed line with the low side on its left: x = pos upward is "left = smaller x" when
  // pointing up (+y); y = pos pointing in -x has smaller y on its left.
  const Point a = axis == 0 ? Point{pos, 0} : Point{0, pos};
  const Point b = axis == 0 ? Point{pos, 1} : Point{-1, pos};
  const int side = classify(ring, a, b, s, c);
  low.clear();
  high.clear();
  if (side > 0) {
    low = ring;
    return;
  }
  if (side < 0) {
    high = ring;
    return;
  }
  split_exact(ring, s, c, line, low, high, [&](std::int32_t edge, Point&) { return engine.add_crossing(edge, line); });
  if (!make_convex(low)) low.clear();
  if (!make_convex(high)) high.clear();
}

void run_tile(const double* tri, const std::vector<std::int64_t>& members, std::int64_t tx, std::int64_t ty,
              const PixelGridOptions& opt, TileResult& res) {
  const std::int64_t T = opt.tile, W = opt.width, H = opt.height;
  const std::int64_t c0 = tx * T, r0 = ty * T;
  const std::int64_t cols = std::min(T, W - c0), rows = std::min(T, H - r0);
  // Tile frame: the full T x T tile is [-1, 1]^2 (u right, v up).
  const double hx = double(T) / double(W), hy = double(T) / double(H);
  const double xc = -1.0 + (2.0 * c0 + T) / double(W);
  const double yc = 1.0 - (2.0 * r0 + T) / double(H);
  const double u0 = -1.0, u1 = -1.0 + 2.0 * cols / double(T);
  const double v1 = 1.0, v0 = 1.0 - 2.0 * rows / double(T);
  const double window[8] = {u0, v0, u1, v0, u1, v1, u0, v1};

  const std::int64_t m = std::int64_t(members.size());
  std::vector<double> local(9 * m);
  std::vector<std::int64_t> labels(m);
  for (std::int64_t k = 0; k < m; ++k) {
    const double* src = tri + 9 * members[k];
    for (int j = 0; j < 3; ++j) {
      local[9 * k + 3 * j] = (src[3 * j] - xc) / hx;
      local[9 * k + 3 * j + 1] = (src[3 * j + 1] - yc) / hy;
      local[9 * k + 3 * j + 2] = src[3 * j + 2];
    }
    labels[k] = k;
  }
  Vectorizer engine;
  VectorizeOptions vo;
  vo.split_penetrating = opt.split_penetrating;
  vo.split_uncovered = false;  // image_line has no record for a constant line of the tile
  engine.reset(window, 4, local.data(), labels.data(), m, vo);
  engine.insert_all();

  // Image grid line numbers of the tile's window edges (bottom, right, top, left).
  const std::int64_t gx_left = c0, gx_right = c0 + cols;
  const std::int64_t gy_top = H - r0, gy_bottom = H - r0 - rows;
  auto image_line = [&](const LineRec& l) -> LineRec {
    switch (l.type) {
      case kTriangleEdge: return LineRec{kTriangleEdge, members[l.a], l.b};
      case kPenetration: return LineRec{kPenetration, members[l.a], members[l.b]};
      case kWindowEdge: {
        const std::int64_t w = l.a;
        if (w == 0) return LineRec{kGridY, gy_bottom, -1};
        if (w == 1) return LineRec{kGridX, gx_right, -1};
        if (w == 2) return LineRec{kGridY, gy_top, -1};
        return LineRec{kGridX, gx_left, -1};
      }
      default: return l;  // grid lines are already in image terms
    }
  };

  PixelPolygonsOutput& out = res.out;
  out.offsets.assign(1, 0);
  Ring strip, rest, cell, rest2;
  std::vector<Ring> strips;
  auto emit = [&](const Ring& r, std::int32_t owner) {
    double cu = 0, cv = 0;
    for (const Vertex& v : r) {
      cu += to_double(v.p.x);
      cv += to_double(v.p.y);
      out.xy.push_back(xc + to_double(v.p.x) * hx);
      out.xy.push_back(yc + to_double(v.p.y) * hy);
      const ProvRec pr = engine.prov(v.prov);
      std::int64_t row[7] = {pr.kind, -1, -1, -1, -1, -1, -1};
      if (pr.kind == kCrossing) {
        const LineRec la = image_line(engine.line(pr.line_a)), lb = image_line(engine.line(pr.line_b));
        row[1] = la.type, row[2] = la.a, row[3] = la.b, row[4] = lb.type, row[5] = lb.a, row[6] = lb.b;
      } else if (pr.kind == kTriangleVertex) {
        row[1] = members[pr.a], row[2] = pr.b;
      } else {  // a window corner is where two grid lines cross
        const std::int64_t w = pr.a;
        row[0] = kCrossing;
        row[1] = kGridX, row[2] = (w == 0 || w == 3) ? gx_left : gx_right;
        row[4] = kGridY, row[5] = (w == 0 || w == 1) ? gy_bottom : gy_top;
      }
      out.prov.insert(out.prov.end(), row, row + 7);
    }
    cu /= double(r.size());
    cv /= double(r.size());
    const std::int64_t col = std::clamp<std::int64_t>(c0 + std::int64_t(std::floor((cu + 1.0) * 0.5 * T)), c0, c0 + cols - 1);
    const std::int64_t row_ = std::clamp<std::int64_t>(r0 + std::int64_t(std::floor((1.0 - cv) * 0.5 * T)), r0, r0 + rows - 1);
    out.offsets.push_back(std::int64_t(out.xy.size() / 2));
    out.pixel.push_back(row_ * W + col);
    out.triangle.push_back(owner < 0 ? -1 : members[owner]);
  };

  for (const VisiblePolygon& p : engine.tree().polygons()) {
    if (p.node < 0) continue;
    // Columns first, then rows within each column strip.
    strips.clear();
    Ring cur = p.ring;
    const Box b0 = bounds(cur);
    for (std::int64_t k = 1; k < cols && !cur.empty(); ++k) {
      const i64 pos = to_fixed(-1.0 + 2.0 * double(k) / double(T));
      if (pos <= b0.x0 || pos >= b0.x1) continue;
      const std::int32_t line = engine.add_line(LineRec{kGridX, c0 + k, -1});
      cut_axis(engine, cur, 0, pos, line, strip, rest);
      if (!strip.empty()) strips.push_back(strip);
      cur.swap(rest);
    }
    if (!cur.empty()) strips.push_back(cur);
    for (Ring& st : strips) {
      const Box b = bounds(st);
      Ring c2 = st;
      for (std::int64_t k = 1; k < rows && !c2.empty(); ++k) {
        const i64 pos = to_fixed(1.0 - 2.0 * double(k) / double(T));  // row boundary r0 + k, top down
        if (pos <= b.y0 || pos >= b.y1) continue;
        const std::int32_t line = engine.add_line(LineRec{kGridY, H - r0 - k, -1});
        cut_axis(engine, c2, 1, pos, line, cell, rest2);
        // `cell` is below the line (smaller v): keep cutting the part above... rows go
        // top-down, so the part above the line is the finished cell.
        if (!rest2.empty()) emit(rest2, p.owner);
        c2.swap(cell);
      }
      if (!c2.empty()) emit(c2, p.owner);
    }
  }
}

}  // namespace

void pixel_polygons(const double* tri, std::int64_t n, const PixelGridOptions& opt, PixelPolygonsOutput& out) {
  const std::int64_t T = opt.tile, W = opt.width, H = opt.height;
  if (T < 1 || (T & (T - 1)) != 0 || T > (1 << 20)) throw std::invalid_argument("tile must be a power of two");
  if (W < 1 || H < 1) throw std::invalid_argument("width and height must be positive");
  const std::int64_t ntx = (W + T - 1) / T, nty = (H + T - 1) / T;

  // Bin triangles to the tiles their bounding boxes touch (a frustum query for the
  // tiles' beams in screen space; triangles behind the camera were clipped by the caller).
  std::vector<std::vector<std::int64_t>> bins(ntx * nty);
  for (std::int64_t t = 0; t < n; ++t) {
    const double* v = tri + 9 * t;
    double x0 = std::min({v[0], v[3], v[6]}), x1 = std::max({v[0], v[3], v[6]});
    double y0 = std::min({v[1], v[4], v[7]}), y1 = std::max({v[1], v[4], v[7]});
    if (!(x1 > -1.0 && x0 < 1.0 && y1 > -1.0 && y0 < 1.0)) continue;
    // pixel columns / rows touched (row 0 at the top)
    const double cx0 = (x0 + 1.0) * 0.5 * W, cx1 = (x1 + 1.0) * 0.5 * W;
    const double ry0 = (1.0 - y1) * 0.5 * H, ry1 = (1.0 - y0) * 0.5 * H;
    const std::int64_t tx0 = std::clamp<std::int64_t>(std::int64_t(std::floor(cx0)) / T, 0, ntx - 1);
    const std::int64_t tx1 = std::clamp<std::int64_t>(std::int64_t(std::floor(cx1)) / T, 0, ntx - 1);
    const std::int64_t ty0 = std::clamp<std::int64_t>(std::int64_t(std::floor(ry0)) / T, 0, nty - 1);
    const std::int64_t ty1 = std::clamp<std::int64_t>(std::int64_t(std::floor(ry1)) / T, 0, nty - 1);
    for (std::int64_t ty = ty0; ty <= ty1; ++ty)
      for (std::int64_t tx = tx0; tx <= tx1; ++tx) bins[ty * ntx + tx].push_back(t);
  }

  std::vector<TileResult> results(ntx * nty);
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(dynamic, 1)
#endif
  for (std::int64_t i = 0; i < ntx * nty; ++i) run_tile(tri, bins[i], i % ntx, i / ntx, opt, results[i]);

  out.xy.clear();
  out.offsets.assign(1, 0);
  out.pixel.clear();
  out.triangle.clear();
  out.prov.clear();
  for (const TileResult& r : results) {
    const std::int64_t base = std::int64_t(out.xy.size() / 2);
    out.xy.insert(out.xy.end(), r.out.xy.begin(), r.out.xy.end());
    out.prov.insert(out.prov.end(), r.out.prov.begin(), r.out.prov.end());
    out.pixel.insert(out.pixel.end(), r.out.pixel.begin(), r.out.pixel.end());
    out.triangle.insert(out.triangle.end(), r.out.triangle.begin(), r.out.triangle.end());
    for (std::size_t k = 1; k < r.out.offsets.size(); ++k) out.offsets.push_back(base + r.out.offsets[k]);
  }
}

}  // namespace tv
