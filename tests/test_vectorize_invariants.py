"""Invariants of every ``torchvec.vectorize`` output, and independence of insertion order.

On all the oracle soups (custom hexagon and triangle windows included): polygons convex
and counter-clockwise (exact integer test), no overlaps, areas summing to the window
area, each polygon inside the triangle it names; the same visible area per triangle
whatever the insertion order; shared labels resolved as documented.
"""

import numpy as np
import pytest
import torch

import oracle
import torchvec
from vectorize_checks import assert_valid
from scenes import Scene, depth_layered_labels, hexagon_window, oracle_scenes, slanted_slabs, snap, triangle_window

SCENES = oracle_scenes()
IDS = [s.name for s in SCENES]


def _run(scene, triangles=None, labels=None, **kw):
    tri = torch.from_numpy(scene.triangles if triangles is None else triangles)
    win = None if scene.window is None else torch.from_numpy(scene.window)
    lab = None if labels is None else torch.from_numpy(np.asarray(labels, dtype=np.int64))
    return torchvec.vectorize(tri, labels=lab, window=win, **kw)


@pytest.mark.parametrize("merge", [False, True])
@pytest.mark.parametrize("scene", SCENES, ids=IDS)
def test_invariants(scene, merge):
    vis = _run(scene, merge_convex=merge)
    assert_valid(vis, len(scene.triangles), scene.window_area, triangles=scene.triangles)


@pytest.mark.parametrize("scene", SCENES, ids=IDS)
def test_insertion_order_independent(scene):
    # The default inserts front to back whatever the input order; "given" takes the input
    # order as it is, so random permutations exercise arbitrary insertion orders.
    n = len(scene.triangles)
    base = _run(scene).visible_area_per_triangle(n).numpy()
    rng = np.random.default_rng(len(scene.name) + n)
    for k in range(3):
        perm = np.arange(n) if k == 0 else rng.permutation(n)
        vis = _run(scene, triangles=scene.triangles[perm], insertion_order="given")
        assert_valid(vis, n, scene.window_area, overlaps=False)
        # Triangle perm[k] was inserted as k: map its area back to its original index.
        got = np.empty(n)
        got[perm] = vis.visible_area_per_triangle(n).numpy()
        err = np.abs(got - base)
        assert err.max() < 1e-5, f"{scene.name}: order {perm.tolist()} changes triangle {int(err.argmax())} by {err.max():.3e}"


def test_merge_convex_reduces_polygons():
    # Merging exists to give fewer polygons; over all soups it must not give more.
    plain = sum(len(_run(s)) for s in SCENES)
    merged = sum(len(_run(s, merge_convex=True)) for s in SCENES)
    assert merged <= plain


