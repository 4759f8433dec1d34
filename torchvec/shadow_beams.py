"""Shadow beams (paper §5.2): the parts of area lights that shading points see.

``visible_light_polygons`` casts one beam per (shading point, area light) pair, runs exact
hidden-surface removal in it (the C++ engine, paper Algorithm 1) and returns the visible
parts of the light's faces as spherical polygons around the point: world-space direction
vectors, already clipped to the point's horizon, ready for an analytic integral (paper
Eq. 10 via ``torchvec.shading.polygon_irradiance``, or LTC). The discrete part (which
faces, which pieces, which lines make each vertex) is done in C++
(``csrc/core/shadow_beams.h``); the directions are rebuilt here from provenance with plain
differentiable torch ops, so gradients reach the scene triangles (occluders, receivers,
lights), the points and the normals.

Beams (what the C++ stage does, details in ``csrc/core/shadow_beams.h``):
    A pair gets a beam when the point is in front of at least one face of the light
    (front = the side of ``(v1 - v0) x (v2 - v0)``) and a vertex of those faces is above
    the horizon ``n . d > 0``. The beam's axis is the normalised mean of the unit directions
    to the front faces' vertices. When a direction lies more than ``MAX_LIGHT_HALF_ANGLE``
    from it (a point close to a large light), the pair gets up to five beams instead, one
    per face of a cube around the normal (``n, +-t, +-b``), each with the cube face's
    square as window: the faces tile the sphere, so the light's pieces add up exactly, and
    their cuts are constant planes. Otherwise the engine's window is the convex
    hull of the light's projection, slightly enlarged (occluders outside the light's
    outline are clipped away at once); candidates come from the scene BVH's frustum query
    over its bounding box, with a near plane at ``1e-4`` of the distance to the light's
    nearest vertex. The point's own face and every
    face whose plane passes through the point (seen edge-on, e.g. coplanar neighbours of the
    own face) are left out, and so is every face wholly below the point's horizon (it
    hides only light that the horizon clip drops); faces crossing the near plane are
    clipped in 3D into pieces.
    Each front face of the beam's light has its own label; every other face (occluders,
    back faces of the light, other lights' faces) shares one occluder label.

Provenance encoding (the one place it is documented; ``csrc/core/shadow_beams.h`` mirrors it):
    Every line in a shadow beam's image is a plane through the shading point ``p``; every
    vertex is a direction from ``p``. Tables (all int64 unless noted):

    * beams ``[B]``: shading point, light, frame ``[B, 3, 3]`` (rows ``u, v, a``, float64,
      constant), window ``[B, 4]`` ``(cx, cy, hx, hy)`` (float64, constant: image point
      ``(x, y)`` of the engine's ``[-1, 1]^2`` is the direction
      ``a + (cx + x hx) u + (cy + y hy) v``), hull ``[B, 16, 2]`` and hull_size ``[B]``
      (the engine's window: the enlarged convex hull of the light's projection, corners
      ``(x, y)``, slots past hull_size repeat the last), near ``[B]`` (float64, constant).
    * pieces ``[Q, 7]`` = ``(face, a0, b0, a1, b1, a2, b2)`` and ``piece_beam [Q]``: the
      triangles given to the engine. Piece vertex ``j`` is corner ``a_j`` of ``face`` when
      ``a_j == b_j``, else the point where the face's edge ``a_j -> b_j`` crosses the near
      plane ``a . (x - p) = near`` (axis and near constant), i.e. the direction
      ``dA + t (dB - dA)`` with ``dX = X - p`` and ``t = (near - a.dA) / (a.dB - a.dA)``.
    * provenance ``[V, 7]``, one row per output vertex, laid out as
      ``torchvec.provenance`` (kind; line A = (type, a, b); line B), with "triangle" meaning a
      row of the pieces table:

      - ``TRIANGLE_VERTEX (q, k)``: piece vertex ``k`` of piece ``q``;
      - ``WINDOW_CORNER (w)``: window corner ``w`` of the vertex's beam (constant);
      - ``CROSSING``: the direction ``m_A x m_B`` of the two lines' planes, signed to point
        along the beam axis, where a line's plane normal ``m`` is:
        ``TRIANGLE_EDGE (q, e)``: ``d_e x d_{e+1}`` of piece ``q``'s vertex directions;
        ``WINDOW_EDGE (w)``: ``D_w x D_{w+1}`` of the window corner directions (constant,
        ``w + 1`` taken modulo hull_size);
        ``PENETRATION (q, r)``: the plane through ``p`` and the line where the planes of
        the faces of pieces ``q`` and ``r`` meet: ``s_r n_q - s_q n_r`` with face normals
        ``n`` and ``s = n . (p - v0)``.

    The rebuilt directions are checked against the engine's own (its fixed-point vertex,
    mapped back through the frame): rows that disagree beyond rounding use the engine's
    direction. Where they still lie on the planes their provenance names (a crossing of
    two nearly parallel planes: correct, but ill-conditioned along them), it moves with
    the planes across them (``_across_planes``); otherwise it is a constant (no gradient
    through that vertex) and a ``ProvenanceMismatchWarning`` says how many.

Convention:
    World space throughout. Directions are counter-clockwise as seen from the point (so
    ``torchvec.shading.polygon_irradiance`` of the directions expressed in the normal's local
    frame is NEGATIVE for a light in front: irradiance = radiance * pi * (-E), see its
    docstring). Horizon clipping keeps ``n . d >= 0``. Float64 output.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch

from . import _C  # noqa: F401  (registers torch.ops.torchvec)
from . import progress
from .provenance import CROSSING, PENETRATION, TRIANGLE_EDGE, TRIANGLE_VERTEX, WINDOW_CORNER, WINDOW_EDGE
from .scene_bvh import SceneBVH
from .shading.polygon_irradiance import _clip_plan
from .validation import as_float_tensor

__all__ = ["LightPolygons", "visible_light_polygons", "MAX_LIGHT_HALF_ANGLE", "ProvenanceMismatchWarning"]

#: Largest angle (radians) between a beam's axis and a direction to a light vertex; beyond
#: it the pair is split into cube-face beams. A wider single beam would stretch the window so
#: far that the engine's fixed-point grid (2^-30 of the window) coarsens in angle (the tangent
#: grows without bound); 80 degrees keeps it below ~1e-8 rad.
MAX_LIGHT_HALF_ANGLE = math.radians(80.0)

# Corners of the engine's window per beam (kept in sync with kMaxWindowHull in
# csrc/core/shadow_beams.h).
_MAX_WINDOW_HULL = 16
# Shading points per batch of beams: bounds the memory of the frustum-query hit lists
# (the path with candidate lists). Beams that query the tree themselves keep no lists, and
# each batch rebuilds per-call tables (the settled-node bounds: 4.5 ms for the 23k-face
# cow), so they take bigger batches.
_POINTS_PER_CHUNK = 4096
_POINTS_PER_TRACED_CHUNK = 32768
# Unit normals are accepted within this relative error.
_UNIT_TOLERANCE = 1e-6
# Largest difference between a rebuilt unit direction and the engine's, relative to the
# window's half-size in tangent units. The engine's vertices are rounded to 2^-30 of the
# window, but crossings of nearly parallel lines are rounded far worse (up to ~7e-6 seen
# under the spot cow); a vertex rebuilt from wrong provenance is off by O(1).
_REBUILD_TOLERANCE = 1e-5
# A suspect vertex (above) on both of its planes, where they are not grazing (below), keeps
# its rebuilt value if within this many tolerances of the engine's (its rounding error is at
# most ~1e-9 / sine of the window, so 1e-3 of it at the grazing limit).
_CONDITIONED_TOLERANCE = 100.0
# Crossings of planes closer than this (sine of their angle) are rebuilt for their place
# across the planes only (_across_planes): rounding to 2^-30 of the window moves them along
# the planes by ~1e-4 of it.
_GRAZING_SINE = 1e-5
# Vertices within this (sine of their elevation) of the horizon lie on it, up to rounding.
_ON_HORIZON = 1e-12


class ProvenanceMismatchWarning(RuntimeWarning):
    """Some rebuilt light-polygon vertices disagreed with the engine (see the module docstring)."""


@dataclass
class LightPolygons:
    """Visible parts of emitter faces as seen from shading points (flat, ragged).

    Attributes:
        directions: float64 ``[V, 3]``, world-space unit vectors from the polygon's shading
            point to its vertices, counter-clockwise as seen from the point, clipped to the
            horizon of the point's normal. Differentiable in triangles, points, normals.
        offsets: int64 ``[P + 1]``: polygon ``k`` is ``directions[offsets[k]:offsets[k + 1]]``
            (at least 3 vertices each).
        point: int64 ``[P]``, the shading point.
        face: int64 ``[P]``, the emitter face (row of ``triangles``).
        light: int64 ``[P]``, ``emitter[face]``.
    """

    directions: torch.Tensor
    offsets: torch.Tensor
    point: torch.Tensor
    face: torch.Tensor
    light: torch.Tensor

    def __len__(self) -> int:
        return self.point.shape[0]

    @property
    def polygon_index(self) -> torch.Tensor:
        """int64 ``[V]``: the polygon each vertex belongs to."""
        return torch.repeat_interleave(torch.arange(len(self)), self.offsets[1:] - self.offsets[:-1])


def _index_tensor(x, name: str, *shape: int) -> torch.Tensor:
    """``x`` checked to be a CPU int64 tensor of ``shape`` (contiguous)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype != torch.int64:
        raise TypeError(f"{name} must have dtype torch.int64, got {x.dtype}")
    if tuple(x.shape) != shape:
        raise ValueError(f"{name} must have shape {list(shape)}, got {list(x.shape)}")
    if x.device.type != "cpu":
        raise ValueError(f"{name} must be on the CPU, got device {x.device}")
    return x.contiguous()


