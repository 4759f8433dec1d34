"""Tests of horizon clipping and the analytic polygon irradiance (paper Eq. 10).

Closed forms (parallel square, perpendicular rectangle, whole hemisphere), Monte Carlo of
the clamped cosine for random planar polygons, the analytic backward against finite
differences and against autograd of a naive formula, and degenerate inputs.
"""

import importlib.util
import math
import os
import sys

import numpy as np
import pytest
import torch


def _import_shading():
    """torchvec.shading, even when the C++ engine (torchvec._C) is not built.

    The subpackage is pure PyTorch; if ``import torchvec`` fails on the engine, register the
    parent package without executing its __init__ and import the subpackage from it.
    """
    try:
        import torchvec.shading as shading
    except ImportError:
        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "torchvec")
        spec = importlib.util.spec_from_file_location(
            "torchvec", os.path.join(root, "__init__.py"), submodule_search_locations=[root])
        sys.modules["torchvec"] = importlib.util.module_from_spec(spec)
        import torchvec.shading as shading
    return shading


shading = _import_shading()
polygon_irradiance = shading.polygon_irradiance
clip_polygon_to_horizon = shading.clip_polygon_to_horizon
vector_irradiance = shading.vector_irradiance

F64 = torch.float64


def _square(a, h, dtype=F64):
    """Square of half-size a at height h centred over the origin, counter-clockwise about +z."""
    return torch.tensor([[a, a, h], [-a, a, h], [-a, -a, h], [a, -a, h]], dtype=dtype)


def _parallel_square_form_factor(a, h):
    """Differential area to a centred parallel square: four corner rectangles of a x a,
    F_corner = 1/(2π) [X/√(1+X²) atan(Y/√(1+X²)) + Y/√(1+Y²) atan(X/√(1+Y²))], X = Y = a/h."""
    x = a / h
    s = math.sqrt(1.0 + x * x)
    return 4.0 * (2.0 * x / s * math.atan(x / s)) / (2.0 * math.pi)


def _perpendicular_rectangle_form_factor(c, b, a):
    """Differential area (normal +z) to the rectangle x = c, 0 ≤ y ≤ b, 0 ≤ z ≤ a, whose
    bottom edge lies in the receiver's plane (Howell's catalogue: X = a/b, Y = c/b):
    F = 1/(2π) [atan(1/Y) − Y/√(X²+Y²) atan(1/√(X²+Y²))]."""
    x, y = a / b, c / b
    r = math.sqrt(x * x + y * y)
    return (math.atan(1.0 / y) - y / r * math.atan(1.0 / r)) / (2.0 * math.pi)


def _naive_irradiance(v):
    """Eq. 10 literally (acos and a normalised cross product), for autograd comparison."""
    q = v / v.norm(dim=1, keepdim=True)
    qn = q.roll(-1, 0)
    c = torch.linalg.cross(q, qn)
    theta = torch.acos((q * qn).sum(1).clamp(-1, 1))
    return (theta * c[:, 2] / c.norm(dim=1)).sum() / (2 * math.pi)


# ---------------------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("a,h", [(0.1, 1.0), (0.7, 1.3), (1.0, 1.0), (5.0, 0.5), (30.0, 2.0)])
def test_parallel_square_matches_closed_form(a, h):
    expected = _parallel_square_form_factor(a, h)
    assert float(polygon_irradiance(_square(a, h))) == pytest.approx(expected, abs=1e-13)
    # float32 keeps about 6 digits.
    got32 = float(polygon_irradiance(_square(a, h, torch.float32)))
    assert got32 == pytest.approx(expected, abs=2e-6)
    # Scaling the vertices does not matter (only directions do); reversal negates.
    assert float(polygon_irradiance(3.7 * _square(a, h))) == pytest.approx(expected, abs=1e-13)
    assert float(polygon_irradiance(_square(a, h).flip(0))) == pytest.approx(-expected, abs=1e-13)


def test_whole_hemisphere_is_one():
    # Vertices exactly on the horizon: the polygon is the upper hemisphere itself.
    for n in (3, 4, 7):
        phi = torch.arange(n, dtype=F64) * (2 * math.pi / n)
        # n = 3: three horizon points 120° apart also bound the whole hemisphere.
        ring = torch.stack([phi.cos(), phi.sin(), torch.zeros_like(phi)], 1)
        assert float(polygon_irradiance(ring)) == pytest.approx(1.0, abs=1e-14)
        assert float(polygon_irradiance(ring.flip(0))) == pytest.approx(-1.0, abs=1e-14)
    # A huge parallel square tends to the whole hemisphere, as its closed form does.
    got = float(polygon_irradiance(_square(1e6, 1.0)))
    assert got == pytest.approx(_parallel_square_form_factor(1e6, 1.0), abs=1e-12)
    assert got == pytest.approx(1.0, abs=1e-6)


