"""Test helper: the ``visible_light_polygons`` contract without any occlusion.

Every front-facing emitter triangle, seen from every shading point, is one light polygon
(its three vertices minus the point, in their winding order, which is counter-clockwise
seen from a point on the front side). Horizon clipping is left to the integrators (both
``polygon_irradiance`` and ``ggx_specular_integral`` clip again), so the result integrates
exactly as the contract's clipped polygons do. Lets the pixel integration of
``torchvec.direct`` be tested against unshadowed closed forms independently of the shadow
beams.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch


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
    return SimpleNamespace(directions=directions, offsets=offsets, point=s, face=faces[l], light=emitter[faces[l]])
