"""Edge adjacency of triangle soups, for shadow beams (torchvec.shadow_beams).

Two faces are neighbours across an edge when, after welding corners at equal positions,
one runs along it one way (corner ``j`` to ``j + 1``) and the other the opposite way, and
no other face uses that edge: the edge is manifold and consistently wound. Such a pair,
projected from a point that sees both from the same side, lies on opposite sides of the
shared edge, so the edge is inside the pair's union; shadow beams use this to cut out only
the occluders along the outline of their union (``csrc/core/shadow_beams.cpp``).
"""

from __future__ import annotations

import torch

__all__ = ["face_neighbors", "weld_corners"]


def weld_corners(triangles: torch.Tensor) -> torch.Tensor:
    """int64 ``[F, 3]``: a vertex id per face corner, equal exactly where the coordinates are.

    Args:
        triangles: float ``[F, 3, 3]`` (detached here).
    """
    tri = triangles.detach()
    if tri.shape[0] == 0:
        return torch.zeros(0, 3, dtype=torch.int64)
    # Equal coordinates have equal bits once -0.0 is +0.0: sort the corners by their bits
    # (stable passes, last key first) and number the runs. torch.unique(dim=0) did the
    # same 28x slower (0.25 s for the 23k-face cow).
    bits = (tri.reshape(-1, 3).to(torch.float64) + 0.0).view(torch.int64)
    order = torch.arange(bits.shape[0])
    for c in (2, 1, 0):
        order = order[torch.sort(bits[order, c], stable=True).indices]
    sorted_bits = bits[order]
    new_run = torch.ones(order.shape[0], dtype=torch.int64)
    new_run[1:] = (sorted_bits[1:] != sorted_bits[:-1]).any(dim=1)
    vid = torch.empty_like(order)
    vid[order] = torch.cumsum(new_run, 0) - 1
    return vid.reshape(tri.shape[0], 3)


def face_neighbors(triangles: torch.Tensor, corner_ids: torch.Tensor | None = None) -> torch.Tensor:
    """int64 ``[F, 3]``: the face across edge ``j`` (corner ``j`` -> ``j + 1``) of each face.

    -1 where the edge is a boundary, joins more than two faces, or is used twice in the
    same direction (inconsistent winding). Degenerate faces (two equal corners) have -1
    everywhere and count for no edge: they cover nothing. Welding is exact: corners are
    the same vertex only at equal coordinates.

    Args:
        triangles: float ``[F, 3, 3]`` (detached here); faces of any number of objects
            (an edge shared by two objects joins them like any other).
        corner_ids: optional :func:`weld_corners` of ``triangles``, when the caller has it.

    Returns:
        The ``neighbors`` argument of :func:`torchvec.shadow_beams.visible_light_polygons`.
    """
    num_faces = triangles.shape[0]
    out = torch.full((num_faces, 3), -1, dtype=torch.int64)
    if num_faces == 0:
        return out
    vid = weld_corners(triangles) if corner_ids is None else corner_ids
    n = int(vid.max()) + 1
    a, b = vid, vid[:, [1, 2, 0]]
    directed = (a * n + b).reshape(-1)
    reverse = (b * n + a).reshape(-1)
    degenerate = ((a == b).any(1)).repeat_interleave(3)
    # Keys of degenerate faces never match (a -1 key per slot: unique, negative).
    slot = torch.arange(3 * num_faces)
    directed = torch.where(degenerate, -1 - slot, directed)
    order = torch.argsort(directed)
    keys = directed[order]
    uniq, counts = torch.unique_consecutive(keys, return_counts=True)
    # Each directed edge must be used once, and its reverse once.
    first = torch.searchsorted(keys, reverse)
    found = (first < keys.shape[0]) & (keys[first.clamp_max(keys.shape[0] - 1)] == reverse)
    count_of = counts[torch.searchsorted(uniq, directed)]
    rev_count = torch.zeros_like(count_of)
    rev_count[found] = counts[torch.searchsorted(uniq, reverse[found])]
    ok = found & (count_of == 1) & (rev_count == 1) & ~degenerate
    partner = order[first.clamp_max(keys.shape[0] - 1)] // 3
    return torch.where(ok, partner, -1).reshape(num_faces, 3)
