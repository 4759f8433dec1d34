// Shoelace areas of ragged polygons and their gradient (paper Eq. 7), one OpenMP pass
// each. Each polygon (forward) and each vertex (backward) is written by one thread from
// its own inputs only, so results do not depend on the thread count.
#pragma once

#include <cstdint>

namespace tv {

// Index of the first offset that breaks 0 = offsets[0] <= offsets[1] <= ... <= offsets[P] = V,
// or -1 when the offsets are well formed.
std::int64_t check_polygon_offsets(const std::int64_t* offsets, std::int64_t num_polygons, std::int64_t num_vertices);

// areas [P]: signed (counter-clockwise positive) areas of polygon k = vertices[offsets[k]:offsets[k+1]] ([V, 2]).
void polygon_areas(const double* vertices, const std::int64_t* offsets, std::int64_t num_polygons, double* areas);

// grad_vertices [V, 2] = dA_k/dv_j * grad_areas[k]: 0.5 g (y_next - y_prev, x_prev - x_next).
void polygon_areas_backward(const double* vertices, const std::int64_t* offsets, std::int64_t num_polygons,
                            const double* grad_areas, double* grad_vertices);

}  // namespace tv
