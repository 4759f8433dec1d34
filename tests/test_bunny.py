"""A whole mesh in one beam (paper Fig. 5 right): the full Stanford bunny, 69,451
triangles, seen orthographically and through a perspective camera.

Every invariant must hold on an output this large, the polygons must tile the window,
and the visible foreground must be exactly the union of the projected triangles.
"""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import oracle
import torchvec
from torchvec import provenance as P
from torchvec.rebuild import rebuild_vertices
from vectorize_checks import assert_convex_ccw, assert_inside_triangles, assert_no_overlaps, assert_structure, assert_tiles
from scenes import orthographic, perspective

BUNNY = Path(__file__).parent / "data" / "bunny.obj"


@pytest.fixture(scope="module")
def bunny():
    mesh = trimesh.load(BUNNY, process=False, force="mesh")
    assert len(mesh.faces) == 69451
    return mesh


PROJECTIONS = {
    "orthographic": lambda m: orthographic(m.vertices, m.faces),
    "perspective": lambda m: perspective(m.vertices, m.faces),
}


@pytest.mark.parametrize("projection", list(PROJECTIONS))
def test_bunny_in_one_beam(bunny, projection):
    tri = PROJECTIONS[projection](bunny)
    n = len(tri)
    vis = torchvec.vectorize(torch.from_numpy(tri))
    assert_structure(vis, n)
    assert_convex_ccw(vis, vis.window.numpy())
    areas = assert_tiles(vis, 4.0)
    # Pairwise intersections of ~1e5 polygons take too long; the union test is exact too.
    assert_no_overlaps(vis, method="union")
    assert_inside_triangles(vis, tri)
    foreground = float(areas[vis.labels.numpy() >= 0].sum())
    assert foreground == pytest.approx(oracle.foreground_area(tri), abs=1e-6)
    per_tri = vis.visible_area_per_triangle(n).numpy()
    assert float(per_tri.sum()) == pytest.approx(foreground, abs=1e-9)
    # Much of the bunny is hidden behind itself: the back must not show through.
    assert (per_tri == 0).sum() > n // 4

    # Insertion order: a random shuffle, inserted as given rather than front to back, gives
    # every triangle the same visible area.
    perm = np.random.default_rng(0).permutation(n)
    again = torchvec.vectorize(torch.from_numpy(tri[perm]), insertion_order="given").visible_area_per_triangle(n)
    again = again.numpy()
    got = np.empty(n)
    got[perm] = again
    err = np.abs(got - per_tri)
    assert err.max() < 1e-5, f"triangle {int(err.argmax())} changes by {err.max():.3e} under reordering"


def test_bunny_merge_convex(bunny):
    tri = PROJECTIONS["perspective"](bunny)
    n = len(tri)
    plain = torchvec.vectorize(torch.from_numpy(tri))
    merged = torchvec.vectorize(torch.from_numpy(tri), merge_convex=True)
    assert_structure(merged, n)
    assert_convex_ccw(merged, merged.window.numpy())
    assert_tiles(merged, 4.0)
    assert len(merged) <= len(plain)
    np.testing.assert_allclose(
        merged.visible_area_per_triangle(n).numpy(), plain.visible_area_per_triangle(n).numpy(), atol=1e-8
    )


def test_bunny_through_a_polygonal_window(bunny):
    # A big beam starts with its uncovered window split into cells (CELL_X / CELL_Y lines):
    # through a window that is not its own bounding box, the cells along the border are
    # clipped to it, and the one window edge lying along the box keeps its own line.
    tri = PROJECTIONS["perspective"](bunny)
    n = len(tri)
    window = torch.tensor([[-0.9, -0.95], [0.8, -0.95], [0.97, 0.1], [0.3, 0.9], [-0.6, 0.85], [-0.98, 0.0]], dtype=torch.float64)
    x, y = window[:, 0], window[:, 1]
    window_area = 0.5 * float((x * y.roll(-1) - x.roll(-1) * y).sum())
    vis = torchvec.vectorize(torch.from_numpy(tri), window=window)
    assert_structure(vis, n)
    assert_convex_ccw(vis, window.numpy())
    assert_tiles(vis, window_area)
    assert_no_overlaps(vis, method="union")
    assert_inside_triangles(vis, tri)

    prov = vis.provenance
    crossing = prov[:, 0] == P.CROSSING
    types = torch.cat([prov[crossing, 1], prov[crossing, 4]])
    assert bool((types == P.CELL_X).any() and (types == P.CELL_Y).any())
    # Every vertex, cell corners and cell crossings with the window's edges included, is
    # rebuilt from the inputs, by both rebuilds.
    triangles = torch.from_numpy(tri)
    for rebuilt in (vis.recompute_vertices(triangles), rebuild_vertices(prov, triangles, window)):
        assert float((rebuilt - vis.vertices).abs().max()) < 1e-6
    # The bottom edge (window edge 0) lies along the box: the cells' crossings there are
    # with that edge's line (so they follow the window), not with a constant line.
    on_bottom = (vis.vertices[:, 1] == round(-0.95 * 2**30) / 2**30) & crossing
    rows = prov[on_bottom]
    assert len(rows) > 10
    assert bool(((rows[:, 1] == P.WINDOW_EDGE) & (rows[:, 2] == 0) | (rows[:, 4] == P.WINDOW_EDGE) & (rows[:, 5] == 0)).all())

    # Inserted in index order (no cells), every triangle shows the same area.
    given = torchvec.vectorize(torch.from_numpy(tri), window=window, insertion_order="given")
    err = np.abs(given.visible_area_per_triangle(n).numpy() - vis.visible_area_per_triangle(n).numpy())
    assert err.max() < 1e-5