def _box_table(boxes) -> torch.Tensor:
    if not isinstance(boxes, torch.Tensor):
        raise TypeError(f"interior_boxes must be a torch.Tensor, got {type(boxes).__name__}")
    if boxes.dtype != torch.float64:
        raise TypeError(f"interior_boxes must be float64, got {boxes.dtype}")
    if boxes.dim() != 2 or boxes.shape[1] != 12:
        raise ValueError(f"interior_boxes must have shape [M, 12], got {list(boxes.shape)}")
    if not bool(torch.isfinite(boxes).all()):
        raise ValueError("interior_boxes must be finite")
    return boxes.detach().cpu().contiguous()


def _validate(triangles, emitter, points, normals, own_face, bvh):
    tri = as_float_tensor(triangles, "triangles", (None, 3, 3)).to(torch.float64)
    num_faces = tri.shape[0]
    if num_faces == 0:
        raise ValueError("triangles must not be empty")
    pts = as_float_tensor(points, "points", (None, 3)).to(torch.float64)
    nrm = as_float_tensor(normals, "normals", (pts.shape[0], 3)).to(torch.float64)
    norm = torch.linalg.vector_norm(nrm.detach(), dim=1)
    if bool(((norm - 1.0).abs() > _UNIT_TOLERANCE).any()):
        worst = int((norm - 1.0).abs().argmax())
        raise ValueError(f"normals must be unit vectors; normals[{worst}] has length {float(norm[worst]):.9g}")
    emitter = _index_tensor(emitter, "emitter", num_faces)
    if bool((emitter < -1).any()):
        raise ValueError("emitter values must be a light index >= 0 or -1 (not an emitter)")
    own_face = _index_tensor(own_face, "own_face", pts.shape[0])
    if bool(((own_face < -1) | (own_face >= num_faces)).any()):
        raise ValueError(f"own_face values must be -1 or a face index in [0, {num_faces})")
    if bvh is not None:
        if not isinstance(bvh, SceneBVH):
            raise TypeError(f"bvh must be a torchvec.SceneBVH or None, got {type(bvh).__name__}")
        if bvh.num_triangles != num_faces:
            raise ValueError(f"bvh holds {bvh.num_triangles} triangles but triangles has {num_faces}")
    return tri, emitter, pts, nrm, own_face


