// Shoelace areas and their gradient; see polygon_areas.h.
#include "polygon_areas.h"

#ifdef TORCHVEC_WITH_OPENMP
#include <omp.h>
#endif

namespace tv {

std::int64_t check_polygon_offsets(const std::int64_t* offsets, std::int64_t num_polygons, std::int64_t num_vertices) {
  if (offsets[0] != 0) return 0;
  for (std::int64_t k = 0; k < num_polygons; ++k)
    if (offsets[k + 1] < offsets[k] || offsets[k + 1] > num_vertices) return k + 1;
  return offsets[num_polygons] == num_vertices ? -1 : num_polygons;
}

void polygon_areas(const double* vertices, const std::int64_t* offsets, std::int64_t num_polygons, double* areas) {
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static, 1024)
#endif
  for (std::int64_t k = 0; k < num_polygons; ++k) {
    const std::int64_t s = offsets[k], e = offsets[k + 1];
    double sum = 0.0;
    for (std::int64_t j = s; j < e; ++j) {
      const double* p = vertices + 2 * j;
      const double* q = vertices + 2 * (j + 1 < e ? j + 1 : s);
      sum += p[0] * q[1] - q[0] * p[1];
    }
    areas[k] = 0.5 * sum;
  }
}

void polygon_areas_backward(const double* vertices, const std::int64_t* offsets, std::int64_t num_polygons,
                            const double* grad_areas, double* grad_vertices) {
#ifdef TORCHVEC_WITH_OPENMP
#pragma omp parallel for schedule(static, 1024)
#endif
  for (std::int64_t k = 0; k < num_polygons; ++k) {
    const std::int64_t s = offsets[k], e = offsets[k + 1];
    const double g = grad_areas[k];
    for (std::int64_t j = s; j < e; ++j) {
      const double* nxt = vertices + 2 * (j + 1 < e ? j + 1 : s);
      const double* prv = vertices + 2 * (j > s ? j - 1 : e - 1);
      grad_vertices[2 * j] = g * (0.5 * (nxt[1] - prv[1]));
      grad_vertices[2 * j + 1] = g * (0.5 * (prv[0] - nxt[0]));
    }
  }
}

}  // namespace tv
