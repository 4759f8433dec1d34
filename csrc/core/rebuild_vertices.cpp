// Provenance rebuild and its analytic backward; see rebuild_vertices.h.
#include "rebuild_vertices.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdlib>
#include <limits>
#include <type_traits>
#include <vector>

#include "fixed_point.h"
#include "provenance.h"

#ifdef TORCHVEC_WITH_OPENMP
#include <omp.h>
#endif

namespace tv {
namespace {

constexpr std::int64_t kCols = 7;
// Vertices per block of the window-gradient partial sums. Fixed (not derived from the
// thread count) so that the order of every floating-point sum is fixed too.
constexpr std::int64_t kBlock = 1 << 14;
// Window slots per corner: its own (x, y) gradient and that of the edge line it starts.
constexpr std::int64_t kWindowSlots = 5;

// Homogeneous line a x + b y + c = 0 (or any 3-vector of the same algebra).
struct Line {
  double a, b, c;
};

// Written as torch.linalg.cross computes it, so that values match the torch version bit for bit.
inline Line cross(const Line& u, const Line& v) {
  return {u.b * v.c - u.c * v.b, u.c * v.a - u.a * v.c, u.a * v.b - u.b * v.a};
}

inline void add(Line& acc, const Line& x, double sign = 1.0) {
  acc.a += sign * x.a;
  acc.b += sign * x.b;
  acc.c += sign * x.c;
}

// The line through p and q: (p, 1) x (q, 1).
inline Line line_through(const double* p, const double* q) {
  return {p[1] - q[1], q[0] - p[0], p[0] * q[1] - p[1] * q[0]};
}

// d/dp and d/dq of line_through given dL/dline = g (only x, y: the 1 is constant).
inline void line_through_vjp(const double* p, const double* q, const Line& g, double* gp, double* gq) {
  // line = p~ x q~, so dL/dp~ = q~ x g and dL/dq~ = g x p~.
  gp[0] += q[1] * g.c - g.b;
  gp[1] += g.a - q[0] * g.c;
  gq[0] += g.b - g.c * p[1];
  gq[1] += g.c * p[0] - g.a;
}

// The normal (v1 - v0) x (v2 - v0) of triangle p [3][3].
inline void triangle_normal(const double* p, double* n) {
  const double e1[3] = {p[3] - p[0], p[4] - p[1], p[5] - p[2]};
  const double e2[3] = {p[6] - p[0], p[7] - p[1], p[8] - p[2]};
  n[0] = e1[1] * e2[2] - e1[2] * e2[1];
  n[1] = e1[2] * e2[0] - e1[0] * e2[2];
  n[2] = e1[0] * e2[1] - e1[1] * e2[0];
}

// Triangle i's depth plane z = a x + b y + c (torchvec.provenance.depth_planes).
inline Line depth_plane(const double* p) {
  double n[3];
  triangle_normal(p, n);
  const double a = -n[0] / n[2], b = -n[1] / n[2];
  return {a, b, p[2] - a * p[0] - b * p[1]};
}

// Adds dL/d(triangle vertices) [3][3] given dL/d(depth plane) = g.
void depth_plane_vjp(const double* p, const Line& g, double* gp) {
  const double e1[3] = {p[3] - p[0], p[4] - p[1], p[5] - p[2]};  // for the normal's vjp below
  const double e2[3] = {p[6] - p[0], p[7] - p[1], p[8] - p[2]};
  double n[3];
  triangle_normal(p, n);
  const double n0 = n[0], n1 = n[1], n2 = n[2];
  const double a = -n0 / n2, b = -n1 / n2;
  // c = z0 - a x0 - b y0
  gp[2] += g.c;
  gp[0] -= a * g.c;
  gp[1] -= b * g.c;
  const double ga = g.a - p[0] * g.c, gb = g.b - p[1] * g.c;
  // a = -n0 / n2, b = -n1 / n2
  const Line gn{-ga / n2, -gb / n2, (ga * n0 + gb * n1) / (n2 * n2)};
  // n = e1 x e2: dL/de1 = e2 x gn, dL/de2 = gn x e1
  const double ge1[3] = {e2[1] * gn.c - e2[2] * gn.b, e2[2] * gn.a - e2[0] * gn.c, e2[0] * gn.b - e2[1] * gn.a};
  const double ge2[3] = {gn.b * e1[2] - gn.c * e1[1], gn.c * e1[0] - gn.a * e1[2], gn.a * e1[1] - gn.b * e1[0]};
  for (int d = 0; d < 3; ++d) {
    gp[3 + d] += ge1[d];
    gp[6 + d] += ge2[d];
    gp[d] -= ge1[d] + ge2[d];
  }
}

inline const double* triangle(const RebuildInputs& in, std::int64_t i) { return in.triangles + 9 * i; }
inline const double* corner(const RebuildInputs& in, std::int64_t w) { return in.window + 2 * w; }
inline const double* next_corner(const RebuildInputs& in, std::int64_t w) {
  return in.window + 2 * ((w + 1) % in.num_corners);
}

// Coefficients of the line record l = (type, a, b), as torchvec.provenance._lines defines them.
Line line_of(const std::int64_t* l, const RebuildInputs& in) {
  const std::int64_t a = l[1], b = l[2];
  switch (l[0]) {
    case kTriangleEdge: {
      const double* t = triangle(in, a);
      return line_through(t + 3 * b, t + 3 * ((b + 1) % 3));
    }
    case kWindowEdge:
      return line_through(corner(in, a), next_corner(in, a));
    case kPenetration: {
      const Line pa = depth_plane(triangle(in, a)), pb = depth_plane(triangle(in, b));
      return {pa.a - pb.a, pa.b - pb.b, pa.c - pb.c};
    }
    case kGridX:
      return {1.0, 0.0, -(in.grid[0] + double(a) * in.grid[2])};
    case kCellX:
      return {1.0, 0.0, -to_double(a)};
    case kCellY:
      return {0.0, 1.0, -to_double(a)};
    default:  // kGridY (rows are validated before use)
      return {0.0, 1.0, -(in.grid[1] + double(a) * in.grid[3])};
  }
}

const char* check_line(const std::int64_t* l, const RebuildInputs& in) {
  const std::int64_t a = l[1], b = l[2], n = in.num_triangles;
  switch (l[0]) {
    case kTriangleEdge:
      if (a < 0 || a >= n) return "a TRIANGLE_EDGE line names a triangle out of range";
      if (b < 0 || b > 2) return "a TRIANGLE_EDGE line names an edge outside 0..2";
      return nullptr;
    case kWindowEdge:
      return (a < 0 || a >= in.num_corners) ? "a WINDOW_EDGE line names a window edge out of range" : nullptr;
    case kPenetration:
      return (a < 0 || a >= n || b < 0 || b >= n) ? "a PENETRATION line names a triangle out of range" : nullptr;
    case kGridX:
    case kGridY:
      return in.grid ? nullptr : "provenance holds pixel-grid lines: pass grid=(x0, y0, dx, dy)";
    case kCellX:
    case kCellY:
      return std::llabs(a) > i64(kGuard * kScale) ? "a CELL line lies outside the guard box" : nullptr;
    default:
      return "unknown line type";
  }
}

const char* check_row(const std::int64_t* r, const RebuildInputs& in) {
  switch (r[0]) {
    case kTriangleVertex:
      if (r[1] < 0 || r[1] >= in.num_triangles) return "a TRIANGLE_VERTEX names a triangle out of range";
      return (r[2] < 0 || r[2] > 2) ? "a TRIANGLE_VERTEX names a vertex outside 0..2" : nullptr;
    case kWindowCorner:
      return (r[1] < 0 || r[1] >= in.num_corners) ? "a WINDOW_CORNER names a corner out of range" : nullptr;
    case kCrossing: {
      const char* e = check_line(r + 1, in);
      return e ? e : check_line(r + 4, in);
    }
    default:
      return "unknown vertex kind";
  }
}

ProvenanceError error_at(std::int64_t row, const RebuildInputs& in) {
  ProvenanceError err;
  if (row < in.num_vertices) {
    err.row = row;
    err.what = check_row(in.prov + kCols * row, in);
  }
  return err;
}

// dL/d(line A) and dL/d(line B) of a crossing, given dL/d(vertex) = (gx, gy).
void crossing_vjp(const std::int64_t* r, const RebuildInputs& in, double gx, double gy, Line& ga, Line& gb) {
  const Line la = line_of(r + 1, in), lb = line_of(r + 4, in);
  const Line h = cross(la, lb);
  const double x = h.a / h.c, y = h.b / h.c;
  const Line gh{gx / h.c, gy / h.c, -(gx * x + gy * y) / h.c};
  ga = cross(lb, gh);  // h = la x lb, so dL/dla = lb x gh and dL/dlb = gh x la
  gb = cross(gh, la);
}

inline bool names_triangle(const std::int64_t* l) { return l[0] == kTriangleEdge || l[0] == kPenetration; }

// Distinct triangles whose coordinates a row depends on (at most 4), in a fixed order.
int referenced_triangles(const std::int64_t* r, std::int64_t* ids) {
  if (r[0] == kTriangleVertex) {
    ids[0] = r[1];
    return 1;
  }
  if (r[0] != kCrossing) return 0;
  int n = 0;
  auto push = [&](std::int64_t i) {
    for (int k = 0; k < n; ++k)
      if (ids[k] == i) return;
    ids[n++] = i;
  };
  for (const std::int64_t* l : {r + 1, r + 4}) {
    if (names_triangle(l)) push(l[1]);
    if (l[0] == kPenetration) push(l[2]);
  }
  return n;
}

// One triangle's gradient before the chain through its line definitions.
struct TriangleSlots {
  double vertex[3][2] = {};  // dL/d(x, y) of its vertices used as polygon vertices
  Line edge[3] = {};         // dL/d(edge line e)
  Line plane = {};           // dL/d(depth plane)
  bool has_plane = false;    // only then is the plane (undefined for degenerate triangles) chained
};

void add_row_to_triangle(const std::int64_t* r, const double* g, std::int64_t i, const RebuildInputs& in,
                         TriangleSlots& s) {
  if (r[0] == kTriangleVertex) {
    s.vertex[r[2]][0] += g[0];
    s.vertex[r[2]][1] += g[1];
    return;
  }
  Line gl[2];
  crossing_vjp(r, in, g[0], g[1], gl[0], gl[1]);
  for (int k = 0; k < 2; ++k) {
    const std::int64_t* l = r + 1 + 3 * k;
    if (l[0] == kTriangleEdge && l[1] == i) add(s.edge[l[2]], gl[k]);
    if (l[0] == kPenetration) {
      if (l[1] == i) add(s.plane, gl[k]), s.has_plane = true;
      if (l[2] == i) add(s.plane, gl[k], -1.0), s.has_plane = true;
    }
  }
}

void finish_triangle(const double* p, const TriangleSlots& s, double* gp) {
  std::fill(gp, gp + 9, 0.0);
  for (int k = 0; k < 3; ++k) {
    gp[3 * k] += s.vertex[k][0];
    gp[3 * k + 1] += s.vertex[k][1];
  }
  for (int e = 0; e < 3; ++e) {
    const int f = (e + 1) % 3;
    double gq[2] = {0.0, 0.0}, gpe[2] = {0.0, 0.0};
    line_through_vjp(p + 3 * e, p + 3 * f, s.edge[e], gpe, gq);
    gp[3 * e] += gpe[0], gp[3 * e + 1] += gpe[1];
    gp[3 * f] += gq[0], gp[3 * f + 1] += gq[1];
  }
  if (s.has_plane) depth_plane_vjp(p, s.plane, gp);
}

// Window slots of one vertex (corner gradients [K][2] then edge-line gradients [K][3]).
void add_row_to_window(const std::int64_t* r, const double* g, const RebuildInputs& in, double* slots) {
  const std::int64_t k = in.num_corners;
  if (r[0] == kWindowCorner) {
    slots[2 * r[1]] += g[0];
    slots[2 * r[1] + 1] += g[1];
    return;
  }
  if (r[0] != kCrossing || (r[1] != kWindowEdge && r[4] != kWindowEdge)) return;
  Line gl[2];
  crossing_vjp(r, in, g[0], g[1], gl[0], gl[1]);
  for (int s = 0; s < 2; ++s) {
    const std::int64_t* l = r + 1 + 3 * s;
    if (l[0] != kWindowEdge) continue;
    double* e = slots + 2 * k + 3 * l[1];
    e[0] += gl[s].a, e[1] += gl[s].b, e[2] += gl[s].c;
  }
}

int max_threads() {
#ifdef TORCHVEC_WITH_OPENMP
  return std::max(1, omp_get_max_threads());
#else
  return 1;
#endif
}

// Index: the narrowest type that holds every reference count and position.
template <class Index>
ProvenanceError backward_impl(const RebuildInputs& in, const double* gv, double* gt, double* gw) {
  const std::int64_t v = in.num_vertices, n = in.num_triangles, k = in.num_corners;
  const std::int64_t blocks = (v + kBlock - 1) / kBlock;
  // Parts: contiguous runs of blocks. Their number only sets the work split; the CSR
  // built from them (each triangle's vertices in increasing order) is the same for any.
  const std::int64_t parts = std::max<std::int64_t>(1, std::min<std::int64_t>(max_threads(), blocks));
  std::vector<double> window_part(std::size_t(blocks * k * kWindowSlots), 0.0);
  std::vector<Index> counts(std::size_t(parts * n), Index(0));
  std::int64_t first_bad = v;

  // Pass 1: validate rows, count each triangle's references per part, and sum the window
  // gradient per fixed block.
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static, 1) reduction(min : first_bad)
#endif
  for (std::int64_t part = 0; part < parts; ++part) {
    Index* cnt = counts.data() + part * n;
    for (std::int64_t blk = blocks * part / parts; blk < blocks * (part + 1) / parts; ++blk) {
      double* slots = window_part.data() + blk * k * kWindowSlots;
      for (std::int64_t j = blk * kBlock; j < std::min(v, (blk + 1) * kBlock); ++j) {
        const std::int64_t* r = in.prov + kCols * j;
        if (check_row(r, in)) {
          first_bad = std::min(first_bad, j);
          continue;
        }
        std::int64_t ids[4];
        for (int q = referenced_triangles(r, ids) - 1; q >= 0; --q) ++cnt[ids[q]];
        add_row_to_window(r, gv + 2 * j, in, slots);
      }
    }
  }
  if (first_bad < v) return error_at(first_bad, in);

