"""``torchvec.vectorize`` on degenerate and hostile input: it must neither crash nor hang
(see ``pytest --durations``), and every output must keep the invariants.

Closed meshes with shared vertices and edges; collinear, overlapping and T-junction
edges; zero-area and sub-grid triangles; coincident triangles at equal depth; triangles
on the window border, equal to the window, entirely outside it, with coordinates up to
1e30; no triangles; many copies of one triangle; and penetrating triangles, checked
against an exact half-plane oracle.
"""

import numpy as np
import pytest
import torch
import trimesh
from shapely.geometry import Polygon

import oracle
import torchvec
from vectorize_checks import assert_valid
from scenes import orthographic, penetrating, random_rotation, snap, triangle_window

TOL = 1e-5


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


def _check(tri, window=None, window_area=4.0, method="point", triangles_inside=True, **kw):
    """Run the engine, check invariants and the oracle; return the per-triangle areas."""
    tri = np.asarray(tri, dtype=np.float64).reshape(-1, 3, 3)
    vis = torchvec.vectorize(_t(tri), window=None if window is None else _t(window), **kw)
    assert_valid(vis, len(tri), window_area, triangles=tri if triangles_inside else None)
    got = vis.visible_area_per_triangle(len(tri)).numpy()
    if triangles_inside:
        want = oracle.visible_area_per_triangle(tri, window, method=method)
        np.testing.assert_allclose(got, want, atol=TOL)
    return vis, got


# --- closed meshes -------------------------------------------------------------------

MESHES = {
    "icosphere": lambda: trimesh.creation.icosphere(subdivisions=2),
    "box": lambda: trimesh.creation.box(),
    "cylinder": lambda: trimesh.creation.cylinder(radius=0.5, height=1.5, sections=24),
    "torus": lambda: trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=24, minor_sections=12),
}
CONVEX = {"icosphere", "box", "cylinder"}


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("name", list(MESHES))
def test_closed_mesh(name, seed):
    mesh = MESHES[name]()
    rot = random_rotation(seed)
    tri = orthographic(mesh.vertices, mesh.faces, rot)
    vis, got = _check(tri)
    assert float(vis.areas()[vis.labels >= 0].sum()) == pytest.approx(oracle.foreground_area(tri), abs=TOL)
    if name in CONVEX:
        # A convex closed mesh hides exactly its back faces: a face is seen whole iff its
        # outward normal points to the viewer (towards -z, smaller depth is nearer).
        normal_z = (mesh.face_normals @ rot.T)[:, 2]
        e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
        flat = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        np.testing.assert_allclose(got, np.where(normal_z < 0, flat, 0.0), atol=TOL)


def test_closed_mesh_clipped_by_window():
    # The mesh reaches past the window on all sides; shared edges get cut by it.
    mesh = MESHES["torus"]()
    tri = orthographic(mesh.vertices, mesh.faces, random_rotation(7), extent=1.4)
    vis, _ = _check(tri)
    assert float(vis.areas()[vis.labels >= 0].sum()) == pytest.approx(oracle.foreground_area(tri), abs=TOL)


# --- collinear, overlapping and T-junction edges -------------------------------------


def test_overlapping_collinear_edges():
    tri = [
        [[-0.8, 0.0, 0.3], [-0.2, 0.0, 0.3], [-0.5, 0.5, 0.3]],
        [[-0.5, 0.0, 0.4], [0.3, 0.0, 0.4], [0.0, 0.6, 0.4]],  # base overlaps the first's
        [[-0.9, 0.0, 0.2], [0.9, 0.0, 0.2], [0.0, -0.7, 0.2]],  # shares that line, below it
        [[-0.5, 0.5, 0.1], [0.0, 0.0, 0.1], [0.5, 0.5, 0.1]],  # T-junctions on both
        [[-1.0, -1.0, 0.6], [1.0, -1.0, 0.6], [1.0, 0.0, 0.6]],  # edge on the window border
        [[0.0, -1.0, 0.05], [1.0, -1.0, 0.05], [0.5, -0.5, 0.05]],  # on that same border
    ]
    _check(tri)


def test_fan_around_shared_vertex():
    # Twelve triangles sharing a centre and their side edges, each at its own depth,
    # and a second fan behind with the same centre, rotated by half a sector.
    ang = np.linspace(0, 2 * np.pi, 13)
    tri = []
    for k in range(12):
        for phase, depth in ((0.0, 0.2 + 0.01 * k), (np.pi / 12, 0.6 + 0.01 * k)):
            a, b = ang[k] + phase, ang[k + 1] + phase
            tri.append([[0.1, -0.05, depth], [0.1 + 0.8 * np.cos(a), -0.05 + 0.8 * np.sin(a), depth], [0.1 + 0.8 * np.cos(b), -0.05 + 0.8 * np.sin(b), depth]])
    _check(tri)


