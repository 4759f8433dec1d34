"""``torchvec.vectorize``: exact, order-independent hidden-surface removal in one beam.

This is the Python face of the C++ engine (paper §4, Algorithm 1). It validates the
input, calls the ``torchvec::vectorize`` op and wraps the ragged result.

Convention:
    Coordinates are the beam's normalized device coordinates: the default window is the
    square ``[-1, 1]^2``, ``x`` to the right, ``y`` up, polygons counter-clockwise in that
    frame, and *smaller depth is nearer*. Depth must be affine in ``(x, y)`` over each
    triangle (true for NDC depth and for ``-1/w``, not for view-space distance).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from . import _C  # noqa: F401  (registers torch.ops.torchvec)
from .provenance import recompute_vertices
from .validation import check_convex_window, check_float_tensor

DEFAULT_WINDOW = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))

#: Fixed-point scale of the engine: coordinates are rounded to multiples of 2^-30.
#: Kept in sync with ``csrc/core/fixed_point.h``.
FIXED_POINT_SCALE = 2.0**30


@dataclass
class VisiblePolygons:
    """The visible convex polygons of one beam, as flat (ragged) tensors.

    Attributes:
        vertices: float64 ``[V, 2]``, polygon vertices (the engine's fixed-point values).
        offsets: int64 ``[P + 1]``: polygon ``k`` is ``vertices[offsets[k]:offsets[k+1]]``,
            counter-clockwise.
        labels: int64 ``[P]``, the label of the visible surface, ``-1`` for uncovered window.
        triangle: int64 ``[P]``, the front-most input triangle (``-1`` = none). Where labels
            are shared, it is a covering triangle of that label (see ``vectorize``).
        provenance: int64 ``[V, 7]``, what made each vertex (``torchvec.provenance``).
        window: float64 ``[K, 2]``, the window the polygons tile.
    """

    vertices: torch.Tensor
    offsets: torch.Tensor
    labels: torch.Tensor
    triangle: torch.Tensor
    provenance: torch.Tensor
    window: torch.Tensor

    def __len__(self) -> int:
        return self.labels.shape[0]

    @property
    def polygon_index(self) -> torch.Tensor:
        """int64 ``[V]``: the polygon each vertex belongs to."""
        counts = self.offsets[1:] - self.offsets[:-1]
        return torch.repeat_interleave(torch.arange(len(self)), counts)

    def polygon(self, k: int) -> torch.Tensor:
        """Vertices ``[n, 2]`` of polygon ``k``."""
        return self.vertices[self.offsets[k] : self.offsets[k + 1]]

    def areas(self, vertices: torch.Tensor | None = None) -> torch.Tensor:
        """Polygon areas ``[P]`` (shoelace). Pass differentiable ``vertices`` for gradients."""
        from .integrals import polygon_areas

        v = self.vertices if vertices is None else vertices
        return polygon_areas(v, self.offsets)

    def recompute_vertices(self, triangles: torch.Tensor, window: torch.Tensor | None = None) -> torch.Tensor:
        """Float vertices ``[V, 2]`` rebuilt from provenance, differentiable in both inputs."""
        return recompute_vertices(self.provenance, triangles, self.window if window is None else window)

    def visible_area_per_label(self, num_labels: int) -> torch.Tensor:
        """float64 ``[num_labels]``: total visible area of every label ``0..num_labels-1``."""
        out = torch.zeros(num_labels, dtype=torch.float64)
        keep = self.labels >= 0
        return out.index_add_(0, self.labels[keep], self.areas()[keep])

    def visible_area_per_triangle(self, num_triangles: int) -> torch.Tensor:
        """float64 ``[num_triangles]``: total visible area of every input triangle."""
        out = torch.zeros(num_triangles, dtype=torch.float64)
        keep = self.triangle >= 0
        return out.index_add_(0, self.triangle[keep], self.areas()[keep])


def vectorize(
    triangles: torch.Tensor,
    labels: torch.Tensor | None = None,
    window: torch.Tensor | None = None,
    *,
    split_penetrating: bool = True,
    merge_convex: bool = False,
    insertion_order: str = "depth",
) -> VisiblePolygons:
    """Visible convex polygons of ``triangles`` inside ``window`` (paper Algorithm 1).

    Triangles are inserted into a Visibility BVH of labelled convex polygons, in exact
    fixed-point arithmetic; the answer does not depend on the insertion order beyond
    fixed-point rounding (2^-30), but the work does (see ``insertion_order``).

    Args:
        triangles: float ``[N, 3, 3]``: three vertices ``(x, y, depth)`` per triangle in the
            beam's NDC; smaller depth is nearer. Triangles may reach past the window, any
            winding is accepted, zero-area triangles are dropped.
        labels: optional int64 ``[N]`` (default: the triangle index). Triangles that share a
            label are never split against each other: use it for all occluders of a shadow
            beam. Their mutual depth order is then only resolved where one covers a whole
            region, so share labels only among surfaces whose order among themselves does
            not change what is visible of the others (e.g. occluders in front of a light).
        window: optional float ``[K, 2]`` convex counter-clockwise polygon inside
            ``[-1, 1]^2`` (default: that square).
        split_penetrating: split overlaps where two triangles pass through each other
            along the line where their depth planes meet (beyond the paper, §8), so that
            penetrating input still gives correct visibility. When False, the depth order
            on an overlap is decided at its centroid, as the paper assumes no penetration.
        merge_convex: merge adjacent polygons of the same label and triangle whose union is
            convex (paper §4.1's "future exploration"), giving fewer output polygons.
        insertion_order: ``"depth"`` (default) inserts front to back by each triangle's
            nearest depth, so that hidden triangles are rejected by the tree's depth bounds
            instead of cutting what is already there (about 4x faster on a mesh);
            ``"given"`` inserts in index order (to exercise arbitrary orders in tests).

    Returns:
        VisiblePolygons tiling the window.

    Raises:
        TypeError: ``triangles``/``window`` not floating point, ``labels`` not integer.
        ValueError: wrong shapes, NaN/inf, a non-convex or clockwise window, labels of the
            wrong length or negative, an unknown ``insertion_order``.

    Example:
        >>> tri = torch.tensor([[[-1., -1., 0.5], [1., -1., 0.5], [0., 1., 0.5]]])
        >>> vis = vectorize(tri)
        >>> float(vis.visible_area_per_triangle(1)[0])
        2.0
    """
    if insertion_order not in ("depth", "given"):
        raise ValueError(f"insertion_order must be 'depth' or 'given', got {insertion_order!r}")
    tri = check_float_tensor(triangles, "triangles", (None, 3, 3))
    n = tri.shape[0]
    if labels is None:
        lab = torch.arange(n, dtype=torch.int64)
    else:
        if not isinstance(labels, torch.Tensor):
            raise TypeError(f"labels must be a torch.Tensor, got {type(labels).__name__}")
        if labels.dtype.is_floating_point or labels.dtype.is_complex or labels.dtype == torch.bool:
            raise TypeError(f"labels must be an integer tensor, got dtype {labels.dtype}")
        if labels.dim() != 1 or labels.shape[0] != n:
            raise ValueError(f"labels must have shape [{n}] (one per triangle), got {list(labels.shape)}")
        lab = labels.detach().to("cpu", torch.int64).contiguous()
        if n and int(lab.min()) < 0:
            raise ValueError("labels must be non-negative (-1 is reserved for the uncovered window)")
    if window is None:
        win = torch.tensor(DEFAULT_WINDOW, dtype=torch.float64)
    else:
        win = check_float_tensor(window, "window", (None, 2))
        check_convex_window(win, "window")
    verts, offsets, out_labels, out_tri, prov = torch.ops.torchvec.vectorize(
        tri, lab, win, bool(split_penetrating), bool(merge_convex), insertion_order == "depth"
    )
    return VisiblePolygons(verts, offsets, out_labels, out_tri, prov, win)
