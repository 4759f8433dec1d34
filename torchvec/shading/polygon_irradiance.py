"""Horizon clipping and the analytic irradiance of spherical polygons (paper Eq. 10).

This is the Lambertian half of area-light shading (paper §5.2) and the integrator that the
LTC specular term (paper Eq. 14) applies to a transformed polygon. It is pure PyTorch, and
works without the C++ engine; where the engine is built, the vector form factor (the
renderer's Lambertian term) runs its float64 CPU forward and backward in C++
(``csrc/core/vector_irradiance.h``: the same formulas, one pass each).

The integral is Lambert's contour formula (Baum et al. 1989; paper Eq. 10):

    E(Q) = 1/(2π) Σ_j acos(<q̂_j, q̂_{j+1}>) <normalize(q_j × q_{j+1}), ẑ>,

the clamped-cosine (projected) solid angle of the horizon-clipped polygon divided by π, so a
polygon covering the whole upper hemisphere gives 1. Each edge term is evaluated as
``(q̂_j × q̂_{j+1})_z · θ/sin θ`` with θ = atan2(|q̂_j × q̂_{j+1}|, <q̂_j, q̂_{j+1}>): this is
the same quantity, but smooth for tiny edges (θ/sin θ → 1) where normalising the cross
product is ill-conditioned, and accurate near θ = π where acos loses digits.
"""

from __future__ import annotations

import math

import torch

try:  # the C++ kernels for float64 CPU input; the subpackage works without them (pure torch)
    from .. import _C  # noqa: F401  (registers torch.ops.torchvec)

    _HAVE_KERNELS = True
except ImportError:
    _HAVE_KERNELS = False

__all__ = ["clip_polygon_to_horizon", "polygon_irradiance", "vector_irradiance"]

_INV_TWO_PI = 1.0 / (2.0 * math.pi)

# Taylor series, used below the thresholds where the closed forms lose accuracy:
#   g(θ) = θ / sin θ                       = 1 + θ²/6 + 7θ⁴/360 + ...
#   k(θ) = g'(θ) / sin θ = (sin θ − θ cos θ) / sin³ θ = 1/3 + 2θ²/15 + 2θ⁴/63 + 4θ⁶/675 + ...
# g is a plain quotient and only needs a guard at θ = 0; k cancels catastrophically
# (relative error ~ eps/θ²), so its series is used up to θ = 0.1 (truncation < 1e-11).
_G_SERIES_BELOW = 1e-3
_K_SERIES_BELOW = 0.1


def _native(vertices: torch.Tensor) -> bool:
    """Whether the C++ kernels take these vertices (float64 on the CPU)."""
    return _HAVE_KERNELS and vertices.dtype == torch.float64 and vertices.device.type == "cpu"


def next_vertex(offsets: torch.Tensor, num_vertices: int) -> torch.Tensor:
    """The next vertex (cyclic within its polygon) of every vertex of ragged polygons
    stored polygon by polygon (polygon k is ``offsets[k]:offsets[k + 1]``)."""
    counts = offsets[1:] - offsets[:-1]
    nxt = torch.arange(1, num_vertices + 1, device=offsets.device)
    nonempty = counts > 0
    nxt[offsets[1:][nonempty] - 1] = offsets[:-1][nonempty]  # last vertex closes the loop
    return nxt


def _polygon_index(offsets: torch.Tensor, num_vertices: int):
    """Polygon id and next vertex (cyclic within its polygon) of every vertex."""
    counts = offsets[1:] - offsets[:-1]
    poly = torch.repeat_interleave(torch.arange(counts.shape[0], device=offsets.device), counts,
                                   output_size=num_vertices)
    return poly, next_vertex(offsets, num_vertices)


