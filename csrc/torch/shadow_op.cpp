// torch glue for shadow beams (paper §5.2): torchvec::shadow_beam_setup and
// torchvec::shadow_beam_polygons (csrc/core/shadow_beams.h). torchvec/shadow_beams.py
// validates values and runs the scene BVH's frustum query between the two; the checks
// here guard direct torch.ops calls. Core exceptions (std::invalid_argument) become ValueError.
#include <torch/library.h>
#include <torch/torch.h>

#include <stdexcept>
#include <vector>

#include "core/interior_boxes.h"
#include "core/scene_bvh.h"
#include "core/shadow_beams.h"
#include "core/shadow_directions.h"
#include "torch/shadow_op.h"
#include "torch/tensor_utils.h"

namespace tvt {

namespace {

// float64 [F, 3, 3] on the CPU, contiguous; returns F.
std::int64_t check_triangles(const at::Tensor& triangles) {
  check_cpu_contiguous(triangles, at::kDouble, "triangles");
  TORCH_CHECK_VALUE(triangles.dim() == 3 && triangles.size(1) == 3 && triangles.size(2) == 3,
                    "triangles must have shape [F, 3, 3], got ", triangles.sizes());
  return triangles.size(0);
}

tv::ShadowInputs shadow_inputs(const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points,
                               const at::Tensor& normals, const at::Tensor& own_face) {
  const std::int64_t f = check_triangles(triangles);
  check_cpu_contiguous(emitter, at::kLong, "emitter");
  check_cpu_contiguous(points, at::kDouble, "points");
  check_cpu_contiguous(normals, at::kDouble, "normals");
  check_cpu_contiguous(own_face, at::kLong, "own_face");
  TORCH_CHECK_VALUE(emitter.dim() == 1 && emitter.size(0) == f, "emitter must have shape [", f, "]");
  TORCH_CHECK_VALUE(points.dim() == 2 && points.size(1) == 3, "points must have shape [S, 3], got ", points.sizes());
  const std::int64_t s = points.size(0);
  TORCH_CHECK_VALUE(normals.sizes() == points.sizes(), "normals must have shape [", s, ", 3]");
  TORCH_CHECK_VALUE(own_face.dim() == 1 && own_face.size(0) == s, "own_face must have shape [", s, "]");
  tv::ShadowInputs in;
  in.triangles = triangles.data_ptr<double>();
  in.emitter = emitter.data_ptr<std::int64_t>();
  in.num_faces = f;
  in.points = points.data_ptr<double>();
  in.normals = normals.data_ptr<double>();
  in.own_face = own_face.data_ptr<std::int64_t>();
  in.num_points = s;
  for (std::int64_t k = 0; k < f; ++k) TORCH_CHECK_VALUE(in.emitter[k] >= -1, "emitter values must be >= -1");
  for (std::int64_t k = 0; k < s; ++k)
    TORCH_CHECK_VALUE(in.own_face[k] >= -1 && in.own_face[k] < f, "own_face values must be in [-1, ", f, ")");
  return in;
}

}  // namespace

namespace {

// The optional box table (interior_boxes.h), checked; `in` gains it.
void take_interior_boxes(tv::ShadowInputs& in, const c10::optional<at::Tensor>& interior_boxes) {
  if (!interior_boxes.has_value()) return;
  check_cpu_contiguous(*interior_boxes, at::kDouble, "interior_boxes");
  TORCH_CHECK_VALUE(interior_boxes->dim() == 2 && interior_boxes->size(1) == tv::kInteriorBoxWidth,
                    "interior_boxes must have shape [M, ", tv::kInteriorBoxWidth, "], got ", interior_boxes->sizes());
  in.interior_boxes = interior_boxes->data_ptr<double>();
  in.num_interior_boxes = interior_boxes->size(0);
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>
shadow_beam_setup(
    const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points, const at::Tensor& normals,
    const at::Tensor& own_face, double max_half_angle, const c10::optional<at::Tensor>& interior_boxes) {
  tv::ShadowInputs in = shadow_inputs(triangles, emitter, points, normals, own_face);
  take_interior_boxes(in, interior_boxes);
  tv::ShadowBeams b;
  try {
    tv::setup_shadow_beams(in, max_half_angle, b);
  } catch (const std::invalid_argument& e) {
    TORCH_CHECK_VALUE(false, e.what());
  }
  const std::int64_t n = b.count();
  return {vector_to_tensor(b.point, {n}, at::kLong),        vector_to_tensor(b.light, {n}, at::kLong),
          vector_to_tensor(b.frame, {n, 3, 3}, at::kDouble), vector_to_tensor(b.window, {n, 4}, at::kDouble),
          vector_to_tensor(b.hull, {n, tv::kMaxWindowHull, 2}, at::kDouble),
          vector_to_tensor(b.hull_size, {n}, at::kLong),
          vector_to_tensor(b.near, {n}, at::kDouble),        vector_to_tensor(b.far, {n}, at::kDouble),
          vector_to_tensor(b.corners, {n, 4, 3}, at::kDouble)};
}

at::Tensor interior_boxes(const at::Tensor& triangles, const at::Tensor& closed) {
  const std::int64_t f = check_triangles(triangles);
  check_cpu_contiguous(closed, at::kLong, "closed");
  TORCH_CHECK_VALUE(closed.dim() == 1 && closed.size(0) == f, "closed must have shape [", f, "]");
  std::vector<double> rows;
  tv::find_interior_boxes(triangles.data_ptr<double>(), closed.data_ptr<std::int64_t>(), f, rows);
  const std::int64_t m = std::int64_t(rows.size()) / tv::kInteriorBoxWidth;
  return vector_to_tensor(rows, {m, tv::kInteriorBoxWidth}, at::kDouble);
}

namespace {

// The beams of stage 1 and the optional tables, checked; `in` gains closed / neighbors.
tv::ShadowBeams polygon_inputs(tv::ShadowInputs& in, const at::Tensor& beam_point, const at::Tensor& beam_light,
                               const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull,
                               const at::Tensor& hull_size, const at::Tensor& near,
                               const c10::optional<at::Tensor>& closed, const c10::optional<at::Tensor>& neighbors,
                               const c10::optional<at::Tensor>& far) {
  if (closed.has_value()) {
    check_cpu_contiguous(*closed, at::kLong, "closed");
    TORCH_CHECK_VALUE(closed->dim() == 1 && closed->size(0) == in.num_faces, "closed must have shape [", in.num_faces,
                      "]");
    in.closed = closed->data_ptr<std::int64_t>();
  }
  if (neighbors.has_value()) {
    check_cpu_contiguous(*neighbors, at::kLong, "neighbors");
    TORCH_CHECK_VALUE(neighbors->dim() == 2 && neighbors->size(0) == in.num_faces && neighbors->size(1) == 3,
                      "neighbors must have shape [", in.num_faces, ", 3]");
    in.neighbors = neighbors->data_ptr<std::int64_t>();
    for (std::int64_t k = 0; k < 3 * in.num_faces; ++k)
      TORCH_CHECK_VALUE(in.neighbors[k] >= -1 && in.neighbors[k] < in.num_faces,
                        "neighbors values must be -1 or a face index in [0, ", in.num_faces, ")");
  }
  check_cpu_contiguous(beam_point, at::kLong, "beam_point");
  check_cpu_contiguous(beam_light, at::kLong, "beam_light");
  check_cpu_contiguous(frame, at::kDouble, "frame");
  check_cpu_contiguous(window, at::kDouble, "window");
  check_cpu_contiguous(hull, at::kDouble, "hull");
  check_cpu_contiguous(hull_size, at::kLong, "hull_size");
  check_cpu_contiguous(near, at::kDouble, "near");
  const std::int64_t n = beam_point.numel();
  TORCH_CHECK_VALUE(beam_point.dim() == 1 && beam_light.sizes() == beam_point.sizes(), "beam_light must have shape [",
                    n, "]");
  TORCH_CHECK_VALUE(frame.dim() == 3 && frame.size(0) == n && frame.size(1) == 3 && frame.size(2) == 3,
                    "frame must have shape [", n, ", 3, 3]");
  TORCH_CHECK_VALUE(window.dim() == 2 && window.size(0) == n && window.size(1) == 4, "window must have shape [", n,
                    ", 4]");
  TORCH_CHECK_VALUE(hull.dim() == 3 && hull.size(0) == n && hull.size(1) == tv::kMaxWindowHull && hull.size(2) == 2,
                    "hull must have shape [", n, ", ", tv::kMaxWindowHull, ", 2]");
  TORCH_CHECK_VALUE(hull_size.dim() == 1 && hull_size.size(0) == n, "hull_size must have shape [", n, "]");
  TORCH_CHECK_VALUE(near.dim() == 1 && near.size(0) == n, "near must have shape [", n, "]");
  // The closed-mesh count needs the depth the candidates reach (shadow_beams.h).
  TORCH_CHECK_VALUE(!closed.has_value() || far.has_value(), "far is required with closed");
  if (far.has_value()) {
    check_cpu_contiguous(*far, at::kDouble, "far");
    TORCH_CHECK_VALUE(far->dim() == 1 && far->size(0) == n, "far must have shape [", n, "]");
  }
  {
    const std::int64_t* hs = hull_size.data_ptr<std::int64_t>();
    for (std::int64_t b = 0; b < n; ++b)
      TORCH_CHECK_VALUE(hs[b] >= 3 && hs[b] <= tv::kMaxWindowHull, "hull_size must be in [3, ", tv::kMaxWindowHull, "]");
  }
  tv::ShadowBeams beams;
  const std::int64_t* bp = beam_point.data_ptr<std::int64_t>();
  const std::int64_t* bl = beam_light.data_ptr<std::int64_t>();
  for (std::int64_t b = 0; b < n; ++b)
    TORCH_CHECK_VALUE(bp[b] >= 0 && bp[b] < in.num_points, "beam_point must index points");
  beams.point.assign(bp, bp + n);
  beams.light.assign(bl, bl + n);
  beams.frame.assign(frame.data_ptr<double>(), frame.data_ptr<double>() + 9 * n);
  beams.window.assign(window.data_ptr<double>(), window.data_ptr<double>() + 4 * n);
  beams.hull.assign(hull.data_ptr<double>(), hull.data_ptr<double>() + 2 * tv::kMaxWindowHull * n);
  beams.hull_size.assign(hull_size.data_ptr<std::int64_t>(), hull_size.data_ptr<std::int64_t>() + n);
  beams.near.assign(near.data_ptr<double>(), near.data_ptr<double>() + n);
  if (far.has_value()) beams.far.assign(far->data_ptr<double>(), far->data_ptr<double>() + n);
  return beams;
}

ShadowPolygonTensors polygon_tensors(tv::ShadowPolygons& out) {
  const std::int64_t v = std::int64_t(out.directions.size() / 3), p = std::int64_t(out.beam.size());
  const std::int64_t q = std::int64_t(out.piece_beam.size());
  return {adopt_as_tensor(std::move(out.directions), {v, 3}, at::kDouble),
          adopt_as_tensor(std::move(out.offsets), {p + 1}, at::kLong),
          adopt_as_tensor(std::move(out.beam), {p}, at::kLong),
          adopt_as_tensor(std::move(out.face), {p}, at::kLong),
          adopt_as_tensor(std::move(out.prov), {v, 7}, at::kLong),
          adopt_as_tensor(std::move(out.pieces), {q, 7}, at::kLong),
          adopt_as_tensor(std::move(out.piece_beam), {q}, at::kLong)};
}

}  // namespace

ShadowPolygonTensors shadow_beam_polygons(
    const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points, const at::Tensor& normals,
    const at::Tensor& own_face, const at::Tensor& beam_point, const at::Tensor& beam_light, const at::Tensor& frame,
    const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size, const at::Tensor& near,
    const at::Tensor& hit_offsets, const at::Tensor& hit_indices, bool subtract, const c10::optional<at::Tensor>& closed,
    const c10::optional<at::Tensor>& neighbors, const c10::optional<at::Tensor>& far,
    const c10::optional<at::Tensor>& interior_boxes) {
  tv::ShadowInputs in = shadow_inputs(triangles, emitter, points, normals, own_face);
  take_interior_boxes(in, interior_boxes);
  const tv::ShadowBeams beams =
      polygon_inputs(in, beam_point, beam_light, frame, window, hull, hull_size, near, closed, neighbors, far);
  const std::int64_t n = beams.count();
  check_cpu_contiguous(hit_offsets, at::kLong, "hit_offsets");
  check_cpu_contiguous(hit_indices, at::kLong, "hit_indices");
  TORCH_CHECK_VALUE(hit_offsets.dim() == 1 && hit_offsets.size(0) == n + 1, "hit_offsets must have shape [", n + 1,
                    "]");
  const std::int64_t* ho = hit_offsets.data_ptr<std::int64_t>();
  const std::int64_t m = hit_indices.numel();
  TORCH_CHECK_VALUE(ho[0] == 0 && ho[n] == m, "hit_offsets must start at 0 and end at len(hit_indices)");
  for (std::int64_t b = 0; b < n; ++b) TORCH_CHECK_VALUE(ho[b] <= ho[b + 1], "hit_offsets must be non-decreasing");
  const std::int64_t* hi = hit_indices.data_ptr<std::int64_t>();
  for (std::int64_t k = 0; k < m; ++k)
    TORCH_CHECK_VALUE(hi[k] >= 0 && hi[k] < in.num_faces, "hit_indices must index triangles");
  tv::ShadowPolygons out;
  tv::shadow_beam_polygons(in, beams, ho, hi, subtract, out);
  return polygon_tensors(out);
}

namespace {

// Stage 2 with the tree; `stats` as in tv::shadow_beam_polygons_traced.
tv::ShadowPolygons run_traced(const tv::SceneBvh& bvh, const at::Tensor& triangles, const at::Tensor& emitter,
                              const at::Tensor& points, const at::Tensor& normals, const at::Tensor& own_face,
                              const at::Tensor& beam_point, const at::Tensor& beam_light, const at::Tensor& frame,
                              const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size,
                              const at::Tensor& near, const at::Tensor& far, bool subtract,
                              const c10::optional<at::Tensor>& closed, const c10::optional<at::Tensor>& neighbors,
                              const c10::optional<at::Tensor>& interior_boxes, std::vector<double>* stats) {
  tv::ShadowInputs in = shadow_inputs(triangles, emitter, points, normals, own_face);
  take_interior_boxes(in, interior_boxes);
  const tv::ShadowBeams beams =
      polygon_inputs(in, beam_point, beam_light, frame, window, hull, hull_size, near, closed, neighbors, far);
  tv::ShadowPolygons out;
  try {
    tv::shadow_beam_polygons_traced(in, beams, bvh, subtract, out, stats);
  } catch (const std::invalid_argument& e) {
    TORCH_CHECK_VALUE(false, e.what());
  }
  return out;
}

}  // namespace

ShadowPolygonTensors shadow_beam_polygons_traced(
    const tv::SceneBvh& bvh, const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points,
    const at::Tensor& normals, const at::Tensor& own_face, const at::Tensor& beam_point, const at::Tensor& beam_light,
    const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size,
    const at::Tensor& near, const at::Tensor& far, bool subtract, const c10::optional<at::Tensor>& closed,
    const c10::optional<at::Tensor>& neighbors, const c10::optional<at::Tensor>& interior_boxes) {
  tv::ShadowPolygons out = run_traced(bvh, triangles, emitter, points, normals, own_face, beam_point, beam_light, frame,
                                      window, hull, hull_size, near, far, subtract, closed, neighbors, interior_boxes,
                                      nullptr);
  return polygon_tensors(out);
}

at::Tensor shadow_beam_statistics_traced(
    const tv::SceneBvh& bvh, const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points,
    const at::Tensor& normals, const at::Tensor& own_face, const at::Tensor& beam_point, const at::Tensor& beam_light,
    const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size,
    const at::Tensor& near, const at::Tensor& far, bool subtract, const c10::optional<at::Tensor>& closed,
    const c10::optional<at::Tensor>& neighbors, const c10::optional<at::Tensor>& interior_boxes) {
  std::vector<double> stats;
  run_traced(bvh, triangles, emitter, points, normals, own_face, beam_point, beam_light, frame, window, hull, hull_size,
             near, far, subtract, closed, neighbors, interior_boxes, &stats);
  const std::int64_t rows = std::int64_t(stats.size() / tv::kBeamStatColumns);
  return adopt_as_tensor(std::move(stats), {rows, tv::kBeamStatColumns}, at::kDouble);
}

namespace {

// The direction rebuild's inputs, checked (shapes, dtypes; the core checks the indices).
tv::ShadowDirectionInputs direction_inputs(const at::Tensor& triangles, const at::Tensor& points,
                                           const at::Tensor& beam_point, const at::Tensor& frame,
                                           const at::Tensor& window, const at::Tensor& hull,
                                           const at::Tensor& hull_size, const at::Tensor& near,
                                           const at::Tensor& pieces, const at::Tensor& piece_beam,
                                           const at::Tensor& provenance, const at::Tensor& vertex_beam) {
  check_cpu_contiguous(triangles, at::kDouble, "triangles");
  check_cpu_contiguous(points, at::kDouble, "points");
  check_cpu_contiguous(beam_point, at::kLong, "beam_point");
  check_cpu_contiguous(frame, at::kDouble, "frame");
  check_cpu_contiguous(window, at::kDouble, "window");
  check_cpu_contiguous(hull, at::kDouble, "hull");
  check_cpu_contiguous(hull_size, at::kLong, "hull_size");
  check_cpu_contiguous(near, at::kDouble, "near");
  check_cpu_contiguous(pieces, at::kLong, "pieces");
  check_cpu_contiguous(piece_beam, at::kLong, "piece_beam");
  check_cpu_contiguous(provenance, at::kLong, "provenance");
  check_cpu_contiguous(vertex_beam, at::kLong, "vertex_beam");
  const std::int64_t b = beam_point.dim() == 1 ? beam_point.size(0) : -1;
  TORCH_CHECK_VALUE(b >= 0, "beam_point must have shape [B], got ", beam_point.sizes());
  TORCH_CHECK_VALUE(triangles.dim() == 3 && triangles.size(1) == 3 && triangles.size(2) == 3,
                    "triangles must have shape [F, 3, 3], got ", triangles.sizes());
  TORCH_CHECK_VALUE(points.dim() == 2 && points.size(1) == 3, "points must have shape [S, 3], got ", points.sizes());
  TORCH_CHECK_VALUE(frame.sizes() == at::IntArrayRef({b, 3, 3}), "frame must have shape [B, 3, 3], got ", frame.sizes());
  TORCH_CHECK_VALUE(window.sizes() == at::IntArrayRef({b, 4}), "window must have shape [B, 4], got ", window.sizes());
  TORCH_CHECK_VALUE(hull.sizes() == at::IntArrayRef({b, tv::kMaxWindowHull, 2}), "hull must have shape [B, ",
                    tv::kMaxWindowHull, ", 2], got ", hull.sizes());
  TORCH_CHECK_VALUE(hull_size.sizes() == at::IntArrayRef({b}), "hull_size must have shape [B], got ", hull_size.sizes());
  TORCH_CHECK_VALUE(near.sizes() == at::IntArrayRef({b}), "near must have shape [B], got ", near.sizes());
  TORCH_CHECK_VALUE(pieces.dim() == 2 && pieces.size(1) == 7, "pieces must have shape [Q, 7], got ", pieces.sizes());
  const std::int64_t q = pieces.size(0);
  TORCH_CHECK_VALUE(piece_beam.sizes() == at::IntArrayRef({q}), "piece_beam must have shape [Q], got ",
                    piece_beam.sizes());
  TORCH_CHECK_VALUE(provenance.dim() == 2 && provenance.size(1) == 7, "provenance must have shape [V, 7], got ",
                    provenance.sizes());
  const std::int64_t v = provenance.size(0);
  TORCH_CHECK_VALUE(vertex_beam.sizes() == at::IntArrayRef({v}), "vertex_beam must have shape [V], got ",
                    vertex_beam.sizes());
  tv::ShadowDirectionInputs in;
  in.triangles = triangles.data_ptr<double>(), in.num_faces = triangles.size(0);
  in.points = points.data_ptr<double>(), in.num_points = points.size(0);
  in.beam_point = beam_point.data_ptr<std::int64_t>(), in.frame = frame.data_ptr<double>();
  in.window = window.data_ptr<double>(), in.hull = hull.data_ptr<double>();
  in.hull_size = hull_size.data_ptr<std::int64_t>(), in.near = near.data_ptr<double>(), in.num_beams = b;
  in.pieces = pieces.data_ptr<std::int64_t>(), in.piece_beam = piece_beam.data_ptr<std::int64_t>(), in.num_pieces = q;
  in.prov = provenance.data_ptr<std::int64_t>(), in.vertex_beam = vertex_beam.data_ptr<std::int64_t>();
  in.num_vertices = v;
  return in;
}

}  // namespace

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> shadow_beam_directions(
    const at::Tensor& triangles, const at::Tensor& points, const at::Tensor& beam_point, const at::Tensor& frame,
    const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size, const at::Tensor& near,
    const at::Tensor& pieces, const at::Tensor& piece_beam, const at::Tensor& provenance,
    const at::Tensor& vertex_beam) {
  const tv::ShadowDirectionInputs in = direction_inputs(triangles, points, beam_point, frame, window, hull, hull_size,
                                                        near, pieces, piece_beam, provenance, vertex_beam);
  at::Tensor piece_dirs = at::empty({in.num_pieces, 3, 3}, at::kDouble);
  at::Tensor window_dirs = at::empty({in.num_beams, tv::kMaxWindowHull, 3}, at::kDouble);
  at::Tensor vertex_dirs = at::empty({in.num_vertices, 3}, at::kDouble);
  at::Tensor sines = at::empty({in.num_vertices}, at::kDouble);
  const std::string err = tv::shadow_directions(in, piece_dirs.data_ptr<double>(), window_dirs.data_ptr<double>(),
                                                vertex_dirs.data_ptr<double>(), sines.data_ptr<double>());
  TORCH_CHECK_VALUE(err.empty(), err);
  return {piece_dirs, window_dirs, vertex_dirs, sines};
}

at::Tensor shadow_shared_corner_crossings(const at::Tensor& triangles, const at::Tensor& pieces,
                                          const at::Tensor& provenance) {
  check_triangles(triangles);
  check_cpu_contiguous(pieces, at::kLong, "pieces");
  check_cpu_contiguous(provenance, at::kLong, "provenance");
  TORCH_CHECK_VALUE(pieces.dim() == 2 && pieces.size(1) == 7, "pieces must have shape [Q, 7]");
  TORCH_CHECK_VALUE(provenance.dim() == 2 && provenance.size(1) == 7, "provenance must have shape [V, 7]");
  at::Tensor out = at::empty({provenance.size(0)}, at::kBool);
  const std::string err = tv::shared_corner_crossings(triangles.data_ptr<double>(), triangles.size(0),
                                                      pieces.data_ptr<std::int64_t>(), pieces.size(0),
                                                      provenance.data_ptr<std::int64_t>(), provenance.size(0),
                                                      out.data_ptr<bool>());
  TORCH_CHECK_VALUE(err.empty(), err);
  return out;
}

std::tuple<at::Tensor, at::Tensor> shadow_beam_directions_backward(
    const at::Tensor& grad_piece_dirs, const at::Tensor& grad_vertex_dirs, const at::Tensor& piece_dirs,
    const at::Tensor& window_dirs, const at::Tensor& triangles, const at::Tensor& points, const at::Tensor& beam_point,
    const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull, const at::Tensor& hull_size,
    const at::Tensor& near, const at::Tensor& pieces, const at::Tensor& piece_beam, const at::Tensor& provenance,
    const at::Tensor& vertex_beam) {
  const tv::ShadowDirectionInputs in = direction_inputs(triangles, points, beam_point, frame, window, hull, hull_size,
                                                        near, pieces, piece_beam, provenance, vertex_beam);
  check_cpu_contiguous(grad_piece_dirs, at::kDouble, "grad_piece_dirs");
  check_cpu_contiguous(grad_vertex_dirs, at::kDouble, "grad_vertex_dirs");
  check_cpu_contiguous(piece_dirs, at::kDouble, "piece_dirs");
  check_cpu_contiguous(window_dirs, at::kDouble, "window_dirs");
  TORCH_CHECK_VALUE(grad_piece_dirs.sizes() == piece_dirs.sizes() &&
                        piece_dirs.sizes() == at::IntArrayRef({in.num_pieces, 3, 3}),
                    "grad_piece_dirs and piece_dirs must have shape [Q, 3, 3]");
  TORCH_CHECK_VALUE(grad_vertex_dirs.sizes() == at::IntArrayRef({in.num_vertices, 3}),
                    "grad_vertex_dirs must have shape [V, 3]");
  TORCH_CHECK_VALUE(window_dirs.sizes() == at::IntArrayRef({in.num_beams, tv::kMaxWindowHull, 3}),
                    "window_dirs must have shape [B, ", tv::kMaxWindowHull, ", 3]");
  const std::string err = tv::check_direction_rows(in);  // the backward reads what it guards
  TORCH_CHECK_VALUE(err.empty(), err);
  at::Tensor grad_triangles = at::zeros({in.num_faces, 3, 3}, at::kDouble);
  at::Tensor grad_points = at::zeros({in.num_points, 3}, at::kDouble);
  tv::shadow_directions_backward(in, piece_dirs.data_ptr<double>(), window_dirs.data_ptr<double>(),
                                 grad_piece_dirs.data_ptr<double>(), grad_vertex_dirs.data_ptr<double>(),
                                 grad_triangles.data_ptr<double>(), grad_points.data_ptr<double>());
  return {grad_triangles, grad_points};
}

}  // namespace tvt

TORCH_LIBRARY_FRAGMENT(torchvec, m) {
  m.def(
      "shadow_beam_setup(Tensor triangles, Tensor emitter, Tensor points, Tensor normals, Tensor own_face, "
      "float max_half_angle, Tensor? interior_boxes=None) -> (Tensor point, Tensor light, Tensor frame, Tensor window, Tensor hull, "
      "Tensor hull_size, Tensor near, Tensor far, Tensor corners)");
  m.def(
      "shadow_beam_polygons(Tensor triangles, Tensor emitter, Tensor points, Tensor normals, Tensor own_face, "
      "Tensor beam_point, Tensor beam_light, Tensor frame, Tensor window, Tensor hull, Tensor hull_size, Tensor near, "
      "Tensor hit_offsets, Tensor hit_indices, bool subtract=True, Tensor? closed=None, Tensor? neighbors=None, Tensor? far=None, Tensor? interior_boxes=None) -> (Tensor directions, Tensor offsets, Tensor beam, Tensor face, Tensor provenance, "
      "Tensor pieces, Tensor piece_beam)");
  m.def("interior_boxes(Tensor triangles, Tensor closed) -> Tensor");
  m.def(
      "shadow_beam_directions(Tensor triangles, Tensor points, Tensor beam_point, Tensor frame, Tensor window, "
      "Tensor hull, Tensor hull_size, Tensor near, Tensor pieces, Tensor piece_beam, Tensor provenance, "
      "Tensor vertex_beam) -> (Tensor piece_dirs, Tensor window_dirs, Tensor vertex_dirs, Tensor sines)");
  m.def(
      "shadow_beam_directions_backward(Tensor grad_piece_dirs, Tensor grad_vertex_dirs, Tensor piece_dirs, "
      "Tensor window_dirs, Tensor triangles, Tensor points, Tensor beam_point, Tensor frame, Tensor window, "
      "Tensor hull, Tensor hull_size, Tensor near, Tensor pieces, Tensor piece_beam, Tensor provenance, "
      "Tensor vertex_beam) -> (Tensor grad_triangles, Tensor grad_points)");
  m.def("shadow_shared_corner_crossings(Tensor triangles, Tensor pieces, Tensor provenance) -> Tensor");
}

TORCH_LIBRARY_IMPL(torchvec, CPU, m) {
  m.impl("shadow_beam_setup", &tvt::shadow_beam_setup);
  m.impl("interior_boxes", &tvt::interior_boxes);
  m.impl("shadow_beam_polygons", &tvt::shadow_beam_polygons);
  m.impl("shadow_beam_directions", &tvt::shadow_beam_directions);
  m.impl("shadow_beam_directions_backward", &tvt::shadow_beam_directions_backward);
  m.impl("shadow_shared_corner_crossings", &tvt::shadow_shared_corner_crossings);
}
