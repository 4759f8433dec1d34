"""A torch spelling of the shadow-beam direction rebuild (csrc/core/shadow_directions.h):
differentiable by autograd to any order. ``torchvec.shadow_beams._ShadowDirections`` runs
the C++ pass and its analytic backward; its backward falls back to this one where a
derivative of the backward is wanted (``create_graph=True``: a jvp by the double-vjp trick,
``torch.autograd.functional.jvp``, second derivatives), since the C++ backward is not
differentiable. Tests compare the C++ pass with it.

``t`` is the table of ``torchvec.shadow_beams._run_engine`` (keys ``point``, ``frame``,
``window``, ``hull``, ``near``, ``pieces``, ``piece_beam``).
"""

from __future__ import annotations

import torch

from .provenance import CROSSING, TRIANGLE_VERTEX, WINDOW_CORNER

__all__ = ["piece_directions", "window_directions", "rebuild"]


def piece_directions(tri, pts, t) -> torch.Tensor:
    """``[Q, 3, 3]`` direction from the beam's point to each piece vertex (differentiable)."""
    pieces, beam = t["pieces"], t["piece_beam"]
    p = pts[t["point"][beam]].unsqueeze(1)
    face = pieces[:, 0:1].expand(-1, 3)
    a, b = pieces[:, 1::2], pieces[:, 2::2]
    da = tri[face, a] - p
    db = tri[face, b] - p
    axis = t["frame"][beam, 2].unsqueeze(1)
    za, zb = (da * axis).sum(-1), (db * axis).sum(-1)
    corner = a == b
    # Safe where(): the unselected branch must stay finite or its zero gradient turns NaN.
    num = torch.where(corner, torch.zeros_like(za), t["near"][beam].unsqueeze(1) - za)
    den = torch.where(corner, torch.ones_like(za), zb - za)
    return da + (num / den).unsqueeze(-1) * (db - da)


def window_directions(t) -> torch.Tensor:
    """``[B, K, 3]`` constant directions of the window corners (CCW from the point)."""
    frame, win, hull = t["frame"], t["window"], t["hull"]
    cx, cy, hx, hy = win.unbind(1)
    x = cx[:, None] + hull[..., 0] * hx[:, None]
    y = cy[:, None] + hull[..., 1] * hy[:, None]
    return frame[:, None, 2] + x[..., None] * frame[:, None, 0] + y[..., None] * frame[:, None, 1]


def rebuild(prov, vbeam, piece_dirs, win_dirs, tri, pts, t, keep=None, sines=None) -> torch.Tensor:
    """Vertex directions ``[V, 3]`` from provenance (rows outside ``keep`` are left zero).

    ``sines``, when a list, receives float64 ``[V]``: the sine of the angle between the two
    planes of each crossing (1 for other rows), constant.
    """
    out = torch.zeros(prov.shape[0], 3, dtype=torch.float64)
    if sines is not None:
        sines.append(torch.ones(prov.shape[0], dtype=torch.float64))
    kind = prov[:, 0]
    sel = torch.ones_like(kind, dtype=torch.bool) if keep is None else keep
    m = sel & (kind == TRIANGLE_VERTEX)
    if m.any():
        out = out.index_put((m.nonzero().squeeze(1),), piece_dirs[prov[m, 1], prov[m, 2]])
    m = sel & (kind == WINDOW_CORNER)
    if m.any():
        out = out.index_put((m.nonzero().squeeze(1),), win_dirs[vbeam[m], prov[m, 1]])
    m = sel & (kind == CROSSING)
    if m.any():
        from .shadow_beams import _plane_normals  # (shadow_beams imports this module)

        rows, vb = prov[m], vbeam[m]
        ma = _plane_normals(rows[:, 1], rows[:, 2], rows[:, 3], vb, piece_dirs, win_dirs, tri, pts, t)
        mb = _plane_normals(rows[:, 4], rows[:, 5], rows[:, 6], vb, piece_dirs, win_dirs, tri, pts, t)
        d = torch.linalg.cross(ma, mb, dim=-1)
        sign = torch.where((d.detach() * t["frame"][vb, 2]).sum(-1) < 0, -1.0, 1.0).to(torch.float64)
        out = out.index_put((m.nonzero().squeeze(1),), d * sign.unsqueeze(1))
        if sines is not None:
            with torch.no_grad():
                norms = torch.linalg.vector_norm(ma, dim=-1) * torch.linalg.vector_norm(mb, dim=-1)
                sines[0][m] = torch.linalg.vector_norm(d, dim=-1) / norms
    return out
