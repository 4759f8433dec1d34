// Small helpers shared by the torch glue files: argument checks and output conversion.
#pragma once

#include <torch/torch.h>

#include <cstring>
#include <tuple>
#include <vector>

#include "core/polygon_areas.h"
#include "core/vectorizer.h"

namespace tvt {

inline void check_cpu_contiguous(const at::Tensor& t, at::ScalarType dtype, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == dtype, name, " must have dtype ", c10::toString(dtype), ", got ",
              c10::toString(t.scalar_type()));
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

// Ragged polygons: vertices float64 [V, width], offsets int64 [P + 1] rising from 0 to V.
inline void check_ragged_polygons(const at::Tensor& vertices, const at::Tensor& offsets, std::int64_t width) {
  check_cpu_contiguous(vertices, at::kDouble, "vertices");
  check_cpu_contiguous(offsets, at::kLong, "offsets");
  TORCH_CHECK_VALUE(vertices.dim() == 2 && vertices.size(1) == width, "vertices must have shape [V, ", width,
                    "], got ", vertices.sizes());
  TORCH_CHECK_VALUE(offsets.dim() == 1 && offsets.size(0) >= 1, "offsets must have shape [P + 1], got ",
                    offsets.sizes());
  const std::int64_t bad = tv::check_polygon_offsets(offsets.data_ptr<std::int64_t>(), offsets.size(0) - 1,
                                                     vertices.size(0));
  TORCH_CHECK_VALUE(bad < 0, "offsets must rise from 0 to the vertex count ", vertices.size(0),
                    " without decreasing; entry ", bad, " breaks that");
}

template <class T, class Alloc>
at::Tensor vector_to_tensor(const std::vector<T, Alloc>& v, std::vector<std::int64_t> shape, at::ScalarType dtype) {
  at::Tensor t = at::empty(shape, at::TensorOptions().dtype(dtype));
  if (!v.empty()) std::memcpy(t.data_ptr(), v.data(), v.size() * sizeof(T));
  return t;
}

// A tensor that owns the vector's storage instead of a copy of it: for outputs sized
// exactly (reserved up front), where a copy of a whole beam's output is pure cost.
template <class T, class Alloc>
at::Tensor adopt_as_tensor(std::vector<T, Alloc>&& v, std::vector<std::int64_t> shape, at::ScalarType dtype) {
  TORCH_CHECK(sizeof(T) == c10::elementSize(dtype), "adopt_as_tensor: element size mismatch");
  if (v.empty()) return at::empty(shape, at::TensorOptions().dtype(dtype));
  auto* owner = new std::vector<T, Alloc>(std::move(v));
  return at::from_blob(
      owner->data(), shape, [owner](void*) { delete owner; }, at::TensorOptions().dtype(dtype));
}

inline std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> to_tensors(tv::VectorizeOutput&& o) {
  const std::int64_t v = std::int64_t(o.xy.size() / 2);
  const std::int64_t p = std::int64_t(o.labels.size());
  return {adopt_as_tensor(std::move(o.xy), {v, 2}, at::kDouble), adopt_as_tensor(std::move(o.offsets), {p + 1}, at::kLong),
          adopt_as_tensor(std::move(o.labels), {p}, at::kLong), adopt_as_tensor(std::move(o.triangle), {p}, at::kLong),
          adopt_as_tensor(std::move(o.prov), {v, 7}, at::kLong)};
}

}  // namespace tvt