@pytest.mark.parametrize("merge", [False, True])
@pytest.mark.parametrize("seed", range(12))
def test_lattice_soup(seed, merge):
    # Vertices on a coarse lattice: many shared vertices, collinear and overlapping
    # edges, T-junctions and whole coincident triangles; depths from a small set give
    # exact ties, which go to the lower index.
    rng = np.random.default_rng(1000 + seed)
    n = 20
    xy = rng.integers(-4, 5, size=(n, 3, 2)) / 4.0
    depth = rng.choice([0.2, 0.5, 0.8], size=n)
    tri = np.concatenate([xy, np.repeat(depth[:, None, None], 3, axis=1)], axis=2)
    _check(tri, merge_convex=merge)


# --- zero-area, sub-grid and flipped triangles ---------------------------------------


def test_zero_area_triangles_dropped():
    tri = [
        [[-0.5, -0.5, 0.2], [0.5, 0.5, 0.2], [0.0, 0.0, 0.2]],  # collinear
        [[0.3, 0.3, 0.1], [0.3, 0.3, 0.1], [0.6, 0.1, 0.1]],  # repeated vertex
        [[0.2, 0.2, 0.1], [0.2, 0.2, 0.1], [0.2, 0.2, 0.1]],  # a point
        [[-0.9, -0.9, 0.5], [0.9, -0.9, 0.5], [0.0, 0.9, 0.5]],  # a real one behind
        [[0.0, 0.0, 0.05], [1.0, 0.0, 0.05], [0.5, 1e-10, 0.05]],  # rounds to a segment
    ]
    vis, got = _check(tri)
    assert np.all(got[[0, 1, 2]] == 0.0)
    assert got[4] < 1e-9
    assert got[3] == pytest.approx(0.5 * 1.8 * 1.8, abs=TOL)
    assert not np.isin(vis.triangle.numpy(), [0, 1, 2]).any(), "zero-area triangles must not own polygons"