@pytest.mark.parametrize("shape", ["hexagon", "triangle"])
def test_custom_window_empty_and_full(shape):
    window = hexagon_window() if shape == "hexagon" else triangle_window()
    scene = Scene(shape, np.zeros((0, 3, 3)), window=window)
    vis = _run(scene)
    assert_valid(vis, 0, scene.window_area)
    assert len(vis) == 1 and int(vis.labels[0]) == -1 and int(vis.triangle[0]) == -1
    # A triangle covering the whole window leaves no background.
    big = np.array([[[-3.0, -3.0, 0.5], [3.0, -3.0, 0.5], [0.0, 3.0, 0.5]]])
    vis = _run(scene, triangles=big)
    assert_valid(vis, 1, scene.window_area)
    assert np.all(vis.triangle.numpy() == 0)
    assert float(vis.visible_area_per_triangle(1)[0]) == pytest.approx(scene.window_area, rel=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_polygons_of_many_vertices_against_the_oracle(seed):
    # The engine keeps up to 8 vertices of a polygon inline and moves longer ones to the
    # heap (csrc/core/ring.h). A 24-gon window gives polygons far past 8 from the first
    # cut on, so both storages and the moves between them are exercised here.
    ang = 0.05 * seed + np.arange(24) * (2 * np.pi / 24)
    window = snap(np.stack([0.97 * np.cos(ang), 0.97 * np.sin(ang)], axis=1))
    base = slanted_slabs(1200 + seed, n=3 + seed)  # few: the background keeps window corners
    scene = Scene(f"24-gon-{seed}", base.triangles, window=window)
    for merge in (False, True):
        vis = _run(scene, merge_convex=merge)
        assert_valid(vis, len(scene.triangles), scene.window_area, triangles=scene.triangles)
        sizes = np.diff(vis.offsets.numpy())
        assert sizes.max() > 8, "some polygon has more vertices than fit inline"
        want = oracle.visible_area_per_triangle(scene.triangles, window)
        np.testing.assert_allclose(vis.visible_area_per_triangle(len(scene.triangles)).numpy(), want, atol=1e-5)


@pytest.mark.parametrize("seed", range(10))
def test_shared_labels_per_label_area(seed):
    scene = depth_layered_labels(800 + seed)
    n, num = len(scene.triangles), int(scene.labels.max()) + 1
    vis = _run(scene, labels=scene.labels)
    assert_valid(vis, n, labels=scene.labels, triangles=scene.triangles)
    want = oracle.visible_area_per_label(scene.triangles, scene.labels, num)
    np.testing.assert_allclose(vis.visible_area_per_label(num).numpy(), want, atol=1e-5)


@pytest.mark.parametrize("front", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_one_label_against_all_others(seed, front):
    # A shadow-beam set-up: every occluder shares label 0, one surface has label 1,
    # wholly in front of or behind all of them.
    base = slanted_slabs(900 + seed, n=12)
    tri = base.triangles.copy()
    k = seed % len(tri)
    tri[k, :, 2] = -0.95 if front else 0.95
    labels = np.zeros(len(tri), dtype=np.int64)
    labels[k] = 1
    scene = Scene(f"one-label-{seed}", tri)
    vis = _run(scene, labels=labels)
    assert_valid(vis, len(tri), labels=labels, triangles=tri)
    want = oracle.visible_area_per_label(tri, labels, 2)
    np.testing.assert_allclose(vis.visible_area_per_label(2).numpy(), want, atol=1e-5)
    # Merging the occluders into one label must not leave holes or cover too much.
    uncovered = 4.0 - oracle.foreground_area(tri)
    assert float(vis.areas()[vis.labels == -1].sum()) == pytest.approx(uncovered, abs=1e-5)


@pytest.mark.parametrize("scene", SCENES[:30], ids=IDS[:30])
def test_default_labels_equal_explicit_index_labels(scene):
    # Default labels are the triangle index: passing them explicitly changes nothing.
    n = len(scene.triangles)
    a = _run(scene)
    b = _run(scene, labels=np.arange(n))
    assert torch.equal(a.labels, b.labels) and torch.equal(a.triangle, b.triangle)
    np.testing.assert_array_equal(a.visible_area_per_label(n).numpy(), a.visible_area_per_triangle(n).numpy())
    np.testing.assert_allclose(b.visible_area_per_triangle(n).numpy(), a.visible_area_per_triangle(n).numpy(), atol=1e-12)


def test_big_beam_two_layers():
    # 160k triangles: big enough that the engine's arrays (planes, polygons, provenance,
    # output) are huge-page maps (csrc/core/big_vector.h), not operator new blocks. A
    # 200 x 200 grid of slanted quads covers the window in front of a shifted copy: every
    # front triangle is visible whole, the back layer nowhere, whatever the order.
    k = 200
    s = np.linspace(-1.0, 1.0, k + 1)
    x, y = np.meshgrid(s, s, indexing="ij")
    p = np.stack([x, y, 0.3 + 0.05 * x + 0.02 * y], axis=-1)
    a, b, c, d = p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]
    front = np.concatenate([np.stack([a, b, c], 2).reshape(-1, 3, 3), np.stack([a, c, d], 2).reshape(-1, 3, 3)])
    back = front.copy()
    back[:, :, :2] += 0.3 / k  # edges that cross the front layer's
    back[:, :, 2] += 0.5
    tri = torch.from_numpy(np.concatenate([front, back]))
    vis = torchvec.vectorize(tri)
    assert_valid(vis, tri.shape[0], overlaps=False)
    per_triangle = torch.zeros(tri.shape[0], dtype=torch.float64).index_add_(
        0, vis.triangle[vis.triangle >= 0], vis.areas()[vis.triangle >= 0])
    assert torch.allclose(per_triangle[: front.shape[0]], torch.full((front.shape[0],), 2.0 / k**2, dtype=torch.float64), rtol=1e-6, atol=0.0)  # rounding to the grid: ~3e-7
    assert float(per_triangle[front.shape[0]:].abs().max()) == 0.0
    assert bool((vis.labels >= 0).all())  # nothing of the window left uncovered
