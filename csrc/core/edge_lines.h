// Canonical line ids of the input triangles' edges: edges with the same two endpoints (a
// mesh edge seen from both of its faces) are one line, and an edge lying exactly on a
// window edge is that window edge's line. The engine uses them to recognise a cut along
// an edge a polygon already has, and faces that share an edge.
#pragma once

#include <cstdint>
#include <vector>

#include "fixed_point.h"

namespace tv {

// `tri` is [n][3][3] (x, y, depth); edge e of triangle t (from vertex e to vertex e+1) has
// line id 3t + e, window edge w (from corner w to corner w+1) has line id 3n + w.
// canon[3t + e] receives the smallest line id of its class.
void canonical_edge_lines(const double* tri, std::int64_t n, const std::vector<Point>& window,
                          std::vector<std::int32_t>& canon);

}  // namespace tv
