"""Tests of shadow beams (torchvec.shadow_beams, paper §5.2).

The returned light polygons are integrated with torchvec.shading.polygon_irradiance and
compared with independent oracles (tests/shadow_oracle.py): closed forms for unoccluded
lights and straight shadow edges, exact shapely projections for layered random scenes, a
ray-cast quadrature for general ones; contacts with the own face and its neighbours;
gradcheck; bad input.
"""

import math

import numpy as np
import pytest
import torch

from shadow_oracle import layered_visible_form_factor, raycast_form_factor, rectangle_form_factor
from torchvec import SceneBVH
from torchvec.closed_meshes import closed_surface_ids
from torchvec.mesh_adjacency import face_neighbors
from torchvec.shading import polygon_irradiance
from torchvec.shadow_beams import MAX_LIGHT_HALF_ANGLE, LightPolygons, visible_light_polygons

F64 = torch.float64


def _frame(n: torch.Tensor) -> torch.Tensor:
    """[S, 3, 3] rows t, b, n: a differentiable orthonormal frame per unit normal."""
    helper = torch.where((n[:, 0].abs() < 0.9).unsqueeze(1), torch.tensor([1.0, 0, 0], dtype=n.dtype),
                         torch.tensor([0, 1.0, 0], dtype=n.dtype))
    t = torch.linalg.cross(helper, n, dim=1)
    t = t / t.norm(dim=1, keepdim=True)
    b = torch.linalg.cross(n, t, dim=1)
    return torch.stack([t, b, n], 1)


def irradiance(lp: LightPolygons, normals: torch.Tensor) -> torch.Tensor:
    """[S] form factor (irradiance / (pi L)) of the visible light polygons per point."""
    frame = _frame(normals)
    vpoint = lp.polygon_index
    vpoint = lp.point[vpoint] if vpoint.numel() else vpoint
    local = torch.einsum("vij,vj->vi", frame[vpoint], lp.directions)
    e = -polygon_irradiance(local, lp.offsets, clip=False)  # CCW seen from the point: negative
    return torch.zeros(normals.shape[0], dtype=e.dtype).index_add(0, lp.point, e)


def quad(x0, x1, y0, y1, z, down=True):
    """Two triangles of the rectangle at height z, front side down (or up)."""
    a, b, c, d = [x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]
    t = [[a, c, b], [a, d, c]] if down else [[a, b, c], [a, c, d]]
    return torch.tensor(t, dtype=F64)


