"""Vertex provenance: enough to rebuild every output vertex, and to differentiate areas.

Recomputing the vertices in float64 from provenance and the input alone must give the
engine's vertices to within fixed-point resolution. With the topology (provenance) held
fixed, areas are smooth functions of the triangles: gradcheck them, check that the total
area has no gradient (pieces share their vertices, so the tiling has no cracks), and
compare the gradient with finite differences of the engine itself.
"""

import numpy as np
import pytest
import torch
import trimesh

import torchvec
from torchvec import provenance as P
from torchvec.rebuild import rebuild_vertices
from vectorize_checks import assert_structure
from scenes import custom_window, past_window, penetrating, screen_parallel, slanted_free, slanted_slabs, snap

# Inputs are snapped to the grid so that the engine sees the very lines provenance
# names; the only difference left is the rounding of constructed crossings (2^-31 per
# axis), not the rounding of input vertices, whose effect on a crossing grows as the
# crossing angle shrinks.
TOL = 1e-8

SCENES = (
    [screen_parallel(2000 + s) for s in range(4)]
    + [slanted_slabs(2100 + s) for s in range(4)]
    + [slanted_free(2200 + s) for s in range(3)]
    + [past_window(2300 + s) for s in range(4)]
    + [custom_window(2400 + s, "hexagon") for s in range(2)]
    + [custom_window(2500 + s, "triangle") for s in range(2)]
    + [penetrating(2600 + s) for s in range(5)]
)


def _run(scene, **kw):
    tri = torch.from_numpy(snap(scene.triangles))
    win = None if scene.window is None else torch.from_numpy(scene.window)
    return tri, torchvec.vectorize(tri, window=win, **kw)


def _check_records(prov: np.ndarray, n: int, k: int) -> None:
    """Every record is well formed and names existing triangles, edges and corners."""
    kind = prov[:, 0]
    assert np.isin(kind, [P.TRIANGLE_VERTEX, P.WINDOW_CORNER, P.CROSSING]).all()
    rest = prov[kind != P.CROSSING]
    assert (rest[:, 4:] == -1).all(), "non-crossing records must have -1 in cols 4..6"
    tv = prov[kind == P.TRIANGLE_VERTEX]
    assert ((tv[:, 1] >= 0) & (tv[:, 1] < n) & (tv[:, 2] >= 0) & (tv[:, 2] < 3)).all()
    wc = prov[kind == P.WINDOW_CORNER]
    assert ((wc[:, 1] >= 0) & (wc[:, 1] < k)).all()
    cr = prov[kind == P.CROSSING]
    for cols in ((1, 2, 3), (4, 5, 6)):
        t, a, b = cr[:, cols[0]], cr[:, cols[1]], cr[:, cols[2]]
        # No pixel-grid lines: only renderers cut along pixels. Cell lines only in big beams.
        assert np.isin(t, [P.TRIANGLE_EDGE, P.WINDOW_EDGE, P.PENETRATION, P.CELL_X, P.CELL_Y]).all()
        c = (t == P.CELL_X) | (t == P.CELL_Y)
        assert (np.abs(a[c]) <= 2**30).all() and (b[c] == -1).all(), "cell lines lie in the window"
        e = t == P.TRIANGLE_EDGE
        assert ((a[e] >= 0) & (a[e] < n) & (b[e] >= 0) & (b[e] < 3)).all()
        w = t == P.WINDOW_EDGE
        assert ((a[w] >= 0) & (a[w] < k)).all()
        p = t == P.PENETRATION
        assert ((a[p] >= 0) & (a[p] < n) & (b[p] >= 0) & (b[p] < n) & (a[p] != b[p])).all()


def test_smoke():
    tri = torch.tensor([[[-0.5, -0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.5, 0.5]]], dtype=torch.float64)
    vis = torchvec.vectorize(tri)
    _check_records(vis.provenance.numpy(), 1, 4)
    rec = vis.recompute_vertices(tri)
    torch.testing.assert_close(rec, vis.vertices, atol=TOL, rtol=0)
    # The triangle's own polygon is made of its three vertices.
    k = int((vis.triangle == 0).nonzero()[0])
    rows = vis.provenance[vis.offsets[k] : vis.offsets[k + 1]]
    assert (rows[:, 0] == P.TRIANGLE_VERTEX).all()
    assert sorted(rows[:, 2].tolist()) == [0, 1, 2]