def _empty(dtype=torch.float64) -> LightPolygons:
    z = torch.zeros(0, dtype=torch.int64)
    return LightPolygons(torch.zeros(0, 3, dtype=dtype), torch.zeros(1, dtype=torch.int64), z, z.clone(), z.clone())


def _shift_pieces(prov: torch.Tensor, pieces_before: int) -> torch.Tensor:
    """Add ``pieces_before`` to every piece index in provenance rows (chunk -> global).

    Dense adds of 0/1 columns: boolean-indexed adds (a gather and a scatter each) took
    1.4x as long over a 512^2 render's 7.2M rows."""
    if pieces_before == 0 or prov.shape[0] == 0:
        return prov
    kind = prov[:, 0]
    crossing = kind == CROSSING
    out = prov.clone()
    out[:, 1].add_((kind == TRIANGLE_VERTEX).to(torch.int64), alpha=pieces_before)
    for col in (1, 4):
        t = prov[:, col]
        penetration = crossing & (t == PENETRATION)
        out[:, col + 1].add_((penetration | (crossing & (t == TRIANGLE_EDGE))).to(torch.int64), alpha=pieces_before)
        out[:, col + 2].add_(penetration.to(torch.int64), alpha=pieces_before)
    return out


# True: each beam queries the scene BVH from C++ (SceneBVH's shadow_beam_polygons), which
# leaves the far layers of closed occluders out of the query itself. False: one batched
# frustum query, then the op torchvec::shadow_beam_polygons over its candidate lists (the
# same light, kept as the reference that tests compare the first with).
_BEAMS_QUERY_THE_TREE = True


def _set_up_chunks(tri_d, emitter, pts_d, nrm_d, own_face, interior_boxes, chunk):
    """Per chunk of ``chunk`` points: (first point, points, normals, own faces, the beam
    set-up's tables for them)."""
    for s0 in range(0, pts_d.shape[0], chunk):
        sl = slice(s0, s0 + chunk)
        p, n, o = pts_d[sl], nrm_d[sl], own_face[sl]
        yield s0, p, n, o, torch.ops.torchvec.shadow_beam_setup(tri_d, emitter, p, n, o, MAX_LIGHT_HALF_ANGLE,
                                                                 interior_boxes)


_ENGINE_KEYS = ("point", "light", "frame", "window", "hull", "hull_size", "near", "dirs", "offsets", "pbeam", "face", "prov",
               "pieces", "piece_beam")


def _engine_chunks(tri_d, emitter, pts_d, nrm_d, own_face, bvh, subtract=True, closed=None, neighbors=None,
                   interior_boxes=None):
    """The C++ stages per chunk of points: one table per chunk that makes beams, its point
    indices global, its beam, piece and vertex indices (and offsets, from 0) its own."""
    chunk = _POINTS_PER_TRACED_CHUNK if _BEAMS_QUERY_THE_TREE else _POINTS_PER_CHUNK
    for s0, p, n, o, beams in _set_up_chunks(tri_d, emitter, pts_d, nrm_d, own_face, interior_boxes, chunk):
        point, light, frame, window, hull, hull_size, near, far, corners = beams
        if point.shape[0] == 0:
            progress.advance(p.shape[0])
            continue
        if _BEAMS_QUERY_THE_TREE:
            dirs, offsets, pbeam, face, prov, pieces, piece_beam = bvh._tree.shadow_beam_polygons(
                tri_d, emitter, p, n, o, point, light, frame, window, hull, hull_size, near, far, subtract, closed,
                neighbors, interior_boxes)
        else:
            # With closed meshes, no near plane in the query: the C++ stage must see the faces
            # of a closed mesh that come nearer to the point than the beam's near plane.
            query_near = near if closed is None else torch.zeros_like(near)
            hits = bvh.query_batch(p[point], corners, query_near, far, axes=frame[:, 2].contiguous())
            dirs, offsets, pbeam, face, prov, pieces, piece_beam = torch.ops.torchvec.shadow_beam_polygons(
                tri_d, emitter, p, n, o, point, light, frame, window, hull, hull_size, near, hits.offsets, hits.indices,
                subtract, closed, neighbors, far, interior_boxes)
        progress.advance(p.shape[0])  # a render's progress (torchvec.progress), if one is reported
        yield dict(zip(_ENGINE_KEYS, (point + s0, light, frame, window, hull, hull_size, near, dirs, offsets, pbeam, face,
                                     prov, pieces, piece_beam)))


def _run_engine(tri_d, emitter, pts_d, nrm_d, own_face, bvh, subtract=True, closed=None, neighbors=None,
                interior_boxes=None):
    """The C++ stages over all points: the chunks' tables concatenated, indices shifted to
    the whole (None when no beam is made). The renderer works chunk by chunk instead
    (visible_light_polygons); tests and the torch reference read the whole table."""
    out = {k: [] for k in _ENGINE_KEYS}
    num_beams = num_pieces = num_verts = 0
    for t in _engine_chunks(tri_d, emitter, pts_d, nrm_d, own_face, bvh, subtract, closed, neighbors,
                            interior_boxes):
        shifted = {"offsets": t["offsets"][1:] + num_verts, "pbeam": t["pbeam"] + num_beams,
                   "prov": _shift_pieces(t["prov"], num_pieces), "piece_beam": t["piece_beam"] + num_beams}
        for k in _ENGINE_KEYS:
            out[k].append(shifted.get(k, t[k]))
        num_beams += t["point"].shape[0]
        num_pieces += t["pieces"].shape[0]
        num_verts += t["dirs"].shape[0]
    if num_beams == 0:
        return None
    cat = {k: v[0] if len(v) == 1 else torch.cat(v) for k, v in out.items()}
    cat["offsets"] = torch.cat([torch.zeros(1, dtype=torch.int64), cat["offsets"]])
    return cat