def box(x0, x1, y0, y1, z0, z1):
    """12 outward-facing triangles of an axis-aligned box."""
    v = np.array([[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], dtype=np.float64)
    faces = [(0, 2, 3), (0, 3, 1), (4, 5, 7), (4, 7, 6), (0, 1, 5), (0, 5, 4),
             (2, 6, 7), (2, 7, 3), (0, 4, 6), (0, 6, 2), (1, 3, 7), (1, 7, 5)]
    return torch.tensor(v[np.array(faces)], dtype=F64)


def run(tris, emitter, points, normals, own=None):
    pts = torch.as_tensor(points, dtype=F64).reshape(-1, 3)
    nrm = torch.as_tensor(normals, dtype=F64).reshape(-1, 3).expand_as(pts).contiguous()
    own = torch.full((pts.shape[0],), -1) if own is None else torch.as_tensor(own).reshape(-1)
    lp = visible_light_polygons(tris, torch.as_tensor(emitter), pts, nrm, own)
    return lp, irradiance(lp, nrm)


UP = [0.0, 0.0, 1.0]


def test_unoccluded_parallel_square():
    for a, h in [(1.0, 2.0), (0.3, 1.0), (2.0, 0.7)]:
        _, e = run(quad(-a, a, -a, a, h), [0, 0], [0.0, 0.0, 0.0], UP)
        assert abs(float(e) - rectangle_form_factor(-a, a, -a, a, h)) < 1e-12


def test_unoccluded_offset_rectangles():
    rng = np.random.default_rng(0)
    for _ in range(10):
        x0, y0 = rng.uniform(-2, 1, 2)
        x1, y1 = x0 + rng.uniform(0.1, 2), y0 + rng.uniform(0.1, 2)
        h = rng.uniform(0.3, 2)
        px, py = rng.uniform(-0.5, 0.5, 2)
        _, e = run(quad(x0, x1, y0, y1, h), [0, 0], [px, py, 0.0], UP)
        expect = rectangle_form_factor(x0 - px, x1 - px, y0 - py, y1 - py, h)
        assert abs(float(e) - expect) < 1e-12


def test_output_layout_and_orientation():
    lp, _ = run(quad(-1, 1, -1, 1, 2.0), [3, 3], [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], UP)
    assert lp.offsets[0] == 0 and lp.offsets[-1] == lp.directions.shape[0]
    assert torch.all(lp.offsets[1:] - lp.offsets[:-1] >= 3)
    assert set(lp.point.tolist()) == {0, 1} and set(lp.face.tolist()) == {0, 1}
    assert torch.all(lp.light == 3)
    assert torch.allclose(lp.directions.norm(dim=1), torch.ones(lp.directions.shape[0], dtype=F64))
    # Counter-clockwise as seen from the point: the right-hand normal of the turn points back
    # at the viewer, against the viewing direction.
    for k in range(len(lp)):
        d = lp.directions[lp.offsets[k]:lp.offsets[k + 1]]
        turn = torch.linalg.cross(d, d.roll(-1, 0), dim=1).sum(0)
        assert float(turn @ d.mean(0)) < 0


def test_light_facing_away_gives_nothing():
    lp, e = run(quad(-1, 1, -1, 1, 2.0, down=False), [0, 0], [0.0, 0.0, 0.0], UP)
    assert len(lp) == 0 and float(e) == 0.0


def test_light_below_horizon_gives_nothing():
    lp, _ = run(quad(-1, 1, -1, 1, 2.0), [0, 0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    assert len(lp) == 0


def vertical_light(top=1.0):
    """Two faces of the light x = 1, |y| <= 1, -1 <= z <= top, facing -x."""
    return torch.tensor([[[1.0, -1, -1], [1.0, 1, top], [1.0, 1, -1]], [[1.0, -1, -1], [1.0, -1, top], [1.0, 1, top]]],
                        dtype=F64)


VERTICAL_LIGHT = vertical_light()


def _half_light_form_factor():
    """Form factor of VERTICAL_LIGHT from the origin under UP (the half z >= 0 counts):
    perpendicular rectangle x = c, |y| <= b, 0 <= z <= a, Howell's 2 F(c, b, a)."""
    c, b, a = 1.0, 1.0, 1.0
    xx, yy = a / b, c / b
    r = math.sqrt(xx * xx + yy * yy)
    return 2 * (math.atan(1 / yy) - yy / r * math.atan(1 / r)) / (2 * math.pi)


def test_light_partly_below_horizon():
    # Vertical light x = 1 facing -x, z in [-1, 1]: the half above z = 0 counts.
    v = VERTICAL_LIGHT
    _, e = run(v, [0, 0], [0.0, 0.0, 0.0], UP)
    assert abs(float(e) - _half_light_form_factor()) < 1e-12
    # Tilted normal: compare with a ray-cast quadrature (independent).
    n = np.array([0.6, 0.0, 0.8])
    _, e2 = run(v, [0, 0], [0.0, 0.0, 0.0], n.tolist())
    ref = raycast_form_factor(v.numpy(), [0, 1], np.zeros(3), n, n=300)
    assert abs(float(e2) - ref) < 2e-4


@pytest.mark.parametrize("query_the_tree", [True, False])
def test_occluders_below_the_horizon_are_left_out(monkeypatch, query_the_tree):
    # A box between the point and the part of the light below its horizon hides only light
    # that the horizon clip drops: its faces (every corner below the horizon) are left out
    # of the beam, by the scene BVH's query (the horizon is one of its planes) or, from a
    # candidate list, when the beam's pieces are made. The light comes out as without the
    # box. Raised across the horizon, the box is traced.
    from torchvec import shadow_beams
    from torchvec.shadow_beams import beam_statistics

    monkeypatch.setattr(shadow_beams, "_BEAMS_QUERY_THE_TREE", query_the_tree)
    tris = torch.cat([VERTICAL_LIGHT, box(0.4, 0.6, -0.5, 0.5, -0.8, -0.05)])
    emitter = torch.tensor([0, 0] + [-1] * 12)
    lp, e = run(tris, emitter, [0.0, 0.0, 0.0], UP)
    assert abs(float(e) - _half_light_form_factor()) < 1e-12
    alone, _ = run(VERTICAL_LIGHT, [0, 0], [0.0, 0.0, 0.0], UP)
    assert torch.equal(lp.offsets, alone.offsets) and torch.equal(lp.directions, alone.directions)
    if query_the_tree:
        pts, nrm = torch.zeros(1, 3, dtype=F64), torch.tensor([UP], dtype=F64)
        stats = beam_statistics(tris, emitter, pts, nrm, torch.tensor([-1]))
        assert stats["seconds"].numel() == 1
        assert int(stats["candidates"][0]) == 2 and int(stats["pieces"][0]) == 2  # the light's two faces
        assert int(stats["cuts"][0]) == 0 and int(stats["polygons"][0]) >= 1
    raised = torch.cat([VERTICAL_LIGHT, box(0.4, 0.6, -0.5, 0.5, -0.8, 0.3)])
    _, e_raised = run(raised, emitter, [0.0, 0.0, 0.0], UP)
    assert float(e_raised) < _half_light_form_factor() - 1e-3
    ref = raycast_form_factor(raised.numpy(), [0, 1], np.zeros(3), np.array(UP), n=300)
    assert abs(float(e_raised) - ref) < 2e-4


def test_light_polygons_on_the_horizon_are_dropped():
    # A light that reaches above the horizon by a rounding error only: clipped to the
    # horizon it keeps no area, and its polygons are dropped, so that every polygon rises
    # above the horizon (torchvec.direct's own-normal test reads the lowest vertex of a
    # point's light). In the cow's renders such polygons came from light that only
    # occluders wholly below the horizon used to hide. A light reaching 1e-6 above stays.
    lp, e = run(vertical_light(1e-14), [0, 0], [0.0, 0.0, 0.0], UP)
    assert len(lp) == 0 and float(e) == 0.0
    lp, e = run(vertical_light(1e-6), [0, 0], [0.0, 0.0, 0.0], UP)
    assert len(lp) >= 1 and 0.0 < float(e) < 1e-6
    highest = torch.full((len(lp),), -1.0, dtype=F64).scatter_reduce(0, lp.polygon_index, lp.directions[:, 2], reduce="amax")
    assert bool((highest > 1e-7).all())


def test_gradcheck_occluder_across_the_horizon():
    # An occluder that crosses the horizon, seen against a light that crosses it too.
    verts = torch.tensor([[1.0, -1, -1], [1.0, 1, 1], [1.0, 1, -1], [1.0, -1, 1],
                          [0.5, -0.3, -0.4], [0.6, 0.3, 0.45], [0.45, 0.35, -0.2]], dtype=F64, requires_grad=True)
    faces = [[0, 1, 2], [0, 3, 1], [4, 5, 6]]
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.05, -0.1, 0.02]], dtype=F64, requires_grad=True)
    nraw = torch.tensor([[0.15, 0.1, 1.0], [-0.1, 0.05, 1.0]], dtype=F64, requires_grad=True)
    f = _scalar(faces, [0, 0, -1], [-1, -1])
    assert torch.autograd.gradcheck(f, (verts, pts, nraw), eps=1e-6, atol=1e-6)


def test_directions_are_unit_where_the_horizon_clips():
    # The clip's crossings are normalised where they are made; the vertices it keeps are
    # unit already (no pass over all directions at the end).
    n = np.array([0.3, -0.1, 0.9]) / np.linalg.norm([0.3, -0.1, 0.9])
    lp, _ = run(VERTICAL_LIGHT, [0, 0], [[0.0, 0.0, 0.0], [0.1, 0.2, 0.05]], n.tolist())
    assert len(lp) >= 2
    torch.testing.assert_close(lp.directions.norm(dim=1), torch.ones(lp.directions.shape[0], dtype=F64),
                               rtol=0, atol=1e-15)


def test_unit_rows_first_and_second_derivatives():
    from torchvec.shadow_beams import _unit

    d = torch.tensor([[1.0, 2.0, -0.5], [1e-3, 0.0, 2e-3], [-3.0, 0.2, 0.1]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(_unit, (d,))
    assert torch.autograd.gradgradcheck(_unit, (d,))


def test_gathered_dot_first_and_second_derivatives():
    from torchvec.shadow_beams import _gathered_dot

    gen = torch.Generator().manual_seed(3)
    a = torch.randn(7, 3, dtype=F64, generator=gen, requires_grad=True)
    b = torch.randn(3, 3, dtype=F64, generator=gen, requires_grad=True)
    index = torch.tensor([0, 2, 2, 1, 0, 2, 2])  # rows of b named several times
    assert torch.equal(_gathered_dot(a, b, index), (a * b[index]).sum(-1))
    assert torch.autograd.gradcheck(_gathered_dot, (a, b, index))
    assert torch.autograd.gradgradcheck(_gathered_dot, (a, b, index))
    assert torch.autograd.gradcheck(lambda x: _gathered_dot(x, b.detach(), index), (a,))  # b constant


def test_straight_edge_penumbra_closed_form():
    # Light [-1,1]^2 at z = 2 facing down; an occluding half-plane x < 0 at z = 1. From the
    # ground point (x, y), the visible light is x_l > -x: a rectangle in closed form.
    occ = quad(-10.0, 0.0, -10.0, 10.0, 1.0, down=False)
    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), occ])
    xs = np.array([-1.2, -0.9, -0.5, -0.1, 0.0, 0.3, 0.77, 0.999, 1.2])
    pts = np.c_[xs, np.full_like(xs, 0.25), np.zeros_like(xs)]
    _, e = run(tris, [0, 0, -1, -1], pts, UP)
    for k, x in enumerate(xs):
        lo = min(max(-1.0, -x), 1.0)
        expect = rectangle_form_factor(lo - x, 1 - x, -1 - 0.25, 1 - 0.25, 2.0)
        assert abs(float(e[k]) - expect) < 1e-9, (x, float(e[k]), expect)


