// torch glue for the vector form factor: torchvec::vector_irradiance and
// torchvec::vector_irradiance_backward (the autograd wiring is in
// torchvec/shading/polygon_irradiance.py). Bad offsets become a ValueError.
#include <torch/library.h>
#include <torch/torch.h>

#include "core/vector_irradiance.h"
#include "torch/tensor_utils.h"

namespace tvt {

at::Tensor vector_irradiance(const at::Tensor& vertices, const at::Tensor& offsets) {
  check_ragged_polygons(vertices, offsets, 3);
  const std::int64_t p = offsets.size(0) - 1;
  at::Tensor out = at::empty({p, 3}, at::kDouble);
  tv::vector_irradiance(vertices.data_ptr<double>(), offsets.data_ptr<std::int64_t>(), p, out.data_ptr<double>());
  return out;
}

at::Tensor vector_irradiance_backward(const at::Tensor& vertices, const at::Tensor& offsets,
                                      const at::Tensor& grad_out) {
  check_ragged_polygons(vertices, offsets, 3);
  const std::int64_t p = offsets.size(0) - 1;
  check_cpu_contiguous(grad_out, at::kDouble, "grad_out");
  TORCH_CHECK_VALUE(grad_out.dim() == 2 && grad_out.size(0) == p && grad_out.size(1) == 3,
                    "grad_out must have shape [", p, ", 3], got ", grad_out.sizes());
  // Vertices outside every polygon (none when the offsets end at V) keep a zero gradient.
  at::Tensor grad = at::zeros_like(vertices);
  tv::vector_irradiance_backward(vertices.data_ptr<double>(), offsets.data_ptr<std::int64_t>(), p,
                                 grad_out.data_ptr<double>(), grad.data_ptr<double>());
  return grad;
}

}  // namespace tvt

TORCH_LIBRARY_FRAGMENT(torchvec, m) {
  m.def("vector_irradiance(Tensor vertices, Tensor offsets) -> Tensor");
  m.def("vector_irradiance_backward(Tensor vertices, Tensor offsets, Tensor grad_out) -> Tensor");
}

TORCH_LIBRARY_IMPL(torchvec, CPU, m) {
  m.impl("vector_irradiance", &tvt::vector_irradiance);
  m.impl("vector_irradiance_backward", &tvt::vector_irradiance_backward);
}
