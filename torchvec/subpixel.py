"""Sub-pixel shading points where a pixel's radiance varies most (direct lighting).

One shading point per group of visible pieces (``torchvec.pixel_groups``) integrates a
pixel exactly in coverage but only to first order in shading: where the radiance bends
inside the pixel (penumbrae, contact shadows, shading seen at a silhouette) the group's
value is off. On the 512^2 spot-cow benchmark scene 1% of the pixels held 99% of the
squared error of a 128^2 render against a 4x4-supersampled one, and shading each piece's
2x2 sub-cells separately cut the error 9x (benchmarks/bench_direct.py records the run).

So the direct renderer ranks pixels by the curvature of its first image (the largest
absolute discrete Laplacian over the colour channels) and re-shades the most curved
fraction (:class:`Refinement`): their visible pieces are cut along a sub-grid of the pixel
(:func:`split_into_cells`, differentiable: cut vertices are interpolated along the piece's
edges), grouped per cell and shaded at one point per group, as whole pixels are.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .pixel_groups import ragged_rows
from .shading.polygon_irradiance import _clip_ragged

__all__ = ["HIGH_QUALITY", "Refinement", "SUBDIVISION", "curved_pixels", "split_into_cells"]

#: Sub-cells per pixel side of the first tier (the default of :class:`Refinement`).
SUBDIVISION = 2


@dataclass(frozen=True)
class Refinement:
    """Which pixels the direct renderer shades again at sub-pixel points, and how finely.

    The ``fraction`` of all pixels whose first image bends most (:func:`curved_pixels`)
    is shaded again with each visible piece cut along a ``cells x cells`` sub-grid; the
    most curved ``fine_fraction`` of those get a ``fine_cells x fine_cells`` grid instead.
    More cells cost more shadow beams where they are most expensive (penumbrae).

    ``fraction`` is the share at ``reference_side`` x ``reference_side`` pixels (128) and
    below; a larger image refines ``fraction * reference_side / sqrt(W * H)`` of its pixels
    (:meth:`share`). The pixels that need more points lie along curves (penumbra edges,
    contact shadows, silhouettes), so their number grows with the image's side, not its
    area: at 512^2, 2.5% of the pixels held 97.8% of the squared error of the unrefined
    image against a reference, and refining 2.5% instead of 10% took 31.2 s instead of
    42.2 s for an RMS error of 2.5e-5 instead of 1.9e-5 (against 1.24e-4 unrefined; one
    run, 2 threads). ``reference_side=None`` refines ``fraction`` of every image.

    Measured on the 128^2 spot-cow benchmark scene (forward, 2 threads, one run each on a
    quiet machine; error against the 512^2 render of ``Refinement(0.3, 2, 1/3, 8)``
    box-filtered 4x4, itself within 6e-6 of the default's at 512^2):

    ====================================  ========  ==========
    setting                               time      RMS error
    ====================================  ========  ==========
    ``Refinement(0.0)`` (one point/group)  6.3 s    1.41e-3
    ``Refinement()`` (the default)         7.9 s    1.36e-4
    ``Refinement(0.3, 2, 1/3, 8)``         25.4 s   4.8e-5
    :data:`HIGH_QUALITY`                   37.3 s   1.26e-5
    ====================================  ========  ==========

    Attributes:
        fraction: share of the pixels refined (of an image of ``reference_side`` squared
            pixels or fewer), in ``[0, 1]`` (0: none).
        cells: sub-cells per side for them, >= 1.
        fine_fraction: share of the refined pixels (most curved first) given
            ``fine_cells`` instead, in ``[0, 1]``.
        fine_cells: sub-cells per side for those, >= ``cells``.
        reference_side: image side (pixels) up to which ``fraction`` applies as it is; a
            positive int, or None to apply it at every size.

    Raises:
        ValueError: a value out of range (named).
    """

    fraction: float = 0.1
    cells: int = SUBDIVISION
    fine_fraction: float = 0.1
    fine_cells: int = 4
    reference_side: int | None = 128

    def __post_init__(self):
        for name in ("fraction", "fine_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{name} must be a number in [0, 1], got {v!r}")
        for name in ("cells", "fine_cells"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")
        if self.fine_cells < self.cells:
            raise ValueError(f"fine_cells ({self.fine_cells}) must be at least cells ({self.cells})")
        side = self.reference_side
        if side is not None and (isinstance(side, bool) or not isinstance(side, int) or side < 1):
            raise ValueError(f"reference_side must be a positive int or None, got {side!r}")

    def share(self, width: int, height: int) -> float:
        """The share of a ``width`` x ``height`` image's pixels to refine (see the class)."""
        if self.reference_side is None:
            return float(self.fraction)
        return float(self.fraction) * min(1.0, self.reference_side / (width * height) ** 0.5)


#: A setting for reference-quality images (the equal-time benchmark's; see :class:`Refinement`).
HIGH_QUALITY = Refinement(fraction=0.3, cells=4, fine_fraction=1.0 / 3.0, fine_cells=8)


def curved_pixels(image: torch.Tensor, width: int, height: int, fraction: float) -> torch.Tensor:
    """int64 indices of the ``fraction`` of pixels whose radiance bends most.

    Args:
        image: float ``[H * W, 3]`` (detached here).
        width, height: image size.
        fraction: in ``[0, 1]``; 0 returns no pixel.

    The score is ``max_c |L_c(left) + L_c(right) + L_c(up) + L_c(down) - 4 L_c|`` (on the
    image border, the second difference of the inner neighbour along that axis); pixels scoring at most 1e-9 of the image's largest value are never chosen
    (flat regions gain nothing from more points).
    """
    if fraction <= 0.0 or image.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64)
    x = image.detach().to(torch.float64).reshape(height, width, 3)
    # Second differences along each axis; a border pixel takes its inner neighbour's
    # (a replicated edge would make every ramp look bent there).
    dxx = torch.zeros_like(x)
    if width >= 3:
        dxx[:, 1:-1] = x[:, :-2] + x[:, 2:] - 2.0 * x[:, 1:-1]
        dxx[:, 0], dxx[:, -1] = dxx[:, 1], dxx[:, -2]
    dyy = torch.zeros_like(x)
    if height >= 3:
        dyy[1:-1] = x[:-2] + x[2:] - 2.0 * x[1:-1]
        dyy[0], dyy[-1] = dyy[1], dyy[-2]
    lap = dxx + dyy
    score = lap.abs().amax(-1).reshape(-1)
    count = min(score.shape[0], int(round(fraction * score.shape[0])))
    if count == 0:
        return torch.zeros(0, dtype=torch.int64)
    top = torch.topk(score, count).indices
    floor = 1e-9 * float(x.abs().max())
    return top[score[top] > floor]