def test_all_zero_area():
    tri = [[[-0.5, -0.5, 0.2], [0.5, 0.5, 0.2], [0.0, 0.0, 0.2]]] * 3
    vis, got = _check(tri)
    assert len(vis) == 1 and int(vis.triangle[0]) == -1
    assert np.all(got == 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_sub_grid_triangles(seed):
    # Triangles smaller than one fixed-point step (2^-30 ~ 9.3e-10), in front of a big one.
    rng = np.random.default_rng(1100 + seed)
    n = 200
    centre = rng.uniform(-0.9, 0.9, size=(n, 1, 2))
    xy = centre + rng.uniform(-4e-10, 4e-10, size=(n, 3, 2))
    small = np.concatenate([xy, np.full((n, 3, 1), 0.1)], axis=2)
    big = np.array([[[-1.0, -1.0, 0.5], [1.0, -1.0, 0.5], [1.0, 1.0, 0.5]]])
    tri = np.concatenate([small, big])
    vis, got = _check(tri)
    assert np.all(got[:n] < 1e-15)
    assert got[n] == pytest.approx(2.0, abs=TOL)


def test_flipped_windings_equal_areas():
    # The same soup with every triangle's winding reversed gives the same answer.
    rng = np.random.default_rng(1200)
    xy = rng.uniform(-1, 1, size=(15, 3, 2))
    tri = np.concatenate([xy, np.repeat(rng.permutation(15)[:, None, None] / 20.0, 3, axis=1)], axis=2)
    _, a = _check(tri)
    _, b = _check(tri[:, ::-1].copy())
    np.testing.assert_allclose(a, b, atol=1e-9)


# --- coincident triangles -------------------------------------------------------------


def test_coincident_equal_depth_lower_index_wins():
    t = np.array([[-0.6, -0.4, 0.5], [0.7, -0.3, 0.5], [0.1, 0.8, 0.5]])
    tri = [t, t[[1, 2, 0]], t[::-1], t]  # same triangle: rotated, flipped, repeated
    vis, got = _check(tri)
    area = Polygon(t[:, :2]).area
    np.testing.assert_allclose(got, [area, 0.0, 0.0, 0.0], atol=TOL)
    # A copy strictly in front wins however late it comes.
    front = t.copy()
    front[:, 2] = 0.4
    _, got = _check(tri + [front])
    np.testing.assert_allclose(got, [0.0, 0.0, 0.0, 0.0, area], atol=TOL)


def test_coplanar_partial_overlap_lower_index_wins():
    tri = [
        [[0.0, -0.5, 0.5], [0.8, 0.3, 0.5], [-0.2, 0.6, 0.5]],
        [[-0.7, -0.6, 0.5], [0.4, -0.2, 0.5], [-0.3, 0.5, 0.5]],
    ]
    for order in ([0, 1], [1, 0]):
        _check(np.asarray(tri)[order])


@pytest.mark.parametrize("depth_step", [0.0, -1e-3, 1e-3])
def test_many_copies(depth_step):
    # 300 copies of one triangle: equal depths (ties), each nearer, or each farther.
    t = np.array([[-0.6, -0.4, 0.5], [0.7, -0.3, 0.5], [0.1, 0.8, 0.5]])
    n = 300
    tri = np.repeat(t[None], n, axis=0)
    tri[:, :, 2] += depth_step * np.arange(n)[:, None]
    vis, got = _check(tri, triangles_inside=False)
    winner = n - 1 if depth_step < 0 else 0
    area = Polygon(t[:, :2]).area
    assert got[winner] == pytest.approx(area, abs=TOL)
    assert np.delete(got, winner).max() < TOL
    # Hidden copies must not fragment the output: no more polygons than with one copy.
    single = torchvec.vectorize(_t(t[None]))
    assert len(vis) <= len(single)


# --- the window: border, equal, outside ------------------------------------------------


def test_triangles_on_window_border():
    half = [[-1.0, -1.0, 0.5], [1.0, -1.0, 0.5], [1.0, 1.0, 0.5]]
    vis, got = _check([half])
    assert got[0] == pytest.approx(2.0, abs=1e-12)
    # Outside, touching the window along its right edge or at a corner only.
    outside = [[[1.0, -1.0, 0.1], [2.0, 0.0, 0.1], [1.0, 1.0, 0.1]], [[1.0, 1.0, 0.1], [2.0, 1.0, 0.1], [1.0, 2.0, 0.1]]]
    vis, got = _check([half] + outside)
    assert np.all(got[1:] == 0.0)
    # Inscribed: every vertex on the border.
    _check([[[0.0, -1.0, 0.3], [1.0, 0.0, 0.3], [-1.0, 1.0, 0.3]], half])


def test_triangles_equal_to_window():
    square = [[[-1.0, -1.0, 0.5], [1.0, -1.0, 0.5], [1.0, 1.0, 0.5]], [[-1.0, -1.0, 0.5], [1.0, 1.0, 0.5], [-1.0, 1.0, 0.5]]]
    vis, got = _check(square)
    np.testing.assert_allclose(got, [2.0, 2.0], atol=1e-12)
    assert not (vis.labels == -1).any(), "no window left uncovered"
    win = triangle_window()
    area = Polygon(win).area
    tri = np.concatenate([win, np.full((3, 1), 0.5)], axis=1)[None]
    vis, got = _check(tri, window=win, window_area=area)
    assert got[0] == pytest.approx(area, rel=1e-9)
    assert not (vis.labels == -1).any()


def test_triangles_entirely_outside():
    tri = [
        [[1.5, 1.5, 0.2], [3.0, 1.5, 0.2], [2.0, 3.0, 0.2]],
        [[-5.0, -5.0, 0.2], [-1.5, -5.0, 0.2], [-3.0, -1.01, 0.2]],
        [[2.0, 2.0, 0.1], [1e30, 2.0, 0.1], [2.0, 1e30, 0.1]],
        [[-1.0, 1.0 + 2**-29, 0.3], [1.0, 1.0 + 2**-29, 0.3], [0.0, 2.0, 0.3]],  # two grid steps above
    ]
    vis, got = _check(tri, triangles_inside=False)
    assert np.all(got == 0.0)
    assert len(vis) == 1 and int(vis.labels[0]) == -1


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_no_triangles(dtype):
    vis = torchvec.vectorize(torch.zeros((0, 3, 3), dtype=dtype))
    assert_valid(vis, 0)
    assert len(vis) == 1 and int(vis.labels[0]) == -1 and int(vis.triangle[0]) == -1
    assert Polygon(vis.polygon(0).numpy()).equals(oracle.window_polygon())


# --- huge coordinates -------------------------------------------------------------------


@pytest.mark.parametrize("huge", [1e6, 1e12, 1e17, 1e30])
def test_huge_coordinates(huge):
    # Each huge triangle's part inside the window is known exactly; the oracle sees that
    # part as small triangles (`clip`, with the same depth plane), the engine the original.
    h = huge
    slope = 0.1 / h  # a slanted plane that stays finite at the far vertices
    def plane(p):
        return 0.5 + slope * p[0]

    huge_xy = [
        ([[-h, 0.0], [h, 0.0], [0.0, h]], [[[-1, 0], [1, 0], [1, 1]], [[-1, 0], [1, 1], [-1, 1]]]),  # upper half
        ([[-h, -h / 2], [h, h / 2], [0.0, h]], [[[-1, -0.5], [1, 0.5], [1, 1]], [[-1, -0.5], [1, 1], [-1, 1]]]),  # above y = x/2
        ([[0.0, 0.0], [h, 0.0], [0.0, h]], [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]]),  # a quadrant
    ]
    small = [
        [[-0.5, 0.2, 0.1], [0.4, 0.3, 0.1], [0.0, 0.9, 0.1]],  # in front of everything
        [[-0.9, -0.9, 0.9], [0.9, -0.8, 0.9], [0.2, 0.95, 0.9]],  # behind everything
    ]
    for big, clip in huge_xy:
        tri = [[[*p, plane(p)] for p in big]] + small
        ref = [[[*p, plane(p)] for p in c] for c in clip] + small
        vis = torchvec.vectorize(_t(tri))
        assert_valid(vis, len(tri))
        got = vis.visible_area_per_triangle(len(tri)).numpy()
        want = oracle.visible_area_per_triangle(np.asarray(ref, dtype=np.float64))
        want = np.concatenate([[want[0] + want[1]], want[2:]])
        np.testing.assert_allclose(got, want, atol=1e-6)
        perm = [2, 0, 1]
        again = torchvec.vectorize(_t(np.asarray(tri)[perm]), insertion_order="given")
        again = again.visible_area_per_triangle(3).numpy()
        np.testing.assert_allclose(again, got[perm], atol=1e-6)


