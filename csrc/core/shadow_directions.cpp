// Provenance rebuild of shadow-beam vertex directions; see shadow_directions.h. The
// arithmetic follows torchvec/shadow_beams.py operation for operation, so the two agree
// to rounding (tests/test_shadow_directions.py).
#include "shadow_directions.h"

#include <cmath>
#include <limits>
#include <string>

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

std::string row_error(const char* table, std::int64_t row, const char* what) {
  return std::string(table) + " row " + std::to_string(row) + ": " + what;
}

}  // namespace

std::string shadow_directions(const ShadowDirectionInputs& in, double* piece_dirs, double* window_dirs,
                              double* vertex_dirs) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  // Indices first, so that the loops below read nothing out of range.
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
  // The normal of the plane through the point that line (type, a, b) of beam vb names.
  auto plane_normal = [&](const std::int64_t* line, std::int64_t vb, double* out) {
    if (line[0] == kTriangleEdge) {
      const double* d = piece_dirs + 9 * line[1];
      cross3(d + 3 * line[2], d + 3 * ((line[2] + 1) % 3), out);
    } else if (line[0] == kWindowEdge) {
      const double* d = window_dirs + 3 * kMaxWindowHull * vb;
      cross3(d + 3 * line[1], d + 3 * ((line[1] + 1) % in.hull_size[vb]), out);
    } else if (line[0] == kPenetration) {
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
      out[0] = out[1] = out[2] = nan;
    }
  };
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
      plane_normal(r + 1, b, ma);
      plane_normal(r + 4, b, mb);
      cross3(ma, mb, out);
      if (dot3(out, in.frame + 9 * b + 6) < 0.0)
        for (int k = 0; k < 3; ++k) out[k] = -out[k];
    } else {
      out[0] = out[1] = out[2] = 0.0;
    }
  }
  return std::string();
}

}  // namespace tv
