// Shadow beams (paper §5.2): beam set-up and per-beam vectorization; see shadow_beams.h.
#include "shadow_beams.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>

#include "face_side.h"
#include "fixed_point.h"
#include "interior_boxes.h"
#include "occluder_outline.h"
#include "provenance.h"
#include "scene_bvh.h"
#include "settled_nodes.h"
#include "vectorizer.h"

#ifdef TORCHVEC_WITH_OPENMP
#include <omp.h>
#endif

namespace tv {

namespace {

// Projected pieces whose doubled area is below this fraction of their squared size are
// segments (as in torchvec/projection.py): dropped.
constexpr double kDegenerateRelArea = 1e-15;

// Whether a projected triangle (x, y, depth rows) is a segment by that measure.
bool flat_projection(const double (*xyz)[3]) {
  const double e1x = xyz[1][0] - xyz[0][0], e1y = xyz[1][1] - xyz[0][1];
  const double e2x = xyz[2][0] - xyz[0][0], e2y = xyz[2][1] - xyz[0][1];
  const double area2 = std::fabs(e1x * e2y - e1y * e2x);
  const double size2 = std::max(e1x * e1x + e1y * e1y, e2x * e2x + e2y * e2y);
  return !(area2 > kDegenerateRelArea * size2);
}
// Smaller batches run on the calling thread: waking a thread team costs more than they
// take, and on a loaded machine it may cost milliseconds (10x slower tests were measured).
constexpr std::int64_t kMinParallelPoints = 256;
constexpr std::int64_t kMinParallelBeams = 16;
// Relative enlargement of the window (about its centroid) around the light's projection.
constexpr double kWindowMargin = 1e-6;
// A candidate face whose corners all lie below the shading point's horizon by more than
// this (sine of the angle) is left out of the beam (below_horizon).
constexpr double kBelowHorizon = 1e-7;

inline double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline void sub3(const double* a, const double* b, double* out) {
  out[0] = a[0] - b[0], out[1] = a[1] - b[1], out[2] = a[2] - b[2];
}
inline void cross3(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}
inline double norm3(const double* a) { return std::sqrt(dot3(a, a)); }

std::vector<std::vector<std::int64_t>> faces_by_light(const ShadowInputs& in) {
  std::int64_t lights = 0;
  for (std::int64_t f = 0; f < in.num_faces; ++f) lights = std::max(lights, in.emitter[f] + 1);
  std::vector<std::vector<std::int64_t>> by(lights);
  for (std::int64_t f = 0; f < in.num_faces; ++f)
    if (in.emitter[f] >= 0) by[in.emitter[f]].push_back(f);
  return by;
}

// u, v with u x v = -a (see the header: CCW in the image = CCW as seen from the point).
void image_basis(const double* a, double* u, double* v) {
  const double ax = std::fabs(a[0]), ay = std::fabs(a[1]), az = std::fabs(a[2]);
  double e[3] = {0.0, 0.0, 0.0};
  e[(ax <= ay && ax <= az) ? 0 : (ay <= az ? 1 : 2)] = 1.0;
  cross3(a, e, u);
  const double l = norm3(u);
  for (int k = 0; k < 3; ++k) u[k] /= l;
  cross3(u, a, v);
}

// The beams of a block of consecutive points, in point order, with the setup's scratch.
struct BeamBlock {
  ShadowBeams beams;
  std::vector<double> scratch, dirs;
};

// Counter-clockwise convex hull (Andrew's monotone chain, collinear points dropped) of the
// points xy [n][2] into hull [k][2]; returns k, or 0 when k would exceed kMaxWindowHull
// (then the caller's bounding box is used instead) or the points are collinear.
int convex_hull(const std::vector<double>& xy, double* hull) {
  const std::size_t n = xy.size() / 2;
  std::vector<std::pair<double, double>> p(n);
  for (std::size_t i = 0; i < n; ++i) p[i] = {xy[2 * i], xy[2 * i + 1]};
  std::sort(p.begin(), p.end());
  p.erase(std::unique(p.begin(), p.end()), p.end());
  if (p.size() < 3) return 0;
  auto turn = [](const std::pair<double, double>& o, const std::pair<double, double>& a,
                 const std::pair<double, double>& b) {
    return (a.first - o.first) * (b.second - o.second) - (a.second - o.second) * (b.first - o.first);
  };
  std::vector<std::pair<double, double>> h(2 * p.size());
  std::size_t k = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    while (k >= 2 && turn(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  for (std::size_t i = p.size() - 1, t = k + 1; i-- > 0;) {
    while (k >= t && turn(h[k - 2], h[k - 1], p[i]) <= 0) --k;
    h[k++] = p[i];
  }
  k -= 1;  // the last point repeats the first
  if (k < 3) return 0;
  if (k > std::size_t(kMaxWindowHull)) {
    // Too many corners: the bounding box (counter-clockwise) encloses them all.
    double x0 = h[0].first, x1 = x0, y0 = h[0].second, y1 = y0;
    for (std::size_t i = 1; i < k; ++i) {
      x0 = std::min(x0, h[i].first), x1 = std::max(x1, h[i].first);
      y0 = std::min(y0, h[i].second), y1 = std::max(y1, h[i].second);
    }
    const double box[8] = {x0, y0, x1, y0, x1, y1, x0, y1};
    std::copy(box, box + 8, hull);
    return 4;
  }
  for (std::size_t i = 0; i < k; ++i) hull[2 * i] = h[i].first, hull[2 * i + 1] = h[i].second;
  return int(k);
}

// Every corner direction d[j] (from the point) below the horizon of unit normal n, by more
// than kBelowHorizon of its length: then so is every point of the face, and of its pieces.
bool below_horizon(const double* n, const double (*d)[3]) {
  for (int j = 0; j < 3; ++j) {
    const double h = dot3(n, d[j]);
    if (h >= 0.0 || h * h <= kBelowHorizon * kBelowHorizon * dot3(d[j], d[j])) return false;
  }
  return true;
}

// The engine rounds its window to fixed point; it needs every corner to turn strictly left.
bool strictly_convex_in_fixed_point(const double* w, int k) {
  for (int i = 0; i < k; ++i) {
    const Point a{to_fixed(w[2 * i]), to_fixed(w[2 * i + 1])};
    const Point b{to_fixed(w[2 * ((i + 1) % k)]), to_fixed(w[2 * ((i + 1) % k) + 1])};
    const Point c{to_fixed(w[2 * ((i + 2) % k)]), to_fixed(w[2 * ((i + 2) % k) + 1])};
    if (cross(a, b, c) <= 0) return false;
  }
  return true;
}

// Append one beam: frame (u, v, a), image window (cx, cy, hx, hy), the engine's window
// corners in [-1, 1]^2 (k of them), near and far along a.
void push_beam(ShadowBeams& b, const double* p, std::int64_t s, std::int64_t l, const double* u, const double* v,
               const double* a, const double* win, const double* engine_window, int k, double z0, double z1) {
  b.point.push_back(s);
  b.light.push_back(l);
  b.frame.insert(b.frame.end(), u, u + 3);
  b.frame.insert(b.frame.end(), v, v + 3);
  b.frame.insert(b.frame.end(), a, a + 3);
  b.window.insert(b.window.end(), win, win + 4);
  for (int w = 0; w < kMaxWindowHull; ++w) {
    const int c = std::min(w, k - 1);  // unused slots repeat the last corner
    b.hull.push_back(engine_window[2 * c]);
    b.hull.push_back(engine_window[2 * c + 1]);
  }
  b.hull_size.push_back(k);
  b.near.push_back(kNearFraction * z0);
  b.far.push_back(z1 * (1.0 + 1e-6));
  const double cu[4] = {-1.0, 1.0, 1.0, -1.0}, cv[4] = {-1.0, -1.0, 1.0, 1.0};
  for (int w = 0; w < 4; ++w) {
    const double X = win[0] + cu[w] * win[2], Y = win[1] + cv[w] * win[3];
    for (int c = 0; c < 3; ++c) b.corners.push_back(p[c] + a[c] + X * u[c] + Y * v[c]);
  }
}

// A light too wide for one beam: up to five beams through the faces of a cube around the
// normal (n, +-t, +-b; the face -n is below the horizon). The faces tile the sphere, so
// the pieces of the light add up exactly; their cuts are constant planes (WINDOW_EDGE).
void split_beams(const ShadowInputs& in, const std::vector<std::int64_t>& faces, const double* p, const double* n,
                 std::int64_t s, std::int64_t l, BeamBlock& res) {
  double t[3], bt[3];
  image_basis(n, t, bt);
  const double* cube[3] = {n, t, bt};
  static const double square[8] = {-1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0};
  static const double unit_window[4] = {0.0, 0.0, 1.0, 1.0};
  std::vector<double> poly, next;
  for (int axis = 0; axis < 5; ++axis) {
    const double sign = (axis == 0 || axis % 2 == 1) ? 1.0 : -1.0;
    double a[3], u[3], v[3];
    const double* base = cube[(axis + 1) / 2];
    for (int c = 0; c < 3; ++c) a[c] = sign * base[c];
    const double* side = axis == 0 ? t : n;  // a cube axis orthogonal to a
    for (int c = 0; c < 3; ++c) u[c] = side[c];
    cross3(u, a, v);  // u x v = -a, v is a cube axis too
    // Clip the front faces to the pyramid |u.d| <= a.d, |v.d| <= a.d and bound a.d there.
    double z0 = std::numeric_limits<double>::infinity(), z1 = 0.0;
    for (const std::int64_t f : faces) {
      const double* vf = in.triangles + 9 * f;
      if (face_side(vf, p) <= 0) continue;
      poly.clear();
      for (int k = 0; k < 3; ++k) {
        double d[3];
        sub3(vf + 3 * k, p, d);
        poly.insert(poly.end(), d, d + 3);
      }
      for (int plane = 0; plane < 4 && !poly.empty(); ++plane) {
        const double* w = plane < 2 ? u : v;
        const double ws = plane % 2 == 0 ? -1.0 : 1.0;
        auto g = [&](const double* d) { return dot3(a, d) + ws * dot3(w, d); };
        next.clear();
        const std::size_t m = poly.size() / 3;
        for (std::size_t i = 0; i < m; ++i) {
          const double* x = &poly[3 * i];
          const double* y = &poly[3 * ((i + 1) % m)];
          const double gx = g(x), gy = g(y);
          if (gx >= 0) next.insert(next.end(), x, x + 3);
          if ((gx >= 0) != (gy >= 0)) {
            const double r = gx / (gx - gy);
            for (int c = 0; c < 3; ++c) next.push_back(x[c] + r * (y[c] - x[c]));
          }
        }
        poly.swap(next);
      }
      for (std::size_t i = 0; i < poly.size() / 3; ++i) {
        const double z = dot3(a, &poly[3 * i]);
        z0 = std::min(z0, z), z1 = std::max(z1, z);
      }
    }
    if (!(z0 > 0.0 && z1 >= z0)) continue;  // the light misses this face of the cube
    push_beam(res.beams, p, s, l, u, v, a, unit_window, square, 4, z0, z1);
  }
}

void setup_point(const ShadowInputs& in, const std::vector<std::vector<std::int64_t>>& by_light,
                 const HiddenLights& hidden, std::int64_t s, double cos_max, BeamBlock& res) {
  const double* p = in.points + 3 * s;
  const double* n = in.normals + 3 * s;
  std::vector<double>& dirs = res.dirs;
  for (std::size_t l = 0; l < by_light.size(); ++l) {
    dirs.clear();
    for (const std::int64_t f : by_light[l]) {
      const double* v = in.triangles + 9 * f;
      if (face_side(v, p) <= 0) continue;
      for (int k = 0; k < 3; ++k) {
        double d[3];
        sub3(v + 3 * k, p, d);
        dirs.insert(dirs.end(), d, d + 3);
      }
    }
    const std::size_t m = dirs.size() / 3;
    if (m == 0) continue;  // behind every face of the light
    bool above = false;
    for (std::size_t k = 0; k < m; ++k) above |= dot3(n, &dirs[3 * k]) > 0.0;
    if (!above) continue;  // the light is entirely below the horizon
    if (hidden.hides(p, std::int64_t(l))) continue;  // behind a box inside a closed occluder
    double a[3] = {0.0, 0.0, 0.0};
    for (std::size_t k = 0; k < m; ++k) {
      const double l2 = norm3(&dirs[3 * k]);
      for (int c = 0; c < 3; ++c) a[c] += dirs[3 * k + c] / l2;
    }
    const double al = norm3(a);
    bool ok = al > 1e-9 * double(m);
    if (ok) {
      for (int c = 0; c < 3; ++c) a[c] /= al;
      for (std::size_t k = 0; k < m && ok; ++k) ok = dot3(a, &dirs[3 * k]) >= cos_max * norm3(&dirs[3 * k]);
    }
    if (!ok) {
      split_beams(in, by_light[l], p, n, s, std::int64_t(l), res);
      continue;
    }
    double u[3], v[3];
    image_basis(a, u, v);
    std::vector<double>& xy = res.scratch;
    xy.clear();
    double z0 = std::numeric_limits<double>::infinity(), z1 = 0.0;
    for (std::size_t k = 0; k < m; ++k) {
      const double* d = &dirs[3 * k];
      const double z = dot3(a, d);
      xy.push_back(dot3(u, d) / z);
      xy.push_back(dot3(v, d) / z);
      z0 = std::min(z0, z), z1 = std::max(z1, z);
    }
    double hull[2 * kMaxWindowHull];
    const int k = convex_hull(xy, hull);
    if (k < 3) continue;  // the light's projection has no area: nothing to see
    // Enlarge about the centroid so that the light's own edges lie strictly inside.
    double gx = 0.0, gy = 0.0;
    for (int w = 0; w < k; ++w) gx += hull[2 * w], gy += hull[2 * w + 1];
    gx /= k, gy /= k;
    double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
    for (int w = 0; w < k; ++w) {
      hull[2 * w] = gx + (1.0 + kWindowMargin) * (hull[2 * w] - gx);
      hull[2 * w + 1] = gy + (1.0 + kWindowMargin) * (hull[2 * w + 1] - gy);
      x0 = std::min(x0, hull[2 * w]), x1 = std::max(x1, hull[2 * w]);
      y0 = std::min(y0, hull[2 * w + 1]), y1 = std::max(y1, hull[2 * w + 1]);
    }
    const double hx = 0.5 * (x1 - x0), hy = 0.5 * (y1 - y0);
    if (!(hx > 0.0 && hy > 0.0)) continue;
    const double win[4] = {0.5 * (x0 + x1), 0.5 * (y0 + y1), hx, hy};
    for (int w = 0; w < k; ++w) {  // into the engine's [-1, 1]^2
      hull[2 * w] = std::clamp((hull[2 * w] - win[0]) / hx, -1.0, 1.0);
      hull[2 * w + 1] = std::clamp((hull[2 * w + 1] - win[1]) / hy, -1.0, 1.0);
    }
    if (!strictly_convex_in_fixed_point(hull, k)) {
      // Corners that rounding merges or straightens (a sliver of a light seen edge-on):
      // the bounding box, which always is a valid window, encloses the light as well.
      static const double square[8] = {-1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0};
      push_beam(res.beams, p, s, std::int64_t(l), u, v, a, win, square, 4, z0, z1);
      continue;
    }
    push_beam(res.beams, p, s, std::int64_t(l), u, v, a, win, hull, k, z0, z1);
  }
}

template <class T>
void append(std::vector<T>& dst, const std::vector<T>& src) {
  dst.insert(dst.end(), src.begin(), src.end());
}

// True when the projected triangle xyz (x, y, depth rows) and the convex CCW window
// (k corners) are strictly apart along one of their edges (separating axis theorem).
bool separated(const double (*xyz)[3], const double* win, int k) {
  for (int w = 0; w < k; ++w) {
    const double ax = win[2 * w], ay = win[2 * w + 1];
    const double bx = win[2 * ((w + 1) % k)] - ax, by = win[2 * ((w + 1) % k) + 1] - ay;
    bool all_out = true;
    for (int j = 0; j < 3 && all_out; ++j) all_out = bx * (xyz[j][1] - ay) - by * (xyz[j][0] - ax) < 0.0;
    if (all_out) return true;
  }
  const double turn = (xyz[1][0] - xyz[0][0]) * (xyz[2][1] - xyz[0][1]) - (xyz[1][1] - xyz[0][1]) * (xyz[2][0] - xyz[0][0]);
  const double sign = turn > 0.0 ? 1.0 : -1.0;
  for (int j = 0; j < 3; ++j) {
    const double ax = xyz[j][0], ay = xyz[j][1];
    const double bx = xyz[(j + 1) % 3][0] - ax, by = xyz[(j + 1) % 3][1] - ay;
    bool all_out = true;
    for (int w = 0; w < k && all_out; ++w) all_out = sign * (bx * (win[2 * w + 1] - ay) - by * (win[2 * w] - ax)) < 0.0;
    if (all_out) return true;
  }
  return false;
}

// Roles of a beam's pieces when its light is planar (planar_light_roles).
constexpr signed char kRoleLight = 1, kRoleOccluder = 0, kRoleBehind = -1;
// A vertex within this fraction of the light's distance from its plane lies on it.
constexpr double kOnLightPlaneRelative = 1e-9;

// The light's plane as planar_light_roles found it, relative to the point: the point's
// side is where sign (normal . x - offset) > 0, and within tol of 0 lies on the plane.
struct LightSide {
  double normal[3], offset, sign, tol;
};

// When the light's front faces in the beam (labels > 0) lie in one plane and every other
// piece lies wholly on the point's side of it (then it hides the light wherever it
// covers it: kRoleOccluder) or wholly on or behind it (it hides nothing: kRoleBehind),
// fills `role` and returns true. Returns false when the light is not planar or a piece
// crosses its plane: then depths decide, and the caller runs the full engine. A piece
// lying in the light's plane (a light set flush into a ceiling) does not hide it.
// `plane` receives the plane the roles were found with.
bool planar_light_roles(const std::vector<std::int64_t>& labels, const std::vector<double>& rel,
                        std::vector<signed char>& role, LightSide& plane) {
  const std::size_t n = labels.size();
  std::size_t first = n;
  double scale = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    if (labels[i] == 0) continue;
    if (first == n) first = i;
    for (int j = 0; j < 3; ++j) scale = std::max(scale, norm3(&rel[9 * i + 3 * j]));
  }
  if (first == n) return false;
  const double* q = &rel[9 * first];
  double e1[3], e2[3], normal[3];
  sub3(q + 3, q, e1);
  sub3(q + 6, q, e2);
  cross3(e1, e2, normal);
  const double len = norm3(normal);
  if (!(len > 0.0)) return false;
  for (double& x : normal) x /= len;
  // side(x) > 0 on the point's side (the point is the origin).
  const double offset = dot3(normal, q);
  const double sign = offset < 0.0 ? 1.0 : -1.0;
  auto side = [&](const double* x) { return sign * (dot3(normal, x) - offset); };
  const double tol = kOnLightPlaneRelative * scale;
  if (!(sign * -offset > tol)) return false;
  plane = LightSide{{normal[0], normal[1], normal[2]}, offset, sign, tol};
  role.assign(n, kRoleBehind);
  for (std::size_t i = 0; i < n; ++i) {
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (int j = 0; j < 3; ++j) {
      const double h = side(&rel[9 * i + 3 * j]);
      lo = std::min(lo, h), hi = std::max(hi, h);
    }
    if (labels[i] != 0) {
      if (!(lo >= -tol && hi <= tol)) return false;  // the light bends
      role[i] = kRoleLight;
    } else if (lo >= -tol && hi > tol) {
      role[i] = kRoleOccluder;
    } else if (!(hi <= tol)) {
      return false;  // crosses the light's plane
    }
  }
  return true;
}

// A light's plane when all its faces lie in one (within kOnLightPlaneRelative of its
// size and distance from the origin), and on which side of it each closed mesh lies
// wholly: the condition for leaving that mesh's entering faces out of the light's beams.
struct LightPlanes {
  std::vector<char> planar;           // [L]
  std::vector<double> plane;          // [L][4]: unit normal n and offset c, n.x = c on the plane
  std::vector<signed char> mesh_side; // [M + 1][L]: +1 / -1 when mesh m lies wholly on that side, else 0
  std::int64_t lights = 0;
  std::vector<std::int64_t> meshes_on;  // [L][2]: how many meshes lie wholly on side -1 / +1
  std::vector<double> mesh_lo, mesh_hi;  // [M + 1][3]: bounding box of each closed mesh's corners
  std::int64_t meshes() const { return std::int64_t(mesh_lo.size() / 3); }  // M + 1
  int side_of(std::int64_t mesh, std::int64_t light) const { return mesh_side[std::size_t(mesh * lights + light)]; }
  std::int64_t count_on(std::int64_t light, int side) const { return meshes_on[std::size_t(2 * light + (side > 0))]; }
};

LightPlanes light_planes(const ShadowInputs& in, const std::vector<std::vector<std::int64_t>>& by_light) {
  LightPlanes lp;
  lp.lights = std::int64_t(by_light.size());
  lp.planar.assign(by_light.size(), 0);
  lp.plane.assign(4 * by_light.size(), 0.0);
  std::vector<double> tol(by_light.size(), 0.0);
  for (std::size_t l = 0; l < by_light.size(); ++l) {
    double normal[3] = {0.0, 0.0, 0.0}, best = 0.0, scale = 0.0;
    for (const std::int64_t f : by_light[l]) {
      const double* v = in.triangles + 9 * f;
      double e1[3], e2[3], nf[3];
      sub3(v + 3, v, e1);
      sub3(v + 6, v, e2);
      cross3(e1, e2, nf);
      const double len = norm3(nf);
      if (len > best) best = len, normal[0] = nf[0] / len, normal[1] = nf[1] / len, normal[2] = nf[2] / len;
      for (int k = 0; k < 9; ++k) scale = std::max(scale, std::fabs(v[k]));
    }
    if (!(best > 0.0)) continue;
    const double* v0 = in.triangles + 9 * by_light[l][0];
    const double offset = dot3(normal, v0);
    tol[l] = kOnLightPlaneRelative * scale;
    bool planar = true;
    for (const std::int64_t f : by_light[l])
      for (int j = 0; j < 3 && planar; ++j) planar = std::fabs(dot3(normal, in.triangles + 9 * f + 3 * j) - offset) <= tol[l];
    if (!planar) continue;
    lp.planar[l] = 1;
    std::copy(normal, normal + 3, &lp.plane[4 * l]);
    lp.plane[4 * l + 3] = offset;
  }
  std::int64_t meshes = 0;
  if (in.closed)
    for (std::int64_t f = 0; f < in.num_faces; ++f) meshes = std::max<std::int64_t>(meshes, std::llabs(in.closed[f]));
  // lo/hi signed distance of each mesh's vertices to each planar light's plane.
  const std::size_t cells = std::size_t((meshes + 1) * lp.lights);
  std::vector<double> lo(cells, std::numeric_limits<double>::infinity()), hi(cells, -std::numeric_limits<double>::infinity());
  lp.mesh_lo.assign(std::size_t(3 * (meshes + 1)), std::numeric_limits<double>::infinity());
  lp.mesh_hi.assign(std::size_t(3 * (meshes + 1)), -std::numeric_limits<double>::infinity());
  if (meshes > 0) {
    for (std::int64_t f = 0; f < in.num_faces; ++f) {
      const std::int64_t m = std::llabs(in.closed[f]);
      if (m == 0) continue;
      for (int j = 0; j < 9; ++j) {
        const std::size_t c = std::size_t(3 * m + j % 3);
        lp.mesh_lo[c] = std::min(lp.mesh_lo[c], in.triangles[9 * f + j]);
        lp.mesh_hi[c] = std::max(lp.mesh_hi[c], in.triangles[9 * f + j]);
      }
      for (std::int64_t l = 0; l < lp.lights; ++l) {
        if (!lp.planar[l]) continue;
        const std::size_t c = std::size_t(m * lp.lights + l);
        for (int j = 0; j < 3; ++j) {
          const double h = dot3(&lp.plane[4 * l], in.triangles + 9 * f + 3 * j) - lp.plane[4 * l + 3];
          lo[c] = std::min(lo[c], h), hi[c] = std::max(hi[c], h);
        }
      }
    }
  }
  lp.mesh_side.assign(cells, 0);
  for (std::size_t c = 0; c < cells; ++c) {
    const double t = tol[c % std::size_t(lp.lights)];
    lp.mesh_side[c] = lo[c] > t ? 1 : (hi[c] < -t ? -1 : 0);
  }
  lp.meshes_on.assign(std::size_t(2 * lp.lights), 0);
  for (std::int64_t m = 1; m <= meshes; ++m)
    for (std::int64_t l = 0; l < lp.lights; ++l)
      if (const int side = lp.side_of(m, l)) ++lp.meshes_on[std::size_t(2 * l + (side > 0))];
  return lp;
}

// Whether some of the beam's 4 corner directions (window_dirs) leaves the point's own face
// (of a closed mesh) on its inner side or along it: a ray there enters the mesh at once.
bool below_own_face(const ShadowInputs& in, std::int64_t own, const double* window_dirs) {
  const double* v = in.triangles + 9 * own;
  double e1[3], e2[3], n[3];
  sub3(v + 3, v, e1);
  sub3(v + 6, v, e2);
  cross3(e1, e2, n);
  bool below = false;
  for (int k = 0; k < 4; ++k) below |= !(dot3(n, window_dirs + 3 * k) * (in.closed[own] > 0 ? 1.0 : -1.0) > 0.0);
  return below;
}

// Per closed mesh in a beam: whether the point is certainly outside it.
struct ClosedWinding {
  std::int64_t mesh;
  int winding;     // exits minus entries of the beam's axis ray so far
  bool ambiguous;  // the ray passes too near an edge, or the point too near a face, to count
  bool outside;
};

// Winding number of the beam's axis ray p + t a (t > 0) about each closed mesh that lies
// wholly on the point's side of the light's plane: then the mesh's crossings with the ray
// all lie within the beam's frustum, so the candidate faces are all it can cross. Zero,
// with no near-miss, means the point is outside every component of the mesh (a signed
// count, not a parity, so a point inside two overlapping components is inside).
//
// Two more conditions, for the rays of the beam that are not its axis. The beam ignores
// what lies nearer than its near plane, so a ray entering the mesh there would be seen
// only by its exit: a mesh with a candidate face reaching within twice the near distance
// (the caller's frustum query has no near plane, so faces wholly inside it are candidates
// too) keeps all its faces. And a ray leaving the point's own face downwards enters the
// mesh there at once: the own face's mesh keeps all its faces unless the whole window
// lies above the own face's plane (`window_dirs`: the beam's 4 corner directions).
//
// Faces are read from two lists: `near_faces` for that near condition and `ray_faces` for
// the count. Given the beam's candidates, both are the candidates. Given the scene BVH
// instead (shadow_beam_polygons_traced), they are the faces meeting the frustum up to
// twice the near distance (a face meeting it nearer than the near plane is among them)
// and the leaves along the axis (every face the count can meet, see segment_leaves).
void closed_windings(const ShadowInputs& in, const LightPlanes& planes, std::int64_t l, int point_side, const double* p,
                     const double* a, double near, const double* window_dirs, const std::int64_t* near_faces,
                     std::int64_t num_near, const std::int64_t* ray_faces, std::int64_t num_ray, std::int64_t own,
                     std::vector<ClosedWinding>& out) {
  constexpr double kNearMiss = 1e-9;
  auto entry = [&](std::int64_t m) -> ClosedWinding& {
    for (ClosedWinding& x : out)
      if (x.mesh == m) return x;
    out.push_back(ClosedWinding{m, 0, false, false});
    return out.back();
  };
  if (own >= 0 && in.closed[own] != 0) entry(std::llabs(in.closed[own])).ambiguous |= below_own_face(in, own, window_dirs);
  auto counted = [&](std::int64_t f) -> ClosedWinding* {  // nullptr: not a face of a mesh being counted
    if (f == own || in.closed[f] == 0 || in.emitter[f] >= 0) return nullptr;
    const std::int64_t m = std::llabs(in.closed[f]);
    if (planes.side_of(m, l) != point_side) return nullptr;
    return &entry(m);
  };
  for (std::int64_t h = 0; h < num_near; ++h) {
    ClosedWinding* w = counted(near_faces[h]);
    if (!w || w->ambiguous) continue;
    const double* v = in.triangles + 9 * near_faces[h];
    for (int j = 0; j < 3; ++j) {
      double s[3];
      sub3(v + 3 * j, p, s);
      w->ambiguous |= dot3(a, s) < 2.0 * near;
    }
  }
  for (std::int64_t h = 0; h < num_ray; ++h) {
    const std::int64_t f = ray_faces[h];
    ClosedWinding* w = counted(f);
    if (!w || w->ambiguous) continue;
    const double* v = in.triangles + 9 * f;
    double e1[3], e2[3], q[3], s[3], r[3];
    // Moller-Trumbore, with near misses of an edge, of the plane or of the origin flagged.
    sub3(v + 3, v, e1);
    sub3(v + 6, v, e2);
    cross3(a, e2, q);
    const double det = dot3(e1, q);
    const double size = norm3(e1) * norm3(e2);
    sub3(p, v, s);
    if (std::fabs(det) <= kNearMiss * size) {
      // The ray runs along the face's plane: it crosses nothing unless it lies in it.
      double n[3];
      cross3(e1, e2, n);
      if (std::fabs(dot3(n, s)) <= kNearMiss * size * (norm3(s) + std::sqrt(size))) w->ambiguous = true;
      continue;
    }
    const double inv = 1.0 / det;
    const double bu = dot3(s, q) * inv;
    cross3(s, e1, r);
    const double bv = dot3(a, r) * inv;
    const double t = dot3(e2, r) * inv;
    const double bw = 1.0 - bu - bv;
    const double lo = std::min({bu, bv, bw});
    if (lo < -kNearMiss) continue;  // misses the face
    const double reach = norm3(s) + std::sqrt(size);
    if (lo <= kNearMiss || std::fabs(t) <= kNearMiss * reach) {
      w->ambiguous = true;  // through an edge or corner, or from the face itself
      continue;
    }
    if (t < 0.0) continue;  // behind the point
    // det > 0: the ray goes against the face's normal (enters, for outward normals).
    const int exits = det > 0.0 ? -1 : 1;
    w->winding += in.closed[f] > 0 ? exits : -exits;
  }
  for (ClosedWinding& w : out) w.outside = !w.ambiguous && w.winding == 0;
}

// Whether a beam leaves out the faces seen from behind of closed mesh m: m lies wholly on
// the point's side of the light's plane and the count found the point outside it (a mesh
// the count never met has winding 0: outside). See closed_windings.
struct LazyCount;
struct DropRule {
  const LightPlanes* planes = nullptr;
  std::int64_t light = 0;
  int point_side = 0;
  const std::vector<ClosedWinding>* windings = nullptr;
  LazyCount* lazy = nullptr;  // traced beams: `windings` are counted on first use
};
// Runs a lazy count once (below, after the scratch it uses); false when it could not run.
bool count_now(LazyCount& lazy);

bool drops_mesh(const void* context, std::int64_t m) {
  const DropRule& r = *static_cast<const DropRule*>(context);
  if (r.planes->side_of(m, r.light) != r.point_side) return false;
  if (r.lazy && !count_now(*r.lazy)) return false;  // keeping a far layer is never wrong
  for (const ClosedWinding& w : *r.windings)
    if (w.mesh == m) return w.outside;
  return true;
}

// A beam that finds its own candidates in the scene BVH (shadow_beam_polygons_traced).
struct Tracer {
  const SceneBvh* bvh = nullptr;
  const SettledNodes* settled = nullptr;  // with neighbours and subtraction: subtrees a beam may settle
  const std::int64_t* cull_mesh = nullptr;  // [F]: in.closed, 0 for emitting faces (never left out)
  const HiddenLights* hidden = nullptr;     // with in.interior_boxes: cut edges the outline method skips
};

struct Piece {
  std::int64_t face;
  std::int64_t a[3], b[3];  // vertex j: corner a[j] if a[j] == b[j], else near crossing on edge a[j] -> b[j]
  bool whole() const { return a[0] == b[0] && a[1] == b[1] && a[2] == b[2]; }
};

// Per-thread scratch of run_beam (a member each, not thread_local: in a shared library
// every use of a thread_local is a call, and the candidate loop's lambda made thousands
// per beam).
struct BeamScratch {
  std::vector<double> tri;
  std::vector<std::int64_t> labels;
  std::vector<Piece> pieces;
  std::vector<std::int32_t> out_id;
  std::vector<std::int64_t> order;
  std::vector<double> rel;  // [n][3][3] piece vertices relative to the point
  std::vector<std::int64_t> missed;
  std::vector<ClosedWinding> windings;
  std::vector<signed char> role;
  OccluderOutline outline;
  std::vector<unsigned char> cuts;  // per piece: cut edges of a regular occluder, else 0
  std::vector<char> whole_occluder;
  std::vector<std::int64_t> face;
  std::vector<std::pair<double, std::int64_t>> keyed;
  std::vector<std::int64_t> light_pieces;
  CoverGrid cover_grid;
  // Traced mode.
  SceneBvhScratch bvh;
  SceneBvhScratch count_bvh;  // the lazy count's, which runs inside the main query
  std::vector<std::int64_t> hits, near_faces, ray_faces;
  std::vector<std::int32_t> taken;     // nodes the main query settled
  std::vector<signed char> taken_side;  // their sides
  std::vector<SettledNode> settled;     // the same, sorted by first slot
  std::vector<std::int32_t> settled_stack;
  std::vector<std::int32_t> shade_boxes;  // interior boxes near enough to prove for this beam
  double* stats = nullptr;  // this beam's row of the statistics (kBeamStatColumns), or nullptr
};

// Relative margin (of the scene's size and the point's distance from it) of the boxes
// along a beam's axis: far above the rounding of the count's own near-miss tests (1e-9).
constexpr double kAxisLeafMargin = 1e-7;

// The closed-mesh count of a traced beam (closed_windings: a near-plane query, the leaves
// along the axis, a winding count), run when the beam's main query first asks whether a
// mesh loses its far layer (drops_mesh), that is when it meets a face or a settled node
// of such a mesh seen from behind. Most beams never ask: the lit beams of a 512^2 cow
// render whose frustum passes beside the cow but within its box spent a fifth of their
// time counting. The count reads the same faces as when it ran before the main query
// (the near query goes through the windows the main query uses), so the same far
// layers are left out.
struct LazyCount {
  const ShadowInputs* in = nullptr;
  const LightPlanes* planes = nullptr;
  const SceneBvh* bvh = nullptr;
  std::int64_t light = 0, own = -1;
  int point_side = 0;
  const double *p = nullptr, *a = nullptr, *window_dirs = nullptr;
  double near = 0.0, far = 0.0;
  const BeamBatch* frustum = nullptr;  // the main query's: its windows
  BeamScratch* ts = nullptr;
  std::vector<ClosedWinding>* windings = nullptr;
  bool done = false, failed = false;
};

bool count_now(LazyCount& c) {
  if (c.done) return !c.failed;
  c.done = true;
  BeamScratch& ts = *c.ts;
  ts.near_faces.clear(), ts.ray_faces.clear();
  BeamBatch near_query = *c.frustum;
  near_query.horizons = nullptr;  // the count follows the axis, which may dip below the horizon
  const double no_near = 0.0, reach = 2.0 * c.near;
  near_query.near = &no_near, near_query.far = &reach;
  if (!c.bvh->query_one(near_query, nullptr, ts.near_faces, ts.count_bvh, nullptr).empty()) {
    c.failed = true;  // not reached: the main query accepted these windows
    return false;
  }
  double to_center[3];
  sub3(c.p, c.bvh->scene_center(), to_center);
  const double margin = kAxisLeafMargin * (c.bvh->scene_radius() + norm3(to_center));
  c.bvh->segment_leaves(c.p, c.a, c.far, margin, ts.ray_faces, ts.count_bvh);
  closed_windings(*c.in, *c.planes, c.light, c.point_side, c.p, c.a, c.near, c.window_dirs, ts.near_faces.data(),
                  std::int64_t(ts.near_faces.size()), ts.ray_faces.data(), std::int64_t(ts.ray_faces.size()), c.own,
                  *c.windings);
  return true;
}


// What a block of consecutive beams hands to the concatenation: their outputs appended
// in beam order, piece ids local to the block (the concatenation adds the pieces before
// it). One table per block, not per beam: the lit beams of a 512^2 cow render took 6%
// longer with a table each (allocations and copies).
struct BeamResult {
  std::vector<double> directions;
  std::vector<std::int64_t> counts, face, prov, pieces;
  std::vector<std::int64_t> poly_beam, piece_beam;  // beam of each polygon / piece
  std::string error;  // traced mode: the scene BVH refused the frustum of beam error_beam
  std::int64_t error_beam = -1;
};

// What a beam's main query asks of each node (settled_nodes.h): leave out a far layer
// that `rule` drops, settle a ring, or descend.
struct SettleQuery {
  const SettledNodes* nodes = nullptr;
  const BeamView* view = nullptr;
  const DropRule* rule = nullptr;  // nullptr: no far layer is left out
  std::vector<signed char>* sides = nullptr;
};

NodeFilter::Verdict settle_node(void* context, std::int32_t node) {
  const SettleQuery& q = *static_cast<const SettleQuery*>(context);
  double min_cos;
  const int side = q.nodes->side(node, *q.view, min_cos);
  if (side == 0) return NodeFilter::kDescend;
  // Every face of the node is seen from `side`, so the query's test of each face would
  // leave them all out (the margin of side() dwarfs face_side's edge-on band).
  const std::int64_t m = q.nodes->mesh(node);
  if (q.rule && m != 0 && side == (m > 0 ? -1 : 1) && drops_mesh(q.rule, std::llabs(m))) return NodeFilter::kLeaveOut;
  if (!q.nodes->settles(node, *q.view, min_cos)) return NodeFilter::kDescend;
  q.sides->push_back(static_cast<signed char>(side));
  return NodeFilter::kTake;
}

struct SettledLookup {
  const SettledNodes* nodes;
  const std::vector<SettledNode>* list;
};

int settled_winding(const void* context, std::int64_t face) {
  const SettledLookup& s = *static_cast<const SettledLookup*>(context);
  return SettledNodes::winding_of(*s.list, s.nodes->slot_of(face));
}

// One beam: candidates -> pieces -> engine -> light polygons.
// hits / num_hits: the beam's candidates, or (tracer.bvh set) found here. With `settle`,
// the query may settle subtrees (settled_nodes.h); returns false when the beam then
// turns out to need their faces after all (depths decide, or a ring reaches the light's
// plane): nothing is written, and the caller runs it again without.
bool run_beam_once(const ShadowInputs& in, const ShadowBeams& beams, std::int64_t bi, const std::int64_t* hits,
                   std::int64_t num_hits, bool subtract, const LightPlanes& planes, const Tracer& tracer,
                   bool settle, BeamScratch& ts, Vectorizer& engine, BeamResult& res) {
  std::vector<double>& tri = ts.tri;
  std::vector<std::int64_t>& labels = ts.labels;
  std::vector<Piece>& pieces = ts.pieces;
  std::vector<std::int32_t>& out_id = ts.out_id;
  std::vector<std::int64_t>& order = ts.order;
  std::vector<double>& rel = ts.rel;
  labels.clear(), pieces.clear();  // tri and rel run ahead of them (add_piece)
  const std::int64_t s = beams.point[bi], l = beams.light[bi];
  const double* p = in.points + 3 * s;
  const double* u = &beams.frame[9 * bi];
  const double* v = u + 3;
  const double* a = u + 6;
  const double cx = beams.window[4 * bi], cy = beams.window[4 * bi + 1];
  const double hx = beams.window[4 * bi + 2], hy = beams.window[4 * bi + 3];
  const double inv_hx = 1.0 / hx, inv_hy = 1.0 / hy;
  const double near = beams.near[bi];
  const std::int64_t own = in.own_face[s];
  const double* normal = in.normals + 3 * s;
  const double* win = &beams.hull[2 * kMaxWindowHull * bi];
  const int k = int(beams.hull_size[bi]);
  BeamView view;
  view.p = p, view.u = u, view.v = v, view.a = a;
  view.cx = cx, view.cy = cy, view.hx = hx, view.hy = hy, view.inv_hx = inv_hx, view.inv_hy = inv_hy;
  view.near = near;
  view.horizon = normal;
  const bool settling = settle && tracer.settled && subtract && in.neighbors && planes.planar[std::size_t(l)];
  ts.taken.clear(), ts.taken_side.clear(), ts.settled.clear();

  // Traced mode, the tree's frustum through the window's hull: every candidate meets the
  // frustum (to the tree's margin), and what a piece keeps of it lies beyond the near
  // plane, so its projection meets the window and the separating-axes test is skipped.
  bool met_hull = tracer.bvh != nullptr;
  // Whole faces whose projection misses the window (occluder_outline: harmless partners).
  std::vector<std::int64_t>& missed = ts.missed;
  missed.clear();
  // False when the piece misses the window.
  auto add_piece = [&](const Piece& pc, const double (*d)[3], std::int64_t label) -> bool {
    double xyz[3][3];
    project_corners(view, d, xyz);
    if (flat_projection(xyz)) return true;
    // Misses the light's outline: the engine would drop it. The window lies in [-1, 1]^2,
    // so a triangle beside that square misses it (the common case, and a cheap test).
    const double x0 = std::min({xyz[0][0], xyz[1][0], xyz[2][0]}), x1 = std::max({xyz[0][0], xyz[1][0], xyz[2][0]});
    const double y0 = std::min({xyz[0][1], xyz[1][1], xyz[2][1]}), y1 = std::max({xyz[0][1], xyz[1][1], xyz[2][1]});
    if (x1 < -1.0 || x0 > 1.0 || y1 < -1.0 || y0 > 1.0 || (!met_hull && separated(xyz, win, k))) return false;
    // Element by element: a range insert of 3 doubles is a call into libc's memmove. The
    // arrays keep the size of the most pieces a beam had, ahead of `pieces`: growing them
    // by 9 per piece was a zero-filling call each (1.4% of a 64^2 render's beam pass).
    const std::size_t at = 9 * pieces.size();
    if (tri.size() < at + 9) {
      tri.resize(2 * (at + 9));
      rel.resize(2 * (at + 9));
    }
    for (int j = 0; j < 3; ++j) {
      for (int c = 0; c < 3; ++c) {
        tri[at + 3 * j + c] = xyz[j][c];
        rel[at + 3 * j + c] = d[j][c];
      }
    }
    labels.push_back(label);
    pieces.push_back(pc);
    return true;
  };

  // Closed meshes wholly between the point and the light's plane, and the point outside
  // them: then every ray that meets one enters it through a face seen from the front, and
  // the faces seen from behind can be left out (they are the farther layer, where the
  // beam is wider: more faces). Only where subtraction may run (planar light).
  std::vector<ClosedWinding>& windings = ts.windings;
  windings.clear();
  DropRule rule;
  bool counted = false;  // the closed meshes were (traced: will be, when asked) counted: `rule` may leave out far layers
  LazyCount lazy;
  double window_dirs[12];  // the beam's 4 corner directions, for the count
  // Traced mode: the frustum of the scene BVH's queries, through the engine's window (the
  // light's hull: up to 1/8 fewer candidates than through its bounding box), or through
  // the bounding box where the tree finds the hull's corners too nearly collinear.
  double corners[3 * kMaxWindowHull];
  // Corner w of the window in world space at distance 1 along the axis (engine units x, y).
  auto window_corner = [&](double x, double y, double* out) {
    const double X = cx + x * hx, Y = cy + y * hy;
    for (int c = 0; c < 3; ++c) out[c] = p[c] + a[c] + X * u[c] + Y * v[c];
  };
  BeamBatch frustum;
  if (tracer.bvh) {
    for (int w = 0; w < k; ++w) window_corner(win[2 * w], win[2 * w + 1], corners + 3 * w);
    frustum.origins = p, frustum.axes = a, frustum.count = 1;
    frustum.horizons = normal;  // what lies wholly below it is left out anyway (below_horizon)
  }
  // One scene BVH query of the beam (far: its far distance, near: 0 for none).
  auto query = [&](double query_near, double query_far, const BehindCull* behind, std::vector<std::int64_t>& out,
                   const NodeFilter* filter) {
    frustum.near = &query_near;
    frustum.far = &query_far;
    frustum.windows = corners, frustum.k = k;
    const std::size_t start = out.size();
    if (tracer.bvh->query_one(frustum, behind, out, ts.bvh, filter).empty()) return true;
    out.resize(start);
    ts.taken.clear(), ts.taken_side.clear();
    met_hull = false;
    double box[12];
    const double bx[4] = {-1.0, 1.0, 1.0, -1.0}, by[4] = {-1.0, -1.0, 1.0, 1.0};
    for (int w = 0; w < 4; ++w) window_corner(bx[w], by[w], box + 3 * w);
    frustum.windows = box, frustum.k = 4;
    std::string error = tracer.bvh->query_one(frustum, behind, out, ts.bvh, filter);
    if (error.empty()) return true;
    if (res.error.empty()) res.error = std::move(error), res.error_beam = bi;
    return false;
  };
  if (in.closed && planes.planar[std::size_t(l)]) {
    const double h = dot3(&planes.plane[4 * l], p) - planes.plane[4 * l + 3];
    const int point_side = h > 0.0 ? 1 : (h < 0.0 ? -1 : 0);
    for (int k = 0; k < 4; ++k) {
      const double X = cx + ((k == 1 || k == 2) ? hx : -hx), Y = cy + (k >= 2 ? hy : -hy);
      for (int c = 0; c < 3; ++c) window_dirs[3 * k + c] = a[c] + X * u[c] + Y * v[c];
    }
    // The count sees only the candidates, which reach no farther than the beam's `far`:
    // the axis must meet the light's plane within that depth, or a crossing beyond it
    // would be missed. A beam's axis points into the light's hull, but a cube-face beam's
    // (split_beams) need not point at the light at all.
    const double t_light = -h / dot3(&planes.plane[4 * l], a);
    // A point on a closed mesh whose own face sees below the window keeps that mesh's far
    // layer (closed_windings); when no other mesh could lose one, there is nothing to count.
    const std::int64_t own_mesh = own >= 0 ? std::llabs(in.closed[own]) : 0;
    bool nothing_to_drop = tracer.bvh && own_mesh != 0 && planes.side_of(own_mesh, l) == point_side &&
                           planes.count_on(l, point_side) == 1 && below_own_face(in, own, window_dirs);
    if (tracer.bvh && !nothing_to_drop) {
      // Nor when the beam misses every mesh that could lose its far layer (a point on the
      // ground whose light passes beside the occluder): the query meets none of their faces.
      // The sides only (no near or far plane): a looser test, never a wrong one.
      BeamBatch sides = frustum;
      sides.windows = corners, sides.k = k, sides.near = sides.far = nullptr;
      nothing_to_drop = true;
      for (std::int64_t m = 1; m < planes.meshes() && nothing_to_drop; ++m)
        if (planes.side_of(m, l) == point_side)
          nothing_to_drop = !tracer.bvh->frustum_meets_box(sides, &planes.mesh_lo[3 * m], &planes.mesh_hi[3 * m]);
    }
    if (point_side != 0 && t_light > 0.0 && t_light <= beams.far[bi] && !nothing_to_drop) {
      counted = true;
      rule = DropRule{&planes, l, point_side, &windings, nullptr};
      if (tracer.bvh) {
        lazy.in = &in, lazy.planes = &planes, lazy.bvh = tracer.bvh, lazy.light = l, lazy.own = own;
        lazy.point_side = point_side, lazy.p = p, lazy.a = a, lazy.window_dirs = window_dirs;
        lazy.near = near, lazy.far = beams.far[bi], lazy.frustum = &frustum, lazy.ts = &ts, lazy.windings = &windings;
        rule.lazy = &lazy;
      } else {
        closed_windings(in, planes, l, point_side, p, a, near, window_dirs, hits, num_hits, hits, num_hits, own,
                        windings);
      }
    }
  }
  if (tracer.bvh) {
    // The beam's own near plane: the count runs its own queries (candidate lists have
    // none with closed meshes, for the count's sake).
    BehindCull behind;
    behind.mesh = tracer.cull_mesh, behind.drops = drops_mesh, behind.context = &rule;
    ts.hits.clear();
    SettleQuery settle_query;
    settle_query.nodes = tracer.settled, settle_query.view = &view;
    settle_query.rule = counted ? &rule : nullptr, settle_query.sides = &ts.taken_side;
    NodeFilter filter;
    filter.classify = settle_node, filter.context = &settle_query, filter.taken = &ts.taken;
    if (!query(near, beams.far[bi], counted ? &behind : nullptr, ts.hits, settling ? &filter : nullptr)) return true;
    hits = ts.hits.data();
    num_hits = std::int64_t(ts.hits.size());
  }
  if (ts.stats) ts.stats[kStatCandidates] = double(num_hits);
  // Candidates given by the caller still hold them; the tree's query left them out.
  auto cull = [&](std::int64_t f, int side) {
    if (!counted || tracer.bvh || in.closed[f] == 0 || in.emitter[f] >= 0) return false;
    return (in.closed[f] > 0 ? side < 0 : side > 0) && drops_mesh(&rule, std::llabs(in.closed[f]));
  };
  for (std::int64_t h = 0; h < num_hits; ++h) {
    const std::int64_t f = hits[h];
    if (f == own) continue;
    const double* vf = in.triangles + 9 * f;
    double d[3][3], z[3];
    int inside = 0;
    for (int j = 0; j < 3; ++j) {
      sub3(vf + 3 * j, p, d[j]);
      z[j] = dot3(a, d[j]);
      inside += z[j] >= near;
    }
    if (inside == 0) continue;  // wholly nearer than the near plane (cheapest test first)
    // Wholly below the point's horizon: it hides only light that the caller's horizon clip
    // drops anyway (every ray that meets it points below). Left out, it cuts nothing: the
    // point's own surface curving away under it made a third of the penumbra beams of the
    // 512^2 cow partly lit. It is not a regular occluder of the beam, so an outline edge
    // it shares is cut (occluder_outline.h); nor is it "missed".
    if (below_horizon(normal, d)) continue;
    const int side = face_side(vf, p);
    if (side == 0) continue;
    if (cull(f, side)) continue;  // the far layer of a closed mesh the point is outside of
    const std::int64_t label = (in.emitter[f] == l && side > 0) ? f + 1 : 0;
    auto crossing = [&](int i, int k, double* out) {  // edge i -> k meets z = near (z[i], z[k] on both sides)
      const double t = (near - z[i]) / (z[k] - z[i]);
      for (int c = 0; c < 3; ++c) out[c] = d[i][c] + t * (d[k][c] - d[i][c]);
    };
    if (inside == 3) {
      if (!add_piece(Piece{f, {0, 1, 2}, {0, 1, 2}}, d, label)) missed.push_back(f);
    } else if (inside == 1) {
      // Rotate so the inside vertex is A; (A, AB, AC) keeps the winding.
      const int A = z[0] >= near ? 0 : (z[1] >= near ? 1 : 2), B = (A + 1) % 3, C = (A + 2) % 3;
      double q[3][3];
      for (int c = 0; c < 3; ++c) q[0][c] = d[A][c];
      crossing(A, B, q[1]);
      crossing(A, C, q[2]);
      add_piece(Piece{f, {A, A, A}, {A, B, C}}, q, label);
    } else {
      // Outside vertex C last: quad A, B, BC, CA cut into (A, B, BC) and (A, BC, CA).
      const int C = z[0] < near ? 0 : (z[1] < near ? 1 : 2), A = (C + 1) % 3, B = (C + 2) % 3;
      double q[3][3], r[3][3];
      for (int c = 0; c < 3; ++c) q[0][c] = d[A][c], q[1][c] = d[B][c], r[0][c] = d[A][c];
      crossing(B, C, q[2]);
      crossing(C, A, r[2]);  // crossing on the edge C -> A (orientation does not matter for the point)
      for (int c = 0; c < 3; ++c) r[1][c] = q[2][c];
      add_piece(Piece{f, {A, B, B}, {A, B, C}}, q, label);
      add_piece(Piece{f, {A, B, C}, {A, C, A}}, r, label);
    }
  }
  std::int64_t n = std::int64_t(labels.size());
  if (n == 0) return true;
  std::vector<signed char>& role = ts.role;
  LightSide light_side;
  const bool subtracting = subtract && planar_light_roles(labels, rel, role, light_side);
  // Settled rings hold regular occluders only where they hide the light wholly.
  std::vector<SettledNode>& settled = ts.settled;
  if (!ts.taken.empty()) {
    if (!subtracting) return false;
    for (std::size_t t = 0; t < ts.taken.size(); ++t) {
      if (!tracer.settled->ring_beyond(ts.taken[t], p, light_side.normal, light_side.offset, light_side.sign,
                                       light_side.tol))
        return false;
      settled.push_back(tracer.settled->settled(ts.taken[t], ts.taken_side[t], view));
    }
    std::sort(settled.begin(), settled.end(),
              [](const SettledNode& x, const SettledNode& y) { return x.begin < y.begin; });
  }
#ifdef TORCHVEC_VERIFY_SETTLED
  // Development check (build with -DTORCHVEC_VERIFY_SETTLED): settled_nodes.h's bounds
  // against each settled face and its neighbours.
  for (const SettledNode& sn : settled) {
    for (std::int32_t slot = sn.begin; slot < sn.end; ++slot) {
      const std::int64_t f0 = tracer.bvh->order()[std::size_t(slot)];
      const std::int64_t ring[4] = {f0, in.neighbors[3 * f0], in.neighbors[3 * f0 + 1], in.neighbors[3 * f0 + 2]};
      for (const std::int64_t f : ring) {
        const double* vf = in.triangles + 9 * f;
        double d[3][3], xyz[3][3];
        for (int j = 0; j < 3; ++j) {
          sub3(vf + 3 * j, p, d[j]);
          if (!(dot3(a, d[j]) >= near)) throw std::logic_error("settled face nearer than the near plane");
          const double h = light_side.sign * (dot3(light_side.normal, d[j]) - light_side.offset);
          if (!(h > light_side.tol)) throw std::logic_error("settled face not in front of the light");
        }
        if (face_side(vf, p) != sn.side) throw std::logic_error("settled face seen from the other side");
        project_corners(view, d, xyz);
        Point c[3];
        if (fixed_winding(&xyz[0][0], c) != sn.side) throw std::logic_error("settled face winds otherwise");
        if (flat_projection(xyz)) throw std::logic_error("settled face degenerate");
        if (in.emitter[f] >= 0) throw std::logic_error("settled face emits");
      }
    }
  }
#endif
  const SettledLookup settled_lookup{tracer.settled, &settled};
  // With `neighbors`, the regular occluders are not cut out but cut along their cut edges
  // only, and what is left of the light is point-tested against them (occluder_outline.h).
  OccluderOutline& outline = ts.outline;
  std::vector<unsigned char>& cuts = ts.cuts;
  const bool outlined = subtracting && in.neighbors;
  cuts.clear();
  if (outlined) {
    std::vector<char>& whole_occluder = ts.whole_occluder;
    std::vector<std::int64_t>& face = ts.face;
    whole_occluder.resize(std::size_t(n));
    face.resize(std::size_t(n));
    for (std::int64_t i = 0; i < n; ++i) {
      whole_occluder[i] = role[i] == kRoleOccluder && pieces[i].whole();
      face[i] = pieces[i].face;
    }
    OutlineInput outline_input{in.num_faces, in.neighbors, face.data(), whole_occluder.data(), tri.data(),
                               std::size_t(n), &missed};
    if (!settled.empty()) outline_input.settled = settled_winding, outline_input.settled_context = &settled_lookup;
    occluder_outline(outline_input, outline);
    // Regular occluders with no cut edge lie inside the union: they stay out of the engine.
    cuts.resize(std::size_t(n));
    std::int64_t kept = 0;
    for (std::int64_t i = 0; i < n; ++i) {
      if (outline.regular[i] && outline.cut_edges[i] == 0) continue;
      if (kept != i) {
        std::copy(&tri[9 * i], &tri[9 * i] + 9, &tri[9 * kept]);
        labels[kept] = labels[i], pieces[kept] = pieces[i], role[kept] = role[i];
      }
      cuts[kept] = outline.cut_edges[i];
      ++kept;
    }
    n = kept;
    labels.resize(std::size_t(n)), pieces.resize(std::size_t(n));  // tri keeps its size (add_piece)
    cuts.resize(std::size_t(n));
  }
  if (!subtracting) {
    // Depths decide, so every occluder gets its own label: a shared one would let the
    // engine keep a farther occluder's depth where a nearer one covers it only in part
    // (same-label pieces are not split), and the light, between the two, would show
    // through there (vectorize's contract: share labels only among surfaces whose order
    // among themselves cannot matter, which occluders on both sides of the light break).
    for (std::int64_t i = 0; i < n; ++i)
      if (labels[i] == 0) labels[i] = in.num_faces + 1 + i;
  }
  if (ts.stats) ts.stats[kStatPieces] = double(n);
  VectorizeOptions opt;
  opt.split_penetrating = true;
  opt.split_uncovered = false;  // line_row has no record for a constant line of the beam
  engine.reset(&beams.hull[2 * kMaxWindowHull * bi], int(beams.hull_size[bi]), tri.data(), labels.data(), n, opt);
  // Nearest first: the result does not depend on the order (paper §4), but the Visibility
  // BVH's depth bounds then reject most of what lies behind (the light comes last), and
  // subtraction empties a wholly shadowed light sooner (10.2 s -> 7.6 s for the beams of
  // a 128^2 cow render without `neighbors`).
  auto nearest = [&](std::int64_t i) { return std::min({tri[9 * i + 2], tri[9 * i + 5], tri[9 * i + 8]}); };
  std::vector<std::pair<double, std::int64_t>>& keyed = ts.keyed;
  keyed.resize(std::size_t(n));
  for (std::int64_t i = 0; i < n; ++i) keyed[std::size_t(i)] = {nearest(i), i};
  std::sort(keyed.begin(), keyed.end());
  order.resize(std::size_t(n));
  for (std::int64_t i = 0; i < n; ++i) order[std::size_t(i)] = keyed[std::size_t(i)].second;
  if (subtracting) {
    // Every occluder lies wholly in front of the light's plane: the visible light is the
    // light minus the occluders' union, whatever their depths.
    std::vector<std::int64_t>& light = ts.light_pieces;
    light.clear();
    for (std::int64_t i = 0; i < n; ++i)
      if (role[i] == kRoleLight) light.push_back(i);
    // Disjoint faces (a quad light's two triangles) are hung as they are: inserting them
    // took 7% of a beam under the spot cow.
    if (!engine.place_disjoint(light.data(), light.size()))
      for (const std::int64_t i : light) engine.insert(i);
    engine.drop_uncovered();
    // Cut out the occluders that are not regular first: they may empty the light.
    for (const std::int64_t i : order) {
      if (engine.empty()) break;  // wholly occluded
      if (role[i] == kRoleOccluder && (!outlined || cuts[i] == 0)) engine.subtract(i);
    }
    if (outlined) {
      // A cut edge whose directions all pass an interior box lies inside the occluders'
      // union wherever the light is (HiddenLights::shades): a fold, not the outline. No
      // piece it would split is lit, and the point test tells inside from outside the
      // same without it. (Under the spot cow: 28% of a partly lit beam's cuts, 90% of a
      // wholly shadowed one's.)
      // The proof needs every such ray to have met an occluder of the beam before the
      // box: to have entered the box's surface through a face seen from the front. From a
      // point on a closed surface a ray may enter it at once, through the own face (no
      // occluder of the beam), and be blocked only by the far side, whose edges there are
      // the outline. Leaving the rays that cross the own face's plane out was not enough
      // (the cow's tilted-normal test still lit 2 of 400 points by 7e-7), so points on a
      // closed surface make no such proof: 21 of 300 beams from a ball were lit by up to
      // 3e-3 (form factor) too much before.
      ts.shade_boxes.clear();
      // Only where there is something to cut: most beams have none (a lit light).
      const bool any_cut = std::any_of(cuts.begin(), cuts.end(), [](unsigned char c) { return c != 0; });
      const bool on_closed_surface = own >= 0 && in.closed && in.closed[own] != 0;
      if (tracer.hidden && any_cut && !on_closed_surface) tracer.hidden->near_boxes(p, l, ts.shade_boxes);
      for (const std::int64_t i : order) {
        if (engine.empty()) break;
        const double* face = in.triangles + 9 * pieces[i].face;
        const bool may_shade = !ts.shade_boxes.empty() && pieces[i].whole();
        for (int e = 0; e < 3; ++e) {
          if (!(cuts[i] >> e & 1u)) continue;
          if (may_shade &&
              tracer.hidden->shades(p, ts.shade_boxes, face + 3 * pieces[i].a[e], face + 3 * pieces[i].a[(e + 1) % 3]))
            continue;
          if (ts.stats) ts.stats[kStatCuts] += 1.0;
          if (!engine.cut_along(i, e)) {  // not reached: a regular occluder lies within the guard box
            engine.subtract(i);
            break;
          }
        }
      }
    }
  } else {
    // Once everything visible is nearer than the next triangle's nearest point, the rest
    // are hidden: the engine would find no leaf for them (its query prunes subtrees whose
    // farthest visible depth is in front), so stopping changes nothing. The margin is ten
    // times the engine's depth tolerance (1e-9 of the beam's depth scale).
    double zscale = 0.0;
    for (std::size_t i = 2; i < std::size_t(9 * n); i += 3) zscale = std::max(zscale, std::fabs(tri[i]));
    const double margin = 1e-8 * zscale;
    const Vbvh& tree = engine.tree();
    for (const std::int64_t i : order) {
      if (tree.zmax() < nearest(i) - margin) break;
      engine.insert(i);
    }
  }

  out_id.assign(std::size_t(n), -1);
  auto piece_id = [&](std::int64_t i) -> std::int64_t {
    if (out_id[i] < 0) {
      out_id[i] = std::int32_t(res.pieces.size() / 7);
      const Piece& pc = pieces[i];
      const std::int64_t row[7] = {pc.face, pc.a[0], pc.b[0], pc.a[1], pc.b[1], pc.a[2], pc.b[2]};
      res.pieces.insert(res.pieces.end(), row, row + 7);
      res.piece_beam.push_back(bi);
    }
    return out_id[i];
  };
  auto line_row = [&](const LineRec& lr, std::int64_t* row) {
    row[0] = lr.type, row[1] = lr.a, row[2] = lr.b;
    if (lr.type == kTriangleEdge) row[1] = piece_id(lr.a);
    if (lr.type == kPenetration) row[1] = piece_id(lr.a), row[2] = piece_id(lr.b);
    if (lr.type == kWindowEdge) row[2] = -1;
  };
  CoverGrid& cover_grid = ts.cover_grid;
  const bool point_test = outlined && (!outline.cover.empty() || !settled.empty());
  // A few pieces of light left read the cover triangles' boxes in turn; more get a grid.
  constexpr std::int64_t kGridFromPieces = 6;
  bool grid = false;
  if (point_test) {
    std::int64_t left = 0;
    for (const VisiblePolygon& poly : engine.tree().polygons()) left += poly.node >= 0 && poly.owner >= 0;
    grid = left >= kGridFromPieces && !outline.cover.empty();
  }
  auto covered = [&](const Point& q) {
    if (grid) {
      if (cover_grid.covers(q)) return true;
    } else {
      for (const CoverTriangle& t : outline.cover)
        if (t.covers(q)) return true;
    }
    return !settled.empty() && tracer.settled->covers(settled, view, q, ts.settled_stack);
  };
  if (grid) {
    i64 x0 = std::numeric_limits<i64>::max(), y0 = x0, x1 = std::numeric_limits<i64>::min(), y1 = x1;
    for (int w = 0; w < k; ++w) {
      const i64 x = 3 * to_fixed(win[2 * w]), y = 3 * to_fixed(win[2 * w + 1]);
      x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
    }
    cover_grid.build(outline.cover, x0, y0, x1, y1);
  }
  for (const VisiblePolygon& poly : engine.tree().polygons()) {
    if (poly.node < 0 || poly.owner < 0 || labels[poly.owner] == 0 || labels[poly.owner] > in.num_faces) continue;
    if (point_test) {  // inside the occluders' union, or wholly outside it
      Point q;
      if (!interior_point3(poly.ring, q) || covered(q)) continue;
    }
    // Both tables grow once per polygon: a push_back per coordinate was a call each (this
    // function is too big for the compiler to inline them), 0.7% of a beam pass.
    const std::size_t d0 = res.directions.size(), p0 = res.prov.size();
    res.directions.resize(d0 + 3 * poly.ring.size());
    res.prov.resize(p0 + 7 * poly.ring.size());
    for (std::size_t j = 0; j < poly.ring.size(); ++j) {
      const Vertex& vx = poly.ring[j];
      const double X = cx + to_double(vx.p.x) * hx, Y = cy + to_double(vx.p.y) * hy;
      for (int c = 0; c < 3; ++c) res.directions[d0 + 3 * j + c] = a[c] + X * u[c] + Y * v[c];
      const ProvRec pr = engine.prov(vx.prov);
      std::int64_t row[7] = {pr.kind, -1, -1, -1, -1, -1, -1};
      if (pr.kind == kTriangleVertex) {
        row[1] = piece_id(pr.a), row[2] = pr.b;
      } else if (pr.kind == kWindowCorner) {
        row[1] = pr.a;
      } else {
        line_row(engine.line(pr.line_a), row + 1);
        line_row(engine.line(pr.line_b), row + 4);
      }
      std::copy(row, row + 7, res.prov.begin() + std::ptrdiff_t(p0 + 7 * j));
    }
    res.counts.push_back(std::int64_t(poly.ring.size()));
    res.face.push_back(pieces[poly.owner].face);
    res.poly_beam.push_back(bi);
    if (ts.stats) ts.stats[kStatPolygons] += 1.0;
  }
  return true;
}

void run_beam(const ShadowInputs& in, const ShadowBeams& beams, std::int64_t bi, const std::int64_t* hits,
              std::int64_t num_hits, bool subtract, const LightPlanes& planes, const Tracer& tracer, BeamScratch& ts,
              Vectorizer& engine, BeamResult& res) {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = ts.stats ? Clock::now() : Clock::time_point();
  // A retry (below) counts afresh: the row describes the run that made the polygons.
  auto clear_stats = [&] {
    if (ts.stats) std::fill(ts.stats, ts.stats + kBeamStatColumns, 0.0);
  };
  clear_stats();
  if (!run_beam_once(in, beams, bi, hits, num_hits, subtract, planes, tracer, true, ts, engine, res)) {
    clear_stats();
    run_beam_once(in, beams, bi, hits, num_hits, subtract, planes, tracer, false, ts, engine, res);
  }
  if (ts.stats)
    ts.stats[kStatSeconds] = std::chrono::duration<double>(Clock::now() - start).count();
}

}  // namespace

void setup_shadow_beams(const ShadowInputs& in, double max_half_angle, ShadowBeams& out) {
  if (!(max_half_angle > 0.0 && max_half_angle < 1.5707963267948966))
    throw std::invalid_argument("max_half_angle must be in (0, pi/2)");
  const auto by_light = faces_by_light(in);
  HiddenLights hidden;
  hidden.build(in, by_light, in.interior_boxes, in.num_interior_boxes);
  const double cos_max = std::cos(max_half_angle);
  // Blocks of points, each filling one table in point order: a table per point cost a
  // third of the setup in allocations and copies.
  constexpr std::int64_t kBlock = 64;
  const std::int64_t num_blocks = (in.num_points + kBlock - 1) / kBlock;
  std::vector<BeamBlock> per(static_cast<std::size_t>(num_blocks));
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(dynamic, 1) if (in.num_points >= kMinParallelPoints)
#endif
  for (std::int64_t k = 0; k < num_blocks; ++k) {
    const std::int64_t end = std::min(in.num_points, (k + 1) * kBlock);
    for (std::int64_t s = k * kBlock; s < end; ++s) setup_point(in, by_light, hidden, s, cos_max, per[k]);
  }
  out = ShadowBeams{};
  std::size_t total = 0;
  for (const BeamBlock& r : per) total += r.beams.point.size();
  out.point.reserve(total), out.light.reserve(total), out.frame.reserve(9 * total), out.window.reserve(4 * total);
  out.hull.reserve(2 * kMaxWindowHull * total), out.hull_size.reserve(total), out.near.reserve(total);
  out.far.reserve(total), out.corners.reserve(12 * total);
  for (const BeamBlock& r : per) {
    append(out.point, r.beams.point);
    append(out.light, r.beams.light);
    append(out.frame, r.beams.frame);
    append(out.window, r.beams.window);
    append(out.hull, r.beams.hull);
    append(out.hull_size, r.beams.hull_size);
    append(out.near, r.beams.near);
    append(out.far, r.beams.far);
    append(out.corners, r.beams.corners);
  }
}

namespace {

// Both entry points: the beams in parallel, then their results in beam order.
void run_beams(const ShadowInputs& in, const ShadowBeams& beams, const std::int64_t* hit_offsets,
               const std::int64_t* hit_indices, const Tracer& tracer, bool subtract, ShadowPolygons& out,
               std::vector<double>* stats) {
  const std::int64_t nb = beams.count();
  const auto by_light = faces_by_light(in);
  const LightPlanes planes = light_planes(in, by_light);
  HiddenLights hidden;
  hidden.build(in, by_light, in.interior_boxes, in.num_interior_boxes);
  Tracer traced = tracer;
  if (!hidden.empty()) traced.hidden = &hidden;
  constexpr std::int64_t kBlock = 8;  // beams per result table (and per work item)
  const std::int64_t num_blocks = (nb + kBlock - 1) / kBlock;
  std::vector<BeamResult> per(static_cast<std::size_t>(num_blocks));
  if (stats) stats->assign(std::size_t(nb * kBeamStatColumns), 0.0);
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel if (nb >= kMinParallelBeams)
#endif
  {
    Vectorizer engine;  // one engine (and its scratch) per thread
    BeamScratch ts;
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp for schedule(dynamic, 1)
#endif
    for (std::int64_t k = 0; k < num_blocks; ++k) {
      const std::int64_t end = std::min(nb, (k + 1) * kBlock);
      for (std::int64_t b = k * kBlock; b < end; ++b) {
        const std::int64_t* hits = hit_indices ? hit_indices + hit_offsets[b] : nullptr;
        const std::int64_t num_hits = hit_indices ? hit_offsets[b + 1] - hit_offsets[b] : 0;
        ts.stats = stats ? stats->data() + kBeamStatColumns * b : nullptr;
        run_beam(in, beams, b, hits, num_hits, subtract, planes, traced, ts, engine, per[std::size_t(k)]);
      }
    }
  }
  for (const BeamResult& r : per)
    if (!r.error.empty()) throw std::invalid_argument("beam " + std::to_string(r.error_beam) + ": " + r.error);
  out = ShadowPolygons{};
  // Sized exactly up front: the torch glue adopts these vectors as tensors, capacity and all.
  std::size_t dirs = 0, prov = 0, pieces = 0, polys = 0;
  for (const BeamResult& r : per)
    dirs += r.directions.size(), prov += r.prov.size(), pieces += r.pieces.size(), polys += r.counts.size();
  out.directions.reserve(dirs), out.prov.reserve(prov), out.pieces.reserve(pieces);
  out.piece_beam.reserve(pieces / 7), out.offsets.reserve(polys + 1), out.beam.reserve(polys), out.face.reserve(polys);
  out.offsets.assign(1, 0);
  for (BeamResult& r : per) {
    const std::int64_t base = std::int64_t(out.pieces.size() / 7);
    for (std::size_t k = 0; k < r.prov.size(); k += 7) {
      std::int64_t* row = &r.prov[k];
      if (row[0] == kTriangleVertex) row[1] += base;
      if (row[0] != kCrossing) continue;
      for (int side = 0; side < 2; ++side) {
        std::int64_t* line = row + 1 + 3 * side;
        if (line[0] == kTriangleEdge) line[1] += base;
        if (line[0] == kPenetration) line[1] += base, line[2] += base;
      }
    }
    append(out.directions, r.directions);
    append(out.prov, r.prov);
    append(out.pieces, r.pieces);
    append(out.piece_beam, r.piece_beam);
    append(out.beam, r.poly_beam);
    append(out.face, r.face);
    for (const std::int64_t c : r.counts) out.offsets.push_back(out.offsets.back() + c);
  }
}

}  // namespace

void shadow_beam_polygons(const ShadowInputs& in, const ShadowBeams& beams, const std::int64_t* hit_offsets,
                          const std::int64_t* hit_indices, bool subtract, ShadowPolygons& out) {
  run_beams(in, beams, hit_offsets, hit_indices, Tracer{}, subtract, out, nullptr);
}

void shadow_beam_polygons_traced(const ShadowInputs& in, const ShadowBeams& beams, const SceneBvh& bvh, bool subtract,
                                 ShadowPolygons& out, std::vector<double>* stats) {
  if (bvh.num_triangles() != in.num_faces)
    throw std::invalid_argument("the scene BVH holds " + std::to_string(bvh.num_triangles()) + " triangles, not " +
                                std::to_string(in.num_faces));
  if (beams.far.size() != beams.point.size()) throw std::invalid_argument("far is required (the depth of each query)");
  std::vector<std::int64_t> cull_mesh;
  if (in.closed) {
    cull_mesh.assign(in.closed, in.closed + in.num_faces);
    for (std::int64_t f = 0; f < in.num_faces; ++f)
      if (in.emitter[f] >= 0) cull_mesh[std::size_t(f)] = 0;
  }
  Tracer tracer;
  tracer.bvh = &bvh;
  tracer.cull_mesh = in.closed ? cull_mesh.data() : nullptr;
  SettledNodes settled;
  if (subtract && in.neighbors) {
    settled.build(bvh, in.triangles, in.neighbors, in.emitter, in.closed);
    tracer.settled = &settled;
  }
  run_beams(in, beams, nullptr, nullptr, tracer, subtract, out, stats);
}

}  // namespace tv