def _as_ragged(vertices: torch.Tensor, offsets: torch.Tensor | None):
    """Normalise the three accepted layouts to flat ``[V, 3]`` + ``[P + 1]`` offsets.

    Returns (flat vertices, offsets, layout), layout being "single" ([n, 3], no offsets),
    "batched" ([B, n, 3]) or "ragged" ([V, 3] with offsets).
    """
    if vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have a last dimension of 3, got {tuple(vertices.shape)}")
    if offsets is not None:
        if vertices.dim() != 2:
            raise ValueError("with offsets, vertices must be flat [V, 3]")
        offsets = torch.as_tensor(offsets, device=vertices.device, dtype=torch.long)
        if offsets.dim() != 1 or offsets.numel() < 1 or int(offsets[-1]) != vertices.shape[0]:
            raise ValueError("offsets must be [P + 1] with offsets[-1] == V")
        return vertices, offsets, "ragged"
    if vertices.dim() == 2:
        n = vertices.shape[0]
        return vertices, torch.tensor([0, n], device=vertices.device), "single"
    if vertices.dim() == 3:
        b, n = vertices.shape[:2]
        offsets = torch.arange(b + 1, device=vertices.device) * n
        return vertices.reshape(b * n, 3), offsets, "batched"
    raise ValueError(f"vertices must be [n, 3], [B, n, 3] or flat [V, 3] with offsets, "
                     f"got {tuple(vertices.shape)}")


def _clip_plan(side: torch.Tensor, offsets: torch.Tensor):
    """Sutherland–Hodgman of ragged polygons against ``side >= 0``, vectorised over all of
    them (``side [V]`` linear in the vertex, e.g. its height over the horizon): which input
    vertices are kept, which edges cross, and where everything goes.

    Returns ``keep`` (vertices kept), ``cut`` (vertices whose edge to the next one crosses),
    ``cut_next`` (those next vertices), ``slots`` (output row of each kept vertex, then of
    each crossing) and the output offsets. A vertex on the plane counts as inside; an edge
    is crossed only when its ends are strictly on opposite sides, so a vertex on the plane
    is never emitted twice.
    """
    nxt = next_vertex(offsets, side.shape[0])
    sa, sb = side, side[nxt]
    inside = sa >= 0
    crosses = ((sa > 0) & (sb < 0)) | ((sa < 0) & (sb > 0))
    emit = inside.long() + crosses.long()
    end = torch.cumsum(emit, 0)
    pos = end - emit  # first output slot of each input vertex
    keep = inside.nonzero().squeeze(1)
    cut = crosses.nonzero().squeeze(1)
    slots = torch.cat([pos[keep], pos[cut] + inside[cut].long()])
    # Vertices are stored polygon by polygon, so the output boundaries are the running
    # output count at the input boundaries.
    return keep, cut, nxt[cut], slots, torch.cat([end.new_zeros(1), end])[offsets]


def _clip_ragged(vertices: torch.Tensor, offsets: torch.Tensor):
    """Sutherland–Hodgman against the plane z = 0, vectorised over all polygons."""
    if vertices.shape[0] == 0:
        return vertices, offsets
    if not bool((vertices[:, 2] < 0).any()):
        return vertices, offsets  # nothing below the horizon (e.g. clipped already)
    keep, cut, cut_next, slots, out_offsets = _clip_plan(vertices[:, 2], offsets)
    # The crossing point of the chord a→b with z = 0. Its direction lies on the great arc
    # a→b, so this is exact for spherical polygons whatever the vertex lengths, and for
    # planar polygons it is the true edge point. za and zb have opposite signs, so zb − za
    # does not cancel.
    ca, cb = vertices[cut], vertices[cut_next]
    za_c, zb_c = ca[:, 2:3], cb[:, 2:3]
    hit_xy = (zb_c * ca[:, :2] - za_c * cb[:, :2]) / (zb_c - za_c)
    hit = torch.cat([hit_xy, torch.zeros_like(hit_xy[:, :1])], dim=1)
    values = torch.cat([vertices[keep], hit])
    out = vertices.new_zeros((slots.shape[0], 3)).index_copy(0, slots, values)
    return out, out_offsets