def _plane_normals(typ, a, b, vbeam, piece_dirs, win_dirs, tri, pts, t) -> torch.Tensor:
    """Normals ``[M, 3]`` of the planes through the point that line records name (NaN if unknown)."""
    out = torch.full((typ.shape[0], 3), math.nan, dtype=torch.float64)
    m = typ == TRIANGLE_EDGE
    if m.any():
        q, e = a[m], b[m]
        out = out.index_put((m.nonzero().squeeze(1),),
                            torch.linalg.cross(piece_dirs[q, e], piece_dirs[q, (e + 1) % 3], dim=-1))
    m = typ == WINDOW_EDGE
    if m.any():
        vb, w = vbeam[m], a[m]
        out = out.index_put((m.nonzero().squeeze(1),),
                            torch.linalg.cross(win_dirs[vb, w], win_dirs[vb, (w + 1) % t["hull_size"][vb]], dim=-1))
    m = typ == PENETRATION
    if m.any():
        p = pts[t["point"][vbeam[m]]]
        fq, fr = t["pieces"][a[m], 0], t["pieces"][b[m], 0]

        def plane(f):
            v = tri[f]
            n = torch.linalg.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], dim=-1)
            return n, (n * (p - v[:, 0])).sum(-1, keepdim=True)

        nq, sq = plane(fq)
        nr, sr = plane(fr)
        out = out.index_put((m.nonzero().squeeze(1),), sr * nq - sq * nr)
    return out


def _unit(d: torch.Tensor) -> torch.Tensor:
    """Rows of ``d`` over their lengths."""
    if d.requires_grad and torch.is_grad_enabled():
        return _UnitRows.apply(d)
    return d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-300)


class _UnitRows(torch.autograd.Function):
    """``d / |d|`` per row with its backward in one expression, ``(g - y (y . g)) / |d|``:
    autograd's own (the division's two sides, the norm's, the clamp's) took a quarter of a
    512^2 render's backward pass over the light polygons' millions of directions. The
    backward is made of differentiable ops on the saved input, so second derivatives work
    too. Only the input is kept; the output is made again in backward (one pass, where
    keeping it held 170 MB of a 512^2 render's graph)."""

    @staticmethod
    def _rows(d):
        return d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-300)

    @staticmethod
    def forward(ctx, d):
        ctx.save_for_backward(d)
        return _UnitRows._rows(d)

    @staticmethod
    def backward(ctx, g):
        d, = ctx.saved_tensors
        y = _UnitRows._rows(d)
        length = (d * y).sum(-1, keepdim=True).clamp_min(1e-300)
        return (g - y * (y * g).sum(-1, keepdim=True)) / length


class _ShadowDirections(torch.autograd.Function):
    """Piece-corner, window-corner and vertex directions of a beam table from provenance
    (``csrc/core/shadow_directions.h``), differentiable in the triangles and points: the
    C++ pass that ``torchvec.shadow_directions_reference`` spells out in torch, with its
    analytic backward. Window directions and the crossings' sines are constants.

    The C++ backward is not differentiable. Where its derivative is wanted (grad mode on
    inside backward: ``create_graph=True``, as in ``torch.autograd.functional.jvp``'s
    double-vjp trick or second derivatives), the backward differentiates the torch
    reference instead, to any order."""

    # The op's tables after the triangles and points: these, then provenance and each
    # vertex's beam (one row per vertex).
    _TABLE_KEYS = ("point", "frame", "window", "hull", "hull_size", "near", "pieces", "piece_beam")
    _PIECES, _PROV = _TABLE_KEYS.index("pieces"), len(_TABLE_KEYS)
    _NARROWED = (_PIECES, _PROV)  # kept as int32 for backward

    @staticmethod
    def forward(ctx, tri, pts, *tables):
        piece_dirs, win_dirs, raw, sines = torch.ops.torchvec.shadow_beam_directions(
            tri.detach().contiguous(), pts.detach().contiguous(), *tables)
        # Piece and window directions are made again in backward rather than kept: 430 MB
        # of a 512^2 render's graph, for a pass that takes a tenth of its backward.
        # The two int64 tables of one row per vertex / piece are kept as int32 (their values
        # are face, piece and edge numbers): 270 MB less of a 512^2 render's graph.
        ctx.save_for_backward(tri, pts, *(x.to(torch.int32) if k in _ShadowDirections._NARROWED else x
                                          for k, x in enumerate(tables)))
        # Rows the torch fallback rebuilds; only a backward reads them (none when neither
        # input needs a gradient).
        ctx.finite = torch.isfinite(raw).all(1) if any(ctx.needs_input_grad[:2]) else None
        ctx.mark_non_differentiable(win_dirs, sines)
        return piece_dirs, win_dirs, raw, sines

    @staticmethod
    def backward(ctx, grad_pieces, grad_win, grad_raw, grad_sines):
        tri, pts, *tables = ctx.saved_tensors
        tables = [x.to(torch.int64) if k in _ShadowDirections._NARROWED else x for k, x in enumerate(tables)]
        num_pieces = tables[_ShadowDirections._PIECES].shape[0]
        grad_pieces = (torch.zeros(num_pieces, 3, 3, dtype=torch.float64) if grad_pieces is None
                       else grad_pieces.contiguous())
        provenance = tables[_ShadowDirections._PROV]
        grad_raw = torch.zeros(provenance.shape[0], 3, dtype=torch.float64) if grad_raw is None else grad_raw.contiguous()
        if torch.is_grad_enabled():
            return _ShadowDirections._differentiable_backward(tri, pts, tables, grad_pieces, grad_raw, ctx.finite)
        tri_d, pts_d = tri.detach().contiguous(), pts.detach().contiguous()
        piece_dirs, win_dirs, _, _ = torch.ops.torchvec.shadow_beam_directions(tri_d, pts_d, *tables)
        g_tri, g_pts = torch.ops.torchvec.shadow_beam_directions_backward(
            grad_pieces, grad_raw, piece_dirs, win_dirs, tri_d, pts_d, *tables)
        return (g_tri, g_pts) + (None,) * len(tables)

    @staticmethod
    def _differentiable_backward(tri, pts, tables, grad_pieces, grad_raw, finite):
        from .shadow_directions_reference import piece_directions, rebuild, window_directions

        keys = _ShadowDirections._TABLE_KEYS
        t = dict(zip(keys, tables[: len(keys)]))
        prov, vbeam = tables[_ShadowDirections._PROV], tables[_ShadowDirections._PROV + 1]
        inputs = [x for x in (tri, pts) if x.requires_grad]
        if not inputs:
            return (None, None) + (None,) * len(tables)
        with torch.enable_grad():
            pieces = piece_directions(tri, pts, t)
            # Non-finite rows are left out (zero), as the caller masks them: their NaN
            # must not reach the other rows' gradients.
            dirs = rebuild(prov, vbeam, pieces, window_directions(t), tri, pts, t, keep=finite)
            pairs = [(o, g) for o, g in ((pieces, grad_pieces), (dirs, grad_raw * finite.unsqueeze(1))) if o.requires_grad]
            if not pairs:
                return (None, None) + (None,) * len(tables)
            grads = torch.autograd.grad([o for o, _ in pairs], inputs, [g for _, g in pairs], create_graph=True,
                                        allow_unused=True)
        grads = [torch.zeros_like(x) if g is None else g for x, g in zip(inputs, grads)]
        it = iter(grads)
        g_tri = next(it) if tri.requires_grad else None
        g_pts = next(it) if pts.requires_grad else None
        return (g_tri, g_pts) + (None,) * len(tables)


