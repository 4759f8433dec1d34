"""The fused C++ provenance rebuild (``torchvec.rebuild_vertices``) and C++ shoelace areas.

Oracle: ``torchvec.provenance.recompute_vertices``, the same formulas as plain torch ops
(differentiated by torch's autograd), on synthetic provenance covering every vertex kind
and line type and on the engine's own output for the bunny (one beam, window edges and
corners) and the dragon (pixel beams, grid lines). Plus gradcheck of the analytic
backward, thread-count independence of its bits, and clear errors for bad rows.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import exact_rebuild
import torchvec
from torchvec import provenance as P
from torchvec.rebuild import rebuild_vertices
from scenes import penetrating, perspective, snap

D = torch.float64
ROOT = Path(__file__).resolve().parents[1]
GRID = (-1.0, -1.0, 2.0 / 7, 2.0 / 5)
LINE_TYPES = (P.TRIANGLE_EDGE, P.WINDOW_EDGE, P.PENETRATION, P.GRID_X, P.GRID_Y, P.CELL_X, P.CELL_Y)
X_LINES, Y_LINES = {P.GRID_X, P.CELL_X}, {P.GRID_Y, P.CELL_Y}  # x = const, y = const


def _random_inputs(seed: int, n: int = 5, k: int = 5):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 3, 2, generator=g, dtype=D) * 2 - 1
    depth = torch.rand(n, 3, 1, generator=g, dtype=D)
    ang = torch.arange(k, dtype=D) * 2 * torch.pi / k + 0.3
    window = torch.stack([0.9 * ang.cos(), 0.8 * ang.sin()], 1) + 0.05 * torch.rand(k, 2, generator=g, dtype=D)
    return torch.cat([xy, depth], -1), window, g


def _line(g, t: int, n: int, k: int):
    pick = lambda m: int(torch.randint(m, (1,), generator=g))  # noqa: E731
    if t == P.TRIANGLE_EDGE:
        return [t, pick(n), pick(3)]
    if t == P.WINDOW_EDGE:
        return [t, pick(k), -1]
    if t == P.PENETRATION:
        a = pick(n)
        return [t, a, (a + 1 + pick(n - 1)) % n]
    if t in (P.CELL_X, P.CELL_Y):  # fixed-point coordinates within the guard box
        return [t, int(torch.randint(-(1 << 31), 1 << 31, (1,), generator=g)), -1]
    return [t, pick(7) - 1, -1]  # grid lines, one off the image too


def synthetic_provenance(seed: int, per_pair: int = 2, n: int = 5, k: int = 5):
    """Rows of every kind: triangle vertices, window corners and crossings of every ordered
    pair of line types (except parallel grid lines); crossings far from the window (badly
    conditioned) are dropped."""
    tri, window, g = _random_inputs(seed, n, k)
    rows = [[P.TRIANGLE_VERTEX, i, e, -1, -1, -1, -1] for i in range(n) for e in range(3)]
    rows += [[P.WINDOW_CORNER, w, -1, -1, -1, -1, -1] for w in range(k)]
    for ta in LINE_TYPES:
        for tb in LINE_TYPES:
            if {ta, tb} <= X_LINES or {ta, tb} <= Y_LINES:
                continue  # parallel
            made = 0
            while made < per_pair:
                row = [P.CROSSING, *_line(g, ta, n, k), *_line(g, tb, n, k)]
                r = torch.tensor([row])
                la, lb = (P._lines(r[:, c], r[:, c + 1], r[:, c + 2], tri, window, GRID)[0] for c in (1, 4))
                # (Nearly) one line twice: 0/0 here, rounding noise in torch; keep well-posed rows.
                sin = (la[0] * lb[1] - la[1] * lb[0]) / (la[:2].norm() * lb[:2].norm())
                v = P.recompute_vertices(r, tri, window, grid=GRID)
                if abs(float(sin)) > 0.05 and float(v.abs().max()) < 3.0:
                    rows.append(row)
                    made += 1
    return torch.tensor(rows, dtype=torch.int64), tri, window


def _both(prov, tri, window, grid, weights=None):
    """Values and (triangle, window) gradients of sum(weights * v) by both implementations."""
    out = []
    for fn in (P.recompute_vertices, rebuild_vertices):
        t, w = tri.clone().requires_grad_(), window.clone().requires_grad_()
        v = fn(prov, t, w, grid=grid)
        wt = torch.ones_like(v) if weights is None else weights
        gt, gw = torch.autograd.grad((v * wt).sum(), (t, w), allow_unused=True, materialize_grads=True)
        out.append((v.detach(), gt, gw))
    return out


def _assert_rel(a, b, rel, what):
    scale = float(a.abs().max()) if a.numel() else 0.0
    err = float((a - b).abs().max()) if a.numel() else 0.0
    assert err <= rel * max(scale, 1e-300), f"{what}: max error {err:.3g} vs scale {scale:.3g}"


def _crossing_sine(prov, tri, window, grid):
    """Per row, |sin| of the angle between a crossing's two lines (1 for other kinds)."""
    sin = torch.ones(prov.shape[0], dtype=D)
    m = prov[:, 0] == P.CROSSING
    if m.any():
        r = prov[m]
        la, lb = (P._lines(r[:, c], r[:, c + 1], r[:, c + 2], tri, window, grid)[:, :2] for c in (1, 4))
        la, lb = la / la.norm(dim=1, keepdim=True), lb / lb.norm(dim=1, keepdim=True)
        sin[m] = (la[:, 0] * lb[:, 1] - la[:, 1] * lb[:, 0]).abs()
    return sin


