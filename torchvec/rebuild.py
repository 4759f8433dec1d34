"""Polygon vertices rebuilt from provenance by a fused C++ kernel, with an analytic backward.

``rebuild_vertices`` computes what ``torchvec.provenance.recompute_vertices`` computes (the
same formulas, the same float64 values) but per vertex in one OpenMP pass, without the many
``[V, 3]`` intermediates of the torch version, which at millions of vertices dominate the
renderer's memory and time (paper §5.5: only the geometry given the topology is
differentiated). Its backward (``torchvec::rebuild_vertices_backward``) chains dL/dvertex
through the crossing ``l_A x l_B`` and each line's definition (triangle edge, window edge,
penetration line of two depth planes; grid lines are constants) into dL/dtriangles and
dL/dwindow. It gathers into each triangle from the vertices that name it, in vertex order,
so gradients are bit-identical for any thread count.

Second derivatives (e.g. ``torch.autograd.functional.jvp``, which differentiates the
backward) are taken through the torch version, ``recompute_vertices``: exact but with its
memory cost, and only when asked for.
"""

from __future__ import annotations

import torch

from . import _C  # noqa: F401  (registers torch.ops.torchvec)
from .provenance import PROVENANCE_COLUMNS, recompute_vertices

__all__ = ["rebuild_vertices"]


def _grid_list(grid):
    if grid is None:
        return None
    values = [float(g) for g in grid]
    if len(values) != 4:
        raise ValueError(f"grid must be (x0, y0, dx, dy), got {len(values)} numbers")
    return values


class _RebuildVertices(torch.autograd.Function):
    @staticmethod
    def forward(ctx, triangles, window, provenance, grid):
        ctx.save_for_backward(triangles, window, provenance)
        ctx.grid = grid
        return torch.ops.torchvec.rebuild_vertices(provenance, triangles, window, grid)

    @staticmethod
    def backward(ctx, grad_vertices):
        triangles, window, provenance = ctx.saved_tensors
        grad_tri, grad_win = _RebuildVerticesBackward.apply(grad_vertices, triangles, window, provenance, ctx.grid)
        return grad_tri, grad_win, None, None


class _RebuildVerticesBackward(torch.autograd.Function):
    """dL/d(triangles, window) from dL/dvertices; differentiable once more through the oracle."""

    @staticmethod
    def forward(ctx, grad_vertices, triangles, window, provenance, grid):
        ctx.save_for_backward(grad_vertices, triangles, window, provenance)
        ctx.grid = grid
        return torch.ops.torchvec.rebuild_vertices_backward(
            grad_vertices.contiguous(), provenance, triangles, window, grid
        )

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gg_tri, gg_win):
        grad_vertices, triangles, window, provenance = ctx.saved_tensors
        # The backward is linear in grad_vertices, bilinear with the Jacobian: rebuild the
        # Jacobian-vector products through the torch version (plain differentiable ops).
        with torch.enable_grad():
            g, t, w = (x.detach().requires_grad_() for x in (grad_vertices, triangles, window))
            v = recompute_vertices(provenance, t, w, grid=ctx.grid)
            if not v.requires_grad:  # no vertex depends on them (e.g. no rows): nothing flows
                return None, None, None, None, None
            gt, gw = torch.autograd.grad(v, (t, w), g, create_graph=True, allow_unused=True, materialize_grads=True)
            s = v.new_zeros(())
            if gg_tri is not None:
                s = s + (gt * gg_tri).sum()
            if gg_win is not None:
                s = s + (gw * gg_win).sum()
            if not s.requires_grad:
                return None, None, None, None, None
            dg, dt, dw = torch.autograd.grad(s, (g, t, w), allow_unused=True, materialize_grads=True)
        return dg, dt, dw, None, None


def rebuild_vertices(
    provenance: torch.Tensor,
    triangles: torch.Tensor,
    window: torch.Tensor,
    grid: tuple[float, float, float, float] | None = None,
) -> torch.Tensor:
    """Output vertices ``[V, 2]`` rebuilt from provenance, differentiably (fused C++ kernel).

    The same function as :func:`torchvec.provenance.recompute_vertices` (same formulas,
    values equal to rounding), computed in float64 with a lean analytic backward.

    Args:
        provenance: int64 ``[V, 7]`` as documented in :mod:`torchvec.provenance`.
        triangles: float ``[N, 3, 3]`` ``(x, y, depth)`` per vertex, as given to the engine.
        window: float ``[K, 2]`` the window given to the engine.
        grid: ``(x0, y0, dx, dy)`` when the provenance holds pixel-grid lines (constants,
            no gradient).

    Returns:
        ``[V, 2]`` vertices in the dtype of ``triangles`` (computed in float64); gradients
        reach ``triangles`` and ``window``. Crossings of parallel lines give inf/NaN, as in
        the torch version.

    Raises:
        TypeError: a non-tensor argument, or provenance that is not int64 / coordinates
            that are not floating point.
        ValueError: a wrong shape, or a provenance row naming a triangle, edge, corner or
            line that does not exist (the message gives the row), or grid lines without
            ``grid``.
    """
    for name, x in (("provenance", provenance), ("triangles", triangles), ("window", window)):
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if x.device.type != "cpu":
            raise ValueError(f"{name} must be on the CPU, got device {x.device}")
    if provenance.dtype != torch.int64:
        raise TypeError(f"provenance must have dtype int64, got {provenance.dtype}")
    if provenance.dim() != 2 or provenance.shape[1] != PROVENANCE_COLUMNS:
        raise ValueError(f"provenance must have shape [V, {PROVENANCE_COLUMNS}], got {list(provenance.shape)}")
    for name, x, shape in (("triangles", triangles, "[N, 3, 3]"), ("window", window, "[K, 2]")):
        if not x.dtype.is_floating_point:
            raise TypeError(f"{name} must be a floating point tensor, got dtype {x.dtype}")
    if triangles.dim() != 3 or tuple(triangles.shape[1:]) != (3, 3):
        raise ValueError(f"triangles must have shape [N, 3, 3], got {list(triangles.shape)}")
    if window.dim() != 2 or window.shape[1] != 2 or window.shape[0] < 1:
        raise ValueError(f"window must have shape [K, 2], got {list(window.shape)}")
    out_dtype = triangles.dtype
    tri = triangles.to(torch.float64).contiguous()
    win = window.to(torch.float64).contiguous()
    verts = _RebuildVertices.apply(tri, win, provenance.contiguous(), _grid_list(grid))
    return verts.to(out_dtype)


@torch.library.register_fake("torchvec::rebuild_vertices")
def _rebuild_vertices_fake(provenance, triangles, window, grid):
    return triangles.new_empty((provenance.shape[0], 2))


@torch.library.register_fake("torchvec::rebuild_vertices_backward")
def _rebuild_vertices_backward_fake(grad_vertices, provenance, triangles, window, grid):
    return torch.empty_like(triangles), torch.empty_like(window)