@pytest.mark.parametrize("seed", range(6))
def test_layered_random_occluders_exact(seed):
    rng = np.random.default_rng(seed)
    lz = 2.0
    light = quad(-1, 1, -1, 1, lz)
    occ = []
    for _ in range(rng.integers(1, 6)):
        c = rng.uniform(-1.0, 1.0, 3) * [1, 1, 0] + [0, 0, rng.uniform(0.4, 1.7)]
        v = c + rng.uniform(-0.6, 0.6, (3, 3)) * [1, 1, 0.2]
        occ.append(v)
    occ = np.array(occ)
    tris = torch.cat([light, torch.tensor(occ, dtype=F64)])
    emitter = [0, 0] + [-1] * len(occ)
    pts = np.c_[rng.uniform(-1.5, 1.5, (8, 2)), np.zeros(8)]
    _, e = run(tris, emitter, pts, UP)
    lxy = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    for k in range(len(pts)):
        ref = layered_visible_form_factor(lxy, lz, occ, pts[k])
        assert abs(float(e[k]) - ref) < 1e-9, (k, float(e[k]), ref)


def test_ground_neighbours_do_not_leak_or_block():
    ground = quad(-3, 3, -3, 3, 0.0, down=False)
    tris = torch.cat([ground, quad(-1, 1, -1, 1, 2.0)])
    emitter = [-1, -1, 0, 0]
    # On face 0, on face 1, and exactly on their shared diagonal.
    pts = [[0.5, -0.5, 0.0], [-0.5, 0.5, 0.0], [0.2, 0.2, 0.0], [1.0, 1.0, 0.0]]
    own = [0, 1, 0, 1]
    _, e = run(tris, emitter, pts, UP, own)
    for k, p in enumerate(pts):
        expect = rectangle_form_factor(-1 - p[0], 1 - p[0], -1 - p[1], 1 - p[1], 2.0)
        assert abs(float(e[k]) - expect) < 1e-12


@pytest.mark.parametrize("delta", [0.0, 1e-7, 1e-3])
def test_contact_box_on_ground(delta):
    # Box [0,1]^3 on the ground; the point on the ground at x = 1 + delta, at the foot of the
    # wall x = 1. Light x in [-1, 2], y in [-0.5, 1.5] at z = 3, facing down. Seen from the
    # point, the box hides exactly x_l < 1 - 2 delta (the top edge x = 1, z = 1 projected).
    ground = quad(-5, 5, -5, 5, 0.0, down=False)
    tris = torch.cat([ground, box(0, 1, 0, 1, 0, 1), quad(-1, 2, -0.5, 1.5, 3.0)])
    emitter = [-1] * 14 + [0, 0]
    px = 1.0 + delta
    _, e = run(tris, emitter, [px, 0.5, 0.0], UP, [0])  # ground face 0 is y < x
    lo = 1.0 - 2.0 * delta
    expect = rectangle_form_factor(lo - px, 2 - px, -0.5 - 0.5, 1.5 - 0.5, 3.0)
    assert abs(float(e[0]) - expect) < 1e-9


def test_other_lights_occlude():
    # Light 1 (small, facing down at z = 1) hides part of light 0 (z = 2) and vice versa
    # light 0 is no occluder for light 1 (behind it). Light 1 is opaque for light 0.
    l0 = quad(-1, 1, -1, 1, 2.0)
    l1 = quad(-0.3, 0.3, -0.3, 0.3, 1.0)
    tris = torch.cat([l0, l1])
    lp, _ = run(tris, [0, 0, 1, 1], [0.0, 0.0, 0.0], UP)
    nrm = torch.tensor([UP], dtype=F64)
    per_light = [float(irradiance(select(lp, lp.light == k), nrm)) for k in (0, 1)]
    lxy = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    ref0 = layered_visible_form_factor(lxy, 2.0, l1.numpy(), np.zeros(3))
    assert abs(per_light[0] - ref0) < 1e-9
    assert abs(per_light[1] - rectangle_form_factor(-0.3, 0.3, -0.3, 0.3, 1.0)) < 1e-12


def select(lp: LightPolygons, keep: torch.Tensor) -> LightPolygons:
    """The polygons of ``lp`` where ``keep`` [P] is true."""
    counts = lp.offsets[1:] - lp.offsets[:-1]
    vkeep = torch.repeat_interleave(keep, counts)
    offsets = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(counts[keep], 0)])
    return LightPolygons(lp.directions[vkeep], offsets, lp.point[keep], lp.face[keep], lp.light[keep])


def test_back_faces_of_the_light_occlude():
    # A closed tetrahedral light seen from below: only the faces facing the point emit;
    # the others are behind them anyway. A bent light whose back face hides a front face:
    # a "V" roof: face A tilts so that its back shadows part of face B from the point.
    a = torch.tensor([[[-1.0, -1, 2], [-1.0, 1, 2], [1.0, 0, 1.0]]], dtype=F64)  # faces down-ish
    b = torch.tensor([[[-1.0, -1, 3], [1.0, 1, 3], [-1.0, 1, 3]]], dtype=F64)
    for emitter in ([0, 0], [0, 1]):
        tris = torch.cat([a, b])
        point = np.array([0.5, 0.0, 0.0])
        _, e = run(tris, emitter, point, UP)
        ref = raycast_form_factor(tris.numpy(), [0, 1], point, np.array(UP), n=300)
        assert abs(float(e[0]) - ref) < 3e-4


@pytest.mark.parametrize("seed", range(3))
def test_random_scene_against_raycast(seed):
    rng = np.random.default_rng(100 + seed)
    light = quad(-0.8, 0.8, -0.8, 0.8, 2.0)
    occ = torch.tensor(rng.uniform(-1, 1, (6, 3, 3)) * [1.0, 1.0, 0.6] + [0, 0, 1.1], dtype=F64)
    tris = torch.cat([light, occ])
    emitter = [0, 0] + [-1] * 6
    pts = np.c_[rng.uniform(-1, 1, (3, 2)), np.zeros(3)]
    normals = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, math.sqrt(1 - 0.09)], [0.0, -0.5, math.sqrt(0.75)]])
    for k in range(3):
        _, e = run(tris, emitter, pts[k], normals[k].tolist())
        ref = raycast_form_factor(tris.numpy(), [0, 1], pts[k], normals[k], n=250)
        assert abs(float(e[0]) - ref) < 1e-3 * max(ref, 0.05) + 2e-4, (k, float(e[0]), ref)


