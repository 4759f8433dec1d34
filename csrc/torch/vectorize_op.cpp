// torch glue for the single-beam engine: tensor checks, tensors <-> plain arrays, and
// registration of torchvec::vectorize. The Python wrapper (torchvec/vectorize.py) has
// already validated values; these checks guard direct torch.ops calls.
#include <torch/library.h>
#include <torch/torch.h>

#include "core/vectorizer.h"
#include "torch/tensor_utils.h"

namespace tvt {

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> vectorize(const at::Tensor& triangles,
                                                                                 const at::Tensor& labels,
                                                                                 const at::Tensor& window,
                                                                                 bool split_penetrating,
                                                                                 bool merge_convex,
                                                                                 bool depth_order) {
  check_cpu_contiguous(triangles, at::kDouble, "triangles");
  check_cpu_contiguous(labels, at::kLong, "labels");
  check_cpu_contiguous(window, at::kDouble, "window");
  TORCH_CHECK(triangles.dim() == 3 && triangles.size(1) == 3 && triangles.size(2) == 3,
              "triangles must have shape [N, 3, 3]");
  TORCH_CHECK(labels.dim() == 1 && labels.size(0) == triangles.size(0), "labels must have shape [N]");
  TORCH_CHECK(window.dim() == 2 && window.size(1) == 2 && window.size(0) >= 3, "window must have shape [K, 2], K >= 3");
  TORCH_CHECK(triangles.size(0) < (std::int64_t(1) << 28), "too many triangles for one beam");
  // The VBVH stores boxes in 32 bits, which holds for anything inside [-1, 1]^2.
  TORCH_CHECK(window.abs().max().item<double>() <= 1.0 + 1e-12, "window must lie inside [-1, 1]^2");

  tv::Vectorizer engine;
  tv::VectorizeOptions options;
  options.split_penetrating = split_penetrating;
  options.merge_convex = merge_convex;
  options.depth_order = depth_order;
  engine.reset(window.data_ptr<double>(), int(window.size(0)), triangles.data_ptr<double>(),
               labels.data_ptr<std::int64_t>(), triangles.size(0), options);
  engine.insert_all();
  tv::VectorizeOutput out;
  engine.emit(out);
  return to_tensors(std::move(out));
}

}  // namespace tvt

TORCH_LIBRARY_FRAGMENT(torchvec, m) {
  m.def(
      "vectorize(Tensor triangles, Tensor labels, Tensor window, bool split_penetrating, bool merge_convex, "
      "bool depth_order) -> "
      "(Tensor vertices, Tensor offsets, Tensor labels, Tensor triangle, Tensor provenance)");
}

TORCH_LIBRARY_IMPL(torchvec, CPU, m) { m.impl("vectorize", &tvt::vectorize); }
