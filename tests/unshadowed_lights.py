"""Test helper: the ``visible_light_polygons`` contract without any occlusion.

Every front-facing emitter triangle, seen from every shading point, is one light polygon
(its three vertices minus the point, in their winding order, which is counter-clockwise
seen from a point on the front side), clipped to the point's horizon as the contract says
(``clip_polygon_to_horizon`` in a frame of the normal, and back). Lets the pixel
integration of ``torchvec.direct`` be tested against unshadowed closed forms independently
of the shadow beams.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch

from test_shadow_beams import _frame
from torchvec.shading import clip_polygon_to_horizon


def _clip_to_horizons(directions, offsets, normals):
    """Ragged world directions (3 per polygon) clipped to z >= 0 of each polygon's frame
    (test_shadow_beams._frame of normals [P, 3]), returned in world space."""
    frame = _frame(normals)  # [P, 3, 3]
    vpoly = torch.arange(normals.shape[0]).repeat_interleave(3)
    local = torch.einsum("vij,vj->vi", frame[vpoly], directions)
    clipped, out_offsets = clip_polygon_to_horizon(local, offsets)
    counts = out_offsets[1:] - out_offsets[:-1]
    vpoly = torch.arange(normals.shape[0]).repeat_interleave(counts)
    return torch.einsum("vji,vj->vi", frame[vpoly], clipped), out_offsets, counts


def visible_light_polygons(triangles, emitter, points, normals, own_face, bvh=None):
    faces = (emitter >= 0).nonzero().squeeze(1)
    tri = triangles[faces]  # [L, 3, 3]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
    rel = tri.unsqueeze(0) - points[:, None, None, :]  # [S, L, 3, 3]
    front = (n.unsqueeze(0) * (points[:, None, :] - tri[None, :, 0])).sum(-1) > 0  # [S, L]
    front &= faces.unsqueeze(0) != own_face.unsqueeze(1)
    s, l = front.nonzero(as_tuple=True)
    directions = rel[s, l].reshape(-1, 3).to(torch.float64)
    offsets = torch.arange(s.shape[0] + 1, dtype=torch.int64) * 3
    directions, offsets, counts = _clip_to_horizons(directions, offsets, normals[s].to(torch.float64))
    keep = counts >= 3
    if not bool(keep.all()):
        directions = directions[keep.repeat_interleave(counts)]
        s, l = s[keep], l[keep]
        offsets = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(counts[keep], 0)])
    return SimpleNamespace(directions=directions, offsets=offsets, point=s, face=faces[l], light=emitter[faces[l]])