def test_occluder_crossing_the_near_plane():
    # A tilted plane passing below the point's height behind it and above it in front, so
    # the beam clips it at the near plane; it hides part of the light.
    light = quad(-1, 1, -1, 1, 2.0)
    occ = torch.tensor([[[-3.0, -3.0, -0.5], [3.0, -3.0, -0.5], [0.0, 0.6, 0.9]]], dtype=F64)
    tris = torch.cat([light, occ])
    for point in ([0.0, 0.0, 0.0], [0.3, -0.2, 0.0], [-0.5, 0.4, 0.05]):
        _, e = run(tris, [0, 0, -1], point, UP)
        ref = raycast_form_factor(tris.numpy(), [0, 1], np.array(point), np.array(UP), n=300)
        assert 0.0 < ref and abs(float(e[0]) - ref) < 3e-4, (point, float(e[0]), ref)


# Two occluders penetrating each other, and a third penetrating the light (its cut is a
# PENETRATION line on the light's visible polygons).
PENETRATING = [[-0.7, -0.3, 1.0], [0.4, -0.5, 1.1], [0.1, 0.6, 0.9],
               [-0.2, 0.1, 1.5], [0.6, 0.2, 0.7], [0.0, 0.9, 1.2],
               [0.3, -0.8, 1.6], [0.9, -0.6, 2.4], [0.6, -0.1, 1.8]]


def test_penetrating_occluders():
    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), torch.tensor(PENETRATING, dtype=F64).reshape(3, 3, 3)])
    point = np.array([0.1, 0.05, 0.0])
    _, e = run(tris, [0, 0, -1, -1, -1], point, UP)
    ref = raycast_form_factor(tris.numpy(), [0, 1], point, np.array(UP), n=300)
    assert abs(float(e[0]) - ref) < 3e-4


def test_independent_of_thread_count():
    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), box(-0.3, 0.3, -0.2, 0.4, 0.5, 0.9),
                      torch.tensor(PENETRATING, dtype=F64).reshape(3, 3, 3)])
    emitter = torch.tensor([0, 0] + [-1] * 15)
    rng = np.random.default_rng(5)
    pts = torch.tensor(np.c_[rng.uniform(-1.5, 1.5, (300, 2)), np.zeros(300)], dtype=F64)
    nrm = torch.tensor([UP], dtype=F64).expand(300, 3).contiguous()
    own = torch.full((300,), -1)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        a = visible_light_polygons(tris, emitter, pts, nrm, own)
        torch.set_num_threads(2)
        b = visible_light_polygons(tris, emitter, pts, nrm, own)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.face, b.face) and torch.equal(a.point, b.point)
    assert torch.equal(a.directions, b.directions)


def test_chunks_of_points_give_the_same_result(monkeypatch):
    import torchvec.shadow_beams as sb

    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), box(-0.3, 0.3, -0.2, 0.4, 0.5, 0.9), quad(1.5, 2, 0, 1, 1.5),
                      torch.tensor(PENETRATING, dtype=F64).reshape(3, 3, 3)])
    emitter = torch.tensor([0, 0] + [-1] * 12 + [1, 1] + [-1] * 3)
    rng = np.random.default_rng(7)
    pts = torch.tensor(np.c_[rng.uniform(-1.5, 2.5, (40, 2)), np.zeros(40)], dtype=F64, requires_grad=True)
    nrm = torch.tensor([UP], dtype=F64).expand(40, 3).contiguous()
    own = torch.full((40,), -1)
    whole = visible_light_polygons(tris, emitter, pts, nrm, own)
    monkeypatch.setattr(sb, "_POINTS_PER_CHUNK", 7)
    monkeypatch.setattr(sb, "_POINTS_PER_TRACED_CHUNK", 7)
    chunked = visible_light_polygons(tris, emitter, pts, nrm, own)
    for name in ("offsets", "point", "face", "light"):
        assert torch.equal(getattr(whole, name), getattr(chunked, name)), name
    assert torch.equal(whole.directions, chunked.directions)
    ga, = torch.autograd.grad(irradiance(whole, nrm).sum(), pts)
    gb, = torch.autograd.grad(irradiance(chunked, nrm).sum(), pts)
    assert torch.equal(ga, gb)


def test_wrong_provenance_falls_back_to_the_engine_with_a_warning():
    import torchvec.shadow_beams as sb

    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), torch.tensor(PENETRATING, dtype=F64).reshape(3, 3, 3)])
    em, own = torch.tensor([0, 0, -1, -1, -1]), torch.tensor([-1])
    pts, nrm = torch.tensor([[0.1, 0.05, 0.0]], dtype=F64), torch.tensor([UP], dtype=F64)
    t = sb._run_engine(tris, em, pts, nrm, own, SceneBVH(tris))
    prov = t["prov"]
    assert bool(((prov[:, 0] == 2) & ((prov[:, 1] == 2) | (prov[:, 4] == 2))).any())  # a PENETRATION line
    good = sb._directions(tris, pts, t)
    k = int((t["prov"][:, 0] == 0).nonzero()[0])
    t["prov"][k, 2] = (t["prov"][k, 2] + 1) % 3  # another corner of the same piece
    with pytest.warns(sb.ProvenanceMismatchWarning, match="1 of"):
        bad = sb._directions(tris, pts, t)
    assert torch.allclose(bad, good, atol=1e-8) and torch.isfinite(bad).all()


def test_opcheck_ops():
    import torchvec.shadow_beams as sb

    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), box(-0.3, 0.3, -0.2, 0.4, 0.5, 0.9)])
    em = torch.tensor([0, 0] + [-1] * 12)
    pts = torch.tensor([[0.1, 0.0, 0.0], [0.5, 0.4, 0.0], [3.0, 0.0, 3.0]], dtype=F64)
    nrm = torch.tensor([UP] * 3, dtype=F64)
    own = torch.tensor([-1, -1, -1])
    args = (tris, em, pts, nrm, own, sb.MAX_LIGHT_HALF_ANGLE)
    torch.library.opcheck(torch.ops.torchvec.shadow_beam_setup.default, args)
    point, light, frame, window, hull, hull_size, near, far, corners = torch.ops.torchvec.shadow_beam_setup(*args)
    assert point.tolist() == [0, 1]  # the third point is above the light
    hits = SceneBVH(tris).query_batch(pts[point], corners, near, far, axes=frame[:, 2].contiguous())
    torch.library.opcheck(torch.ops.torchvec.shadow_beam_polygons.default,
                          (tris, em, pts, nrm, own, point, light, frame, window, hull, hull_size, near,
                           hits.offsets, hits.indices))
    closed = closed_surface_ids(tris, torch.tensor([0, 2, 14]))
    torch.library.opcheck(torch.ops.torchvec.shadow_beam_polygons.default,
                          (tris, em, pts, nrm, own, point, light, frame, window, hull, hull_size, near,
                           hits.offsets, hits.indices, True, closed, face_neighbors(tris), far))
    with pytest.raises(ValueError, match="far is required"):
        torch.ops.torchvec.shadow_beam_polygons(tris, em, pts, nrm, own, point, light, frame, window, hull, hull_size,
                                                near, hits.offsets, hits.indices, True, closed)


