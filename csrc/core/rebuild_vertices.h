// Polygon vertices rebuilt from provenance in float64, and the analytic backward of that
// rebuild (paper §5.5: the discrete engine fixes the topology, the geometry is a smooth
// function of the input given it). The provenance encoding is documented in
// torchvec/provenance.py; every formula here is the one written there with torch ops
// (torchvec.provenance.recompute_vertices, the oracle of the tests), evaluated per vertex
// without the [V, 3] intermediates that version materialises.
//
// Both passes are deterministic and independent of the thread count: the forward writes
// each vertex on its own, and the backward *gathers* into each triangle from the vertices
// that name it, in vertex order, instead of scattering into shared sums.
#pragma once

#include <cstdint>
#include <string>

namespace tv {

struct RebuildInputs {
  const std::int64_t* prov = nullptr;    // [V, 7] provenance rows
  std::int64_t num_vertices = 0;         // V
  const double* triangles = nullptr;     // [N, 3, 3] (x, y, depth) per triangle vertex
  std::int64_t num_triangles = 0;        // N
  const double* window = nullptr;        // [K, 2] beam window corners
  std::int64_t num_corners = 0;          // K
  const double* grid = nullptr;          // (x0, y0, dx, dy) of GRID_X / GRID_Y lines; null = none
};

// The first malformed provenance row (lowest index), or row == -1 when all are valid.
struct ProvenanceError {
  std::int64_t row = -1;
  std::string what;
};

// vertices: [V, 2] output. Crossings of parallel lines give inf/NaN, as in the torch version.
ProvenanceError rebuild_vertices(const RebuildInputs& in, double* vertices);

// Given dL/dvertices [V, 2], writes dL/dtriangles [N, 3, 3] and dL/dwindow [K, 2]
// (both overwritten). Grid lines are constants and receive nothing.
ProvenanceError rebuild_vertices_backward(const RebuildInputs& in, const double* grad_vertices,
                                          double* grad_triangles, double* grad_window);

}  // namespace tv
