// The vector form factor of ragged spherical polygons and its vertex gradient, one OpenMP
// pass each (the autograd wiring and the formulas' derivation are in
// torchvec/shading/polygon_irradiance.py, whose torch version stays for other dtypes and
// second derivatives): F_k = (1/2 pi) sum_j theta_j normalize(q_j x q_{j+1}).
//
// Why in C++: the torch version made ~40 passes over [E, 3] tensors per direction, and at
// 256^2 the renderer's 2.1M light vertices spent about 1 s there with gradients. Each
// polygon (forward) and each polygon's vertices (backward) are written by one thread from
// that polygon's inputs only, so results do not depend on the thread count.
#pragma once

#include <cstdint>

namespace tv {

// out [P][3]; vertices [V][3] (any non-zero length), polygon k = rows offsets[k]..offsets[k+1].
void vector_irradiance(const double* vertices, const std::int64_t* offsets, std::int64_t num_polygons, double* out);

// grad_vertices [V][3] = sum_k grad_out[k] . dF_k/dv_j.
void vector_irradiance_backward(const double* vertices, const std::int64_t* offsets, std::int64_t num_polygons,
                                const double* grad_out, double* grad_vertices);

}  // namespace tv