def clip_polygon_to_horizon(vertices: torch.Tensor, offsets: torch.Tensor | None = None):
    """Clip spherical (or planar) polygons to the upper hemisphere z ≥ 0.

    Args:
        vertices: one of
            ``[n, 3]``: a single polygon;
            ``[B, n, 3]``: B polygons with n vertices each;
            ``[V, 3]`` with ``offsets``: ragged polygons, polygon k is
            ``vertices[offsets[k]:offsets[k+1]]``.
            Vertices are directions (any non-zero length) or points relative to the
            shading point, in the local frame.
        offsets: ``[P + 1]`` int64, only for the ragged layout.

    Returns:
        For ``[n, 3]``: the clipped polygon ``[m, 3]`` (m = 0 when it is entirely below).
        Otherwise ``(clipped_vertices [V', 3], clipped_offsets [P + 1])``, flat and ragged
        (a batched input also comes back ragged, since clipping changes vertex counts).
        Differentiable by autograd: a kept vertex is passed through and a crossing point
        is the chord interpolation (z_b·a − z_a·b)/(z_b − z_a). When no vertex is below the
        horizon the inputs themselves are returned (no copy).

    Convention:
        Local shading frame, normal = +z; "above the horizon" is z ≥ 0 and a vertex exactly
        on the horizon is kept. Vertex order (and so the orientation) is preserved. The
        polygon is the region bounded by its edges' shorter great arcs; it must lie within
        an open hemisphere (true for any planar polygon not through the shading point),
        which is what makes clipping each edge, then closing along the horizon, exact.
    """
    flat, offs, layout = _as_ragged(vertices, offsets)
    out, out_offsets = _clip_ragged(flat, offs)
    if layout == "single":
        return out
    return out, out_offsets


def _edge_geometry(a: torch.Tensor, b: torch.Tensor):
    """Per edge a -> b: |a|, |b|, â, b̂, c = â × b̂, sin θ = |c|, cos θ, θ, the floored sin θ,
    θ² and g(θ) = θ/sin θ (series near 0)."""
    tiny = torch.finfo(a.dtype).tiny
    la = torch.linalg.vector_norm(a, dim=1, keepdim=True).clamp_min(tiny ** 0.25)
    lb = torch.linalg.vector_norm(b, dim=1, keepdim=True).clamp_min(tiny ** 0.25)
    ua, ub = a / la, b / lb
    c = torch.cross(ua, ub, dim=1)
    sin = torch.linalg.vector_norm(c, dim=1)
    cos = (ua * ub).sum(dim=1)
    theta = torch.atan2(sin, cos)
    # Floor so that k ~ 1/sin³ cannot overflow even in float32.
    sin_safe = sin.clamp_min(tiny ** (1.0 / 3.0))
    t2 = theta * theta
    g = torch.where(theta < _G_SERIES_BELOW, 1.0 + t2 * (1.0 / 6.0 + t2 * (7.0 / 360.0)),
                    theta / sin_safe)
    return la, lb, ua, ub, c, sin, cos, theta, sin_safe, t2, g


def _k_of_theta(sin, cos, theta, sin_safe, t2):
    """k(θ) = g'(θ) / sin θ, by its series below _K_SERIES_BELOW (the closed form cancels)."""
    k_series = 1.0 / 3.0 + t2 * (2.0 / 15.0 + t2 * (2.0 / 63.0 + t2 * (4.0 / 675.0)))
    k_closed = (sin - theta * cos) / sin_safe ** 3
    return torch.where(theta < _K_SERIES_BELOW, k_series, k_closed)


def _edge_terms(a: torch.Tensor, b: torch.Tensor, with_grad: bool):
    """Edge integral f(a, b) = (â × b̂)_z · θ/sin θ, and optionally df/da, df/db.

    Derivation (with â = a/|a|, c = â × b̂, sin θ = |c|, θ = atan2(|c|, â·b̂)):
        g(θ) = θ/sin θ, k(θ) = g'(θ)/sin θ, ∂θ/∂a = −(c × â)/(|a| sin θ)
        ∂f/∂a = (1/|a|) [ g (b̂ × ẑ) − c_z (k (c × â) + g â) ]
        ∂f/∂b = (1/|b|) [ g (ẑ × â) + c_z (k (c × b̂) − g b̂) ]
    Both are orthogonal to their vertex (f is scale invariant) and bounded as θ → 0
    (k → 1/3). As θ → π the edge's great circle is undefined and g, k blow up; sin θ is
    floored so the result stays finite (an exactly antipodal pair has c = 0 and gives 0).
    """
    la, lb, ua, ub, c, sin, cos, theta, sin_safe, t2, g = _edge_geometry(a, b)
    f = c[:, 2] * g
    if not with_grad:
        return f, None, None
    k = _k_of_theta(sin, cos, theta, sin_safe, t2)
    zeros = torch.zeros_like(ua[:, 0])
    b_cross_z = torch.stack([ub[:, 1], -ub[:, 0], zeros], dim=1)
    z_cross_a = torch.stack([-ua[:, 1], ua[:, 0], zeros], dim=1)
    cz, g1, k1 = c[:, 2:3], g.unsqueeze(1), k.unsqueeze(1)
    dfa = (g1 * b_cross_z - cz * (k1 * torch.cross(c, ua, dim=1) + g1 * ua)) / la
    dfb = (g1 * z_cross_a + cz * (k1 * torch.cross(c, ub, dim=1) - g1 * ub)) / lb
    return f, dfa, dfb