def _directions(tri, pts, t) -> torch.Tensor:
    """Rebuilt, checked, unit directions ``[V, 3]`` of the engine's polygon vertices."""
    prov = t["prov"]
    counts = t["offsets"][1:] - t["offsets"][:-1]
    vbeam = torch.repeat_interleave(t["pbeam"], counts)
    grad = (tri.requires_grad or pts.requires_grad) and torch.is_grad_enabled()
    piece_dirs, win_dirs, raw, plane_sines = _ShadowDirections.apply(
        tri, pts, t["point"], t["frame"], t["window"], t["hull"], t["hull_size"], t["near"], t["pieces"],
        t["piece_beam"], prov, vbeam)
    sines = [plane_sines] if grad else None
    unit_raw = _unit(raw)  # the output unless rows are suspect (differentiable with `grad`)
    rebuilt = unit_raw.detach()
    engine = _unit(t["dirs"])
    half = t["window"][vbeam, 2:].amax(1)
    tol = _REBUILD_TOLERANCE * half.clamp_min(1e-3)
    err = (rebuilt - engine).abs().amax(1)
    suspect = ~(err <= tol)  # NaN is suspect too
    slide = _grazing_crossings(prov, sines[0], t, tri) if grad else torch.zeros_like(suspect)
    out = unit_raw
    if bool(suspect.any()):
        # Correct but ill-conditioned crossings still lie on both named planes: no warning.
        rows = suspect.nonzero().squeeze(1)
        with torch.no_grad():
            pr, vb = prov[rows], vbeam[rows]
            on_planes = pr[:, 0] == CROSSING
            normals = []
            for col in (1, 4):
                m = _unit(_plane_normals(pr[:, col], pr[:, col + 1], pr[:, col + 2], vb, piece_dirs, win_dirs, tri, pts, t))
                on_planes &= (m * engine[rows]).sum(-1).abs() <= tol[rows]
                normals.append(m)
            # Of those, crossings of planes that are not grazing are rebuilt to float64's
            # accuracy (the engine's rounding, 2^-30 of the window, grows as 1 / sine along
            # the planes; float64's stays ~1e-16 / sine): they keep the rebuilt value and its
            # exact gradient, which moves them along both planes. A vertex where another
            # polygon's edge passes (a T-junction) then stays on that edge, so the two sides'
            # gradients cancel; across-planes gradients (below) would not keep it there.
            sine = torch.linalg.vector_norm(torch.linalg.cross(normals[0], normals[1], dim=-1), dim=-1)
            sound = on_planes & (sine >= _GRAZING_SINE) & (err[rows] <= _CONDITIONED_TOLERANCE * tol[rows])
        if bool(sound.any()):
            suspect[rows[sound]] = False
            rows, on_planes = rows[~sound], on_planes[~sound]
    if bool(suspect.any()):
        if not bool(on_planes.all()):
            warnings.warn(
                f"{int((~on_planes).sum())} of {prov.shape[0]} light-polygon vertices do not lie on the planes their "
                "provenance names; using the engine's directions there, without gradient",
                ProvenanceMismatchWarning, stacklevel=3)
        if grad:
            # Suspect rows masked before normalising: their non-finite values must not reach
            # backward (rows are independent: the others keep their values).
            good = _unit(torch.where(suspect.unsqueeze(1), torch.ones_like(raw), raw))
        else:
            good = rebuilt  # no backward: the rows already normalised serve
        out = good.index_put((rows,), engine[rows])  # `rows`: the suspect ones
        slide[rows[on_planes]] = True
    if grad and bool(slide.any()):
        rows = slide.nonzero().squeeze(1)
        out = out.index_put((rows,), _across_planes(out[rows].detach(), prov[rows], vbeam[rows], piece_dirs, win_dirs,
                                                     tri, pts, t))
    return out


