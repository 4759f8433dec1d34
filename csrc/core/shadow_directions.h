// Float64 directions of shadow-beam polygon vertices, rebuilt from their provenance: the
// forward values of torchvec/shadow_beams.py's _piece_directions, _window_directions and
// _rebuild in one pass, for renders without gradients (in torch those passes over millions
// of rows took 4.5 s of a 36 s 512^2 render), with its analytic backward.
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
// [B][kMaxWindowHull][3] (the hull's corner directions), vertex_dirs [V][3] (not
// normalised; NaN where a crossing names a line of no known plane) and sines [V] (of the
// angle between a crossing's two planes, 1 for other rows). Returns an empty
// string, or what is wrong with the first malformed row (an index out of range).
std::string shadow_directions(const ShadowDirectionInputs& in, double* piece_dirs, double* window_dirs,
                              double* vertex_dirs, double* sines);

// What is wrong with the first row of `in` holding an index out of range, or "".
std::string check_direction_rows(const ShadowDirectionInputs& in);

// Backward of the triangles' and points' part: given the gradients of piece_dirs (or
// nullptr) and vertex_dirs, adds the gradients of the triangles [F][3][3] and points
// [S][3] to grad_triangles and grad_points. Window directions are constants of the beam.
// `in` must have passed check_direction_rows; rows with a
// zero gradient are skipped, so a non-finite row the caller masked out stays out.
void shadow_directions_backward(const ShadowDirectionInputs& in, const double* piece_dirs, const double* window_dirs,
                                const double* grad_piece_dirs, const double* grad_vertex_dirs, double* grad_triangles,
                                double* grad_points);

// Per provenance row [V][7]: whether it is a crossing of two triangle edges (of pieces
// [Q][7] over triangles [F][3][3]) that share a corner, by equal coordinates (a corner of
// the face, not a near-plane crossing). Two such edges meet only at that corner, so a
// crossing elsewhere along them exists only because rounding made collinear edges cross
// (torchvec/shadow_beams.py: _grazing_crossings). Returns an empty string, or what is
// wrong with the first row naming a piece, an edge or a corner out of range.
std::string shared_corner_crossings(const double* triangles, std::int64_t num_faces, const std::int64_t* pieces,
                                    std::int64_t num_pieces, const std::int64_t* prov, std::int64_t num_vertices,
                                    bool* out);

}  // namespace tv
