"""Vertex provenance: the one place where its encoding is defined.

The C++ engine (``csrc/core/provenance.h`` mirrors these numbers) emits, for every
output polygon vertex, the record of what made it. Provenance is what turns the
discrete, fixed-point visibility answer back into differentiable float64 geometry:
every output vertex is either an input vertex, a window corner, or the crossing of
two *lines*, and every line is defined by the inputs alone.

Encoding: ``provenance`` is an int64 tensor ``[V, 7]``, one row per output vertex::

    col 0        kind
    cols 1..3    first item  (for CROSSING: line A = (type, a, b))
    cols 4..6    second item (for CROSSING: line B = (type, a, b)); else -1

Vertex kinds (col 0):

* ``TRIANGLE_VERTEX = 0``: vertex ``k`` (col 2) of input triangle ``i`` (col 1).
* ``WINDOW_CORNER = 1``: corner ``w`` (col 1) of the beam window.
* ``CROSSING = 2``: the intersection point of line A (cols 1..3) and line B (cols 4..6).

Line types (cols 1 and 4 of a CROSSING row):

* ``TRIANGLE_EDGE = 0``: ``(a, b) = (i, e)``, the edge of input triangle ``i`` from its
  vertex ``e`` to vertex ``(e + 1) % 3``, in the order the caller gave them.
* ``WINDOW_EDGE = 1``: ``a = w``, the window edge from corner ``w`` to ``(w + 1) % K``.
* ``PENETRATION = 2``: ``(a, b) = (i, k)``, the line where the depth planes of
  triangles ``i`` and ``k`` meet (only when penetrating triangles are split).
* ``GRID_X = 3`` / ``GRID_Y = 4``: ``a = n``, the pixel-grid line ``x = x0 + n * dx``
  (``y = y0 + n * dy``); used by renderers that cut visible polygons along pixels.
  The grid itself is the renderer's, so ``recompute_vertices`` needs it passed in.
* ``CELL_X = 5`` / ``CELL_Y = 6``: ``a = m``, the constant line ``x = m / 2**30``
  (``y = m / 2**30``), ``m`` a fixed-point coordinate of the beam. A big beam (32768
  triangles or more, inserted front to back) starts with its uncovered window split
  into cells along such lines, so that what stays uncovered is made of short pieces:
  they bound uncovered polygons, and the pieces of a partly hidden triangle that lay in
  different cells. Nothing depends on them, so they carry no gradient.

A line is turned into homogeneous coefficients ``l = (A, B, C)`` with
``A x + B y + C = 0``; a crossing is ``l_A x l_B`` dehomogenised. Everything here is
written with plain differentiable torch ops, so gradients flow from the vertices back to
the triangles and the window.
"""

from __future__ import annotations

import torch

TRIANGLE_VERTEX = 0
WINDOW_CORNER = 1
CROSSING = 2

TRIANGLE_EDGE = 0
WINDOW_EDGE = 1
PENETRATION = 2
GRID_X = 3
GRID_Y = 4
CELL_X = 5
CELL_Y = 6
CELL_SCALE = 2.0**-30  # window units per fixed-point unit of a CELL line

PROVENANCE_COLUMNS = 7


def _homogeneous(p: torch.Tensor) -> torch.Tensor:
    return torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)