def _grazing_crossings(prov, sines, t, tri) -> torch.Tensor:
    """bool ``[V]``: crossings whose two planes meet at a grazing angle.

    Those are crossings of planes less than ``_GRAZING_SINE`` apart, and crossings of two
    triangle edges that share a corner (not at it): two such edges meet only there, so the
    vertex exists only because rounding made collinear edges (the halves of a split mesh
    edge, along a silhouette) cross somewhere else along them. Either way its place along
    the planes is noise. The second kind is found in C++ (in torch it took 1.5 s of a 25 s
    512^2 render with gradients).
    """
    crossing = prov[:, 0] == CROSSING
    shared = torch.ops.torchvec.shadow_shared_corner_crossings(tri.detach().contiguous(), t["pieces"], prov)
    return crossing & ((sines < _GRAZING_SINE) | shared)


def _across_planes(value, rows, vbeam, piece_dirs, win_dirs, tri, pts, t) -> torch.Tensor:
    """``value`` (directions of crossings of two nearly parallel planes), with a gradient.

    Where two planes meet at a grazing angle, their crossing recomputed from them is noise
    along them (its derivative there grows as 1 / angle), but the vertex still lies on
    both. The value stays as given; the gradient is that of the value projected onto the
    mean of the two planes, so the boundary moves across when they do. Between collinear
    edges the place along them moves no area to first order.
    """
    ma = _unit(_plane_normals(rows[:, 1], rows[:, 2], rows[:, 3], vbeam, piece_dirs, win_dirs, tri, pts, t))
    mb = _unit(_plane_normals(rows[:, 4], rows[:, 5], rows[:, 6], vbeam, piece_dirs, win_dirs, tri, pts, t))
    mb = mb * torch.where((ma * mb).detach().sum(-1, keepdim=True) < 0, -1.0, 1.0)
    m = _unit(ma + mb)
    projected = value - (value * m).sum(-1, keepdim=True) * m
    return value + (projected - projected.detach())  # exactly value, with the projection's gradient


def _rises_above_horizon(side, offsets) -> torch.Tensor:
    """bool ``[P]``: polygons (clipped to the horizon; ``side [V]`` = n . d of their near-unit
    vertex directions) with a vertex above the horizon by more than ``_ON_HORIZON``. The
    others lie on the horizon: no area, no light, and their vertices would pass for the
    lowest of their point's light (the own-normal test of ``torchvec.direct``). The engine
    makes them from light that only occluders below the horizon used to hide, where an
    occluder's edge lies on the horizon (the edge shared by the point's own face and a
    neighbour)."""
    above = torch.cat([side.new_zeros(1, dtype=torch.int64), torch.cumsum((side > _ON_HORIZON).to(torch.int64), 0)])
    return above[offsets[1:]] > above[offsets[:-1]]


def _clip_to_horizon(dirs, offsets, side):
    """Clip ragged spherical polygons to ``side >= 0`` (``side`` linear in the direction;
    ``torchvec.shading.polygon_irradiance._clip_plan``): the crossing on the great arc
    a->b is ``(s_b a - s_a b) / (s_b - s_a)``, exact whatever the vertex lengths, and
    normalised here. Returns the clipped directions and offsets, and ``side`` of the
    vertices kept (0 at the crossings)."""
    if dirs.shape[0] == 0 or not bool((side < 0).any()):
        return dirs, offsets, side
    keep, cut, cut_next, slots, out_offsets = _clip_plan(side, offsets)
    za, zb = side[cut].unsqueeze(1), side[cut_next].unsqueeze(1)
    hit = _unit((zb * dirs[cut] - za * dirs[cut_next]) / (zb - za))  # the vertices kept are unit already
    out = dirs.new_zeros((slots.shape[0], 3)).index_copy(0, slots, torch.cat([dirs[keep], hit]))
    side_out = side.new_zeros(out.shape[0]).index_copy_(0, slots[: keep.shape[0]], side[keep])
    return out, out_offsets, side_out


@torch.library.register_fake("torchvec::shadow_beam_setup")
def _shadow_beam_setup_fake(triangles, emitter, points, normals, own_face, max_half_angle, interior_boxes=None):
    b = torch.library.get_ctx().new_dynamic_size()
    f, i = dict(dtype=torch.float64), dict(dtype=torch.int64)
    return (points.new_empty((b,), **i), points.new_empty((b,), **i), points.new_empty((b, 3, 3), **f),
            points.new_empty((b, 4), **f), points.new_empty((b, _MAX_WINDOW_HULL, 2), **f),
            points.new_empty((b,), **i), points.new_empty((b,), **f), points.new_empty((b,), **f),
            points.new_empty((b, 4, 3), **f))


@torch.library.register_fake("torchvec::interior_boxes")
def _interior_boxes_fake(triangles, closed):
    return triangles.new_empty((torch.library.get_ctx().new_dynamic_size(), 12), dtype=torch.float64)


@torch.library.register_fake("torchvec::shadow_beam_directions")
def _shadow_beam_directions_fake(triangles, points, beam_point, frame, window, hull, hull_size, near, pieces,
                                 piece_beam, provenance, vertex_beam):
    f = dict(dtype=torch.float64)
    return (points.new_empty((pieces.shape[0], 3, 3), **f), points.new_empty((beam_point.shape[0], _MAX_WINDOW_HULL, 3), **f),
            points.new_empty((provenance.shape[0], 3), **f), points.new_empty((provenance.shape[0],), **f))


@torch.library.register_fake("torchvec::shadow_shared_corner_crossings")
def _shadow_shared_corner_crossings_fake(triangles, pieces, provenance):
    return provenance.new_empty((provenance.shape[0],), dtype=torch.bool)


