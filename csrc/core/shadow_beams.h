// Shadow beams (paper §5.2): from a shading point towards one area light, the discrete
// part of "which parts of the light does the point see?". Two stages, batched over
// (shading point, light) pairs, so that the caller can run the scene BVH's frustum query
// in between with its own tree, or hand stage 2 the tree itself (torchvec/shadow_beams.py
// drives them, the second way by default: shadow_beam_polygons_traced below):
//
//   1. setup_shadow_beams: one beam per pair that can receive light (the point is in front
//      of at least one face of the light and the light reaches above the point's horizon).
//      Beam frame: axis a = normalised mean of the unit directions to the vertices of the
//      light's front faces; u, v orthonormal with u x v = -a, so that counter-clockwise in
//      the image plane (x right, y up, looking along a) is counter-clockwise as seen from
//      the point. Image plane at distance 1: a direction d maps to (u.d, v.d) / (a.d).
//      Window: the convex hull of the projected front-face vertices (at most
//      kMaxWindowHull corners, else its bounding box), enlarged by a relative 1e-6 about
//      its centroid so that the light's own edges lie strictly inside, and mapped to the
//      engine's [-1, 1]^2 by X = cx + x hx, Y = cy + y hy (its bounding box becomes
//      [-1, 1]^2). Occluders outside the light's outline are clipped away at once.
//      The frustum query uses the bounding box (4 corners for every beam of a batch).
//      near = kNearFraction * (nearest front-face vertex along a), far = farthest one
//      (times 1 + 1e-6): the frustum for the scene BVH. A light reaching further than
//      max_half_angle from the axis is split into cube-face beams (setup_shadow_beams).
//   2. shadow_beam_polygons: per beam, the candidate faces (BVH hits) minus the point's
//      own face and minus faces whose plane passes through the point (seen edge-on: they
//      cover no solid angle; this is what keeps coplanar neighbours of the own face from
//      leaking or blocking) and minus faces wholly below the point's horizon (every
//      corner below it by more than kBelowHorizon: they hide only light that the caller's
//      horizon clip drops), clipped in 3D to the near plane (a crossing face becomes 1 or
//      2 "pieces"), projected with depth -1/z (affine in the image, smaller = nearer),
//      dropped when they miss the window (separating axes). Each front face of the beam's
//      light is a light piece; every other face occludes (back faces of the light and
//      other lights' faces too). Then one of two paths:
//      - subtraction (the usual case): the light is planar and every occluder lies wholly
//        on the point's side of its plane (or wholly behind it: dropped). The light's
//        faces go into the engine, the uncovered window is dropped, and each occluder's
//        outline is cut out (Vectorizer::subtract), with no depth tests, until nothing is
//        left. Any order gives the same result.
//        With `neighbors` (occluder_outline.h), the light is only cut along the edges
//        that can bound the occluders' union (an edge whose two faces are occluders
//        projected with the same winding lies inside it), and each piece of light left
//        is dropped when an occluder covers a point inside it: its interior meets no
//        outline, so it lies wholly inside the union or wholly outside. Occluders that
//        are not whole faces (clipped by the near plane) or not wound after rounding
//        are cut out as above.
//      - depths (otherwise): every piece is vectorized, nearest first (the result does not
//        depend on the order; the speed does: 3.7x under the spot cow), each occluder
//        with a label of its own, stopped once all that is visible is nearer than the rest.
//      The visible polygons owned by the light's front faces are kept with their
//      provenance expressed in pieces (encoding: torchvec/shadow_beams.py, the one place
//      it is documented; the numbers below mirror it).
//
// Plain arrays and std containers only (no torch). Beams run in parallel (OpenMP, from 16
// beams / 256 points on), one engine per thread; outputs are concatenated in beam order,
// so they do not depend on the thread count.
#pragma once

#include <cstdint>
#include <vector>

