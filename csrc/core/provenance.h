// Vertex provenance records. The encoding is defined in torchvec/provenance.py (the one
// place it is documented); the numbers here mirror it.
#pragma once

#include <cstdint>

namespace tv {

enum VertexKind : std::int32_t { kTriangleVertex = 0, kWindowCorner = 1, kCrossing = 2 };

enum LineType : std::int32_t {
  kTriangleEdge = 0,
  kWindowEdge = 1,
  kPenetration = 2,
  kGridX = 3,
  kGridY = 4,
  kCellX = 5,  // x = a / 2^30 (a fixed-point coordinate): where a big beam's uncovered window is split
  kCellY = 6,
  // Internal only: a side of the guard box. Guard lines lie outside the window, so no
  // vertex made from one survives window clipping and none is ever emitted.
  kGuardSide = 99,
};

struct LineRec {
  std::int32_t type;
  std::int64_t a, b;
};

// What made a vertex. For kCrossing, line_a and line_b index the engine's line table.
struct ProvRec {
  std::int32_t kind;
  std::int64_t a, b;             // triangle/vertex or corner, for the non-crossing kinds
  std::int32_t line_a, line_b;   // for kCrossing
};

}  // namespace tv