def _assert_same_as_oracle(prov, tri, window, grid, rel=1e-12, seed=0, min_sine=1e-2, grad_rel=1e-12):
    """Values agree to ``rel`` once the rounding a crossing amplifies by 1/sin is allowed for
    (torch's cross product rounds differently; near-parallel crossings are ill-conditioned
    in both, see test_provenance._conditioning); gradients, which grow as 1/sin^2, are
    compared to ``grad_rel`` (relative to the largest) through rows whose lines meet at
    |sin| >= min_sine. Returns the weights and both triangle gradients."""
    sin = _crossing_sine(prov, tri, window, grid)
    g = torch.Generator().manual_seed(seed)
    weights = torch.randn(prov.shape[0], 2, generator=g, dtype=D) * (sin >= min_sine).unsqueeze(1)
    (va, ga, wa), (vb, gb, wb) = _both(prov, tri, window, grid, weights)
    finite = torch.isfinite(va).all(1)
    assert torch.equal(finite, torch.isfinite(vb).all(1))
    scale = float(va[finite].abs().max())
    err = ((va - vb).abs().amax(1) * sin.clamp(max=1.0))[finite]
    assert float(err.max()) <= rel * scale, f"vertex {int(err.argmax())}: scaled error {float(err.max()):.3g}"
    assert int((sin < min_sine).sum()) <= max(2, prov.shape[0] // 100), "few rows are ill-conditioned"
    if bool(finite[sin >= min_sine].all()):
        _assert_rel(ga, gb, grad_rel, "triangle gradient")
        _assert_rel(wa, wb, grad_rel, "window gradient")
    return weights, ga, gb


def _assert_near_exact_where_they_differ(prov, tri, window, grid, weights, ga, gb, rel):
    """On the triangle where the two float64 gradients differ most, both are within ``rel``
    (of the largest gradient) of the exact rational derivative."""
    i = int((ga - gb).abs().amax((1, 2)).argmax())
    exact = exact_rebuild.triangle_gradient(prov, tri, window, grid, weights, i)
    scale = float(ga.abs().max())
    for name, g in (("torch", ga), ("fused", gb)):
        err = float((g[i] - exact).abs().max())
        assert err <= rel * scale, f"{name} gradient of triangle {i}: {err:.3g} from exact (scale {scale:.3g})"


# -- synthetic provenance: every kind and line type ---------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_matches_recompute_vertices_every_line_type(seed):
    prov, tri, window = synthetic_provenance(seed)
    _assert_same_as_oracle(prov, tri, window, GRID, seed=seed)


@pytest.mark.parametrize("seed", range(3))
def test_gradcheck(seed):
    prov, tri, window = synthetic_provenance(100 + seed, per_pair=1)
    f = lambda t, w: rebuild_vertices(prov, t, w, grid=GRID)  # noqa: E731
    assert torch.autograd.gradcheck(f, (tri.clone().requires_grad_(), window.clone().requires_grad_()), eps=1e-6, atol=1e-6)


def test_gradgradcheck_goes_through_the_oracle():
    # torch.autograd.functional.jvp (used on render) differentiates the backward.
    prov, tri, window = synthetic_provenance(200, per_pair=1, n=3, k=4)
    f = lambda t, w: rebuild_vertices(prov, t, w, grid=GRID)  # noqa: E731
    assert torch.autograd.gradgradcheck(f, (tri.clone().requires_grad_(), window.clone().requires_grad_()), eps=1e-6, atol=1e-5)


def test_float32_in_float32_out():
    prov, tri, window = synthetic_provenance(3)
    v = rebuild_vertices(prov, tri.float(), window.float(), grid=GRID)
    assert v.dtype == torch.float32
    torch.testing.assert_close(v, P.recompute_vertices(prov, tri, window, grid=GRID).float())


def test_degenerate_triangle_without_plane_use_gets_a_finite_gradient():
    # Only triangles whose depth plane a row names go through it; a flat one elsewhere must
    # not turn its gradient into 0/0.
    prov, tri, window = synthetic_provenance(4)
    tri = torch.cat([tri, tri[:1, [0, 0, 1]]])  # repeated vertex: zero projected area
    extra = torch.tensor([[P.TRIANGLE_VERTEX, tri.shape[0] - 1, 2, -1, -1, -1, -1]])
    t = tri.clone().requires_grad_()
    v = rebuild_vertices(torch.cat([prov, extra]), t, window, grid=GRID)
    (g,) = torch.autograd.grad(v.sum(), t)
    assert torch.isfinite(g).all()
    assert torch.equal(g[-1, 2], torch.tensor([1.0, 1.0, 0.0], dtype=D))


# -- the engine's own provenance -----------------------------------------------------------


@pytest.fixture(scope="module")
def bunny_beam():
    mesh = trimesh.load(ROOT / "tests" / "data" / "bunny.obj", process=False, force="mesh")
    tri = torch.from_numpy(perspective(mesh.vertices, mesh.faces))
    return tri, torchvec.vectorize(tri)


def test_matches_recompute_vertices_on_the_bunny(bunny_beam):
    tri, vis = bunny_beam
    kinds = torch.bincount(vis.provenance[:, 0], minlength=3)
    assert (kinds > 0).all(), "the bunny beam has every vertex kind"
    # Tiny triangles (edges ~1e-2 of the window) make the homogeneous line coefficients
    # cancel: the two roundings differ by up to ~1e-10 of the largest gradient, and both
    # are that close to the exact derivative.
    found = _assert_same_as_oracle(vis.provenance, tri, vis.window, None, grad_rel=1e-10)
    _assert_near_exact_where_they_differ(vis.provenance, tri, vis.window, None, *found, rel=1e-10)


def test_matches_recompute_vertices_on_penetration_lines():
    with_penetration = 0
    for seed in range(2600, 2605):
        tri = torch.from_numpy(snap(penetrating(seed).triangles))
        vis = torchvec.vectorize(tri)
        cross = vis.provenance[vis.provenance[:, 0] == P.CROSSING]
        with_penetration += int(((cross[:, 1] == P.PENETRATION) | (cross[:, 4] == P.PENETRATION)).any())
        _assert_same_as_oracle(vis.provenance, tri, vis.window, None, seed=seed)
    assert with_penetration >= 2


@pytest.fixture(scope="module")
def dragon_pixels():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_primary

    v, f = bench_primary._load({"mesh": "dragon"})
    scene, _ = bench_primary._scene(v, f, torch.rand(f.shape[0], 3, dtype=D), 96)
    tri = torchvec.project_scene(scene).triangles.detach()
    return tri, torchvec.pixel_polygons(tri, 96, 96, tile=8)


def test_matches_recompute_vertices_on_the_dragon(dragon_pixels):
    tri, polys = dragon_pixels
    window = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=D)
    # As on the bunny; which crossings the tiles have depends on the engine's cut order,
    # and after a change of it the torch oracle's worst gradient was 1.6e-10 from exact
    # (the fused one 5e-11).
    found = _assert_same_as_oracle(polys.provenance, tri, window, polys.grid, grad_rel=3e-10)
    _assert_near_exact_where_they_differ(polys.provenance, tri, window, polys.grid, *found, rel=3e-10)
    # and through the areas, as the renderer uses them
    w = torch.randn(len(polys), dtype=D, generator=torch.Generator().manual_seed(5))
    grads = []
    for fn in (P.recompute_vertices, rebuild_vertices):
        t = tri.clone().requires_grad_()
        area = torchvec.polygon_areas(fn(polys.provenance, t, window, grid=polys.grid), polys.offsets)
        grads.append(torch.autograd.grad((area * w).sum(), t)[0])
    _assert_rel(grads[0], grads[1], 1e-10, "area gradient")


