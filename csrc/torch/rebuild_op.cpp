// torch glue for the provenance rebuild: torchvec::rebuild_vertices and its backward
// torchvec::rebuild_vertices_backward (the autograd wiring is in torchvec/rebuild.py).
// Malformed provenance becomes a ValueError naming the row, never an out-of-bounds read.
#include <torch/library.h>
#include <torch/torch.h>

#include <optional>
#include <vector>

#include "core/rebuild_vertices.h"
#include "torch/tensor_utils.h"

namespace tvt {

namespace {

tv::RebuildInputs rebuild_inputs(const at::Tensor& provenance, const at::Tensor& triangles, const at::Tensor& window,
                                 const std::optional<std::vector<double>>& grid) {
  check_cpu_contiguous(provenance, at::kLong, "provenance");
  check_cpu_contiguous(triangles, at::kDouble, "triangles");
  check_cpu_contiguous(window, at::kDouble, "window");
  TORCH_CHECK_VALUE(provenance.dim() == 2 && provenance.size(1) == 7, "provenance must have shape [V, 7], got ",
                    provenance.sizes());
  TORCH_CHECK_VALUE(triangles.dim() == 3 && triangles.size(1) == 3 && triangles.size(2) == 3,
                    "triangles must have shape [N, 3, 3], got ", triangles.sizes());
  TORCH_CHECK_VALUE(window.dim() == 2 && window.size(1) == 2 && window.size(0) >= 1,
                    "window must have shape [K, 2] with K >= 1, got ", window.sizes());
  TORCH_CHECK_VALUE(!grid.has_value() || grid->size() == 4, "grid must be (x0, y0, dx, dy), got ",
                    grid.has_value() ? grid->size() : 0, " numbers");
  tv::RebuildInputs in;
  in.prov = provenance.data_ptr<std::int64_t>();
  in.num_vertices = provenance.size(0);
  in.triangles = triangles.data_ptr<double>();
  in.num_triangles = triangles.size(0);
  in.window = window.data_ptr<double>();
  in.num_corners = window.size(0);
  in.grid = grid.has_value() ? grid->data() : nullptr;
  return in;
}

void raise_if(const tv::ProvenanceError& err) {
  TORCH_CHECK_VALUE(err.row < 0, "provenance row ", err.row, ": ", err.what);
}

}  // namespace

at::Tensor rebuild_vertices(const at::Tensor& provenance, const at::Tensor& triangles, const at::Tensor& window,
                            std::optional<std::vector<double>> grid) {
  const tv::RebuildInputs in = rebuild_inputs(provenance, triangles, window, grid);
  at::Tensor out = at::empty({in.num_vertices, 2}, at::kDouble);
  raise_if(tv::rebuild_vertices(in, out.data_ptr<double>()));
  return out;
}

std::tuple<at::Tensor, at::Tensor> rebuild_vertices_backward(const at::Tensor& grad_vertices,
                                                             const at::Tensor& provenance,
                                                             const at::Tensor& triangles, const at::Tensor& window,
                                                             std::optional<std::vector<double>> grid) {
  const tv::RebuildInputs in = rebuild_inputs(provenance, triangles, window, grid);
  check_cpu_contiguous(grad_vertices, at::kDouble, "grad_vertices");
  TORCH_CHECK_VALUE(grad_vertices.dim() == 2 && grad_vertices.size(0) == in.num_vertices && grad_vertices.size(1) == 2,
                    "grad_vertices must have shape [", in.num_vertices, ", 2], got ", grad_vertices.sizes());
  at::Tensor grad_triangles = at::empty_like(triangles), grad_window = at::empty_like(window);
  raise_if(tv::rebuild_vertices_backward(in, grad_vertices.data_ptr<double>(), grad_triangles.data_ptr<double>(),
                                         grad_window.data_ptr<double>()));
  return {grad_triangles, grad_window};
}

}  // namespace tvt

TORCH_LIBRARY_FRAGMENT(torchvec, m) {
  m.def("rebuild_vertices(Tensor provenance, Tensor triangles, Tensor window, float[]? grid) -> Tensor");
  m.def(
      "rebuild_vertices_backward(Tensor grad_vertices, Tensor provenance, Tensor triangles, Tensor window, "
      "float[]? grid) -> (Tensor grad_triangles, Tensor grad_window)");
}

TORCH_LIBRARY_IMPL(torchvec, CPU, m) {
  m.impl("rebuild_vertices", &tvt::rebuild_vertices);
  m.impl("rebuild_vertices_backward", &tvt::rebuild_vertices_backward);
}
