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
