// torch glue for the scene BVH: the custom class torch.classes.torchvec.SceneBVH and the
// one-shot op torchvec::frustum_query.
//
// Why a custom class: a BVH is state that optimisation loops keep across iterations and
// refit when vertices move (issue 3, item 2), and beams of one render (pixels, tiles,
// shading points, paper §5.1/§5.2) query the same tree many times; rebuilding it on every
// call would throw that away. The functional op builds a tree per call for one-shot use and
// is an ordinary schema'd op (torch.library.opcheck, fake tensors). Both return flat
// (offsets, indices) tensors. Core exceptions (std::invalid_argument) become ValueError.
#include <torch/custom_class.h>
#include <torch/library.h>
#include <torch/torch.h>

#include <optional>
#include <stdexcept>

#include "core/scene_bvh.h"
#include "torch/shadow_op.h"
#include "torch/tensor_utils.h"

namespace tvt {

namespace {

void check_triangles(const at::Tensor& triangles) {
  check_cpu_contiguous(triangles, at::kDouble, "triangles");
  TORCH_CHECK_VALUE(triangles.dim() == 3 && triangles.size(1) == 3 && triangles.size(2) == 3,
                    "triangles must have shape [N, 3, 3], got ", triangles.sizes());
  TORCH_CHECK_VALUE(triangles.size(0) >= 1, "triangles must not be empty");
}

const double* optional_beam_array(const std::optional<at::Tensor>& t, std::int64_t b, std::int64_t width,
                                  const char* name) {
  if (!t.has_value()) return nullptr;
  check_cpu_contiguous(*t, at::kDouble, name);
  if (width == 0) {
    TORCH_CHECK_VALUE(t->dim() == 1 && t->size(0) == b, name, " must have shape [", b, "], got ", t->sizes());
  } else {
    TORCH_CHECK_VALUE(t->dim() == 2 && t->size(0) == b && t->size(1) == width, name, " must have shape [", b, ", ",
                      width, "], got ", t->sizes());
  }
  return t->data_ptr<double>();
}

std::tuple<at::Tensor, at::Tensor> run_query(const tv::SceneBvh& bvh, const at::Tensor& origins,
                                             const at::Tensor& windows, const std::optional<at::Tensor>& axes,
                                             const std::optional<at::Tensor>& near,
                                             const std::optional<at::Tensor>& far) {
  check_cpu_contiguous(origins, at::kDouble, "origins");
  check_cpu_contiguous(windows, at::kDouble, "windows");
  TORCH_CHECK_VALUE(origins.dim() == 2 && origins.size(1) == 3, "origins must have shape [B, 3], got ",
                    origins.sizes());
  const std::int64_t b = origins.size(0);
  TORCH_CHECK_VALUE(windows.dim() == 3 && windows.size(0) == b && windows.size(2) == 3, "windows must have shape [",
                    b, ", K, 3], got ", windows.sizes());
  TORCH_CHECK_VALUE(windows.size(1) >= 3 && windows.size(1) <= tv::kMaxWindowCorners, "windows must have 3 to ",
                    tv::kMaxWindowCorners, " corners, got ", windows.size(1));
  tv::BeamBatch batch;
  batch.origins = origins.data_ptr<double>();
  batch.windows = windows.data_ptr<double>();
  batch.axes = optional_beam_array(axes, b, 3, "axes");
  batch.near = optional_beam_array(near, b, 0, "near");
  batch.far = optional_beam_array(far, b, 0, "far");
  batch.count = b;
  batch.k = int(windows.size(1));
  tv::FrustumHits hits;
  try {
    bvh.query(batch, hits);
  } catch (const std::invalid_argument& e) {
    TORCH_CHECK_VALUE(false, e.what());
  }
  return {vector_to_tensor(hits.offsets, {b + 1}, at::kLong),
          vector_to_tensor(hits.indices, {std::int64_t(hits.indices.size())}, at::kLong)};
}

}  // namespace

// State of torch.classes.torchvec.SceneBVH. query() is const and may run from several
// Python threads at once; refit() must not overlap a query on the same object.
struct SceneBvhClass : torch::CustomClassHolder {
  tv::SceneBvh bvh;

  explicit SceneBvhClass(const at::Tensor& triangles) {
    check_triangles(triangles);
    try {
      bvh.build(triangles.data_ptr<double>(), triangles.size(0));
    } catch (const std::invalid_argument& e) {
      TORCH_CHECK_VALUE(false, e.what());
    }
  }

  // New triangles (any count): a full build that reuses this tree's memory.
  void rebuild(const at::Tensor& triangles) {
    check_triangles(triangles);
    try {
      bvh.build(triangles.data_ptr<double>(), triangles.size(0));
    } catch (const std::invalid_argument& e) {
      TORCH_CHECK_VALUE(false, e.what());
    }
  }

  void refit(const at::Tensor& triangles) {
    check_triangles(triangles);
    try {
      bvh.refit(triangles.data_ptr<double>(), triangles.size(0));
    } catch (const std::invalid_argument& e) {
      TORCH_CHECK_VALUE(false, e.what());
    }
  }

  std::tuple<at::Tensor, at::Tensor> query(const at::Tensor& origins, const at::Tensor& windows,
                                           const std::optional<at::Tensor>& axes, const std::optional<at::Tensor>& near,
                                           const std::optional<at::Tensor>& far) {
    return run_query(bvh, origins, windows, axes, near, far);
  }

