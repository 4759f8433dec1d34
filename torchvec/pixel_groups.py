"""Shading points of a pixel: visible pieces grouped into at most 4, each lifted onto a plane.

The pixel half of the hybrid region-to-region integral (paper §3.2, Appendix A): the
visible pieces of a pixel (convex polygons from ``pixel_polygons``) are grouped
(:func:`group_pixel_pieces`), each group gets one position in image NDC on a visible part
of it (:func:`shading_centroids`), and that position is lifted onto the plane of the
group's founder face along the camera ray (:func:`lift_to_planes`). Everything that
produces a position is differentiable torch; the grouping itself is discrete.
``torchvec.direct`` shades the resulting points.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .integrals import polygon_areas
from .shading.polygon_irradiance import next_vertex

__all__ = [
    "MAX_GROUPS",
    "PixelGroups",
    "camera_rays",
    "group_pixel_pieces",
    "lift_to_planes",
    "polygon_moments",
    "ragged_rows",
    "shading_centroids",
]

#: At most this many shading points per pixel (paper §3.2).
MAX_GROUPS = 4

#: A face joins a group of its own object before any other: dot products of unit normals
#: differ by at most 2, so a bonus above 2 always wins.
_SAME_OBJECT_BONUS = 3.0
#: ... and the founder of its own face before any other of its object.
_SAME_FACE_BONUS = 6.0

def polygon_moments(vertices: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed areas ``[P]`` and first moments ``[P, 2]`` (area x centroid) of ragged polygons.

    The moment is the shoelace form ``1/6 sum (v_j + v_{j+1}) (v_j x v_{j+1})``, so a
    group's centroid is ``sum of moments / sum of areas`` over any set of polygons.
    Differentiable by autograd (areas through ``polygon_areas``' analytic backward).
    """
    area = polygon_areas(vertices, offsets)
    num = offsets.shape[0] - 1
    counts = offsets[1:] - offsets[:-1]
    poly = torch.repeat_interleave(torch.arange(num), counts, output_size=vertices.shape[0])
    nxt = next_vertex(offsets, vertices.shape[0])
    a, b = vertices, vertices[nxt]
    cross = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    moment = torch.zeros(num, 2, dtype=vertices.dtype).index_add(0, poly, (a + b) * cross.unsqueeze(1)) / 6.0
    return area, moment


@dataclass
class PixelGroups:
    """Result of :func:`group_pixel_pieces`: the group of every entry (visible piece).

    Attributes:
        entry_group: int64 ``[E]`` group of each entry.
        group_seed: int64 ``[G]`` the entry that founded each group (its representative).
    """

    entry_group: torch.Tensor
    group_seed: torch.Tensor


