"""Test oracle: the exact per-pixel image of a small set of NDC triangles, with shapely.

Independent of the C++ engine: each triangle's visible region is the triangle minus, for
every other triangle, the part of it that lies in front. Depth is affine over a triangle,
so "triangle j is in front of triangle i" holds on a half-plane bounded by the line where
their depth planes meet; the subtraction is therefore exact even for penetrating or
cyclically overlapping triangles. The visible regions are then intersected with every
pixel square (GEOS, snap-rounded to a 1e-12 grid). Quadratic in the triangle count: small
scenes only.

Convention: the image NDC of ``torchvec.camera`` (pixel ``(r, c)`` covers
``x in [-1 + 2c/W, -1 + 2(c+1)/W]``, ``y in [1 - 2(r+1)/H, 1 - 2r/H]``), depth smaller = nearer.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon, box

# Overlays snap-round to this grid (GEOS OverlayNG). Mesh triangles share edges exactly,
# and floating-point overlays of such inputs can return slivers or, worse, inconsistent
# results (a difference that keeps an occluded face); a fixed precision grid makes every
# overlay robust at a cost of ~1e-12 in area, far below the tests' 1e-5.
GRID = 1e-12


def depth_planes(tris: np.ndarray) -> np.ndarray:
    """``[N, 3]`` coefficients (a, b, c) of ``depth = a x + b y + c`` per triangle."""
    m = np.concatenate([tris[:, :, :2], np.ones_like(tris[:, :, :1])], axis=2)  # [N, 3, 3]
    return np.linalg.solve(m, tris[:, :, 2:3])[:, :, 0]


def _halfplane(coef: np.ndarray, bound: float) -> Polygon:
    """The part of the square ``[-bound, bound]^2`` where ``A x + B y + C > 0``."""
    pts = np.array([[-bound, -bound], [bound, -bound], [bound, bound], [-bound, bound]])
    val = pts @ coef[:2] + coef[2]
    out = []
    for k in range(4):
        p, q, sp, sq = pts[k], pts[(k + 1) % 4], val[k], val[(k + 1) % 4]
        if sp >= 0:
            out.append(p)
        if (sp >= 0) != (sq >= 0):
            out.append(p + (q - p) * (sp / (sp - sq)))
    return Polygon(out) if len(out) >= 3 else Polygon()


def _polygonal(geom):
    """The areal part of an overlay result.

    GEOS 3.14 (shapely 2.2) may return a collection that mixes polygons with the lines and
    points that snap-rounding collapsed them to, and refuses such mixed input to the next
    overlay; the collapsed parts have no area, so dropping them changes nothing measured.
    """
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    parts = [p for p in shapely.get_parts(geom) if p.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts, grid_size=GRID) if parts else Polygon()


def visible_regions(tris: np.ndarray) -> list:
    """Visible region (shapely geometry) of every triangle of ``tris [N, 3, 3]``."""
    tris = np.asarray(tris, dtype=np.float64)
    n = tris.shape[0]
    polys = [Polygon(t[:, :2]).buffer(0) for t in tris]
    planes = depth_planes(tris)
    bound = 4.0 * max(1.0, float(np.abs(tris[:, :, :2]).max()))
    out = []
    for i in range(n):
        region = polys[i]
        for j in range(n):
            if i == j or region.is_empty or not region.intersects(polys[j]):
                continue
            # depth_i - depth_j > 0  <=>  j is nearer than i there.
            diff = planes[i] - planes[j]
            if abs(diff[0]) + abs(diff[1]) < 1e-14:
                front = polys[j] if diff[2] > 0 else None
            else:
                front = _polygonal(shapely.intersection(polys[j], _halfplane(diff, bound), grid_size=GRID))
            if front is not None and not front.is_empty:
                region = _polygonal(shapely.difference(region, front, grid_size=GRID))
        out.append(region)
    return out


def pixel_boxes(width: int, height: int) -> list:
    """Pixel squares in row-major order (row 0 = top)."""
    dx, dy = 2.0 / width, 2.0 / height
    return [
        box(-1 + c * dx, 1 - (r + 1) * dy, -1 + (c + 1) * dx, 1 - r * dy) for r in range(height) for c in range(width)
    ]


def pixel_areas(tris: np.ndarray, width: int, height: int) -> np.ndarray:
    """Visible fraction ``[H * W, N]`` of each pixel covered by each triangle."""
    regions = visible_regions(tris)
    pixels = pixel_boxes(width, height)
    pix_area = (2.0 / width) * (2.0 / height)
    out = np.zeros((width * height, len(regions)))
    for j, reg in enumerate(regions):
        if reg.is_empty:
            continue
        areas = shapely.area(shapely.intersection(np.array(pixels, dtype=object), reg, grid_size=GRID))
        out[:, j] = areas / pix_area
    return out


def exact_image(tris: np.ndarray, colors: np.ndarray, background: np.ndarray, width: int, height: int):
    """Exact box-filtered image of NDC triangles.

    Args:
        tris: ``[N, 3, 3]`` (x, y, depth) in image NDC.
        colors: ``[N, 3]`` RGB per triangle.
        background: ``[3]`` RGB.

    Returns:
        ``(image [H, W, 3], coverage [H, W], fractions [H*W, N])`` as float64 numpy arrays.
    """
    frac = pixel_areas(tris, width, height)
    cover = frac.sum(1)
    img = frac @ np.asarray(colors, dtype=np.float64) + (1.0 - cover)[:, None] * np.asarray(background)[None]
    return img.reshape(height, width, 3), cover.reshape(height, width), frac