  // Node boxes [M, 2, 3] (lo, hi) and links [M, 2]: (first, count) as in SceneBvhNode.
  std::tuple<at::Tensor, at::Tensor> nodes() {
    const auto& nodes = bvh.nodes();
    const std::int64_t m = std::int64_t(nodes.size());
    at::Tensor boxes = at::empty({m, 2, 3}, at::kDouble), links = at::empty({m, 2}, at::kLong);
    double* pb = boxes.data_ptr<double>();
    std::int64_t* pl = links.data_ptr<std::int64_t>();
    for (std::int64_t i = 0; i < m; ++i) {
      for (int k = 0; k < 3; ++k) pb[6 * i + k] = nodes[i].lo[k], pb[6 * i + 3 + k] = nodes[i].hi[k];
      pl[2 * i] = nodes[i].first, pl[2 * i + 1] = nodes[i].count;
    }
    return {boxes, links};
  }

  // Original triangle index of every leaf slot [N].
  at::Tensor order() {
    const auto& o = bvh.order();
    at::Tensor t = at::empty({std::int64_t(o.size())}, at::kLong);
    std::int64_t* p = t.data_ptr<std::int64_t>();
    for (std::size_t i = 0; i < o.size(); ++i) p[i] = o[i];
    return t;
  }

  // Stage 2 of the shadow beams with this tree (torch/shadow_op.h).
  ShadowPolygonTensors shadow_beam_polygons(const at::Tensor& triangles, const at::Tensor& emitter,
                                            const at::Tensor& points, const at::Tensor& normals,
                                            const at::Tensor& own_face, const at::Tensor& beam_point,
                                            const at::Tensor& beam_light, const at::Tensor& frame,
                                            const at::Tensor& window, const at::Tensor& hull,
                                            const at::Tensor& hull_size, const at::Tensor& near, const at::Tensor& far,
                                            bool subtract, const std::optional<at::Tensor>& closed,
                                            const std::optional<at::Tensor>& neighbors,
                                            const std::optional<at::Tensor>& interior_boxes) {
    return shadow_beam_polygons_traced(bvh, triangles, emitter, points, normals, own_face, beam_point, beam_light,
                                       frame, window, hull, hull_size, near, far, subtract, closed, neighbors,
                                       interior_boxes);
  }

  // Its per-beam statistics instead of its polygons (torch/shadow_op.h).
  at::Tensor shadow_beam_statistics(const at::Tensor& triangles, const at::Tensor& emitter, const at::Tensor& points,
                                    const at::Tensor& normals, const at::Tensor& own_face,
                                    const at::Tensor& beam_point, const at::Tensor& beam_light,
                                    const at::Tensor& frame, const at::Tensor& window, const at::Tensor& hull,
                                    const at::Tensor& hull_size, const at::Tensor& near, const at::Tensor& far,
                                    bool subtract, const std::optional<at::Tensor>& closed,
                                    const std::optional<at::Tensor>& neighbors,
                                    const std::optional<at::Tensor>& interior_boxes) {
    return shadow_beam_statistics_traced(bvh, triangles, emitter, points, normals, own_face, beam_point, beam_light,
                                         frame, window, hull, hull_size, near, far, subtract, closed, neighbors,
                                         interior_boxes);
  }

  std::int64_t num_triangles() { return bvh.num_triangles(); }
  std::int64_t num_nodes() { return std::int64_t(bvh.nodes().size()); }
  std::int64_t depth() { return bvh.depth(); }
};

std::tuple<at::Tensor, at::Tensor> frustum_query(const at::Tensor& triangles, const at::Tensor& origins,
                                                 const at::Tensor& windows, const std::optional<at::Tensor>& axes,
                                                 const std::optional<at::Tensor>& near,
                                                 const std::optional<at::Tensor>& far) {
  SceneBvhClass tree(triangles);
  return run_query(tree.bvh, origins, windows, axes, near, far);
}

}  // namespace tvt

TORCH_LIBRARY_FRAGMENT(torchvec, m) {
  m.class_<tvt::SceneBvhClass>("SceneBVH")
      .def(torch::init<const at::Tensor&>())
      .def("rebuild", &tvt::SceneBvhClass::rebuild)
      .def("refit", &tvt::SceneBvhClass::refit)
      .def("query", &tvt::SceneBvhClass::query)
      .def("nodes", &tvt::SceneBvhClass::nodes)
      .def("order", &tvt::SceneBvhClass::order)
      .def("shadow_beam_polygons", &tvt::SceneBvhClass::shadow_beam_polygons)
      .def("shadow_beam_statistics", &tvt::SceneBvhClass::shadow_beam_statistics)
      .def("num_triangles", &tvt::SceneBvhClass::num_triangles)
      .def("num_nodes", &tvt::SceneBvhClass::num_nodes)
      .def("depth", &tvt::SceneBvhClass::depth);
  m.def(
      "frustum_query(Tensor triangles, Tensor origins, Tensor windows, Tensor? axes, Tensor? near, Tensor? far) -> "
      "(Tensor offsets, Tensor indices)");
}

TORCH_LIBRARY_IMPL(torchvec, CPU, m) { m.impl("frustum_query", &tvt::frustum_query); }