class _PolygonIrradiance(torch.autograd.Function):
    """Eq. 10 on already-clipped ragged polygons, with the analytic vertex gradient.

    The backward is written with differentiable torch ops, so a second derivative
    (create_graph=True) is available through autograd of the backward.
    """

    @staticmethod
    def forward(ctx, vertices, offsets):
        num_polygons = offsets.shape[0] - 1
        out = vertices.new_zeros(num_polygons)
        ctx.save_for_backward(vertices, offsets)
        if vertices.shape[0] == 0:
            return out
        poly, nxt = _polygon_index(offsets, vertices.shape[0])
        f, _, _ = _edge_terms(vertices, vertices[nxt], with_grad=False)
        return out.index_add_(0, poly, f) * _INV_TWO_PI

    @staticmethod
    def backward(ctx, grad_out):
        vertices, offsets = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None
        if vertices.shape[0] == 0:
            return torch.zeros_like(vertices), None
        poly, nxt = _polygon_index(offsets, vertices.shape[0])
        _, dfa, dfb = _edge_terms(vertices, vertices[nxt], with_grad=True)
        gv = (grad_out * _INV_TWO_PI)[poly].unsqueeze(1)
        # Vertex j is the start of edge j and the end of the edge that ends at nxt == j.
        grad = (gv * dfa).index_add(0, nxt, gv * dfb)
        return grad, None


class _VectorIrradiance(torch.autograd.Function):
    """The vector form factor of already-clipped ragged polygons, with the analytic vertex
    gradient: _PolygonIrradiance's, with the upstream gradient G (a vector per polygon)
    in place of ẑ. For f_e = (c·e) g, ∂f_e/∂a = (1/|a|) [g (b̂ × e) − (c·e)(k (c × â) + g â)]
    is linear in e, so Σ_e G_e ∂f_e/∂a is that expression with e = G (and likewise for b)."""

    @staticmethod
    def forward(ctx, vertices, offsets):
        num_polygons = offsets.shape[0] - 1
        ctx.save_for_backward(vertices, offsets)
        if _native(vertices):
            return torch.ops.torchvec.vector_irradiance(vertices.contiguous(), offsets.to(torch.int64).contiguous())
        out = vertices.new_zeros(num_polygons, 3)
        if vertices.shape[0] == 0:
            return out
        poly, nxt = _polygon_index(offsets, vertices.shape[0])
        _, _, _, _, c, _, _, _, _, _, g = _edge_geometry(vertices, vertices[nxt])
        return out.index_add_(0, poly, c * g.unsqueeze(1)) * _INV_TWO_PI

    @staticmethod
    def backward(ctx, grad_out):
        vertices, offsets = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None
        if vertices.shape[0] == 0:
            return torch.zeros_like(vertices), None
        # The C++ pass is not differentiable: a second derivative (grad mode on here, as
        # under create_graph=True) takes the torch formulation below.
        if _native(vertices) and grad_out.dtype == torch.float64 and not torch.is_grad_enabled():
            return torch.ops.torchvec.vector_irradiance_backward(
                vertices.contiguous(), offsets.to(torch.int64).contiguous(), grad_out.contiguous()), None
        poly, nxt = _polygon_index(offsets, vertices.shape[0])
        la, lb, ua, ub, c, sin, cos, theta, sin_safe, t2, g = _edge_geometry(vertices, vertices[nxt])
        k = _k_of_theta(sin, cos, theta, sin_safe, t2).unsqueeze(1)
        e = (grad_out * _INV_TWO_PI)[poly]  # [E, 3]: each edge's upstream gradient
        ce, g1 = (c * e).sum(1, keepdim=True), g.unsqueeze(1)
        dfa = (g1 * torch.cross(ub, e, dim=1) - ce * (k * torch.cross(c, ua, dim=1) + g1 * ua)) / la
        dfb = (g1 * torch.cross(e, ua, dim=1) + ce * (k * torch.cross(c, ub, dim=1) - g1 * ub)) / lb
        # Vertex j is the start of edge j and the end of the edge that ends at nxt == j.
        return dfa.index_add(0, nxt, dfb), None