@torch.library.register_fake("torchvec::shadow_beam_directions_backward")
def _shadow_beam_directions_backward_fake(grad_piece_dirs, grad_vertex_dirs, piece_dirs, window_dirs, triangles,
                                          points, *tables):
    return triangles.new_empty(triangles.shape), points.new_empty(points.shape)


@torch.library.register_fake("torchvec::shadow_beam_polygons")
def _shadow_beam_polygons_fake(triangles, emitter, points, normals, own_face, beam_point, beam_light, frame, window,
                               hull, hull_size, near, hit_offsets, hit_indices, subtract=True, closed=None,
                               neighbors=None, far=None, interior_boxes=None):
    ctx = torch.library.get_ctx()
    v, p, q = ctx.new_dynamic_size(), ctx.new_dynamic_size(), ctx.new_dynamic_size()
    f, i = dict(dtype=torch.float64), dict(dtype=torch.int64)
    return (points.new_empty((v, 3), **f), points.new_empty((p + 1,), **i), points.new_empty((p,), **i),
            points.new_empty((p,), **i), points.new_empty((v, 7), **i), points.new_empty((q, 7), **i),
            points.new_empty((q,), **i))


def visible_light_polygons(triangles, emitter, points, normals, own_face, bvh=None, *, closed=None, neighbors=None,
                           interior_boxes=None, subtract: bool = True) -> LightPolygons:
    """Visible parts of the area lights' front faces from each shading point (paper §5.2).

    Args:
        triangles: float ``[F, 3, 3]``, world space, ALL scene triangles (meshes and light
            faces); differentiable (float64 recommended for gradients).
        emitter: int64 ``[F]``, the light index of each emitting face, -1 for others.
        points: float ``[S, 3]`` shading points, differentiable.
        normals: float ``[S, 3]`` unit shading normals (the side being shaded), differentiable.
        own_face: int64 ``[S]``, the face each point lies on (left out of its beams), or -1.
        bvh: optional ``torchvec.SceneBVH`` built over ``triangles`` (detached); built here
            when None. Reuse one (``refit`` when vertices move) to save the build.
        closed: optional int64 ``[F]`` from :func:`torchvec.closed_meshes.closed_surface_ids`:
            ``+m`` / ``-m`` for the faces of closed surface ``m >= 1`` with outward / inward
            normals, 0 for others. A ray that meets a closed surface leaves it through a face
            seen from behind, so where such a mesh lies wholly between the point and a planar
            light, its faces seen from the front are left out: the same shadow from half the
            occluders. None treats every face as open.
        neighbors: optional int64 ``[F, 3]`` from :func:`torchvec.mesh_adjacency.face_neighbors`:
            the face across each edge. With it, subtraction cuts the light only along
            the edges that can bound the occluders' union (an edge whose two faces are
            occluders seen from the same side lies inside it) and drops each piece of
            light left that an occluder covers: the same visible light, from cuts along
            the outline alone (``csrc/core/occluder_outline.h``). None cuts out every
            occluder.
        interior_boxes: optional float64 ``[M, 12]`` from
            :func:`torchvec.closed_meshes.interior_boxes` of these ``triangles``: boxes
            inside closed surfaces (boxes found for other vertex positions prove nothing).
            No beam is made towards a light that one of them proves hidden (every segment
            from the point to the light passes through it): such a light would have given
            no polygons. With ``neighbors``, the light is not cut along occluder edges
            whose every direction passes a box (folds inside the occluders' union): the
            same polygons from fewer cuts. None proves nothing.
        subtract: where a beam's light is planar and every occluder lies wholly in front
            of its plane (the usual case), cut the occluders' outlines out of the light
            with no depth tests (faster, and an occluded light ends the beam early);
            ``False`` resolves every depth with the full engine. Both give the same
            polygons except where a face lies in the light's plane: subtraction lets the
            light shine through it (a light set flush into a ceiling), depths pick one.

    Returns:
        :class:`LightPolygons` (float64). Only front faces of emitters (as seen from the point)
        give polygons; a face may give several convex pieces. Every polygon is clipped to
        its point's horizon (``normals . d >= 0``; the clip's own vertices lie on it up to
        rounding), so integrators need not clip again (``torchvec.direct`` does not);
        a polygon left lying on the horizon (no vertex above it by more than 1e-12 of its
        length: no area) is dropped.

    Raises:
        TypeError: wrong tensor types or dtypes, ``bvh`` not a SceneBVH.
        ValueError: wrong shapes, NaN/inf, non-unit normals, ``emitter``/``own_face``/``neighbors`` values
            out of range, or ``bvh`` over another number of triangles.

    Example:
        >>> light = torch.tensor([[[-1., -1., 2.], [-1., 1., 2.], [1., 1., 2.]],
        ...                       [[-1., -1., 2.], [1., 1., 2.], [1., -1., 2.]]])  # faces down
        >>> lp = visible_light_polygons(light, torch.tensor([0, 0]), torch.zeros(1, 3),
        ...                             torch.tensor([[0., 0., 1.]]), torch.tensor([-1]))
        >>> len(lp) >= 2
        True
    """
    tri, emitter, pts, nrm, own_face = _validate(triangles, emitter, points, normals, own_face, bvh)
    if pts.shape[0] == 0 or not bool((emitter >= 0).any()):
        return _empty()
    tri_d = tri.detach().contiguous()
    bvh, closed, neighbors, interior_boxes = _optional_tables(tri_d, bvh, closed, neighbors, interior_boxes)
    # Chunk by chunk: no concatenated engine table (a copy of each of its columns, and a
    # shift of the pieces named in provenance, cost 0.4 s of a 512^2 render's forward),
    # and the peak memory of one chunk's table.
    parts = [_chunk_polygons(tri, pts, nrm, t)
             for t in _engine_chunks(tri_d, emitter, pts.detach().contiguous(), nrm.detach().contiguous(), own_face, bvh,
                                     bool(subtract), closed, neighbors, interior_boxes)
             if t["pbeam"].shape[0] > 0]
    if not parts:
        return _empty()
    dirs, counts, point, face = parts[0] if len(parts) == 1 else (torch.cat(c) for c in zip(*parts))
    offsets = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(counts, 0)])
    return LightPolygons(dirs, offsets, point, face, emitter[face])  # unit: _directions' and the clip's