def test_scene_geometry_of_meshes_and_lights():
    # Part A's SceneGeometry feeds this function directly: a ground mesh, an occluding
    # box, a point light (no faces, a gap in the light indices) and two area lights.
    import torchvec

    ground = torchvec.Mesh([[-3.0, -3, 0], [3.0, -3, 0], [3.0, 3, 0], [-3.0, 3, 0]], [[0, 1, 2], [0, 2, 3]], name="ground")
    b = box(-0.2, 0.2, -0.2, 0.2, 0.8, 1.0)
    blocker = torchvec.Mesh(b.reshape(-1, 3), torch.arange(36).reshape(12, 3), name="blocker")
    lights = [torchvec.PointLight([0.0, 0.0, 5.0]),
              torchvec.AreaLight([[-1.0, -1, 2], [1.0, -1, 2], [1.0, 1, 2], [-1.0, 1, 2]], [[0, 2, 1], [0, 3, 2]]),
              torchvec.AreaLight([[2.0, -0.5, 1.5], [2.5, -0.5, 1.5], [2.5, 0.5, 1.5]], [[0, 2, 1]])]
    cam = torchvec.Camera.look_at([0.0, -5, 3], [0.0, 0, 0], [0.0, 0, 1], fov=40.0, width=8, height=8)
    geo = torchvec.Scene([ground, blocker], lights, camera=cam).geometry()
    pts = torch.tensor([[0.1, 0.0, 0.0], [1.5, 0.2, 0.0]], dtype=F64)
    nrm = torch.tensor([UP, UP], dtype=F64)
    own = torch.tensor([0, 1])
    lp = visible_light_polygons(geo.triangles, geo.emitter, pts, nrm, own)
    assert set(lp.light.tolist()) == {1, 2}
    assert torch.all(geo.emitter[lp.face] == lp.light)
    e = irradiance(select(lp, lp.light == 1), nrm)
    lxy = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    for k in range(2):
        ref = layered_visible_form_factor(lxy, 2.0, b.numpy(), pts[k].numpy())
        assert abs(float(e[k]) - ref) < 1e-9


def test_bvh_argument_matches_internal():
    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), box(-0.2, 0.2, -0.2, 0.2, 0.8, 1.0)])
    emitter = torch.tensor([0, 0] + [-1] * 12)
    pts = torch.tensor([[0.1, 0.0, 0.0], [0.5, 0.4, 0.0]], dtype=F64)
    nrm = torch.tensor([UP, UP], dtype=F64)
    own = torch.tensor([-1, -1])
    a = visible_light_polygons(tris, emitter, pts, nrm, own)
    b = visible_light_polygons(tris, emitter, pts, nrm, own, bvh=SceneBVH(tris))
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.directions, b.directions)


def _scalar(faces, emitter, own):
    """Total form factor as a function of (mesh vertices, points, raw normals).

    Faces index one vertex tensor, as in a mesh: where two faces share a vertex, the engine
    may attribute a polygon corner to either copy, so only the gradient w.r.t. the shared
    vertex (the sum over its copies) is defined, not w.r.t. each face's copy alone.
    """
    faces = torch.tensor(faces)

    def f(verts, pts, nraw):
        nrm = nraw / nraw.norm(dim=1, keepdim=True)
        lp = visible_light_polygons(verts[faces], torch.tensor(emitter), pts, nrm, torch.tensor(own))
        return irradiance(lp, nrm)
    return f


SQUARE_LIGHT = ([[-1.0, -1, 2], [1.0, -1, 2], [1.0, 1, 2], [-1.0, 1, 2]], [[0, 2, 1], [0, 3, 2]])


def test_gradcheck_occluded():
    verts = torch.tensor(SQUARE_LIGHT[0] + PENETRATING, dtype=F64, requires_grad=True)
    faces = SQUARE_LIGHT[1] + [[4, 5, 6], [7, 8, 9], [10, 11, 12]]
    pts = torch.tensor([[0.1, 0.05, 0.0], [-0.3, 0.2, 0.1]], dtype=F64, requires_grad=True)
    nraw = torch.tensor([[0.1, 0.2, 1.0], [0.0, -0.3, 1.0]], dtype=F64, requires_grad=True)
    f = _scalar(faces, [0, 0, -1, -1, -1], [-1, -1])
    # fast_mode (random directions instead of the full Jacobian): ~50 inputs would take a
    # hundred engine runs, each paying an OpenMP team wake-up on a loaded machine.
    assert torch.autograd.gradcheck(f, (verts, pts, nraw), eps=1e-6, atol=1e-6, fast_mode=True)


def test_gradcheck_horizon_clip():
    # A vertical light crossing the horizon of a tilted normal, partly hidden by a triangle.
    verts = torch.tensor([[1.0, -1, -1], [1.0, 1, 1], [1.0, 1, -1], [1.0, -1, 1],
                          [0.5, -0.2, 0.2], [0.6, 0.3, 0.5], [0.4, 0.35, 0.1]], dtype=F64, requires_grad=True)
    faces = [[0, 1, 2], [0, 3, 1], [4, 5, 6]]
    pts = torch.tensor([[0.0, 0.0, 0.0]], dtype=F64, requires_grad=True)
    nraw = torch.tensor([[0.2, 0.1, 1.0]], dtype=F64, requires_grad=True)
    f = _scalar(faces, [0, 0, -1], [-1])
    assert torch.autograd.gradcheck(f, (verts, pts, nraw), eps=1e-6, atol=1e-6)


def test_gradcheck_receiver_on_mesh():
    # The point lies on a ground face (own_face) whose coplanar neighbour must not matter;
    # the point moves with the ground vertices through barycentric weights.
    ground = [[-2.0, -2, 0], [2.0, -2, 0], [2.0, 2, 0], [-2.0, 2, 0]]
    occ = [[-0.5, -0.4, 1.0], [0.5, -0.25, 1.2], [0.0, 0.5, 0.8]]
    verts = torch.tensor(SQUARE_LIGHT[0] + ground + occ, dtype=F64, requires_grad=True)
    faces = torch.tensor(SQUARE_LIGHT[1] + [[4, 5, 6], [4, 6, 7], [8, 9, 10]])
    bary = torch.tensor([0.3, 0.5, 0.2], dtype=F64)

    def f(v):
        pts = (bary[:, None] * v[faces[2]]).sum(0, keepdim=True)
        nrm = torch.linalg.cross(v[faces[2], 1] - v[faces[2], 0], v[faces[2], 2] - v[faces[2], 0]).reshape(1, 3)
        nrm = nrm / nrm.norm()
        lp = visible_light_polygons(v[faces], torch.tensor([0, 0, -1, -1, -1]), pts, nrm, torch.tensor([2]))
        return irradiance(lp, nrm)
    assert torch.autograd.gradcheck(f, (verts,), eps=1e-6, atol=1e-6, fast_mode=True)


