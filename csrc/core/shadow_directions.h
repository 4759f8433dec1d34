// Float64 directions of shadow-beam polygon vertices, rebuilt from their provenance: the
// forward values of torchvec/shadow_beams.py's _piece_directions, _window_directions and
// _rebuild in one pass, for renders without gradients (in torch those passes over millions
// of rows took 4.5 s of a 36 s 512^2 render). Gradients still take the torch path, which
// records the same arithmetic for autograd.
#pragma once

#include <cstdint>
#include <string>

namespace tv {

struct ShadowDirectionInputs {
  const double* triangles = nullptr;      // [F][3][3]
  std::int64_t num_faces = 0;
  const double* points = nullptr;         // [S][3]
  std::int64_t num_points = 0;
  // Beams (ShadowBeams's tables): point [B], frame [B][3][3] (rows u, v, a), window [B][4]
  // (cx, cy, hx, hy), hull [B][kMaxWindowHull][2], hull_size [B], near [B].
  const std::int64_t* beam_point = nullptr;
  const double* frame = nullptr;
  const double* window = nullptr;
  const double* hull = nullptr;
  const std::int64_t* hull_size = nullptr;
  const double* near = nullptr;
  std::int64_t num_beams = 0;
  const std::int64_t* pieces = nullptr;      // [Q][7] (face, a0, b0, a1, b1, a2, b2)
  const std::int64_t* piece_beam = nullptr;  // [Q]
  std::int64_t num_pieces = 0;
  const std::int64_t* prov = nullptr;         // [V][7] (torchvec/provenance.py)
  const std::int64_t* vertex_beam = nullptr;  // [V]
  std::int64_t num_vertices = 0;
};

// Fills piece_dirs [Q][3][3] (piece corners relative to their beam's point), window_dirs
// [B][kMaxWindowHull][3] (the hull's corner directions) and vertex_dirs [V][3] (not
// normalised; NaN where a crossing names a line of no known plane). Returns an empty
// string, or what is wrong with the first malformed row (an index out of range).
std::string shadow_directions(const ShadowDirectionInputs& in, double* piece_dirs, double* window_dirs,
                              double* vertex_dirs);

}  // namespace tv