  // Exclusive prefix sums: counts become each part's write cursor into its triangle's run.
  std::vector<std::int64_t> start(std::size_t(n + 1));
  std::int64_t total = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    start[i] = total;
    for (std::int64_t part = 0; part < parts; ++part) {
      Index& c = counts[part * n + i];
      const Index here = c;
      c = Index(total);
      total += std::int64_t(here);
    }
  }
  start[n] = total;

  // Pass 2: the vertices naming each triangle, in increasing order.
  std::vector<Index> refs(static_cast<std::size_t>(total));
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static, 1)
#endif
  for (std::int64_t part = 0; part < parts; ++part) {
    Index* cur = counts.data() + part * n;
    const std::int64_t j0 = std::min(v, blocks * part / parts * kBlock);
    const std::int64_t j1 = std::min(v, blocks * (part + 1) / parts * kBlock);
    for (std::int64_t j = j0; j < j1; ++j) {
      std::int64_t ids[4];
      const std::int64_t* r = in.prov + kCols * j;
      for (int q = referenced_triangles(r, ids) - 1; q >= 0; --q) refs[std::size_t(cur[ids[q]]++)] = Index(j);
    }
  }
  std::vector<Index>().swap(counts);

  // Pass 3: gather into each triangle, then chain through its edge lines and depth plane.
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(dynamic, 512)
#endif
  for (std::int64_t i = 0; i < n; ++i) {
    TriangleSlots s;
    for (std::int64_t q = start[i]; q < start[i + 1]; ++q) {
      const std::int64_t j = std::int64_t(refs[std::size_t(q)]);
      add_row_to_triangle(in.prov + kCols * j, gv + 2 * j, i, in, s);
    }
    finish_triangle(triangle(in, i), s, gt + 9 * i);
  }

  // Window: block partial sums in block order, then the chain through the edge lines.
  std::vector<double> slots(std::size_t(k * kWindowSlots), 0.0);
  for (std::int64_t blk = 0; blk < blocks; ++blk)
    for (std::int64_t q = 0; q < k * kWindowSlots; ++q) slots[q] += window_part[blk * k * kWindowSlots + q];
  std::fill(gw, gw + 2 * k, 0.0);
  for (std::int64_t w = 0; w < k; ++w) {
    gw[2 * w] += slots[2 * w];
    gw[2 * w + 1] += slots[2 * w + 1];
  }
  for (std::int64_t w = 0; w < k; ++w) {
    const double* e = slots.data() + 2 * k + 3 * w;
    const std::int64_t w2 = (w + 1) % k;
    line_through_vjp(corner(in, w), corner(in, w2), Line{e[0], e[1], e[2]}, gw + 2 * w, gw + 2 * w2);
  }
  return {};
}

}  // namespace