@pytest.mark.parametrize("merge", [False, True])
@pytest.mark.parametrize("scene", SCENES, ids=[s.name for s in SCENES])
def test_recompute_matches_vertices(scene, merge):
    tri, vis = _run(scene, merge_convex=merge)
    assert_structure(vis, len(tri))
    _check_records(vis.provenance.numpy(), len(tri), vis.window.shape[0])
    rec = vis.recompute_vertices(tri)
    assert rec.dtype == torch.float64
    err = (rec - vis.vertices).abs().max(dim=1).values / _conditioning(vis, tri)
    k = int(err.argmax())
    assert float(err[k]) < TOL, f"{scene.name}: vertex {k} {vis.vertices[k].tolist()} recomputed as {rec[k].tolist()} from {vis.provenance[k].tolist()}"


def _conditioning(vis, tri) -> torch.Tensor:
    """Per vertex, 1 / sin of the angle between the two lines of a crossing (1 otherwise).

    A constructed crossing lies on segments whose ends were themselves rounded, so its
    distance from the exact crossing is a few grid steps divided by the sine of the angle
    between the lines: nearly parallel lines amplify rounding, which is conditioning, not
    an engine error. A wrong line in the record gives errors far above this bound.
    """
    prov = vis.provenance
    factor = torch.ones(prov.shape[0], dtype=torch.float64)
    m = prov[:, 0] == P.CROSSING
    if m.any():
        rows = prov[m]
        la = P._lines(rows[:, 1], rows[:, 2], rows[:, 3], tri, vis.window, None)
        lb = P._lines(rows[:, 4], rows[:, 5], rows[:, 6], tri, vis.window, None)
        na = la[:, :2] / la[:, :2].norm(dim=1, keepdim=True)
        nb = lb[:, :2] / lb[:, :2].norm(dim=1, keepdim=True)
        sin = (na[:, 0] * nb[:, 1] - na[:, 1] * nb[:, 0]).abs()
        factor[m] = 1.0 / sin.clamp_min(1e-6)
    return factor


# Minimal scenes shrunk from failing random soups, kept as exact regressions.
SHRUNK = {
    # One triangle crossing the window's right edge: the background is cut along the
    # extension of its edge 1, which must stay on that edge's line up to the top border.
    "edge_extension": (
        [[[1.6739030666649342, 0.5002446947619319, -0.5715843765065074],
          [1.5743638323619962, 0.4935241788625717, -0.5313898166641593],
          [0.9534608814865351, 0.6366197504103184, -0.30306571535766125]]],
        None,
    ),
    # One triangle in a triangular window: every crossing must name two different lines.
    "triangle_window": (
        [[[-1.178665586747229, -0.9227047087624669, -0.5086642280220985],
          [-0.09801511466503143, 0.06062248721718788, -0.550461295992136],
          [-0.2927152793854475, 0.33696618396788836, -0.5091107143089175]]],
        [[-0.9500000001862645, -0.7999999998137355], [0.900000000372529, -0.599999999627471],
         [-0.09999999962747097, 0.9699999997392297]],
    ),
}


@pytest.mark.parametrize("case", list(SHRUNK))
def test_recompute_shrunk_cases(case):
    tri, window = SHRUNK[case]
    tri = torch.from_numpy(snap(tri))  # already on the grid: snapping keeps them exact
    win = None if window is None else torch.tensor(window, dtype=torch.float64)
    vis = torchvec.vectorize(tri, window=win)
    prov = vis.provenance.numpy()
    _check_records(prov, len(tri), vis.window.shape[0])
    cross = prov[prov[:, 0] == P.CROSSING]
    assert not (cross[:, 1:4] == cross[:, 4:7]).all(axis=1).any(), "a crossing of a line with itself"
    err = (vis.recompute_vertices(tri) - vis.vertices).abs().max()
    assert float(err) < TOL


def test_recompute_with_penetration_lines():
    # The soups above must include records of the split along penetration lines.
    records = torch.cat([_run(s)[1].provenance for s in SCENES if s.name.startswith("penetrating")])
    cross = records[records[:, 0] == P.CROSSING]
    assert ((cross[:, 1] == P.PENETRATION) | (cross[:, 4] == P.PENETRATION)).any()