def test_below_horizon_is_zero():
    assert float(polygon_irradiance(_square(0.8, -1.0))) == 0.0
    # Straddling polygons clipped: the part below contributes nothing, so a polygon whose
    # upper part is a single vertex on the horizon gives exactly 0 as well.
    touching = torch.tensor([[0.0, 1.0, 0.0], [-1.0, 1.0, -0.5], [1.0, 1.0, -0.5]], dtype=F64)
    assert float(polygon_irradiance(touching)) == 0.0
    # Without clipping it is the unclamped cosine integral: negative cosine, and the order
    # is clockwise about the outward direction −z, so the signed value is +F(0.8, 1).
    unclamped = float(polygon_irradiance(_square(0.8, -1.0), clip=False))
    assert unclamped == pytest.approx(_parallel_square_form_factor(0.8, 1.0), abs=1e-13)


def test_orientation_convention():
    # Paper Eq. 10's sign: positive when the point is behind a triangle wound
    # counter-clockwise about its normal (v1 − v0) × (v2 − v0), negative in front of it.
    tri = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]], dtype=F64)
    normal = torch.linalg.cross(tri[1] - tri[0], tri[2] - tri[0])
    assert float(normal @ (torch.zeros(3, dtype=F64) - tri[0])) < 0  # origin is behind
    assert float(polygon_irradiance(tri)) > 0
    assert float(polygon_irradiance(tri[[0, 2, 1]])) < 0  # origin in front


@pytest.mark.parametrize("c,b,a,below", [(1.0, 1.0, 1.0, 0.5), (0.3, 2.0, 0.7, 3.0),
                                         (2.0, 0.5, 4.0, 0.01)])
def test_perpendicular_rectangle_straddling_horizon_matches_closed_form(c, b, a, below):
    # Rectangle in the plane x = c from z = −below to z = a: only z ≥ 0 is seen.
    rect = torch.tensor([[c, 0, -below], [c, b, -below], [c, b, a], [c, 0, a]], dtype=F64)
    expected = _perpendicular_rectangle_form_factor(c, b, a)
    assert float(polygon_irradiance(rect)) == pytest.approx(expected, abs=1e-13)
    # The same rectangle already cut at the horizon (bottom vertices exactly on it).
    cut = rect.clone()
    cut[:2, 2] = 0.0
    assert float(polygon_irradiance(cut)) == pytest.approx(expected, abs=1e-13)


# ---------------------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------------------


def _random_planar_polygons(rng, count):
    """Random star-shaped (often non-convex) planar polygons in front of the origin."""
    polygons = []
    for _ in range(count):
        m = int(rng.integers(3, 9))
        angles = np.sort(rng.uniform(0, 2 * np.pi, m))
        radii = rng.uniform(0.3, 1.5, m)
        local = np.stack([radii * np.cos(angles), radii * np.sin(angles)], 1)
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        u = np.cross(normal, rng.normal(size=3))
        u /= np.linalg.norm(u)
        w = np.cross(normal, u)
        # Centre at distance 0.6-2 along a direction with z ∈ [−0.5, 1]: many straddle.
        d = rng.normal(size=3)
        d[2] = rng.uniform(-0.5, 1.0) * np.linalg.norm(d[:2]) * 2
        d = d / np.linalg.norm(d) * rng.uniform(0.6, 2.0)
        polygons.append(d + local[:, :1] * u + local[:, 1:] * w)
    return polygons