_THREADS_SCRIPT = """
import hashlib, sys, torch
sys.path.insert(0, {tests!r})
from test_rebuild import synthetic_provenance, GRID
from torchvec.rebuild import rebuild_vertices
prov, tri, window = synthetic_provenance(7)
# many rows naming few triangles, over several fixed blocks of the backward
idx = torch.randint(prov.shape[0], (70000,), generator=torch.Generator().manual_seed(0))
prov = prov[idx]
t, w = tri.clone().requires_grad_(), window.clone().requires_grad_()
v = rebuild_vertices(prov, t, w, grid=GRID)
gt, gw = torch.autograd.grad((v * torch.randn(v.shape, dtype=v.dtype, generator=torch.Generator().manual_seed(1))).sum(), (t, w))
print(hashlib.sha256(v.detach().numpy().tobytes() + gt.numpy().tobytes() + gw.numpy().tobytes()).hexdigest())
"""


def test_bits_do_not_depend_on_the_thread_count():
    digests = set()
    for threads in (1, 2, 3):
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
        code = _THREADS_SCRIPT.format(tests=str(ROOT / "tests"))
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        digests.add(out.stdout.strip().splitlines()[-1])
    assert len(digests) == 1


# -- errors --------------------------------------------------------------------------------


def _small():
    prov, tri, window = synthetic_provenance(9, per_pair=1)
    return prov, tri, window