@pytest.mark.parametrize("scale", [1e-4, 1.0, 1e4])
def test_scale_invariance_and_float32(scale):
    occ = quad(-10.0, 0.0, -10.0, 10.0, 1.0, down=False)
    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), occ]) * scale
    pts = np.array([[-0.5, 0.25, 0.0], [0.3, -0.4, 0.0]]) * scale
    for dtype in (F64, torch.float32):
        _, e = run(tris.to(dtype), [0, 0, -1, -1], torch.tensor(pts, dtype=dtype), UP)
        for k, (x, y, _z) in enumerate(pts / scale):
            expect = rectangle_form_factor(max(-1.0, -x) - x, 1 - x, -1 - y, 1 - y, 2.0)
            assert abs(float(e[k]) - expect) < (1e-9 if dtype == F64 else 1e-5)


def test_degenerate_light_faces_gaps_in_light_indices_and_enclosed_points():
    light = quad(-1, 1, -1, 1, 2.0)
    flat = torch.tensor([[[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [2.0, 0.0, 2.0]]], dtype=F64)  # zero area
    tris = torch.cat([light, flat, box(4, 6, -1, 1, -0.5, 0.5)])
    emitter = [2, 2, 2] + [-1] * 12  # only light 2 exists
    lp, e = run(tris, emitter, [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 0.0, 1.0]], UP)
    assert abs(float(e[0]) - rectangle_form_factor(-1, 1, -1, 1, 2.0)) < 1e-12
    assert float(e[1]) == 0.0  # inside a closed box: nothing visible
    assert abs(float(e[2]) - rectangle_form_factor(-6, -4, -1, 1, 1.0)) < 1e-12  # on top of it
    assert set(lp.light.tolist()) == {2} and set(lp.face.tolist()) <= {0, 1}


@pytest.mark.parametrize("gap", [1e-3, 1e-6, 1e-8])
def test_lights_seen_almost_edge_on(gap):
    # A light in the plane y = gap (facing -y) seen from the origin, and a needle-thin
    # light along a diagonal: windows that rounding would flatten still work.
    from shadow_oracle import lambert_irradiance

    v = torch.tensor([[[-1.0, gap, 0.5], [1.0, gap, 0.5], [1.0, gap, 2.5]],
                      [[-1.0, gap, 0.5], [1.0, gap, 2.5], [-1.0, gap, 2.5]]], dtype=F64)
    _, e = run(v, [0, 0], [0.0, 0.0, 0.0], UP)
    quad_pts = np.array([[-1.0, gap, 0.5], [1.0, gap, 0.5], [1.0, gap, 2.5], [-1.0, gap, 2.5]])
    ref = lambert_irradiance(quad_pts, np.zeros(3), np.array(UP))
    assert abs(float(e) - ref) < 1e-9 * max(1.0, ref / gap)
    needle = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 1.0 + gap, 2.0], [1.0, 1.0, 2.0]]], dtype=F64)
    _, e = run(needle, [0], [0.0, 0.0, 0.0], UP)
    ref = lambert_irradiance(needle[0].numpy(), np.zeros(3), np.array(UP))
    assert abs(float(e) - ref) < 1e-6 * ref


def test_no_emitters_and_no_points():
    tris = box(0, 1, 0, 1, 0, 1)
    lp = visible_light_polygons(tris, torch.full((12,), -1), torch.zeros(1, 3, dtype=F64),
                                torch.tensor([UP], dtype=F64), torch.tensor([-1]))
    assert len(lp) == 0 and lp.directions.shape == (0, 3) and lp.offsets.tolist() == [0]
    lp = visible_light_polygons(tris, torch.zeros(12, dtype=torch.int64), torch.zeros(0, 3, dtype=F64),
                                torch.zeros(0, 3, dtype=F64), torch.zeros(0, dtype=torch.int64))
    assert len(lp) == 0


@pytest.mark.parametrize("height", [0.01, 0.1, 0.5])
def test_wide_light_is_split_into_cube_beams(height):
    # A point almost touching a large light: directions span nearly a hemisphere, beyond
    # MAX_LIGHT_HALF_ANGLE, so the pair is cut into cube-face beams whose pieces add up.
    assert MAX_LIGHT_HALF_ANGLE < math.atan(5.0 / 0.5)
    for px in (0.0, 0.37):
        lp, e = run(quad(-5, 5, -4, 6, height), [0, 0], [px, 0.0, 0.0], UP)
        assert abs(float(e) - rectangle_form_factor(-5 - px, 5 - px, -4, 6, height)) < 1e-12
    # Occluded, against the exact layered oracle, with a tilted normal against ray casting.
    occ = np.array([[[-0.2, -0.1, 0.6 * height], [0.3, 0.05, 0.5 * height], [0.0, 0.4, 0.7 * height]]])
    tris = torch.cat([quad(-5, 5, -4, 6, height), torch.tensor(occ, dtype=F64)])
    _, e = run(tris, [0, 0, -1], [0.0, 0.0, 0.0], UP)
    lxy = np.array([[-5, -4], [5, -4], [5, 6], [-5, 6]], dtype=np.float64)
    assert abs(float(e) - layered_visible_form_factor(lxy, height, occ, np.zeros(3))) < 1e-9


def test_gradcheck_wide_light():
    verts = torch.tensor([[-3.0, -3, 0.2], [3.0, -3, 0.2], [3.0, 3, 0.2], [-3.0, 3, 0.2],
                          [-0.1, -0.05, 0.1], [0.15, 0.02, 0.12], [0.0, 0.2, 0.08]], dtype=F64, requires_grad=True)
    faces = [[0, 2, 1], [0, 3, 2], [4, 5, 6]]
    pts = torch.tensor([[0.05, 0.1, 0.0]], dtype=F64, requires_grad=True)
    nraw = torch.tensor([[0.1, -0.2, 1.0]], dtype=F64, requires_grad=True)
    f = _scalar(faces, [0, 0, -1], [-1])
    assert torch.autograd.gradcheck(f, (verts, pts, nraw), eps=1e-6, atol=1e-6)


