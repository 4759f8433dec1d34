// Provenance rebuild of shadow-beam vertex directions; see shadow_directions.h. The
// arithmetic follows torchvec/shadow_beams.py operation for operation, so the two agree
// to rounding (tests/test_shadow_directions.py).
#include "shadow_directions.h"

#include <cmath>
#include <limits>
#include <string>
#include <vector>
#include <algorithm>

#include "provenance.h"
#include "shadow_beams.h"

#ifdef TORCHVEC_WITH_OPENMP
#include <omp.h>
#endif

namespace tv {

namespace {

constexpr std::int64_t kParallelFrom = 4096;  // rows; fewer run on the calling thread

inline double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline void cross3(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

// The normal of the plane through the point that line (type, a, b) of beam vb names
// (torchvec/shadow_beams.py: _plane_normals), NaN for a line of no known plane.
void plane_normal(const ShadowDirectionInputs& in, const double* piece_dirs, const double* window_dirs,
                  const std::int64_t* line, std::int64_t vb, double* out) {
  if (line[0] == kTriangleEdge) {
    const double* d = piece_dirs + 9 * line[1];
    cross3(d + 3 * line[2], d + 3 * ((line[2] + 1) % 3), out);
  } else if (line[0] == kWindowEdge) {
    const double* d = window_dirs + 3 * kMaxWindowHull * vb;
    cross3(d + 3 * line[1], d + 3 * ((line[1] + 1) % in.hull_size[vb]), out);
  } else if (line[0] == kPenetration) {
    // s_r n_q - s_q n_r: n the face's normal, s = n . (p - v0).
    const double* p = in.points + 3 * in.beam_point[vb];
    double n[2][3], s[2];
    for (int i = 0; i < 2; ++i) {
      const double* v = in.triangles + 9 * in.pieces[7 * line[1 + i]];
      const double e1[3] = {v[3] - v[0], v[4] - v[1], v[5] - v[2]}, e2[3] = {v[6] - v[0], v[7] - v[1], v[8] - v[2]};
      cross3(e1, e2, n[i]);
      const double rel[3] = {p[0] - v[0], p[1] - v[1], p[2] - v[2]};
      s[i] = dot3(n[i], rel);
    }
    for (int k = 0; k < 3; ++k) out[k] = s[1] * n[0][k] - s[0] * n[1][k];
  } else {
    out[0] = out[1] = out[2] = std::numeric_limits<double>::quiet_NaN();
  }
}

// Adds the gradient of plane_normal's output (g) to its inputs.
void plane_normal_backward(const ShadowDirectionInputs& in, const double* piece_dirs, const std::int64_t* line,
                           std::int64_t vb, const double* g, double* grad_piece_dirs, double* grad_triangles,
                           double* grad_points) {
  if (line[0] == kTriangleEdge) {  // m = d0 x d1: dm/dd0 = d1 x g, dm/dd1 = g x d0
    const double* d = piece_dirs + 9 * line[1];
    const int e0 = int(line[2]), e1 = (e0 + 1) % 3;
    double t[3];
    cross3(d + 3 * e1, g, t);
    for (int k = 0; k < 3; ++k) grad_piece_dirs[9 * line[1] + 3 * e0 + k] += t[k];
    cross3(g, d + 3 * e0, t);
    for (int k = 0; k < 3; ++k) grad_piece_dirs[9 * line[1] + 3 * e1 + k] += t[k];
  } else if (line[0] == kPenetration) {
    const std::int64_t point = in.beam_point[vb];
    const double* p = in.points + 3 * point;
    double n[2][3], s[2], e[2][2][3];
    const double* vs[2];
    for (int i = 0; i < 2; ++i) {
      const double* v = vs[i] = in.triangles + 9 * in.pieces[7 * line[1 + i]];
      for (int k = 0; k < 3; ++k) e[i][0][k] = v[3 + k] - v[k], e[i][1][k] = v[6 + k] - v[k];
      cross3(e[i][0], e[i][1], n[i]);
      const double rel[3] = {p[0] - v[0], p[1] - v[1], p[2] - v[2]};
      s[i] = dot3(n[i], rel);
    }
    // m = s1 n0 - s0 n1.
    double gn[2][3], gs[2] = {-dot3(n[1], g), dot3(n[0], g)};
    for (int k = 0; k < 3; ++k) gn[0][k] = s[1] * g[k], gn[1][k] = -s[0] * g[k];
    for (int i = 0; i < 2; ++i) {
      double* gt = grad_triangles + 9 * in.pieces[7 * line[1 + i]];
      const double* v = vs[i];
      // s = n . (p - v0)
      for (int k = 0; k < 3; ++k) {
        gn[i][k] += gs[i] * (p[k] - v[k]);
        grad_points[3 * point + k] += gs[i] * n[i][k];
        gt[k] -= gs[i] * n[i][k];
      }
      // n = e1 x e2: dn/de1 = e2 x gn, dn/de2 = gn x e1; e1 = v1 - v0, e2 = v2 - v0.
      double a[3], b[3];
      cross3(e[i][1], gn[i], a);
      cross3(gn[i], e[i][0], b);
      for (int k = 0; k < 3; ++k) gt[3 + k] += a[k], gt[6 + k] += b[k], gt[k] -= a[k] + b[k];
    }
  }
}

std::string row_error(const char* table, std::int64_t row, const char* what) {
  return std::string(table) + " row " + std::to_string(row) + ": " + what;
}

}  // namespace

std::string check_direction_rows(const ShadowDirectionInputs& in) {
  for (std::int64_t b = 0; b < in.num_beams; ++b) {
    if (in.beam_point[b] < 0 || in.beam_point[b] >= in.num_points) return row_error("beam", b, "point out of range");
    if (in.hull_size[b] < 3 || in.hull_size[b] > kMaxWindowHull) return row_error("beam", b, "hull_size out of range");
  }
  for (std::int64_t q = 0; q < in.num_pieces; ++q) {
    const std::int64_t* pc = in.pieces + 7 * q;
    if (in.piece_beam[q] < 0 || in.piece_beam[q] >= in.num_beams) return row_error("piece", q, "beam out of range");
    if (pc[0] < 0 || pc[0] >= in.num_faces) return row_error("piece", q, "face out of range");
    for (int k = 1; k < 7; ++k)
      if (pc[k] < 0 || pc[k] > 2) return row_error("piece", q, "corner out of range");
  }
  for (std::int64_t v = 0; v < in.num_vertices; ++v) {
    const std::int64_t* r = in.prov + 7 * v;
    const std::int64_t b = in.vertex_beam[v];
    if (b < 0 || b >= in.num_beams) return row_error("provenance", v, "beam out of range");
    if (r[0] == kTriangleVertex) {
      if (r[1] < 0 || r[1] >= in.num_pieces || r[2] < 0 || r[2] > 2) return row_error("provenance", v, "bad piece corner");
    } else if (r[0] == kWindowCorner) {
      if (r[1] < 0 || r[1] >= in.hull_size[b]) return row_error("provenance", v, "bad window corner");
    } else if (r[0] == kCrossing) {
      for (int side = 0; side < 2; ++side) {
        const std::int64_t* line = r + 1 + 3 * side;
        const bool ok = (line[0] == kTriangleEdge && line[1] >= 0 && line[1] < in.num_pieces && line[2] >= 0 && line[2] <= 2) ||
                        (line[0] == kWindowEdge && line[1] >= 0 && line[1] < in.hull_size[b]) ||
                        (line[0] == kPenetration && line[1] >= 0 && line[1] < in.num_pieces && line[2] >= 0 &&
                         line[2] < in.num_pieces) ||
                        (line[0] != kTriangleEdge && line[0] != kWindowEdge && line[0] != kPenetration);
        if (!ok) return row_error("provenance", v, "bad line");
      }
    }
  }
  return std::string();
}

std::string shadow_directions(const ShadowDirectionInputs& in, double* piece_dirs, double* window_dirs,
                              double* vertex_dirs, double* sines) {
  // Indices first, so that the loops below read nothing out of range.
  std::string err = check_direction_rows(in);
  if (!err.empty()) return err;

#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static) if (in.num_pieces >= kParallelFrom)
#endif
  for (std::int64_t q = 0; q < in.num_pieces; ++q) {  // _piece_directions
    const std::int64_t* pc = in.pieces + 7 * q;
    const std::int64_t b = in.piece_beam[q];
    const double* p = in.points + 3 * in.beam_point[b];
    const double* axis = in.frame + 9 * b + 6;
    const double* t = in.triangles + 9 * pc[0];
    for (int j = 0; j < 3; ++j) {
      const std::int64_t a = pc[1 + 2 * j], c = pc[2 + 2 * j];
      double da[3], db[3];
      for (int k = 0; k < 3; ++k) da[k] = t[3 * a + k] - p[k], db[k] = t[3 * c + k] - p[k];
      const double za = dot3(da, axis), zb = dot3(db, axis);
      const double s = a == c ? 0.0 : (in.near[b] - za) / (zb - za);
      for (int k = 0; k < 3; ++k) piece_dirs[9 * q + 3 * j + k] = da[k] + s * (db[k] - da[k]);
    }
  }
  for (std::int64_t b = 0; b < in.num_beams; ++b) {  // _window_directions
    const double* f = in.frame + 9 * b;
    const double* w = in.window + 4 * b;
    for (int c = 0; c < kMaxWindowHull; ++c) {
      const double x = w[0] + in.hull[2 * (kMaxWindowHull * b + c)] * w[2];
      const double y = w[1] + in.hull[2 * (kMaxWindowHull * b + c) + 1] * w[3];
      for (int k = 0; k < 3; ++k) window_dirs[3 * (kMaxWindowHull * b + c) + k] = f[6 + k] + x * f[k] + y * f[3 + k];
    }
  }
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static) if (in.num_vertices >= kParallelFrom)
#endif
  for (std::int64_t v = 0; v < in.num_vertices; ++v) {  // _rebuild
    const std::int64_t* r = in.prov + 7 * v;
    const std::int64_t b = in.vertex_beam[v];
    double* out = vertex_dirs + 3 * v;
    if (r[0] == kTriangleVertex) {
      for (int k = 0; k < 3; ++k) out[k] = piece_dirs[9 * r[1] + 3 * r[2] + k];
    } else if (r[0] == kWindowCorner) {
      for (int k = 0; k < 3; ++k) out[k] = window_dirs[3 * (kMaxWindowHull * b + r[1]) + k];
    } else if (r[0] == kCrossing) {
      double ma[3], mb[3];
      plane_normal(in, piece_dirs, window_dirs, r + 1, b, ma);
      plane_normal(in, piece_dirs, window_dirs, r + 4, b, mb);
      cross3(ma, mb, out);
      if (dot3(out, in.frame + 9 * b + 6) < 0.0)
        for (int k = 0; k < 3; ++k) out[k] = -out[k];
      sines[v] = std::sqrt(dot3(out, out)) / (std::sqrt(dot3(ma, ma)) * std::sqrt(dot3(mb, mb)));
      continue;
    } else {
      out[0] = out[1] = out[2] = 0.0;
    }
    sines[v] = 1.0;
  }
  return std::string();
}

std::string shared_corner_crossings(const double* triangles, std::int64_t num_faces, const std::int64_t* pieces,
                                    std::int64_t num_pieces, const std::int64_t* prov, std::int64_t num_vertices,
                                    bool* out) {
  for (std::int64_t q = 0; q < num_pieces; ++q) {
    const std::int64_t* pc = pieces + 7 * q;
    bool ok = pc[0] >= 0 && pc[0] < num_faces;
    for (int j = 1; j < 7; ++j) ok = ok && pc[j] >= 0 && pc[j] < 3;
    if (!ok) return "pieces row " + std::to_string(q) + ": face or corner out of range";
  }
  for (std::int64_t v = 0; v < num_vertices; ++v) {
    const std::int64_t* r = prov + 7 * v;
    out[v] = false;
    if (r[0] != kCrossing || r[1] != kTriangleEdge || r[4] != kTriangleEdge) continue;
    for (int side = 0; side < 2; ++side) {
      const std::int64_t q = r[2 + 3 * side], e = r[3 + 3 * side];
      if (q < 0 || q >= num_pieces || e < 0 || e >= 3)
        return "provenance row " + std::to_string(v) + ": bad triangle edge";
    }
    // The corners at the ends of each edge; a near-plane crossing (a != b) is no corner.
    const double* ends[2][2];
    for (int side = 0; side < 2; ++side) {
      const std::int64_t* pc = pieces + 7 * r[2 + 3 * side];
      const std::int64_t e = r[3 + 3 * side];
      for (int k = 0; k < 2; ++k) {
        const std::int64_t j = (e + k) % 3, a = pc[1 + 2 * j], b = pc[2 + 2 * j];
        ends[side][k] = a == b ? triangles + 9 * pc[0] + 3 * a : nullptr;
      }
    }
    for (int i = 0; i < 2 && !out[v]; ++i)
      for (int k = 0; k < 2 && !out[v]; ++k) {
        const double *x = ends[0][i], *y = ends[1][k];
        out[v] = x && y && x[0] == y[0] && x[1] == y[1] && x[2] == y[2];
      }
  }
  return std::string();
}

void shadow_directions_backward(const ShadowDirectionInputs& in, const double* piece_dirs, const double* window_dirs,
                                const double* grad_piece_dirs, const double* grad_vertex_dirs, double* grad_triangles,
                                double* grad_points) {
  std::vector<double> gp(std::size_t(9 * in.num_pieces), 0.0);
  if (grad_piece_dirs) std::copy(grad_piece_dirs, grad_piece_dirs + 9 * in.num_pieces, gp.begin());
  for (std::int64_t v = 0; v < in.num_vertices; ++v) {
    const double* g = grad_vertex_dirs + 3 * v;
    if (g[0] == 0.0 && g[1] == 0.0 && g[2] == 0.0) continue;
    const std::int64_t* r = in.prov + 7 * v;
    const std::int64_t b = in.vertex_beam[v];
    if (r[0] == kTriangleVertex) {
      for (int k = 0; k < 3; ++k) gp[std::size_t(9 * r[1] + 3 * r[2] + k)] += g[k];
    } else if (r[0] == kCrossing) {  // out = sign (ma x mb), the sign a constant
      double ma[3], mb[3], d[3];
      plane_normal(in, piece_dirs, window_dirs, r + 1, b, ma);
      plane_normal(in, piece_dirs, window_dirs, r + 4, b, mb);
      cross3(ma, mb, d);
      const double sign = dot3(d, in.frame + 9 * b + 6) < 0.0 ? -1.0 : 1.0;
      const double gs[3] = {sign * g[0], sign * g[1], sign * g[2]};
      double ga[3], gb[3];
      cross3(mb, gs, ga);
      cross3(gs, ma, gb);
      plane_normal_backward(in, piece_dirs, r + 1, b, ga, gp.data(), grad_triangles, grad_points);
      plane_normal_backward(in, piece_dirs, r + 4, b, gb, gp.data(), grad_triangles, grad_points);
    }
  }
  for (std::int64_t q = 0; q < in.num_pieces; ++q) {  // dir = da + s (db - da), da = corner a - p
    const std::int64_t* pc = in.pieces + 7 * q;
    const std::int64_t bq = in.piece_beam[q], point = in.beam_point[bq];
    const double* p = in.points + 3 * point;
    const double* axis = in.frame + 9 * bq + 6;
    const double* t = in.triangles + 9 * pc[0];
    double* gt = grad_triangles + 9 * pc[0];
    for (int j = 0; j < 3; ++j) {
      const double* g = &gp[std::size_t(9 * q + 3 * j)];
      if (g[0] == 0.0 && g[1] == 0.0 && g[2] == 0.0) continue;
      const std::int64_t a = pc[1 + 2 * j], c = pc[2 + 2 * j];
      double gda[3], gdb[3] = {0.0, 0.0, 0.0};
      if (a == c) {
        for (int k = 0; k < 3; ++k) gda[k] = g[k];
      } else {  // s = (near - za) / (zb - za), za = da . axis, zb = db . axis
        double da[3], db[3];
        for (int k = 0; k < 3; ++k) da[k] = t[3 * a + k] - p[k], db[k] = t[3 * c + k] - p[k];
        const double za = dot3(da, axis), zb = dot3(db, axis), num = in.near[bq] - za, den = zb - za;
        const double s = num / den;
        double diff[3];
        for (int k = 0; k < 3; ++k) diff[k] = db[k] - da[k];
        const double g_s = dot3(g, diff);
        const double ds_dza = (num - den) / (den * den), ds_dzb = -num / (den * den);
        for (int k = 0; k < 3; ++k) {
          gda[k] = (1.0 - s) * g[k] + g_s * ds_dza * axis[k];
          gdb[k] = s * g[k] + g_s * ds_dzb * axis[k];
        }
      }
      for (int k = 0; k < 3; ++k) {
        gt[3 * a + k] += gda[k];
        gt[3 * c + k] += gdb[k];
        grad_points[3 * point + k] -= gda[k] + gdb[k];
      }
    }
  }
}

}  // namespace tv