def test_huge_triangle_diagonal_window_corners():
    # Edges on y = x pass exactly through two window corners.
    h = 1e12
    tri = [[[-h, -h, 0.5], [h, h, 0.5], [-h, h, 0.5]]]
    vis = torchvec.vectorize(_t(tri))
    assert_valid(vis, 1)
    assert float(vis.visible_area_per_triangle(1)[0]) == pytest.approx(2.0, abs=1e-9)


# --- penetrating triangles ---------------------------------------------------------------


def test_penetrating_x_pair():
    # Two triangles crossing in an X in depth along x = 0: left of it the slanted one is
    # nearer, right of it the flat one.
    flat = [[-0.8, -0.7, 0.5], [0.8, -0.7, 0.5], [0.0, 0.8, 0.5]]
    slanted = [[-0.7, 0.7, 0.5 - 0.21], [0.7, 0.7, 0.5 + 0.21], [0.0, -0.8, 0.5]]
    tri = np.array([flat, slanted])
    assert oracle.penetrating_pairs(tri) == [(0, 1)]
    vis, got = _check(tri, method="halfplane")
    # The half-plane answer, once more by hand: each loses the overlap on its far side.
    ov = Polygon(tri[0, :, :2]).intersection(Polygon(tri[1, :, :2]))
    left = ov.intersection(Polygon([[-1, -1], [0, -1], [0, 1], [-1, 1]])).area
    right = ov.area - left
    full = [Polygon(t[:, :2]).area for t in tri]
    np.testing.assert_allclose(got, [full[0] - left, full[1] - right], atol=TOL)
    # Without the split, each overlap goes whole to one of the two; invariants still hold.
    vis = torchvec.vectorize(_t(tri), split_penetrating=False)
    assert_valid(vis, 2, triangles=tri)
    total = vis.visible_area_per_triangle(2).sum()
    assert float(total) == pytest.approx(oracle.foreground_area(tri), abs=TOL)


@pytest.mark.parametrize("seed", range(15))
def test_penetrating_soup(seed):
    scene = penetrating(1300 + seed)
    _check(scene.triangles, method="halfplane")
    _check(scene.triangles[::-1].copy(), method="halfplane")


def test_penetrating_soup_has_penetrations():
    # The soups above must actually exercise the split.
    count = sum(bool(oracle.penetrating_pairs(penetrating(1300 + s).triangles)) for s in range(15))
    assert count >= 10


def test_depth_planes_meeting_on_window_diagonals():
    # Planes meeting exactly along the window's diagonals: along the overlap's border
    # (touching, not penetrating) for the first pair, through two window corners for the
    # third triangle against the first.
    tri = snap([
        [[-1.2, -1.2, 0.5], [1.2, -1.2, 0.5], [1.2, 1.2, 0.5]],  # flat, below y = x
        [[-1.2, -1.2, 0.5], [1.2, -1.2, 0.9], [-1.2, 1.2, 0.1]],  # z = 0.5 + (x - y) / 6
        [[1.2, -1.2, 0.5], [1.2, 1.2, 0.9], [-1.2, 1.2, 0.5]],  # z = 0.5 + (x + y) / 6
    ])
    _, got = _check(tri[:2], method="halfplane")
    np.testing.assert_allclose(got, [2.0, 1.0], atol=TOL)
    _check(tri, method="halfplane")
    _check(tri[::-1].copy(), method="halfplane")