@pytest.mark.parametrize(
    "row,match",
    [
        ([P.TRIANGLE_VERTEX, 99, 0, -1, -1, -1, -1], "row 3: a TRIANGLE_VERTEX names a triangle out of range"),
        ([P.TRIANGLE_VERTEX, 0, 3, -1, -1, -1, -1], "row 3: a TRIANGLE_VERTEX names a vertex outside 0..2"),
        ([P.WINDOW_CORNER, 5, -1, -1, -1, -1, -1], "row 3: a WINDOW_CORNER names a corner out of range"),
        ([7, 0, 0, -1, -1, -1, -1], "row 3: unknown vertex kind"),
        ([P.CROSSING, P.TRIANGLE_EDGE, 0, 3, P.WINDOW_EDGE, 0, -1], "row 3: a TRIANGLE_EDGE line names an edge"),
        ([P.CROSSING, P.TRIANGLE_EDGE, 0, 0, P.WINDOW_EDGE, -1, -1], "row 3: a WINDOW_EDGE line names a window edge"),
        ([P.CROSSING, P.PENETRATION, 0, 5, P.WINDOW_EDGE, 0, -1], "row 3: a PENETRATION line names a triangle"),
        ([P.CROSSING, 9, 0, 0, P.WINDOW_EDGE, 0, -1], "row 3: unknown line type"),
        ([P.CROSSING, P.CELL_X, 1 << 40, -1, P.WINDOW_EDGE, 0, -1], "row 3: a CELL line lies outside the guard box"),
    ],
)
def test_exception_bad_rows(row, match):
    prov, tri, window = _small()
    prov = prov.clone()
    prov[3] = torch.tensor(row)
    prov[10] = torch.tensor(row)  # the first bad row is the one reported
    with pytest.raises(ValueError, match=match):
        rebuild_vertices(prov, tri, window, grid=GRID)
    with pytest.raises(ValueError, match=match):
        torch.ops.torchvec.rebuild_vertices_backward(torch.zeros(prov.shape[0], 2, dtype=D), prov, tri, window, list(GRID))