def _monte_carlo_form_factor(polygon, directions):
    """Fraction of cosine-distributed directions that hit the planar polygon, and its
    standard error. With ω ~ cos θ/π, E = P(ω ∈ Q) exactly."""
    centre = polygon.mean(0)
    normal = np.cross(polygon[1] - polygon[0], polygon[2] - polygon[0])
    normal /= np.linalg.norm(normal)
    u = polygon[1] - polygon[0]
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    denom = directions @ normal
    t = (centre @ normal) / np.where(denom == 0, 1e-300, denom)
    hit = directions * t[:, None]
    p = np.stack([(hit - centre) @ u, (hit - centre) @ w], 1)
    q = np.stack([(polygon - centre) @ u, (polygon - centre) @ w], 1)
    inside = np.zeros(len(directions), dtype=bool)
    for j in range(len(q)):  # even-odd rule, one edge at a time
        (x0, y0), (x1, y1) = q[j], q[(j + 1) % len(q)]
        straddle = (y0 > p[:, 1]) != (y1 > p[:, 1])
        x_at = x0 + (p[:, 1] - y0) * (x1 - x0) / ((y1 - y0) if y1 != y0 else 1e-300)
        inside ^= straddle & (p[:, 0] < x_at)
    inside &= t > 0
    estimate = inside.mean()
    return estimate, math.sqrt(max(estimate * (1 - estimate), 1e-12) / len(directions))


def test_random_polygons_match_monte_carlo():
    rng = np.random.default_rng(20210801)
    n = 400_000
    u1, u2 = rng.random(n), rng.random(n)
    r = np.sqrt(u1)
    directions = np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2),
                           np.sqrt(1 - u1)], 1)
    polygons = _random_planar_polygons(rng, 12)
    verts = torch.tensor(np.concatenate(polygons), dtype=F64)
    offsets = torch.tensor(np.cumsum([0] + [len(p) for p in polygons]))
    got = polygon_irradiance(verts, offsets).numpy()
    straddling = 0
    for k, poly in enumerate(polygons):
        estimate, se = _monte_carlo_form_factor(poly, directions)
        # The sign says which side faces the point: + for counter-clockwise about the
        # outward direction (Newell normal pointing away from the origin).
        newell = np.cross(poly, np.roll(poly, -1, 0)).sum(0)
        sign = 1.0 if newell @ poly.mean(0) > 0 else -1.0
        assert sign * got[k] == pytest.approx(estimate, abs=4.5 * se + 1e-12), (k, got[k], se)
        straddling += bool((poly[:, 2] > 0).any() and (poly[:, 2] < 0).any())
    assert straddling >= 3  # the horizon clip is exercised


# ---------------------------------------------------------------------------------------
# Gradients
# ---------------------------------------------------------------------------------------


def _gradcheck_polygons(seed):
    """Ragged polygons, several straddling the horizon, vertices at |z| ≥ 0.1."""
    g = torch.Generator().manual_seed(seed)
    counts = [3, 5, 4, 4]
    v = torch.randn(sum(counts), 3, generator=g, dtype=F64)
    v[:, 2] = torch.where(v[:, 2].abs() < 0.1, v[:, 2].sign() * 0.1 + v[:, 2], v[:, 2])
    offsets = torch.tensor(np.cumsum([0] + counts))
    return v, offsets


def test_gradcheck_with_horizon_clipping():
    v, offsets = _gradcheck_polygons(3)
    clipped, _ = clip_polygon_to_horizon(v, offsets)
    assert clipped.shape[0] != v.shape[0]  # some polygons really are cut
    v.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: polygon_irradiance(x, offsets), (v,))
    assert torch.autograd.gradcheck(lambda x: polygon_irradiance(x, offsets, clip=False), (v,))


def test_gradcheck_small_edges_and_second_derivative():
    # Edges of 0.05 rad and 1e-4 rad use the series branches of θ/sin θ and its derivative.
    base = torch.tensor([[0.3, 0.1, 1.0], [0.35, 0.1, 1.0], [0.35, 0.1001, 1.0],
                         [0.0, 0.5, 1.0], [-0.4, -0.2, 0.5]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(polygon_irradiance, (base,))
    assert torch.autograd.gradgradcheck(polygon_irradiance, (base,))


def test_analytic_backward_matches_autograd_of_naive_formula():
    g = torch.Generator().manual_seed(7)
    for _ in range(5):
        v = torch.randn(6, 3, generator=g, dtype=F64)
        v[:, 2] = v[:, 2].abs() + 0.2  # no clipping: compare the integral alone
        a = v.clone().requires_grad_(True)
        b = v.clone().requires_grad_(True)
        ea, eb = polygon_irradiance(a), _naive_irradiance(b)
        assert float(ea.detach()) == pytest.approx(float(eb.detach()), abs=1e-14)
        ea.backward()
        eb.backward()
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------------------
# Degenerate inputs
# ---------------------------------------------------------------------------------------


def test_duplicate_and_tiny_edges_are_harmless():
    square = _square(0.5, 1.0)
    expected = float(polygon_irradiance(square))
    for gap in (0.0, 1e-12, 1e-7):
        dup = torch.cat([square[:2], square[1:2] + gap, square[2:]]).requires_grad_(True)
        e = polygon_irradiance(dup)
        # Moving the copy by `gap` changes the polygon by O(gap), not more.
        assert float(e.detach()) == pytest.approx(expected, abs=1e-14 + gap)
        e.backward()
        assert torch.isfinite(dup.grad).all()
        # The two copies share the gradient of the original vertex.
        ref = square.clone().requires_grad_(True)
        polygon_irradiance(ref).backward()
        torch.testing.assert_close(dup.grad[1] + dup.grad[2], ref.grad[1], atol=1e-6, rtol=0)


def test_vertices_on_the_horizon_are_continuous():
    tri = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.4], [-1.0, 0.2, 0.0]], dtype=F64)
    on = float(polygon_irradiance(tri))
    for eps in (1e-9, -1e-9):
        moved = tri.clone()
        moved[0, 2] = eps
        moved[2, 2] = -eps
        assert float(polygon_irradiance(moved)) == pytest.approx(on, abs=1e-8)
    # A vertex on the horizon is kept once, never duplicated by the clipper.
    out = clip_polygon_to_horizon(tri)
    assert out.shape[0] == 3