ProvenanceError rebuild_vertices(const RebuildInputs& in, double* out) {
  const std::int64_t v = in.num_vertices;
  std::int64_t first_bad = v;
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static, 4096) reduction(min : first_bad)
#endif
  for (std::int64_t j = 0; j < v; ++j) {
    const std::int64_t* r = in.prov + kCols * j;
    double* o = out + 2 * j;
    if (check_row(r, in)) {
      first_bad = std::min(first_bad, j);
      o[0] = o[1] = std::numeric_limits<double>::quiet_NaN();
      continue;
    }
    if (r[0] == kTriangleVertex) {
      const double* p = triangle(in, r[1]) + 3 * r[2];
      o[0] = p[0], o[1] = p[1];
    } else if (r[0] == kWindowCorner) {
      o[0] = corner(in, r[1])[0], o[1] = corner(in, r[1])[1];
    } else {
      const Line h = cross(line_of(r + 1, in), line_of(r + 4, in));
      o[0] = h.a / h.c, o[1] = h.b / h.c;
    }
  }
  return error_at(first_bad, in);
}

ProvenanceError rebuild_vertices_backward(const RebuildInputs& in, const double* grad_vertices,
                                          double* grad_triangles, double* grad_window) {
  // Each vertex names at most 4 triangles, so 4 V bounds every count and position.
  if (4 * in.num_vertices < std::int64_t(std::numeric_limits<std::uint32_t>::max()))
    return backward_impl<std::uint32_t>(in, grad_vertices, grad_triangles, grad_window);
  return backward_impl<std::int64_t>(in, grad_vertices, grad_triangles, grad_window);
}

}  // namespace tv