def test_exception_grid_lines_without_grid():
    prov, tri, window = _small()
    with pytest.raises(ValueError, match="pass grid=\\(x0, y0, dx, dy\\)"):
        rebuild_vertices(prov, tri, window)


@pytest.mark.parametrize(
    "change,error,match",
    [
        (dict(provenance=torch.zeros(4, 7)), TypeError, "provenance must have dtype int64"),
        (dict(provenance=torch.zeros(4, 6, dtype=torch.int64)), ValueError, "provenance must have shape"),
        (dict(triangles=torch.zeros(4, 3, 2, dtype=D)), ValueError, "triangles must have shape"),
        (dict(triangles=torch.zeros(4, 3, 3, dtype=torch.int64)), TypeError, "triangles must be a floating point"),
        (dict(window=torch.zeros(4, 3, dtype=D)), ValueError, "window must have shape"),
        (dict(window=[[0.0, 0.0]]), TypeError, "window must be a torch.Tensor"),
        (dict(grid=(0.0, 1.0)), ValueError, "grid must be"),
    ],
)
def test_exception_bad_arguments(change, error, match):
    prov, tri, window = _small()
    args = dict(provenance=prov, triangles=tri, window=window, grid=GRID, **{})
    args.update(change)
    with pytest.raises(error, match=match):
        rebuild_vertices(**args)


def test_empty_provenance():
    _, tri, window = _small()
    t = tri.clone().requires_grad_()
    v = rebuild_vertices(torch.zeros(0, 7, dtype=torch.int64), t, window)
    assert v.shape == (0, 2)
    (g,) = torch.autograd.grad(v.sum(), t, allow_unused=True, materialize_grads=True)
    assert torch.equal(g, torch.zeros_like(tri))


def test_opcheck():
    prov, tri, window = _small()
    grad = torch.randn(prov.shape[0], 2, dtype=D)
    torch.library.opcheck(torch.ops.torchvec.rebuild_vertices.default, (prov, tri, window, list(GRID)))
    torch.library.opcheck(torch.ops.torchvec.rebuild_vertices_backward.default, (grad, prov, tri, window, list(GRID)))
    verts = torch.rand(7, 2, dtype=D)
    offsets = torch.tensor([0, 3, 7])
    torch.library.opcheck(torch.ops.torchvec.polygon_areas.default, (verts, offsets))
    torch.library.opcheck(torch.ops.torchvec.polygon_areas_backward.default, (verts, offsets, torch.rand(2, dtype=D)))


# -- C++ shoelace areas --------------------------------------------------------------------


def test_polygon_areas_native_matches_torch_formulation():
    g = torch.Generator().manual_seed(2)
    counts = torch.randint(0, 9, (50,), generator=g)  # empty, point and segment polygons too
    offsets = torch.cat([torch.zeros(1, dtype=torch.int64), counts.cumsum(0)])
    verts = torch.rand(int(counts.sum()), 2, generator=g, dtype=D)
    w = torch.randn(50, generator=g, dtype=D)
    out = []
    for v in (verts, verts.float()):  # float64: C++; float32: the torch formulation
        x = v.clone().requires_grad_()
        a = torchvec.polygon_areas(x, offsets)
        out.append((a.double(), torch.autograd.grad((a * w.to(a.dtype)).sum(), x)[0].double()))
    torch.testing.assert_close(out[0][0], out[1][0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out[0][1], out[1][1], rtol=1e-5, atol=1e-6)
    assert (out[0][0][counts < 3] == 0).all()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("offsets", [[1, 3, 7], [0, 5, 3, 7], [0, 3, 6]])
def test_exception_polygon_areas_bad_offsets(offsets, dtype):
    with pytest.raises(ValueError, match="offsets must rise from 0 to the vertex count 7"):
        torchvec.polygon_areas(torch.rand(7, 2, dtype=dtype), torch.tensor(offsets))


def test_polygon_areas_as_numpy_oracle():
    rng = np.random.default_rng(4)
    verts = rng.uniform(-1, 1, size=(10, 2))
    offsets = [0, 4, 10]
    expected = [0.5 * sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(poly, np.roll(poly, -1, 0)))
                for poly in (verts[0:4], verts[4:10])]
    got = torchvec.polygon_areas(torch.from_numpy(verts), torch.tensor(offsets))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-14, atol=1e-15)