namespace tv {

class SceneBvh;

// Fraction of the distance to the light's nearest vertex at which the near plane sits.
// Smaller leaks less light at contacts with thin occluders, but widens the depth range
// of the beam, and the engine's depth tolerance is relative to that range (1e-9 of it):
// 1e-4 keeps depth ties resolved to ~1e-5 of the light's distance.
constexpr double kNearFraction = 1e-4;

// Most corners of a beam's window (the hull of the light's projection).
constexpr int kMaxWindowHull = 16;

// Scene and shading points, row-major float64 / int64.
struct ShadowInputs {
  const double* triangles = nullptr;     // [F][3][3] world space
  const std::int64_t* emitter = nullptr; // [F] light index, -1 for non-emitting faces
  std::int64_t num_faces = 0;            // F
  const double* points = nullptr;        // [S][3]
  const double* normals = nullptr;       // [S][3] unit, the side being shaded
  const std::int64_t* own_face = nullptr;// [S] face each point lies on, -1 = none
  std::int64_t num_points = 0;           // S
  // Optional [F]: +m for the faces of closed surface m (m >= 1: a mesh whose every edge
  // joins exactly two faces of opposite winding) with outward normals, -m for one with
  // inward normals, 0 for other faces. A ray from any point that meets a closed surface
  // leaves it through a face seen from behind (outward normals), so where a closed mesh
  // lies wholly between the point and a planar light's plane, its faces seen from the
  // front are left out of the beam: half the occluders, the same shadow.
  const std::int64_t* closed = nullptr;
  // Optional [F][3]: the face across edge j (corner j -> j + 1) of each face, wound the
  // other way along it (torchvec/mesh_adjacency.py), or -1 (a boundary, non-manifold or
  // inconsistently wound edge). With it the subtraction path cuts out only the occluders
  // along the outline of their union (see occluder_outline below) and tests what is left
  // of the light against the rest: the same polygons from far fewer cuts.
  const std::int64_t* neighbors = nullptr;
  // Optional [M][kInteriorBoxWidth]: boxes inside closed surfaces (interior_boxes.h).
  // setup_shadow_beams makes no beam towards a light that one of them proves hidden, and
  // the outline path does not cut along edges that one of them shades (folds inside the
  // occluders' union).
  const double* interior_boxes = nullptr;
  std::int64_t num_interior_boxes = 0;
};

// Stage 1 result, one entry per beam (ordered by point, then light).
struct ShadowBeams {
  std::vector<std::int64_t> point;  // [B] shading point
  std::vector<std::int64_t> light;  // [B] light index
  std::vector<double> frame;        // [B][3][3] rows u, v, a (world space)
  std::vector<double> window;       // [B][4] cx, cy, hx, hy (image plane at distance 1)
  std::vector<double> hull;         // [B][kMaxWindowHull][2] engine window corners (CCW, in [-1, 1]^2;
                                    //   slots past hull_size repeat the last corner)
  std::vector<std::int64_t> hull_size;  // [B] corners used, 3..kMaxWindowHull
  std::vector<double> near, far;    // [B] distances along a
  std::vector<double> corners;      // [B][4][3] world-space window corners p + a + X u + Y v, CCW from p
  std::int64_t count() const { return std::int64_t(point.size()); }
};

// A light with a vertex more than max_half_angle (radians) from its beam's axis gets up
// to five beams instead, one per face of a cube around the normal (n, +-t, +-b), each
// with the cube face's square as window: the faces tile the sphere, so the light's pieces
// add up exactly. Throws std::invalid_argument for max_half_angle outside (0, pi/2).
void setup_shadow_beams(const ShadowInputs& in, double max_half_angle, ShadowBeams& out);

// Stage 2 result. Provenance rows [V][7] follow torchvec/provenance.py, with "triangle"
// meaning a row of `pieces`; pieces [Q][7] = (face, a0, b0, a1, b1, a2, b2): piece vertex
// j is corner a_j of the face when a_j == b_j, else the crossing of the face's edge
// a_j -> b_j with the beam's near plane.
struct ShadowPolygons {
  std::vector<double> directions;     // [V][3] engine's vertex as a world direction from the point
  std::vector<std::int64_t> offsets;  // [P + 1]
  std::vector<std::int64_t> beam;     // [P]
  std::vector<std::int64_t> face;     // [P] emitter face
  std::vector<std::int64_t> prov;     // [V][7]
  std::vector<std::int64_t> pieces;   // [Q][7]
  std::vector<std::int64_t> piece_beam;  // [Q]
};

// hit_offsets [B + 1] / hit_indices: the faces meeting each beam's frustum; with
// in.closed, beams.far must be filled (the depth those faces reach).
// subtract: where the light is planar and every occluder lies wholly in front of its
// plane (the usual case), subtract the occluders' outlines from the light instead of
// resolving depths (Vectorizer::subtract): the same polygons up to ties, found faster;
// false always runs the full engine (for comparison).
void shadow_beam_polygons(const ShadowInputs& in, const ShadowBeams& beams, const std::int64_t* hit_offsets,
                          const std::int64_t* hit_indices, bool subtract, ShadowPolygons& out);

// The same polygons, each beam querying the scene BVH (built over in.triangles, same
// coordinates) itself: no candidate lists in memory, and where the closed meshes are
// counted (closed_windings), their far layers are left out by the query rather than after
// it (about half of a shadowed beam's candidates under a closed occluder). The count then
// reads the leaves along the beam's axis and the faces within twice the near distance
// instead of the candidates (shadow_beams.cpp says why that suffices). With in.neighbors
// and subtraction, the query also settles subtrees of occluder surfaces without reading
// their faces (settled_nodes.h): the same polygons as reading them. Throws
// std::invalid_argument naming a beam the BVH refuses, or for a BVH over another number
// of triangles.
//
// `stats` (nullptr: none) receives kBeamStatColumns values per beam, in beam order, for
// benchmarks/bench_beam_categories.py: what each beam cost and did.
void shadow_beam_polygons_traced(const ShadowInputs& in, const ShadowBeams& beams, const SceneBvh& bvh, bool subtract,
                                 ShadowPolygons& out, std::vector<double>* stats = nullptr);

// Columns of the per-beam statistics: wall seconds of the beam (its thread's), candidate
// faces the scene BVH returned, pieces the engine received, cuts along occluder edges
// (the outline path), light polygons kept.
enum BeamStat { kStatSeconds = 0, kStatCandidates, kStatPieces, kStatCuts, kStatPolygons, kBeamStatColumns };

}  // namespace tv
