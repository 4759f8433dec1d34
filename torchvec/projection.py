"""Scene triangles to image NDC, with 3D clipping at the near and far planes.

Paper §4.1 transforms every triangle with the beam's perspective projection and clips the
ones that leave the frustum, so that visibility becomes a 2D problem on ``(x, y)`` with a
depth key. Dividing by depth is only valid in front of the camera, so triangles are clipped
in camera space *before* the division: a triangle crossing a clip plane becomes one or two
triangles whose new vertices are the edge/plane crossings, computed with ``torch.lerp`` so
that gradients flow through them. Everything is vectorised over triangles.

Convention:
    Output triangles are ``(x, y, depth)`` in the image NDC of ``torchvec.camera``
    (``x`` right, ``y`` up, image ``[-1, 1]^2``) with ``depth = -1/d``, ``d`` the distance
    along the optical axis: affine in ``(x, y)`` over a planar triangle and smaller = nearer,
    as ``torchvec.pixel_beams`` requires. Clipping keeps each triangle's vertex order
    (winding), computes in float64 and keeps ``near_clip <= d <= far_clip``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .camera import Camera

__all__ = ["ProjectedTriangles", "clip_triangles", "project_scene", "scene_triangles"]

# A projected triangle whose doubled area is below this fraction of its squared size is a
# segment: it covers nothing, and its depth plane would be non-finite (a NaN gradient
# source in torchvec.provenance.depth_planes), so it is dropped.
_DEGENERATE_REL_AREA = 1e-15


@dataclass
class ProjectedTriangles:
    """Triangles in image NDC and where each came from.

    Attributes:
        triangles: float64 ``[N, 3, 3]`` ``(x, y, -1/d)`` per vertex; differentiable with
            respect to the scene's vertices and camera.
        mesh: int64 ``[N]`` index of the source object: ``scene.meshes[mesh]``, or the
            area light ``scene.lights[mesh - len(scene.meshes)]``.
        face: int64 ``[N]`` face index within that object.
        global_face: int64 ``[N]`` face index into all faces of the scene, meshes then area
            lights (``scene.face_offsets()[mesh] + face``, the row of ``scene.geometry()``).

    A face crossing a clip plane may appear twice (split into two triangles).
    """

    triangles: torch.Tensor
    mesh: torch.Tensor
    face: torch.Tensor
    global_face: torch.Tensor

    def __len__(self) -> int:
        return self.triangles.shape[0]


def _rotate(x: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """Cyclically rotate the vertex axis (dim 1) of ``x [T, 3, ...]`` to begin at ``start [T]``."""
    idx = (start.unsqueeze(1) + torch.arange(3)) % 3
    if x.dim() == 3:
        return torch.gather(x, 1, idx.unsqueeze(2).expand(-1, -1, x.shape[2]))
    return torch.gather(x, 1, idx)


def _crossing(p: torch.Tensor, q: torch.Tensor, sp: torch.Tensor, sq: torch.Tensor) -> torch.Tensor:
    """Point where the segment p->q meets the plane s = 0 (``sp >= 0 > sq``), differentiably."""
    t = sp / (sp - sq)
    return torch.lerp(p, q, t.unsqueeze(-1))


def clip_triangles(tris: torch.Tensor, signed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Clip triangles to the half-space ``signed >= 0`` (Sutherland-Hodgman on one plane).

    Args:
        tris: float ``[T, 3, C]`` vertices (any coordinates in which the plane is affine).
        signed: float ``[T, 3]`` signed plane distance per vertex (affine in position);
            vertices with ``signed >= 0`` are inside.

    Returns:
        ``(clipped [N, 3, C], source [N])``: whole-inside triangles first, then triangles
        with one vertex inside (one output each), then those with two inside (a quad, two
        outputs each); wholly outside triangles are dropped. ``source`` indexes ``tris``.
        Each output keeps its source's winding.
    """
    inside = signed >= 0
    count = inside.sum(1)
    ar = torch.arange(tris.shape[0])
    out, src = [tris[count == 3]], [ar[count == 3]]

    one = count == 1
    if one.any():
        # Rotate so the inside vertex is A; (A, AB, AC) keeps the cyclic order of (A, B, C).
        k = inside[one].to(torch.int64).argmax(1)
        t, s = _rotate(tris[one], k), _rotate(signed[one], k)
        ab = _crossing(t[:, 0], t[:, 1], s[:, 0], s[:, 1])
        ac = _crossing(t[:, 0], t[:, 2], s[:, 0], s[:, 2])
        out.append(torch.stack([t[:, 0], ab, ac], 1))
        src.append(ar[one])

    two = count == 2
    if two.any():
        # Rotate so the outside vertex is C, last: the quad A, B, BC, CA (same cyclic order)
        # is cut along A-BC into (A, B, BC) and (A, BC, CA).
        k = (~inside[two]).to(torch.int64).argmax(1)
        t, s = _rotate(tris[two], (k + 1) % 3), _rotate(signed[two], (k + 1) % 3)
        bc = _crossing(t[:, 1], t[:, 2], s[:, 1], s[:, 2])
        ca = _crossing(t[:, 0], t[:, 2], s[:, 0], s[:, 2])
        out.append(torch.stack([t[:, 0], t[:, 1], bc], 1))
        out.append(torch.stack([t[:, 0], bc, ca], 1))
        src += [ar[two], ar[two]]
    return torch.cat(out), torch.cat(src)


def scene_triangles(scene) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All faces of the scene (meshes, then area lights) as float64 world-space triangles.

    Returns:
        ``(triangles [T, 3, 3], object [T], face [T])`` in ``scene.geometry()`` order; the
        object index counts ``scene.meshes`` then ``scene.lights``.
    """
    geometry = scene.geometry()
    return geometry.triangles, geometry.object_index, geometry.face_index


def project_scene(scene, camera: Camera | None = None, *, cull: bool = True) -> ProjectedTriangles:
    """Project every scene triangle into image NDC, clipped to ``near_clip <= d <= far_clip``.

    Args:
        scene: a ``torchvec.Scene``.
        camera: camera to project with (default ``scene.camera``).
        cull: also drop triangles that cannot touch the image: wholly beyond one side of
            ``[-1, 1]^2`` or degenerate (zero projected area, e.g. seen edge-on).

    Returns:
        :class:`ProjectedTriangles`, float64, differentiable in mesh vertices and camera.
    """
    cam = scene.camera if camera is None else camera
    world, mesh, face = scene_triangles(scene)
    local = cam.to_camera(world)  # [T, 3, 3] (left, up, forward)
    d = local[..., 2]
    # Near plane (paper §4.1: clip before the perspective division), then far plane.
    local, src = clip_triangles(local, d - cam.near_clip)
    local, src2 = clip_triangles(local, cam.far_clip - local[..., 2])
    src = src[src2]
    ndc = cam.camera_to_ndc(local)

    if cull and ndc.shape[0]:
        xy = ndc[..., :2].detach()
        outside = ((xy >= 1.0).all(1) | (xy <= -1.0).all(1)).any(1)
        e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
        area2 = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).abs()
        size2 = torch.maximum((e1 * e1).sum(1), (e2 * e2).sum(1)).clamp_min(1.0)
        keep = ~outside & (area2 > _DEGENERATE_REL_AREA * size2)
        ndc, src = ndc[keep], src[keep]

    offsets = scene.face_offsets()
    m, f = mesh[src], face[src]
    return ProjectedTriangles(ndc, m, f, offsets[m] + f)