def vector_irradiance(vertices: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Vector form factor ``[P, 3]`` of ragged spherical polygons already clipped to the
    horizon: F = (1/2π) Σ_j θ_j normalize(q_j × q_{j+1}), whose z component is
    :func:`polygon_irradiance` with ``clip=False``. Lambert's formula is linear in the
    normal, so ``n · F`` is the form factor for any unit normal n above which the whole
    polygon lies (torchvec.direct shades faceted pixels this way); one pass gives all three
    components, value and gradient (same sign convention as polygon_irradiance).

    Args:
        vertices: flat ``[V, 3]`` directions (any non-zero length), local frame.
        offsets: ``[P + 1]`` int64 polygon boundaries.
    """
    flat, offs, layout = _as_ragged(vertices, offsets)
    if layout != "ragged":
        raise ValueError("vector_irradiance takes flat [V, 3] vertices with offsets")
    return _VectorIrradiance.apply(flat, offs)


def polygon_irradiance(vertices: torch.Tensor, offsets: torch.Tensor | None = None,
                       clip: bool = True) -> torch.Tensor:
    """Form factor (clamped-cosine integral / π) of spherical polygons, paper Eq. 10.

    E(Q) = (1/π) ∫_Q max(0, <ω, ẑ>) dω, evaluated in closed form over the polygon's edges.

    Args:
        vertices: ``[n, 3]`` (one polygon), ``[B, n, 3]`` (B polygons), or flat ``[V, 3]``
            with ``offsets`` (ragged). Directions or points relative to the shading point,
            local frame, any non-zero length (only directions matter).
        offsets: ``[P + 1]`` int64 polygon boundaries, ragged layout only.
        clip: clip to the horizon z ≥ 0 first (default). With ``clip=False`` the result is
            the integral of the unclamped cosine; use it only for polygons already clipped.

    Returns:
        ``[]`` for a single polygon, ``[B]`` or ``[P]`` otherwise; same dtype as vertices.
        Differentiable w.r.t. vertices: the integral has an analytic backward; the horizon
        clip (if any) is differentiated by autograd.

    Convention:
        Local shading frame with the normal along +z. The result is signed: positive when
        the vertices turn counter-clockwise about the outward direction (right-hand rule,
        thumb pointing from the shading point through the polygon), i.e. clockwise as seen
        from the shading point; reversing the order negates it. So a light triangle wound
        counter-clockwise seen from its front (normal (v1 − v0) × (v2 − v0), the Mitsuba /
        OpenGL convention) gives a NEGATIVE value at a point in front of it: a one-sided
        emitter's contribution is max(0, −E), a two-sided one's |E|. A whole upper hemisphere
        (e.g. vertices (1,0,0), (0,1,0), (−1,0,0), (0,−1,0)) gives 1, a polygon entirely
        below the horizon gives 0. Polygons must lie within an open hemisphere (see
        ``clip_polygon_to_horizon``); an edge whose ends are nearly antipodal has an
        ill-defined great circle and an ill-conditioned (finite) result.
    """
    flat, offs, layout = _as_ragged(vertices, offsets)
    if clip:
        flat, offs = _clip_ragged(flat, offs)
    out = _PolygonIrradiance.apply(flat, offs)
    return out[0] if layout == "single" else out


if _HAVE_KERNELS:

    @torch.library.register_fake("torchvec::vector_irradiance")
    def _vector_irradiance_fake(vertices, offsets):
        return vertices.new_empty((offsets.shape[0] - 1, 3))

    @torch.library.register_fake("torchvec::vector_irradiance_backward")
    def _vector_irradiance_backward_fake(vertices, offsets, grad_out):
        return torch.empty_like(vertices)