def _line_through(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(_homogeneous(p), _homogeneous(q), dim=-1)


def depth_planes(triangles: torch.Tensor) -> torch.Tensor:
    """Depth plane ``z = a x + b y + c`` of each triangle as ``[N, 3]`` = (a, b, c).

    Solved from the three ``(x, y, depth)`` vertices; degenerate (zero projected area)
    triangles give non-finite coefficients, which the engine never asks for.
    """
    p = triangles
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    n = torch.linalg.cross(e1, e2, dim=-1)  # normal (nx, ny, nz); z = z0 - (nx dx + ny dy)/nz
    a = -n[:, 0] / n[:, 2]
    b = -n[:, 1] / n[:, 2]
    c = p[:, 0, 2] - a * p[:, 0, 0] - b * p[:, 0, 1]
    return torch.stack([a, b, c], dim=-1)


def _lines(kind_type, a, b, triangles, window, grid):
    """Homogeneous line coefficients [M, 3] for line records (type, a, b)."""
    dtype = triangles.dtype
    out = torch.zeros(kind_type.shape[0], 3, dtype=dtype, device=triangles.device)

    m = kind_type == TRIANGLE_EDGE
    if m.any():
        i, e = a[m], b[m]
        p = triangles[i, e, :2]
        q = triangles[i, (e + 1) % 3, :2]
        out = out.index_put((m.nonzero().squeeze(1),), _line_through(p, q))
    m = kind_type == WINDOW_EDGE
    if m.any():
        w = a[m]
        k = window.shape[0]
        out = out.index_put((m.nonzero().squeeze(1),), _line_through(window[w], window[(w + 1) % k]))
    m = kind_type == PENETRATION
    if m.any():
        planes = depth_planes(triangles)
        d = planes[a[m]] - planes[b[m]]  # (a_i - a_k) x + (b_i - b_k) y + (c_i - c_k) = 0
        out = out.index_put((m.nonzero().squeeze(1),), d)
    # Axis-parallel lines x = coord (axis 0) or y = coord (axis 1), constants.
    for t, axis in ((GRID_X, 0), (GRID_Y, 1), (CELL_X, 0), (CELL_Y, 1)):
        m = kind_type == t
        if m.any():
            if t in (CELL_X, CELL_Y):
                coord = a[m].to(dtype) * CELL_SCALE
            elif grid is None:
                raise ValueError("provenance holds pixel-grid lines: pass grid=(x0, y0, dx, dy)")
            else:
                coord = grid[axis] + a[m].to(dtype) * grid[2 + axis]
            coeff = torch.zeros(coord.shape[0], 3, dtype=dtype, device=triangles.device)
            coeff[:, axis] = 1.0
            coeff[:, 2] = -coord
            out = out.index_put((m.nonzero().squeeze(1),), coeff)
    return out


def recompute_vertices(
    provenance: torch.Tensor,
    triangles: torch.Tensor,
    window: torch.Tensor,
    grid: tuple[float, float, float, float] | None = None,
) -> torch.Tensor:
    """Recompute output vertices ``[V, 2]`` from provenance, differentiably.

    Args:
        provenance: int64 ``[V, 7]`` as documented in this module.
        triangles: ``[N, 3, 3]`` the triangles given to the engine (any float dtype; use
            float64 for gradients).
        window: ``[K, 2]`` the window given to the engine.
        grid: ``(x0, y0, dx, dy)`` when the provenance holds pixel-grid lines.

    Returns:
        ``[V, 2]`` vertices in the dtype of ``triangles``; gradients reach ``triangles``
        and ``window``.
    """
    prov = provenance
    dtype = triangles.dtype
    window = window.to(dtype)
    out = torch.zeros(prov.shape[0], 2, dtype=dtype, device=triangles.device)
    kind = prov[:, 0]

    m = kind == TRIANGLE_VERTEX
    if m.any():
        out = out.index_put((m.nonzero().squeeze(1),), triangles[prov[m, 1], prov[m, 2], :2])
    m = kind == WINDOW_CORNER
    if m.any():
        out = out.index_put((m.nonzero().squeeze(1),), window[prov[m, 1]])
    m = kind == CROSSING
    if m.any():
        rows = prov[m]
        la = _lines(rows[:, 1], rows[:, 2], rows[:, 3], triangles, window, grid)
        lb = _lines(rows[:, 4], rows[:, 5], rows[:, 6], triangles, window, grid)
        h = torch.linalg.cross(la, lb, dim=-1)
        out = out.index_put((m.nonzero().squeeze(1),), h[:, :2] / h[:, 2:3])
    return out