def group_pixel_pieces(
    pixel: torch.Tensor,
    area: torch.Tensor,
    normal: torch.Tensor,
    obj: torch.Tensor,
    face: torch.Tensor,
    max_groups: int = MAX_GROUPS,
) -> PixelGroups:
    """Put the shaded visible pieces (convex polygons) of every pixel into at most ``max_groups`` groups.

    Rule: in each pixel, the ``max_groups`` pieces with the largest visible area found one
    group each (ties: the entry given first); every further piece joins the founder of its
    own face if there is one, else a founder on its own object with the nearest (oriented)
    normal, else the founder with the nearest normal.

    Why: a pixel's value is dominated by its largest pieces, so they get a shading point of
    their own, at their centroid (inside them: pieces are convex). Grouping pieces rather
    than faces spends the budget where visibility is complicated: a face is cut into
    several pieces only by occluders, i.e. at silhouettes and contact shadows, where its
    shading varies fastest within the pixel (paper §3.2 / App. A sample such pixels more,
    as MSAA does). In the rare pixel with more than ``max_groups`` pieces (a fine mesh's
    vertex, a silhouette), the small rest are mostly pieces of the same face or neighbouring
    triangles of the same smooth surface, where shading varies slowly with position and
    normal, so a shared shading point on the founder's plane is a close approximation (Wang
    et al. 2015 group pixel samples the same way, by object and normal). A pixel with at
    most ``max_groups`` pieces is shaded with no grouping error beyond one point per piece.

    Args:
        pixel: int64 ``[E]`` pixel of each entry (one entry = one visible piece).
        area: float ``[E]`` its visible area (only the order matters; not differentiated).
        normal: float ``[E, 3]`` its face's unit normal as it is shaded (oriented).
        obj: int64 ``[E]`` its face's object.
        face: int64 ``[E]`` its face.
        max_groups: positive int.

    Returns:
        :class:`PixelGroups`.
    """
    num = pixel.shape[0]
    if num == 0:
        empty = torch.zeros(0, dtype=torch.int64)
        return PixelGroups(empty, empty)
    by_area = torch.argsort(-area.detach(), stable=True)
    order = by_area[torch.argsort(pixel[by_area], stable=True)]
    sorted_pixel = pixel[order]
    _, counts = torch.unique_consecutive(sorted_pixel, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    run = torch.repeat_interleave(torch.arange(counts.shape[0]), counts)
    rank = torch.empty(num, dtype=torch.int64)
    rank[order] = torch.arange(num) - starts[run]
    slot = torch.empty(num, dtype=torch.int64)
    slot[order] = run

    is_seed = rank < max_groups
    seeds = is_seed.nonzero().squeeze(1)
    entry_group = torch.full((num,), -1, dtype=torch.int64)
    entry_group[seeds] = torch.arange(seeds.shape[0])
    rest = (~is_seed).nonzero().squeeze(1)
    if rest.numel():
        # A pixel with a non-founder has all max_groups founders: the table row is full.
        table = torch.full((counts.shape[0], max_groups), -1, dtype=torch.int64)
        table[slot[seeds], rank[seeds]] = seeds
        cand = table[slot[rest]]  # [R, max_groups]
        n = normal.detach()
        score = (n[rest].unsqueeze(1) * n[cand]).sum(-1)
        score = score + _SAME_OBJECT_BONUS * (obj[rest].unsqueeze(1) == obj[cand]).to(score.dtype)
        score = score + _SAME_FACE_BONUS * (face[rest].unsqueeze(1) == face[cand]).to(score.dtype)
        best = cand.gather(1, score.argmax(1, keepdim=True)).squeeze(1)
        entry_group[rest] = entry_group[best]
    return PixelGroups(entry_group, seeds)


def camera_rays(ndc_xy: torch.Tensor, camera) -> torch.Tensor:
    """World-space directions ``[N, 3]`` of the camera rays through image NDC points ``[N, 2]``.

    Inverts ``Camera.camera_to_ndc``: local ``(x/z, y/z) = (-x_ndc / sx, y_ndc / sy)``.
    """
    sx, sy = camera.ndc_scale(torch.float64)
    local = torch.stack([-ndc_xy[:, 0] / sx, ndc_xy[:, 1] / sy, torch.ones_like(ndc_xy[:, 0])], 1)
    return local @ camera.frame(torch.float64)


def lift_to_planes(ndc_xy: torch.Tensor, triangles: torch.Tensor, camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Points where the camera rays through ``ndc_xy [N, 2]`` meet the planes of ``triangles [N, 3, 3]``.

    Returns:
        ``(points [N, 3], ok [N])``; ``ok`` is False where the ray misses the plane in
        front of the camera (parallel or behind); those points are not meaningful.
        Differentiable in the NDC points, the triangles and the camera.
    """
    origin = camera.origin.to(torch.float64)
    ray = camera_rays(ndc_xy, camera)
    n = torch.linalg.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0], dim=1)
    denom = (n * ray).sum(1)
    num = (n * (triangles[:, 0] - origin)).sum(1)
    ok = (denom != 0) & torch.isfinite(num / denom.detach()) & (num / denom.detach() > 0)
    t = num / torch.where(ok, denom, torch.ones_like(denom))
    return origin + t.unsqueeze(1) * ray, ok


def _inside_convex(vertices: torch.Tensor, offsets: torch.Tensor, rows: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """bool ``[R]``: ``points[i]`` lies in (or on the boundary of) the convex CCW polygon ``rows[i]``."""
    vidx, off = ragged_rows(offsets, rows)
    counts = off[1:] - off[:-1]
    owner = torch.repeat_interleave(torch.arange(rows.shape[0]), counts, output_size=vidx.shape[0])
    nxt = next_vertex(off, vidx.shape[0])
    v = vertices.detach()[vidx]
    edge = v[nxt] - v
    rel = points.detach()[owner] - v
    cross = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    # Tolerance relative to the edge and the distance (a point on an edge is inside).
    outside = cross < -1e-9 * edge.norm(dim=1) * (rel.norm(dim=1) + edge.norm(dim=1))
    return torch.zeros(rows.shape[0], dtype=torch.bool).index_put((owner,), outside, accumulate=True).logical_not()


def shading_centroids(vertices, offsets, rows, groups: PixelGroups, area, moment):
    """Image-NDC shading positions ``[G, 2]`` of the groups, and their founders' centroids.

    A group's position is the area-weighted centroid of its pieces (polygons ``rows``, with
    areas and first moments ``area``/``moment``) where that lies inside one of them;
    otherwise the founder piece's centroid (convex, so on it). A group's pieces need not
    form a convex region (an L around an occluder's corner), and a centroid on a hidden
    part (e.g. under the occluder, in its shadow) would not shade the visible surface.
    """
    num_groups = groups.group_seed.shape[0]

    def safe(a):
        return torch.where(a.detach() > 1e-300, a, torch.ones_like(a))

    seed = groups.group_seed
    seed_centroid = moment[seed] / safe(area[seed]).unsqueeze(1)
    g_area = torch.zeros(num_groups, dtype=torch.float64).index_add(0, groups.entry_group, area)
    g_moment = torch.zeros(num_groups, 2, dtype=torch.float64).index_add(0, groups.entry_group, moment)
    centroid = g_moment / safe(g_area).unsqueeze(1)
    inside = _inside_convex(vertices, offsets, rows, centroid[groups.entry_group])
    on_visible = torch.zeros(num_groups, dtype=torch.bool).index_put((groups.entry_group,), inside, accumulate=True)
    return torch.where(on_visible.unsqueeze(1), centroid, seed_centroid), seed_centroid


def ragged_rows(offsets: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertex indices and offsets of the polygons ``rows`` (repeats allowed) of a ragged array."""
    counts = offsets[1:][rows] - offsets[:-1][rows]
    new_off = torch.zeros(rows.shape[0] + 1, dtype=torch.int64)
    new_off[1:] = torch.cumsum(counts, 0)
    total = int(new_off[-1])
    owner = torch.repeat_interleave(torch.arange(rows.shape[0]), counts, output_size=total)
    index = offsets[:-1][rows][owner] + torch.arange(total) - new_off[:-1][owner]
    return index, new_off