def test_nearly_antipodal_edges_stay_finite():
    # Clipping a wide light in a plane close to the shading point gives horizon points
    # almost 180° apart.
    for gap in (1e-3, 1e-6, 1e-9):
        poly = torch.tensor([[-1.0, gap, -0.3], [-1.0, gap, 0.5], [1.0, gap, 0.5],
                             [1.0, gap, -0.3]], dtype=F64, requires_grad=True)
        e = polygon_irradiance(poly)
        e.backward()
        assert torch.isfinite(e) and torch.isfinite(poly.grad).all()
        # The clipped wall is two perpendicular rectangles (x ≤ 0 and x ≥ 0) at distance
        # gap, each with its bottom edge on the horizon: the closed form still holds.
        half = _perpendicular_rectangle_form_factor(gap, 1.0, 0.5)
        assert float(e.detach()) == pytest.approx(2 * half, abs=1e-13)
    exact = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64)
    assert torch.isfinite(polygon_irradiance(exact))


# ---------------------------------------------------------------------------------------
# Clipping and layouts
# ---------------------------------------------------------------------------------------


def test_clip_layouts_agree():
    v, offsets = _gradcheck_polygons(11)
    clipped, clipped_offsets = clip_polygon_to_horizon(v, offsets)
    assert (clipped[:, 2] >= 0).all()
    assert clipped_offsets[0] == 0 and clipped_offsets[-1] == clipped.shape[0]
    ragged = polygon_irradiance(v, offsets)
    for k in range(offsets.numel() - 1):
        single = v[offsets[k]:offsets[k + 1]]
        out = clip_polygon_to_horizon(single)
        torch.testing.assert_close(out, clipped[clipped_offsets[k]:clipped_offsets[k + 1]])
        assert float(polygon_irradiance(single)) == pytest.approx(float(ragged[k]), abs=1e-15)
    # Batched [B, n, 3]: ragged output, and one value per polygon.
    batch = torch.stack([_square(0.5, 1.0), _square(0.8, -1.0), _square(0.3, 0.2)])
    bv, bo = clip_polygon_to_horizon(batch)
    assert bo.tolist() == [0, 4, 4, 8]
    torch.testing.assert_close(polygon_irradiance(batch),
                               torch.stack([polygon_irradiance(p) for p in batch]))
    # Empty polygons and an empty batch.
    empty = polygon_irradiance(v[:0], torch.zeros(3, dtype=torch.long))
    assert empty.shape == (2,) and (empty == 0).all()


def test_clipped_straddling_polygon():
    # Square in the plane y = 1, centred on the horizon: the clip keeps its upper half.
    poly = torch.tensor([[-1.0, 1.0, -1.0], [-1.0, 1.0, 1.0], [1.0, 1.0, 1.0],
                         [1.0, 1.0, -1.0]], dtype=F64)
    out = clip_polygon_to_horizon(poly)
    expected = torch.tensor([[-1.0, 1.0, 0.0], [-1.0, 1.0, 1.0], [1.0, 1.0, 1.0],
                             [1.0, 1.0, 0.0]], dtype=F64)
    torch.testing.assert_close(out, expected)


# ---------------------------------------------------------------------------------------
# The vector form factor
# ---------------------------------------------------------------------------------------


