"""Which objects of a scene are closed surfaces, for shadow beams (torchvec.shadow_beams).

A ray that meets a closed, consistently wound surface leaves it through a face seen from
behind (with outward normals), whether it starts outside, inside or on the surface. So
the shadow such a mesh casts from a point onto a light behind it is the shadow of those
faces alone, and the shadow beams leave out the faces seen from the front: half the
occluders for the same, exact, shadow (and the same gradients: the silhouette edges
belong to both halves).

Closed here is topological and exact: after welding vertices at equal positions, every
directed edge appears once and its reverse once (each edge joins exactly two faces of
opposite winding), and the enclosed signed volume is not zero. Which way the normals
point comes from the sign of that volume, in world space (a mirroring transform flips it).
"""

from __future__ import annotations

import torch

from . import _C  # noqa: F401  (registers torch.ops.torchvec)
from .mesh_adjacency import weld_corners
from .validation import check_float_tensor

__all__ = ["closed_surface_ids", "interior_boxes"]


def _is_closed(tri: torch.Tensor, vid: torch.Tensor) -> int:
    """+1 closed with outward normals, -1 closed with inward normals, 0 open (``tri`` [F, 3, 3],
    ``vid`` [F, 3] its welded corner ids, any numbering)."""
    if tri.shape[0] < 4:
        return 0
    corners = tri.reshape(-1, 3)
    if bool(((vid[:, 0] == vid[:, 1]) | (vid[:, 1] == vid[:, 2]) | (vid[:, 2] == vid[:, 0])).any()):
        return 0  # a face with two equal corners: no consistent winding to speak of
    a = vid.reshape(-1)
    b = vid[:, [1, 2, 0]].reshape(-1)
    n = int(vid.max()) + 1
    directed = a * n + b
    reverse = b * n + a
    uniq, counts = torch.unique(directed, return_counts=True)
    if bool((counts != 1).any()):
        return 0  # an edge used twice the same way: open, or not consistently wound
    if not bool(torch.isin(reverse, uniq).all()):
        return 0  # a boundary edge
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    volume = float((v0 * torch.linalg.cross(v1, v2, dim=1)).sum()) / 6.0
    scale = float(corners.abs().max()) ** 3
    if not abs(volume) > 1e-12 * scale:
        return 0  # flat: two-sided sheets glued back to back
    return 1 if volume > 0.0 else -1


def closed_surface_ids(triangles: torch.Tensor, face_offsets: torch.Tensor,
                       corner_ids: torch.Tensor | None = None) -> torch.Tensor:
    """int64 ``[F]``: ``+(o + 1)`` for the faces of object ``o`` when it is a closed surface
    with outward normals, ``-(o + 1)`` when its normals point inwards, 0 for open objects.

    Args:
        triangles: float ``[F, 3, 3]`` world-space triangles of every object, in order
            (``SceneGeometry.triangles``; detached here).
        face_offsets: int64 ``[O + 1]``: object ``o`` owns rows
            ``face_offsets[o]:face_offsets[o + 1]`` (``SceneGeometry.face_offsets``).
        corner_ids: optional :func:`torchvec.mesh_adjacency.weld_corners` of ``triangles``,
            when the caller has it.

    Returns:
        The ``closed`` argument of :func:`torchvec.shadow_beams.visible_light_polygons`.
    """
    tri = triangles.detach().to(torch.float64)
    vid = weld_corners(tri) if corner_ids is None else corner_ids
    out = torch.zeros(tri.shape[0], dtype=torch.int64)
    offsets = [int(x) for x in face_offsets]
    for o in range(len(offsets) - 1):
        lo, hi = offsets[o], offsets[o + 1]
        if hi > lo:
            out[lo:hi] = _is_closed(tri[lo:hi], vid[lo:hi]) * (o + 1)
    return out


def interior_boxes(triangles: torch.Tensor, closed: torch.Tensor) -> torch.Tensor:
    """Axis-aligned boxes proved to lie inside the closed surfaces, for shadow beams.

    A shading point whose segments to every corner of a light all pass through one such
    box sees none of the light: past the box each segment must leave the surface, through
    a face, before it reaches the light (when the light's faces stay outside the surface's
    bounding box). Shadow beams make no beam there (``csrc/core/interior_boxes.h`` gives
    the proof and how the boxes are found and certified); on the spot cow that settles
    about half of the wholly shadowed beams, the dearest ones, before they start.

    Args:
        triangles: float ``[F, 3, 3]`` world-space triangles of every object (detached here).
        closed: int64 ``[F]`` from :func:`closed_surface_ids`.

    Returns:
        float64 ``[M, 12]``: per box its lower and upper corner, then the lower and upper
        corner of its surface's bounding box. Surfaces of fewer than 64 faces get none.
        The ``interior_boxes`` argument of
        :func:`torchvec.shadow_beams.visible_light_polygons`.

    Raises:
        ValueError: wrong shapes, NaN/inf in ``triangles``.
        TypeError: wrong dtypes.
    """
    tri = check_float_tensor(triangles, "triangles", (None, 3, 3))
    if not isinstance(closed, torch.Tensor) or closed.dtype != torch.int64:
        raise TypeError(f"closed must be an int64 tensor, got {getattr(closed, 'dtype', type(closed).__name__)}")
    if closed.shape != (tri.shape[0],):
        raise ValueError(f"closed must have shape [{tri.shape[0]}], got {list(closed.shape)}")
    return torch.ops.torchvec.interior_boxes(tri, closed.detach().cpu().contiguous())
