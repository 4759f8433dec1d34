"""Analytic integrals over visible polygons, as autograd Functions with analytic backward.

Polygon area (paper Eq. 7) is the shoelace sum; its derivative with respect to vertex
``v_j`` is ``0.5 * (y_{j+1} - y_{j-1}, x_{j-1} - x_{j+1})``, so the backward pass is one
gather and costs the same as the forward pass. Both passes run in C++ (``torchvec::polygon_areas``
and ``torchvec::polygon_areas_backward``, one OpenMP pass each, no ``[V]`` index tensors) for
float64 CPU input; other dtypes, and the second derivative, use the torch formulation below.
"""

from __future__ import annotations

import torch

from . import _C  # noqa: F401  (registers torch.ops.torchvec)


def _native(vertices: torch.Tensor) -> bool:
    return vertices.dtype == torch.float64 and vertices.device.type == "cpu"


def _neighbours(vertices: torch.Tensor, offsets: torch.Tensor):
    """Next and previous vertex of every vertex, within its own polygon."""
    v_count = vertices.shape[0]
    counts = offsets[1:] - offsets[:-1]
    poly = torch.repeat_interleave(torch.arange(counts.shape[0], device=vertices.device), counts)
    idx = torch.arange(v_count, device=vertices.device)
    start = offsets[:-1][poly]
    n = counts[poly]
    nxt = start + (idx - start + 1) % n
    prv = start + (idx - start - 1) % n
    return poly, nxt, prv


class _PolygonAreas(torch.autograd.Function):
    @staticmethod
    def forward(ctx, vertices, offsets):
        ctx.save_for_backward(vertices, offsets)
        if _native(vertices):
            return torch.ops.torchvec.polygon_areas(vertices.contiguous(), offsets.to(torch.int64).contiguous())
        poly, nxt, _ = _neighbours(vertices, offsets)
        x, y = vertices[:, 0], vertices[:, 1]
        cross = x * y[nxt] - x[nxt] * y
        area = torch.zeros(offsets.shape[0] - 1, dtype=vertices.dtype, device=vertices.device)
        area.index_add_(0, poly, cross)
        return 0.5 * area

    @staticmethod
    def backward(ctx, grad_area):
        vertices, offsets = ctx.saved_tensors
        return _PolygonAreasBackward.apply(vertices, offsets, grad_area), None


class _PolygonAreasBackward(torch.autograd.Function):
    """d(area)/d(vertices) times the incoming gradient; itself differentiable (gradgradcheck)."""

    @staticmethod
    def forward(ctx, vertices, offsets, grad_area):
        ctx.save_for_backward(vertices, offsets, grad_area)
        if _native(vertices) and grad_area.dtype == torch.float64:
            return torch.ops.torchvec.polygon_areas_backward(
                vertices.contiguous(), offsets.to(torch.int64).contiguous(), grad_area.contiguous()
            )
        poly, nxt, prv = _neighbours(vertices, offsets)
        g = grad_area[poly]
        dx = 0.5 * (vertices[nxt, 1] - vertices[prv, 1])
        dy = 0.5 * (vertices[prv, 0] - vertices[nxt, 0])
        return torch.stack([g * dx, g * dy], dim=1)

    @staticmethod
    def backward(ctx, gg):
        vertices, offsets, grad_area = ctx.saved_tensors
        poly, nxt, prv = _neighbours(vertices, offsets)
        g = grad_area[poly]
        # out_x[j] = 0.5 g (y[n(j)] - y[p(j)]), out_y[j] = 0.5 g (x[p(j)] - x[n(j)])
        gv = torch.zeros_like(vertices)
        hx = 0.5 * g * gg[:, 0]
        hy = 0.5 * g * gg[:, 1]
        gv[:, 1].index_add_(0, nxt, hx)
        gv[:, 1].index_add_(0, prv, -hx)
        gv[:, 0].index_add_(0, prv, hy)
        gv[:, 0].index_add_(0, nxt, -hy)
        dx = 0.5 * (vertices[nxt, 1] - vertices[prv, 1])
        dy = 0.5 * (vertices[prv, 0] - vertices[nxt, 0])
        ggrad = torch.zeros_like(grad_area)
        ggrad.index_add_(0, poly, gg[:, 0] * dx + gg[:, 1] * dy)
        return gv, None, ggrad


def polygon_areas(vertices: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Signed areas ``[P]`` of ragged polygons (positive for counter-clockwise).

    Args:
        vertices: float ``[V, 2]``.
        offsets: int64 ``[P + 1]``; polygon ``k`` is ``vertices[offsets[k]:offsets[k+1]]``.

    Returns:
        ``[P]`` in the dtype of ``vertices``; differentiable twice (gradgradcheck).

    Raises:
        ValueError: offsets that do not rise from 0 to ``V`` without decreasing.
    """
    if offsets.shape[0] <= 1:
        return torch.zeros(0, dtype=vertices.dtype, device=vertices.device)
    if not _native(vertices):  # the C++ op checks its own offsets
        bad = bool(offsets[0] != 0) or bool(offsets[-1] != vertices.shape[0]) or bool((offsets[1:] < offsets[:-1]).any())
        if bad:
            raise ValueError(f"offsets must rise from 0 to the vertex count {vertices.shape[0]} without decreasing")
    return _PolygonAreas.apply(vertices, offsets)


@torch.library.register_fake("torchvec::polygon_areas")
def _polygon_areas_fake(vertices, offsets):
    return vertices.new_empty((offsets.shape[0] - 1,))


@torch.library.register_fake("torchvec::polygon_areas_backward")
def _polygon_areas_backward_fake(vertices, offsets, grad_areas):
    return torch.empty_like(vertices)
