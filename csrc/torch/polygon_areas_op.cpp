// torch glue for shoelace areas: torchvec::polygon_areas and torchvec::polygon_areas_backward
// (the autograd wiring is in torchvec/integrals.py). Bad offsets become a ValueError.
#include <torch/library.h>
#include <torch/torch.h>

#include "core/polygon_areas.h"
#include "torch/tensor_utils.h"

namespace tvt {

at::Tensor polygon_areas(const at::Tensor& vertices, const at::Tensor& offsets) {
  check_ragged_polygons(vertices, offsets, 2);
  const std::int64_t p = offsets.size(0) - 1;
  at::Tensor areas = at::empty({p}, at::kDouble);
  tv::polygon_areas(vertices.data_ptr<double>(), offsets.data_ptr<std::int64_t>(), p, areas.data_ptr<double>());
  return areas;
}

at::Tensor polygon_areas_backward(const at::Tensor& vertices, const at::Tensor& offsets, const at::Tensor& grad_areas) {
  check_ragged_polygons(vertices, offsets, 2);
  const std::int64_t p = offsets.size(0) - 1;
  check_cpu_contiguous(grad_areas, at::kDouble, "grad_areas");
  TORCH_CHECK_VALUE(grad_areas.dim() == 1 && grad_areas.size(0) == p, "grad_areas must have shape [", p, "], got ",
                    grad_areas.sizes());
  at::Tensor grad = at::empty_like(vertices);
  tv::polygon_areas_backward(vertices.data_ptr<double>(), offsets.data_ptr<std::int64_t>(), p,
                             grad_areas.data_ptr<double>(), grad.data_ptr<double>());
  return grad;
}

}  // namespace tvt

TORCH_LIBRARY_FRAGMENT(torchvec, m) {
  m.def("polygon_areas(Tensor vertices, Tensor offsets) -> Tensor");
  m.def("polygon_areas_backward(Tensor vertices, Tensor offsets, Tensor grad_areas) -> Tensor");
}

TORCH_LIBRARY_IMPL(torchvec, CPU, m) {
  m.impl("polygon_areas", &tvt::polygon_areas);
  m.impl("polygon_areas_backward", &tvt::polygon_areas_backward);
}