def test_bad_inputs():
    tris = quad(-1, 1, -1, 1, 2.0)
    em = torch.tensor([0, 0])
    p = torch.zeros(1, 3, dtype=F64)
    n = torch.tensor([UP], dtype=F64)
    own = torch.tensor([-1])
    with pytest.raises(ValueError, match="triangles"):
        visible_light_polygons(tris[:, :2], em, p, n, own)
    with pytest.raises(TypeError, match="triangles"):
        visible_light_polygons(tris.long(), em, p, n, own)
    with pytest.raises(ValueError, match="triangles"):
        visible_light_polygons(tris * math.nan, em, p, n, own)
    with pytest.raises(ValueError, match="emitter"):
        visible_light_polygons(tris, torch.tensor([0]), p, n, own)
    with pytest.raises(TypeError, match="emitter"):
        visible_light_polygons(tris, torch.tensor([0.0, 0.0]), p, n, own)
    with pytest.raises(ValueError, match="emitter"):
        visible_light_polygons(tris, torch.tensor([0, -2]), p, n, own)
    with pytest.raises(ValueError, match="points"):
        visible_light_polygons(tris, em, torch.zeros(1, 2, dtype=F64), n, own)
    with pytest.raises(ValueError, match="points"):
        visible_light_polygons(tris, em, torch.full((1, 3), math.inf, dtype=F64), n, own)
    with pytest.raises(ValueError, match="normals"):
        visible_light_polygons(tris, em, p, torch.tensor([[0.0, 0.0, 2.0]], dtype=F64), own)
    with pytest.raises(ValueError, match="normals"):
        visible_light_polygons(tris, em, p, torch.zeros(2, 3, dtype=F64), own)
    with pytest.raises(ValueError, match="own_face"):
        visible_light_polygons(tris, em, p, n, torch.tensor([2]))
    with pytest.raises(ValueError, match="own_face"):
        visible_light_polygons(tris, em, p, n, torch.tensor([0, 0]))
    with pytest.raises(TypeError, match="bvh"):
        visible_light_polygons(tris, em, p, n, own, bvh="tree")
    with pytest.raises(ValueError, match="bvh"):
        visible_light_polygons(tris, em, p, n, own, bvh=SceneBVH(torch.cat([tris, tris])))


def spot_cow_scene():
    """(cow [C, 3, 3], ground [2, 3, 3] facing up, light [2, 3, 3] facing down, (cx, g, cz, ext)):
    the spot cow, a ground quad under it and a quad light above it (y up)."""
    import os

    from torchvec.mesh_io import load_mesh

    path = os.path.join(os.path.dirname(__file__), os.pardir, "torchvec", "data", "meshes", "spot.obj")
    cow = load_mesh(path, dtype=F64).triangles().to(F64)
    lo, hi = cow.reshape(-1, 3).min(0).values, cow.reshape(-1, 3).max(0).values
    ext, g = float((hi - lo).max()), float(lo[1])
    cx, cz = float(lo[0] + hi[0]) / 2, float(lo[2] + hi[2]) / 2

    def yquad(x0, x1, z0, z1, y, down):
        a, b, c, d = [x0, y, z0], [x1, y, z0], [x1, y, z1], [x0, y, z1]
        return torch.tensor([[a, b, c], [a, c, d]] if down else [[a, c, b], [a, d, c]], dtype=F64)

    ground = yquad(cx - 2 * ext, cx + 2 * ext, cz - 2 * ext, cz + 2 * ext, g, down=False)
    light = yquad(cx - 0.3 * ext, cx + 0.1 * ext, cz - 0.2 * ext, cz + 0.2 * ext, float(hi[1]) + 0.8 * ext, down=True)
    return cow, ground, light, (cx, g, cz, ext)


@pytest.mark.slow
def test_spot_cow_penumbrae_against_raycast():
    # Ground points around the spot cow under a quad light (y up), where the cow casts
    # penumbrae, against ray-cast quadrature over the light (120^2 samples per face: its
    # error at shadow boundaries is ~1e-6 here; measured agreement 1e-7 .. 1.3e-6).
    cow, ground, light, (cx, g, cz, ext) = spot_cow_scene()
    tris = torch.cat([cow, ground, light])
    f = tris.shape[0]
    emitter = torch.full((f,), -1)
    emitter[-2:] = 0
    rng = np.random.default_rng(3)
    u = rng.uniform(-0.4, 0.4, (40, 2))
    pts = torch.tensor(np.c_[cx + u[:, 0] * ext, np.full(40, g), cz + u[:, 1] * ext], dtype=F64)
    nrm = torch.tensor([[0.0, 1.0, 0.0]], dtype=F64).expand(40, 3).contiguous()
    lp = visible_light_polygons(tris, emitter, pts, nrm, torch.full((40,), -1))
    e = irradiance(lp, nrm)
    penumbra = [k for k in range(40) if 0.0 < float(e[k]) < 0.98 * float(e.max())][:3]
    assert len(penumbra) == 3
    for k in penumbra:
        ref = raycast_form_factor(tris.numpy(), [f - 2, f - 1], pts[k].numpy(), np.array([0.0, 1.0, 0.0]),
                                  skip={f - 4, f - 3}, n=120)
        assert abs(float(e[k]) - ref) < 5e-6, (k, float(e[k]), ref)


def _per_point(lp: LightPolygons, normals, num_points):
    e = irradiance(lp, normals)
    counts = torch.bincount(lp.point, minlength=num_points)
    return e, counts


@pytest.mark.parametrize("seed", range(8))
def test_subtraction_matches_the_full_engine(seed):
    # Planar light, occluders wholly in front of it: subtraction (the default) and the full
    # depth-resolving engine must give the same visible light. Occluders are random
    # triangles (some overlapping, some touching the light plane from below, some behind
    # it), and boxes, so shared mesh edges are cut along both ways.
    rng = np.random.default_rng(300 + seed)
    light = quad(-1, 1, -1, 1, 2.0)
    occ = rng.uniform(-1.2, 1.2, (12, 3, 3)) * [1.0, 1.0, 0.0] + rng.uniform(0.3, 1.9, (12, 1, 1)) * [0, 0, 1.0]
    occ[:, :, 2] += rng.uniform(-0.1, 0.1, (12, 3))
    occ[0, :, 2] = [2.0, 1.5, 1.2]  # touches the light's plane at a vertex, from the point's side
    occ[1, :, 2] = [2.3, 2.6, 2.2]  # behind the light: hides nothing
    parts = [light, torch.tensor(occ, dtype=F64), box(-0.4, 0.1, -0.3, 0.3, 0.8, 1.1)]
    tris = torch.cat(parts)
    emitter = torch.tensor([0, 0] + [-1] * (tris.shape[0] - 2))
    n = 24
    pts = torch.tensor(np.c_[rng.uniform(-1.5, 1.5, (n, 2)), np.zeros(n)], dtype=F64)
    nrm = torch.tensor([UP], dtype=F64).expand(n, 3).contiguous()
    own = torch.full((n,), -1)
    fast = visible_light_polygons(tris, emitter, pts, nrm, own)
    full = visible_light_polygons(tris, emitter, pts, nrm, own, subtract=False)
    e_fast, _ = _per_point(fast, nrm, n)
    e_full, _ = _per_point(full, nrm, n)
    assert float(e_full.max()) > 0.0 and float((e_full == 0).sum()) < n  # something is lit
    assert torch.allclose(e_fast, e_full, rtol=0, atol=1e-12), (e_fast - e_full).abs().max()