def _gathered_dot(a, b, index):
    """``(a * b[index]).sum(-1)``, rows of ``a`` dotted with the rows of ``b`` they name."""
    if (a.requires_grad or b.requires_grad) and torch.is_grad_enabled():
        return _GatheredDot.apply(a, b, index)
    return (a * b[index]).sum(-1)


class _GatheredDot(torch.autograd.Function):
    """:func:`_gathered_dot` without keeping the gathered ``b[index]`` for backward (one
    normal per light-polygon vertex: 170 MB of a 512^2 render's graph); backward gathers it
    again. Its ops are differentiable, so second derivatives work too."""

    @staticmethod
    def forward(ctx, a, b, index):
        ctx.save_for_backward(a, b, index)
        return (a * b[index]).sum(-1)

    @staticmethod
    def backward(ctx, g):
        a, b, index = ctx.saved_tensors
        g = g.unsqueeze(-1)
        grad_a = g * b.index_select(0, index) if ctx.needs_input_grad[0] else None
        grad_b = (torch.zeros_like(b).index_add(0, index, (g * a).to(b.dtype)) if ctx.needs_input_grad[1]
                  else None)
        return grad_a, grad_b, None


def _chunk_polygons(tri, pts, nrm, t):
    """One engine table's light polygons, clipped to their points' horizons: unit
    directions ``[V, 3]`` (differentiable), vertex counts, point and face per polygon."""
    dirs = _directions(tri, pts, t)
    offsets = t["offsets"]
    counts = offsets[1:] - offsets[:-1]
    point = t["point"][t["pbeam"]]
    vpoint = torch.repeat_interleave(point, counts)
    dirs, offsets, side = _clip_to_horizon(dirs, offsets, _gathered_dot(dirs, nrm, vpoint))  # differentiable: the crossings
    counts = offsets[1:] - offsets[:-1]
    keep = (counts >= 3) & _rises_above_horizon(side.detach(), offsets)
    face = t["face"]
    if not bool(keep.all()):
        vkeep = torch.repeat_interleave(keep, counts)
        dirs = dirs[vkeep]
        counts, point, face = counts[keep], point[keep], face[keep]
    return dirs, counts, point, face


def _optional_tables(tri_d, bvh, closed, neighbors, interior_boxes):
    """The tree (built when None) and the checked optional tables of visible_light_polygons."""
    if bvh is None:
        bvh = SceneBVH(tri_d)
    if closed is not None:
        closed = _index_tensor(closed, "closed", tri_d.shape[0])
    if neighbors is not None:
        neighbors = _index_tensor(neighbors, "neighbors", tri_d.shape[0], 3)
        if bool(((neighbors < -1) | (neighbors >= tri_d.shape[0])).any()):
            raise ValueError(f"neighbors values must be -1 or a face index in [0, {tri_d.shape[0]})")
    if interior_boxes is not None:
        interior_boxes = _box_table(interior_boxes)
    return bvh, closed, neighbors, interior_boxes


# Columns of beam_statistics (csrc/core/shadow_beams.h: BeamStat).
BEAM_STAT_COLUMNS = ("seconds", "candidates", "pieces", "cuts", "polygons")


def beam_statistics(triangles, emitter, points, normals, own_face, bvh=None, *, closed=None, neighbors=None,
                    interior_boxes=None, subtract: bool = True) -> dict:
    """What each shadow beam of :func:`visible_light_polygons` (same arguments) costs and does.

    For benchmarks (``benchmarks/bench_beam_categories.py``): the beams are made and traced
    as there, and their polygons dropped. Returns a dict of tensors ``[B]``: ``point``,
    ``light``, and per :data:`BEAM_STAT_COLUMNS` column: ``seconds`` (wall time of the
    beam on its thread), ``candidates`` (faces the scene BVH returned), ``pieces`` (what
    the engine received), ``cuts`` (cuts along occluder edges), ``polygons`` (light
    polygons kept, before the horizon clip).
    """
    tri, emitter, pts, nrm, own_face = _validate(triangles, emitter, points, normals, own_face, bvh)
    tri_d = tri.detach().contiguous()
    bvh, closed, neighbors, interior_boxes = _optional_tables(tri_d, bvh, closed, neighbors, interior_boxes)
    pts_d, nrm_d = pts.detach().contiguous(), nrm.detach().contiguous()
    rows, point, light = [], [], []
    for s0, p, n, o, beams in _set_up_chunks(tri_d, emitter, pts_d, nrm_d, own_face, interior_boxes,
                                             _POINTS_PER_TRACED_CHUNK):
        b_point, b_light, frame, window, hull, hull_size, near, far, _ = beams
        if b_point.shape[0] == 0:
            continue
        rows.append(bvh._tree.shadow_beam_statistics(tri_d, emitter, p, n, o, b_point, b_light, frame, window, hull,
                                                     hull_size, near, far, bool(subtract), closed, neighbors,
                                                     interior_boxes))
        point.append(b_point + s0)
        light.append(b_light)
    table = torch.cat(rows) if rows else torch.zeros(0, len(BEAM_STAT_COLUMNS), dtype=torch.float64)
    out = {"point": torch.cat(point) if point else torch.zeros(0, dtype=torch.int64),
           "light": torch.cat(light) if light else torch.zeros(0, dtype=torch.int64)}
    out.update({name: table[:, k] for k, name in enumerate(BEAM_STAT_COLUMNS)})
    return out