# A small fixed scene in general position: three slanted, non-penetrating triangles
# overlapping each other, one reaching past the window, seen through a hexagon.
GRAD_TRI = [
    [[-0.7, -0.5, 0.30], [0.5, -0.6, 0.35], [0.1, 0.6, 0.32]],
    [[-0.3, -0.1, 0.60], [0.9, 0.2, 0.55], [-0.1, 1.3, 0.62]],
    [[-0.9, 0.3, 0.10], [0.2, -0.2, 0.12], [-0.4, 0.8, 0.08]],
]


def _grad_setup():
    tri = torch.tensor(GRAD_TRI, dtype=torch.float64)
    ang = 0.2 + torch.arange(6, dtype=torch.float64) * torch.pi / 3
    win = torch.stack([0.95 * ang.cos(), 0.95 * ang.sin()], dim=1)
    vis = torchvec.vectorize(tri, window=win)
    # Weight each polygon by who owns it, so every triangle's area matters differently.
    weights = torch.tensor([0.3, 1.0, -0.7, 2.0], dtype=torch.float64)[vis.triangle + 1]
    return tri, win, vis, weights


def _weighted_area(vis, weights):
    def f(tri, win):
        v = P.recompute_vertices(vis.provenance, tri, win)
        return (torchvec.polygon_areas(v, vis.offsets) * weights).sum()

    return f


def test_gradcheck():
    tri, win, vis, weights = _grad_setup()
    f = _weighted_area(vis, weights)
    assert torch.autograd.gradcheck(f, (tri.clone().requires_grad_(), win.clone().requires_grad_()), eps=1e-6, atol=1e-6)


def test_total_area_has_no_gradient():
    # The polygons tile the window for any nearby triangles, so their total area moves
    # only with the window: d/d(triangles) = 0 and d/d(window) = d(window area).
    tri, win, vis, _ = _grad_setup()
    tri = tri.clone().requires_grad_()
    win = win.clone().requires_grad_()
    total = torchvec.polygon_areas(P.recompute_vertices(vis.provenance, tri, win), vis.offsets).sum()
    g_tri, g_win = torch.autograd.grad(total, (tri, win))
    assert float(total.detach()) == pytest.approx(float(vis.areas().sum()), abs=1e-8)
    assert float(g_tri.abs().max()) < 1e-10
    w = win.detach().clone().requires_grad_()
    (g_area,) = torch.autograd.grad(torchvec.polygon_areas(w, torch.tensor([0, 6])).sum(), w)
    torch.testing.assert_close(g_win, g_area, atol=1e-10, rtol=0)


def test_gradient_matches_engine_finite_differences():
    # The provenance gradient of each triangle's visible area must describe how the
    # engine's own answer moves when the triangles move a little.
    tri, win, vis, _ = _grad_setup()
    n = tri.shape[0]
    t = tri.clone().requires_grad_()
    v = P.recompute_vertices(vis.provenance, t, win)
    per_tri = torch.zeros(n + 1, dtype=torch.float64).index_add(0, vis.triangle + 1, torchvec.polygon_areas(v, vis.offsets))[1:]
    rng = np.random.default_rng(3)
    h = 2e-4
    for k in range(n):
        (g,) = torch.autograd.grad(per_tri[k], t, retain_graph=True)
        for _ in range(3):
            u = torch.from_numpy(rng.normal(size=tri.shape))
            plus = torchvec.vectorize(tri + h * u, window=win).visible_area_per_triangle(n)[k]
            minus = torchvec.vectorize(tri - h * u, window=win).visible_area_per_triangle(n)[k]
            fd = float(plus - minus) / (2 * h)
            # Rounding to 2^-30 changes an area by ~1e-9, i.e. ~1e-5 in the quotient.
            assert fd == pytest.approx(float((g * u).sum()), abs=1e-4, rel=1e-3)


def _random_polygons(seed: int):
    rng = np.random.default_rng(seed)
    counts = rng.integers(3, 8, size=5)
    verts = torch.from_numpy(rng.uniform(-1, 1, size=(int(counts.sum()), 2)))
    offsets = torch.from_numpy(np.concatenate([[0], np.cumsum(counts)]))
    return verts, offsets


def test_gradcheck_polygon_areas():
    verts, offsets = _random_polygons(0)
    assert torch.autograd.gradcheck(lambda v: torchvec.polygon_areas(v, offsets), (verts.requires_grad_(),))


def test_gradgradcheck_polygon_areas():
    verts, offsets = _random_polygons(1)
    assert torch.autograd.gradgradcheck(lambda v: torchvec.polygon_areas(v, offsets), (verts.requires_grad_(),))