def _upper_polygons(seed, counts=(3, 5, 4, 6)):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(sum(counts), 3, generator=g, dtype=F64)
    v[:, :2] *= 0.4
    v[:, 2] = v[:, 2].abs() + 0.5
    return v, torch.tensor(np.cumsum([0, *counts]))


def test_vector_irradiance_is_the_form_factor_about_any_normal():
    # Lambert's formula is linear in the normal: E about a unit normal n (every vertex above
    # its horizon) is n . F. Here E comes from polygon_irradiance in a frame whose +z is n.
    v, offsets = _upper_polygons(5)
    f = vector_irradiance(v, offsets)
    assert torch.allclose(f[:, 2], polygon_irradiance(v, offsets, clip=False), rtol=0, atol=1e-15)
    for tilt in ([0.2, -0.1, 1.0], [-0.3, 0.25, 1.0], [0.0, 0.4, 1.0]):
        n = torch.nn.functional.normalize(torch.tensor(tilt, dtype=F64), dim=0)
        x = torch.nn.functional.normalize(torch.linalg.cross(torch.tensor([0.0, 1.0, 0.0], dtype=F64), n), dim=0)
        rows = torch.stack([x, torch.linalg.cross(n, x), n])  # a right-handed frame with +z = n
        local = v @ rows.T
        assert bool((local[:, 2] > 0).all())
        torch.testing.assert_close(f @ n, polygon_irradiance(local, offsets, clip=False), rtol=1e-12, atol=1e-14)


def test_vector_irradiance_gradients():
    v, offsets = _upper_polygons(8)
    v.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: vector_irradiance(x, offsets), (v,))
    # Edges of 0.05 rad and 1e-4 rad (the series branches), and second derivatives.
    base = torch.tensor([[0.3, 0.1, 1.0], [0.35, 0.1, 1.0], [0.35, 0.1001, 1.0],
                         [0.0, 0.5, 1.0], [-0.4, -0.2, 0.5]], dtype=F64, requires_grad=True)
    offs = torch.tensor([0, 5])
    assert torch.autograd.gradcheck(lambda x: vector_irradiance(x, offs), (base,))
    assert torch.autograd.gradgradcheck(lambda x: vector_irradiance(x, offs), (base,))


def test_vector_irradiance_kernels_match_the_torch_formulation(monkeypatch):
    # The C++ forward and backward (float64 CPU) against the torch formulas they replace,
    # on random polygons plus edges in both series branches and an empty polygon.
    pi = importlib.import_module("torchvec.shading.polygon_irradiance")  # the module, not the function

    v, offsets = _upper_polygons(40)
    tiny = torch.tensor([[0.3, 0.1, 1.0], [0.35, 0.1, 1.0], [0.35, 0.1001, 1.0], [0.0, 0.5, 1.0]], dtype=F64)
    v = torch.cat([v, tiny])
    offsets = torch.cat([offsets, offsets[-1:], offsets[-1:] + 4])
    w = torch.randn(offsets.shape[0] - 1, 3, generator=torch.Generator().manual_seed(3), dtype=F64)

    def value_and_grad():
        x = v.clone().requires_grad_(True)
        f = vector_irradiance(x, offsets)
        (f * w).sum().backward()
        return f.detach(), x.grad

    f_cpp, g_cpp = value_and_grad()
    monkeypatch.setattr(pi, "_native", lambda vertices: False)
    f_ref, g_ref = value_and_grad()
    assert torch.allclose(f_cpp, f_ref, rtol=0, atol=1e-15)
    assert torch.allclose(g_cpp, g_ref, rtol=1e-12, atol=1e-13)
    assert bool((f_cpp[-2] == 0).all())  # the empty polygon


def test_vector_irradiance_kernels_check_their_input():
    v, offsets = _upper_polygons(3)
    with pytest.raises(ValueError, match="offsets"):
        torch.ops.torchvec.vector_irradiance(v, offsets + 1)
    with pytest.raises(ValueError, match="vertices"):
        torch.ops.torchvec.vector_irradiance(v[:, :2].contiguous(), offsets)
    with pytest.raises(ValueError, match="grad_out"):
        torch.ops.torchvec.vector_irradiance_backward(v, offsets, torch.zeros(2, 3, dtype=F64))


def test_vector_irradiance_wants_ragged_input():
    with pytest.raises(ValueError, match="offsets"):
        vector_irradiance(torch.ones(2, 3, 3, dtype=F64), None)