def _clip_side(vertices: torch.Tensor, offsets: torch.Tensor, signed: torch.Tensor):
    """Keep the part of each polygon where ``signed`` (one value per vertex, affine in the
    vertex position) is >= 0; the vertices come back with their interpolated positions."""
    lifted = torch.cat([vertices, signed.unsqueeze(1)], dim=1)
    out, out_offsets = _clip_ragged(lifted, offsets)
    return out[:, :2], out_offsets


def split_into_cells(vertices: torch.Tensor, offsets: torch.Tensor, pixel: torch.Tensor, width: int, height: int,
                     k: int = SUBDIVISION):
    """Cut convex polygons, each inside one pixel, along their pixel's ``k x k`` sub-grid.

    Args:
        vertices: float ``[V, 2]`` image NDC (``torchvec.pixel_beams`` convention),
            differentiable.
        offsets: int64 ``[P + 1]``.
        pixel: int64 ``[P]`` the pixel (``row * width + col``) of each polygon.
        width, height: image size; k: sub-cells per side.

    Returns:
        ``(vertices [V', 2], offsets [Q + 1], source [Q], cell [Q])``: the non-empty
        pieces (at least 3 vertices), the polygon each came from and its cell, numbered
        ``pixel * k * k + sub_row * k + sub_col`` (sub-row 0 at the top, as pixel rows).
    """
    num = offsets.shape[0] - 1
    f64 = dict(dtype=torch.float64)
    if num == 0:
        return vertices[:0], offsets[:1], pixel[:0], pixel[:0]
    counts = offsets[1:] - offsets[:-1]
    sub = torch.arange(k * k)
    source = torch.arange(num).repeat_interleave(k * k)  # polygon-major: all cells of polygon 0 first
    cell_of = sub.repeat(num)
    rep_counts = counts[source]
    rep_off = torch.zeros(source.shape[0] + 1, dtype=torch.int64)
    rep_off[1:] = torch.cumsum(rep_counts, 0)
    total = int(rep_off[-1])
    owner = torch.repeat_interleave(torch.arange(source.shape[0]), rep_counts, output_size=total)
    vidx = offsets[:-1][source][owner] + torch.arange(total) - rep_off[:-1][owner]
    v = vertices[vidx]
    # Cell bounds in NDC per replicated polygon.
    pix = pixel[source]
    col, row = (pix % width).to(torch.float64), (pix // width).to(torch.float64)
    sr, sc = (cell_of // k).to(torch.float64), (cell_of % k).to(torch.float64)
    dx, dy = 2.0 / (width * k), 2.0 / (height * k)
    x0 = -1.0 + (col * k + sc) * dx
    y1 = 1.0 - (row * k + sr) * dy  # top edge (rows go down)
    bounds = torch.stack([x0, x0 + dx, y1 - dy, y1], 1).to(**f64)
    off = rep_off
    keep_src = torch.arange(source.shape[0])
    for side in range(4):
        b = bounds[keep_src]
        counts_now = off[1:] - off[:-1]
        vo = torch.repeat_interleave(torch.arange(keep_src.shape[0]), counts_now, output_size=v.shape[0])
        if side == 0:
            s = v[:, 0] - b[vo, 0]
        elif side == 1:
            s = b[vo, 1] - v[:, 0]
        elif side == 2:
            s = v[:, 1] - b[vo, 2]
        else:
            s = b[vo, 3] - v[:, 1]
        v, off = _clip_side(v, off, s)
        counts_now = off[1:] - off[:-1]
        alive = counts_now >= 3
        if not bool(alive.all()):
            idx, new_off = ragged_rows(off, alive.nonzero().squeeze(1))
            v, off, keep_src = v[idx], new_off, keep_src[alive]
    src = source[keep_src]
    cell = pixel[src] * (k * k) + cell_of[keep_src]
    return v, off, src, cell