def test_polygon_areas_values():
    # Counter-clockwise unit square and clockwise triangle: signed shoelace areas.
    v = torch.tensor([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0], [0, 2], [2, 0]], dtype=torch.float64)
    torch.testing.assert_close(torchvec.polygon_areas(v, torch.tensor([0, 4, 7])), torch.tensor([1.0, -2.0], dtype=torch.float64))
    assert torchvec.polygon_areas(v[:0], torch.tensor([0])).shape == (0,)


def _sheared_grid(n, tilt):
    """An n x n grid of quads at depth 0.5, sheared: its rows and columns are lines of
    collinear edges whose corners are not exactly collinear in double."""
    xs = np.linspace(-0.8, 0.8, n + 1)

    def p(i, j):
        return [xs[i] + tilt * xs[j], xs[j] * (1 - tilt) + 0.3 * tilt * xs[i], 0.5]

    faces = []
    for i in range(n):
        for j in range(n):
            faces += [[p(i, j), p(i + 1, j), p(i + 1, j + 1)], [p(i, j), p(i + 1, j + 1), p(i, j + 1)]]
    return np.array(faces)


@pytest.mark.parametrize("n, tilt", [(4, 0.013), (10, 0.013), (16, 0.013), (10, 0.1), (16, 0.1)])
def test_rebuild_along_rows_of_collinear_edges(n, tilt):
    # Regression: cutting along one edge of a grid row crossed another edge of the same
    # row at a grazing angle, far from any corner; the two lines are (nearly) parallel, so
    # the vertex rebuilt from them was NaN or off by up to 1e-2.
    rng = np.random.default_rng(n)
    occluders = rng.uniform(-0.9, 0.9, (5, 3, 3))
    occluders[..., 2] = 0.2
    tri = torch.tensor(np.concatenate([occluders, _sheared_grid(n, tilt)]), dtype=torch.float64)
    vis = torchvec.vectorize(tri)
    window = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=torch.float64)
    for v in (rebuild_vertices(vis.provenance, tri, window), vis.recompute_vertices(tri)):
        assert torch.isfinite(v).all()
        # Not snapped to the grid (unlike TOL's scenes): input rounding shows, ill-conditioned by the crossing angle.
        assert float((v - vis.vertices).abs().max()) < 1e-6


def test_gradient_under_a_subdivided_plate_matches_the_plain_one():
    # A plate split 3 times by midpoint subdivision covers what the plate of 2 triangles
    # covers; its boundary runs along 8 collinear edges per side. The uncovered area's
    # gradient with respect to moving the plate was NaN before cuts along collinear edges
    # were kept from crossing each other.
    corners = [[-0.6, -0.5, 0.5], [0.4, -0.45, 0.5], [0.45, 0.55, 0.5], [-0.55, 0.5, 0.5]]
    mesh = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)
    plain = torch.tensor(mesh.vertices[mesh.faces], dtype=torch.float64)
    for _ in range(3):
        mesh = mesh.subdivide()
    split = torch.tensor(mesh.vertices[mesh.faces], dtype=torch.float64)
    rng = np.random.default_rng(3)
    occluders = torch.tensor(rng.uniform(-0.9, 0.9, (6, 3, 3)), dtype=torch.float64)
    occluders[..., 2] = 0.2
    direction = torch.tensor([1.0, 0.3, 0.0], dtype=torch.float64)
    window = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=torch.float64)

    def uncovered(plate, s, fused):
        tri = torch.cat([occluders, plate + s * direction])
        vis = torchvec.vectorize(tri.detach())
        v = rebuild_vertices(vis.provenance, tri, window) if fused else vis.recompute_vertices(tri)
        return (torchvec.polygon_areas(v, vis.offsets) * (vis.labels < 0)).sum()

    for fused in (True, False):
        grads = []
        for plate in (plain, split):
            s = torch.zeros((), dtype=torch.float64, requires_grad=True)
            grads.append(torch.autograd.grad(uncovered(plate, s, fused), s)[0])
        h = torch.tensor(1e-6, dtype=torch.float64)
        fd = (uncovered(plain, h, fused) - uncovered(plain, -h, fused)) / (2 * h)
        torch.testing.assert_close(grads[0], fd, rtol=1e-7, atol=0)
        torch.testing.assert_close(grads[1], grads[0], rtol=1e-9, atol=0)
