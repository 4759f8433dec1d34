"""Tests of torchvec.subpixel: cutting pixel pieces into sub-cells (against shapely) and
picking the pixels whose radiance bends most."""

import numpy as np
import pytest
import shapely.geometry as sg
import torch

from torchvec.integrals import polygon_areas
from torchvec.subpixel import curved_pixels, split_into_cells

F64 = torch.float64


def _random_pieces(rng, width, height, n, whole=0.3):
    """n convex CCW polygons, each inside a random pixel (random hull of points)."""
    verts, offsets, pixels = [], [0], []
    for _ in range(n):
        col, row = rng.integers(width), rng.integers(height)
        x0, x1 = -1 + 2 * col / width, -1 + 2 * (col + 1) / width
        y1, y0 = 1 - 2 * row / height, 1 - 2 * (row + 1) / height
        pts = np.c_[rng.uniform(x0, x1, 7), rng.uniform(y0, y1, 7)]
        if rng.uniform() < whole:  # the whole pixel, whose corners lie on the cell lines
            pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        hull = sg.MultiPoint(pts).convex_hull
        ring = np.array(hull.exterior.coords)[:-1]
        if sg.LinearRing(ring).is_ccw is False:
            ring = ring[::-1]
        verts.append(ring)
        offsets.append(offsets[-1] + len(ring))
        pixels.append(row * width + col)
    return (torch.tensor(np.concatenate(verts), dtype=F64), torch.tensor(offsets), torch.tensor(pixels))


@pytest.mark.parametrize("seed", range(5))
def test_cells_tile_each_piece_exactly(seed):
    rng = np.random.default_rng(seed)
    w, h, k = 5, 3, 2
    v, off, pix = _random_pieces(rng, w, h, 20)
    sv, soff, src, cell = split_into_cells(v, off, pix, w, h, k)
    areas = polygon_areas(sv, soff)
    assert bool((areas > 0).all())
    for p in range(len(pix)):
        piece = sg.Polygon(v[off[p]:off[p + 1]].numpy())
        mine = (src == p).nonzero().squeeze(1).tolist()
        assert abs(float(areas[mine].sum()) - piece.area) < 1e-14
        for q in mine:
            c = int(cell[q]) - int(pix[p]) * k * k
            col, row = int(pix[p]) % w, int(pix[p]) // w
            sr, sc = c // k, c % k
            x0 = -1 + 2 * (col * k + sc) / (w * k)
            y1 = 1 - 2 * (row * k + sr) / (h * k)
            box = sg.box(x0, y1 - 2 / (h * k), x0 + 2 / (w * k), y1)
            want = piece.intersection(box).area
            assert abs(float(areas[q]) - want) < 1e-14, (p, q, float(areas[q]), want)
    # every non-empty intersection is there
    for p in range(len(pix)):
        piece = sg.Polygon(v[off[p]:off[p + 1]].numpy())
        found = int((src == p).sum())
        col, row = int(pix[p]) % w, int(pix[p]) // w
        expect = 0
        for sr in range(k):
            for sc in range(k):
                x0 = -1 + 2 * (col * k + sc) / (w * k)
                y1 = 1 - 2 * (row * k + sr) / (h * k)
                expect += piece.intersection(sg.box(x0, y1 - 2 / (h * k), x0 + 2 / (w * k), y1)).area > 1e-15
        assert found == expect


def test_cell_areas_gradcheck():
    # Pieces strictly inside their pixels (a vertex on the pixel's border would sit on a
    # cut line, where the cell areas have a kink); interior cut lines cross them.
    rng = np.random.default_rng(9)
    v, off, pix = _random_pieces(rng, 3, 2, 4, whole=0.0)
    v = v.clone().requires_grad_(True)

    def areas(x):
        sv, soff, _, _ = split_into_cells(x, off, pix, 3, 2, 2)
        return polygon_areas(sv, soff)

    torch.autograd.gradcheck(areas, (v,), eps=1e-7, atol=1e-8)


def test_empty_input():
    v = torch.zeros(0, 2, dtype=F64)
    sv, soff, src, cell = split_into_cells(v, torch.zeros(1, dtype=torch.int64), torch.zeros(0, dtype=torch.int64), 2, 2)
    assert sv.shape == (0, 2) and soff.tolist() == [0] and src.numel() == 0 and cell.numel() == 0


def test_curved_pixels_finds_the_kink_and_skips_flat_images():
    w, h = 8, 6
    x = torch.linspace(-1, 1, w, dtype=F64)
    ramp = x.clamp(min=0.1).repeat(h, 1)  # bends at columns 3 (0.1 | 0.143) and 4
    img = ramp.reshape(-1, 1).expand(-1, 3)
    chosen = curved_pixels(img, w, h, 2 * h / (w * h))
    cols = sorted(set((chosen % w).tolist()))
    assert cols == [3, 4]
    assert curved_pixels(torch.ones(w * h, 3, dtype=F64), w, h, 0.5).numel() == 0
    assert curved_pixels(img, w, h, 0.0).numel() == 0
    assert curved_pixels(img, w, h, 1.0).numel() <= w * h