def test_subtraction_on_the_spot_cow_matches_the_full_engine():
    # Ground points under and around the cow (umbra, penumbra and lit), and points on the
    # cow itself: the two paths agree to rounding on a real closed mesh.
    cow, _, light, (cx, g, cz, ext) = spot_cow_scene()
    tris = torch.cat([cow, light])
    emitter = torch.full((tris.shape[0],), -1)
    emitter[-2:] = 0
    rng = np.random.default_rng(11)
    m = 60
    u = rng.uniform(-0.5, 0.5, (m, 2))
    ground = np.c_[cx + u[:, 0] * ext, np.full(m, g - 1e-3 * ext), cz + u[:, 1] * ext]
    cn = cow.numpy()
    face = rng.choice(cow.shape[0], size=m)
    on_cow = cn[face].mean(axis=1)
    nc = np.cross(cn[face, 1] - cn[face, 0], cn[face, 2] - cn[face, 0])
    nc /= np.linalg.norm(nc, axis=1, keepdims=True)
    pts = torch.tensor(np.r_[ground, on_cow], dtype=F64)
    nrm = torch.tensor(np.r_[np.tile([[0.0, 1.0, 0.0]], (m, 1)), nc], dtype=F64)
    own = torch.tensor(np.r_[np.full(m, -1), face], dtype=torch.int64)
    bvh = SceneBVH(tris)
    fast = visible_light_polygons(tris, emitter, pts, nrm, own, bvh=bvh)
    full = visible_light_polygons(tris, emitter, pts, nrm, own, bvh=bvh, subtract=False)
    # And with the cow known to be closed (its far layer left out where that is exact).
    from torchvec.closed_meshes import closed_surface_ids

    closed = closed_surface_ids(tris, torch.tensor([0, cow.shape[0], tris.shape[0]]))
    assert int(closed[0]) == 1
    culled = visible_light_polygons(tris, emitter, pts, nrm, own, bvh=bvh, closed=closed)
    e_fast, _ = _per_point(fast, nrm, 2 * m)
    e_full, _ = _per_point(full, nrm, 2 * m)
    e_culled, _ = _per_point(culled, nrm, 2 * m)
    lit = e_full[:m]
    assert (lit == 0).any() and (lit > 0.98 * lit.max()).any() and ((lit > 0) & (lit < 0.9 * lit.max())).any()
    assert torch.allclose(e_fast, e_full, rtol=0, atol=1e-11), (e_fast - e_full).abs().max()
    assert torch.allclose(e_culled, e_full, rtol=0, atol=1e-11), (e_culled - e_full).abs().max()


def _patterned_light(k, z):
    """A k x k grid of quads over [-1, 1]^2 at height z, front side down: 2 k^2 faces."""
    cuts = np.linspace(-1.0, 1.0, k + 1)
    return torch.cat([quad(cuts[i], cuts[i + 1], cuts[j], cuts[j + 1], z) for i in range(k) for j in range(k)])


@pytest.mark.parametrize("light_kind", ["quad", "fan", "grid", "overlapping"])
def test_subtraction_start_with_many_or_overlapping_light_faces(light_kind):
    # Subtraction starts from the light's faces: hung as they are when they are few and
    # disjoint (Vectorizer::place_disjoint), inserted otherwise (more than 8 of them, or
    # two overlapping in the light's plane: then they count once). Each way the visible
    # light matches the full engine's, and an unoccluded point sees the whole rectangle.
    z = 2.0
    if light_kind == "quad":
        light = quad(-1, 1, -1, 1, z)
    elif light_kind == "fan":  # four faces around the centre
        c, corners = [0.0, 0.0, z], [[-1.0, -1.0, z], [1.0, -1.0, z], [1.0, 1.0, z], [-1.0, 1.0, z]]
        light = torch.tensor([[c, corners[(i + 1) % 4], corners[i]] for i in range(4)], dtype=F64)
    elif light_kind == "grid":
        light = _patterned_light(3, z)  # 18 faces
    else:  # the quad, and a face over part of it
        light = torch.cat([quad(-1, 1, -1, 1, z), torch.tensor([[[-0.5, -0.5, z], [0.5, 0.5, z], [0.5, -0.5, z]]],
                                                                   dtype=F64)])
    occluder = torch.tensor([[[-0.3, -0.3, 1.0], [0.4, -0.2, 1.0], [0.0, 0.4, 1.0]]], dtype=F64)
    tris = torch.cat([light, occluder])
    emitter = torch.tensor([0] * light.shape[0] + [-1])
    rng = np.random.default_rng(5)
    n = 16
    pts = torch.tensor(np.c_[rng.uniform(-0.6, 0.6, (n, 2)), np.zeros(n)], dtype=F64)
    pts[0] = torch.tensor([3.0, 3.0, 0.0], dtype=F64)  # beside the light: the occluder is not in the way
    nrm = torch.tensor([UP], dtype=F64).expand(n, 3).contiguous()
    own = torch.full((n,), -1)
    e_fast, _ = _per_point(visible_light_polygons(tris, emitter, pts, nrm, own), nrm, n)
    e_full, _ = _per_point(visible_light_polygons(tris, emitter, pts, nrm, own, subtract=False), nrm, n)
    assert torch.allclose(e_fast, e_full, rtol=0, atol=1e-13), (e_fast - e_full).abs().max()
    assert abs(float(e_fast[0]) - rectangle_form_factor(-4.0, -2.0, -4.0, -2.0, z)) < 1e-12
    assert float(e_fast[1:].max()) < 0.999 * rectangle_form_factor(-1.0, 1.0, -1.0, 1.0, z)  # shadowed


def test_subtraction_falls_back_where_depths_matter():
    # A light that is not planar (two faces folded along a crease) and an occluder crossing
    # a planar light's plane: the default gives what the full engine gives, and both agree
    # with the ray-cast oracle.
    folded = torch.tensor([[[-1.0, -1.0, 2.0], [1.0, 1.0, 2.0], [1.0, -1.0, 2.4]],
                           [[-1.0, -1.0, 2.0], [-1.0, 1.0, 2.4], [1.0, 1.0, 2.0]]], dtype=F64)
    crossing = torch.tensor([[[-0.5, -0.4, 1.5], [0.6, -0.2, 2.5], [0.0, 0.5, 1.8]]], dtype=F64)
    occluder = torch.tensor([[[-0.3, -0.3, 1.0], [0.4, -0.2, 1.0], [0.0, 0.4, 1.0]]], dtype=F64)
    for light in (folded, quad(-1, 1, -1, 1, 2.0)):
        tris = torch.cat([light, crossing, occluder])
        emitter = torch.tensor([0, 0, -1, -1])
        pts = torch.tensor([[0.1, 0.05, 0.0], [-0.4, 0.3, 0.0]], dtype=F64)
        nrm = torch.tensor([UP], dtype=F64).expand(2, 3).contiguous()
        own = torch.full((2,), -1)
        e_fast, _ = _per_point(visible_light_polygons(tris, emitter, pts, nrm, own), nrm, 2)
        e_full, _ = _per_point(visible_light_polygons(tris, emitter, pts, nrm, own, subtract=False), nrm, 2)
        assert torch.allclose(e_fast, e_full, rtol=0, atol=1e-13)
        for k in range(2):
            ref = raycast_form_factor(tris.numpy(), [0, 1], pts[k].numpy(), np.array(UP), n=300)
            assert abs(float(e_fast[k]) - ref) < 3e-4, (k, float(e_fast[k]), ref)
