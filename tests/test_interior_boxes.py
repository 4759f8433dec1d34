"""Interior boxes (csrc/core/interior_boxes.h): boxes certified inside closed surfaces, and
the shadow beams they settle before making them. Checked against an independent winding
number, against the beams made without boxes (the removed ones must have been empty),
and on hand-made box tables for each condition of the proof."""

import math

import numpy as np
import pytest
import torch

from test_occluder_outline import sphere
from test_settled_nodes import _bumpy_sphere
from test_shadow_beams import UP, box, irradiance, quad
from torchvec.closed_meshes import closed_surface_ids, interior_boxes
from torchvec.mesh_adjacency import face_neighbors
from torchvec.shadow_beams import MAX_LIGHT_HALF_ANGLE, visible_light_polygons

F64 = torch.float64


def _winding(tris: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Generalized winding number of the triangles at points ``x`` [K, 3]."""
    v = tris[None] - x[:, None, None, :]
    a, b, c = v[..., 0, :], v[..., 1, :], v[..., 2, :]
    la, lb, lc = (np.linalg.norm(t, axis=-1) for t in (a, b, c))
    det = np.einsum("kfi,kfi->kf", a, np.cross(b, c))
    dot = lambda p, q: np.einsum("kfi,kfi->kf", p, q)  # noqa: E731
    den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
    return np.arctan2(det, den).sum(axis=1) / (2 * math.pi)


def _closed(*objects):
    tris = torch.cat(objects)
    return tris, closed_surface_ids(tris, torch.tensor(np.cumsum([0] + [o.shape[0] for o in objects])))


@pytest.mark.parametrize("make", [lambda: [_bumpy_sphere([0.1, -0.2, 0.4], 0.8, 3, 0.05, 3)],
                                  lambda: [sphere([0, 0, 0], 1.0, 3).flip(1)],  # inward normals
                                  lambda: [sphere([-1.5, 0, 0], 0.6, 3), sphere([1.5, 0, 0], 0.5, 3)]])
def test_boxes_lie_inside_and_meet_no_face(make):
    tris, closed = _closed(*make())
    assert (closed != 0).all()
    boxes = interior_boxes(tris, closed)
    assert boxes.dtype == F64 and boxes.shape[1] == 12 and boxes.shape[0] >= 2
    t = tris.numpy()
    lo, hi = t.min(axis=1), t.max(axis=1)
    rng = np.random.default_rng(0)
    for b in boxes.numpy():
        assert (b[:3] < b[3:6]).all()
        # Within its surface's bounding box, and no face's bounding box meets it.
        assert (b[6:9] <= b[:3]).all() and (b[9:12] >= b[3:6]).all()
        assert not ((lo <= b[3:6]) & (hi >= b[:3])).all(axis=1).any()
        # Inside: winding +-1 at its corners and at random points in it.
        corners = np.array([[b[i], b[1 + j], b[2 + k]] for i in (0, 3) for j in (0, 3) for k in (0, 3)])
        x = np.r_[corners, b[:3] + rng.uniform(size=(20, 3)) * (b[3:6] - b[:3])]
        assert np.allclose(np.abs(_winding(t, x)), 1.0, atol=1e-6)


def test_open_or_small_surfaces_get_no_boxes():
    ball = sphere([0, 0, 0], 1.0, 3)
    tris, closed = _closed(ball[1:])  # one face missing: open
    assert (closed == 0).all() and interior_boxes(tris, closed).shape == (0, 12)
    tris, closed = _closed(sphere([0, 0, 0], 1.0, 0))  # 20 faces: closed, too small to pay
    assert (closed != 0).all() and interior_boxes(tris, closed).shape == (0, 12)
    assert interior_boxes(torch.zeros(0, 3, 3, dtype=F64), torch.zeros(0, dtype=torch.int64)).shape == (0, 12)


def _setup(tris, emitter, pts, normals, boxes=None):
    own = torch.full((pts.shape[0],), -1)
    nrm = torch.as_tensor(normals, dtype=F64).reshape(-1, 3).expand_as(pts).contiguous()
    out = torch.ops.torchvec.shadow_beam_setup(tris, emitter, pts, nrm, own, MAX_LIGHT_HALF_ANGLE, boxes)
    return set(zip(out[0].tolist(), out[1].tolist()))


def _only(lp, light):
    """The polygons of one light."""
    keep = lp.light == light
    counts = (lp.offsets[1:] - lp.offsets[:-1])[keep]
    vkeep = torch.repeat_interleave(keep, lp.offsets[1:] - lp.offsets[:-1])
    offsets = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum(counts, 0)])
    return type(lp)(lp.directions[vkeep], offsets, lp.point[keep], lp.face[keep], lp.light[keep])


def _ball_scene(seed):
    # Two quad lights over a ground; between them a bumpy sphere of 5k faces, big enough
    # for umbrae, and a small closed box.
    lights = [quad(-0.6, 0.6, -0.6, 0.6, 3.0), quad(0.9, 1.5, -0.3, 0.3, 2.6)]
    ball = _bumpy_sphere([0.05, -0.03, 1.3], 0.8, 4, 0.03, seed)
    cube = box(0.9, 1.2, -1.0, -0.7, 0.4, 0.7)
    tris, closed = _closed(*lights, ball, cube)
    emitter = torch.tensor([0, 0, 1, 1] + [-1] * (tris.shape[0] - 4))
    return tris, emitter, closed


@pytest.mark.parametrize("seed", range(2))
def test_beams_left_out_would_have_seen_no_light(seed):
    tris, emitter, closed = _ball_scene(seed)
    boxes = interior_boxes(tris, closed)
    rng = np.random.default_rng(seed)
    ground = np.c_[rng.uniform(-1.6, 1.6, (400, 2)), np.zeros(400)]
    pts = torch.tensor(ground, dtype=F64)
    every, kept = _setup(tris, emitter, pts, UP), _setup(tris, emitter, pts, UP, boxes)
    removed = every - kept
    assert kept <= every and len(removed) >= 20, len(removed)  # the proof settles many umbra beams
    # Without the boxes, the removed (point, light) pairs give no polygons.
    nrm = torch.tensor(UP, dtype=F64).expand_as(pts).contiguous()
    own = torch.full((pts.shape[0],), -1)
    kw = dict(closed=closed, neighbors=face_neighbors(tris))
    full = visible_light_polygons(tris, emitter, pts, nrm, own, **kw)
    lit = set(zip(full.point.tolist(), full.light.tolist()))
    assert not (lit & removed)
    # With them, the same light per point and light, from fewer cuts: no fold inside the
    # occluders' union splits the lit pieces (HiddenLights::shades), so fewer vertices.
    fast = visible_light_polygons(tris, emitter, pts, nrm, own, interior_boxes=boxes, **kw)
    for light in (0, 1):
        a, b = (irradiance(_only(lp, light), nrm) for lp in (fast, full))
        assert torch.allclose(a, b, rtol=0, atol=1e-12), (a - b).abs().max()
    assert fast.directions.shape[0] < full.directions.shape[0]


def test_points_on_the_occluder_and_lights_inside_its_bounds():
    # Points on the sphere itself, facing down and up: those whose light is behind the
    # sphere lose their beams, nothing else changes. A third light inside the sphere's
    # bounding box (under its equator, beside it) is never proved hidden.
    ball = sphere([0.0, 0.0, 1.3], 0.8, 4)
    inner = quad(0.55, 0.75, -0.1, 0.1, 1.0)  # faces down, inside the sphere's bounds
    tris, closed = _closed(quad(-0.6, 0.6, -0.6, 0.6, 3.0), inner, ball)
    emitter = torch.tensor([0, 0, 1, 1] + [-1] * ball.shape[0])
    boxes = interior_boxes(tris, closed)
    b = ball.numpy()
    centres = b.mean(axis=1)
    n = np.cross(b[:, 1] - b[:, 0], b[:, 2] - b[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pick = np.random.default_rng(1).choice(len(b), 300, replace=False)
    pts, nrm = torch.tensor(centres[pick], dtype=F64), torch.tensor(n[pick], dtype=F64)
    own = torch.tensor(pick + 4)
    args = (tris, emitter, pts, nrm, own, MAX_LIGHT_HALF_ANGLE)
    every = set(zip(*[x.tolist() for x in torch.ops.torchvec.shadow_beam_setup(*args)[:2]]))
    kept = set(zip(*[x.tolist() for x in torch.ops.torchvec.shadow_beam_setup(*args, boxes)[:2]]))
    removed = every - kept
    assert all(light == 0 for _, light in removed)
    full = visible_light_polygons(tris, emitter, pts, nrm, own, closed=closed)
    assert not (set(zip(full.point.tolist(), full.light.tolist())) & removed)


def _hand_table(lo, hi, surface_lo=None, surface_hi=None):
    surface_lo = lo if surface_lo is None else surface_lo
    surface_hi = hi if surface_hi is None else surface_hi
    return torch.tensor([list(lo) + list(hi) + list(surface_lo) + list(surface_hi)], dtype=F64)


@pytest.mark.parametrize("point,light_z,box,hidden", [
    ((0.0, 0.0, 0.0), 3.0, ((-1, -1, 1), (1, 1, 2)), True),     # the light's shadow through the box
    ((0.0, 0.0, 0.0), 3.0, ((0.0, -1, 1), (1, 1, 2)), False),   # corners x < 0: their segments miss it
    ((0.0, 0.0, 0.0), 3.0, ((-1, -1, 1), (1, 1, 3.2)), False),  # the light inside the surface's bounds
    ((0.0, 0.0, 0.999), 3.0, ((-1, -1, 1), (1, 1, 2)), False),  # within kNearRatio of the box
    ((0.0, 0.0, 0.99), 3.0, ((-1, -1, 1), (1, 1, 2)), True),    # just beyond it
    ((0.0, 0.0, 4.0), 3.0, ((-1, -1, 1), (1, 1, 2)), False),    # the box behind the point
])
def test_each_condition_of_the_proof(point, light_z, box, hidden):
    light = quad(-0.3, 0.3, -0.3, 0.3, light_z)  # faces down
    if point[2] > light_z:
        light = light.flip(1)
    tris = torch.cat([light, torch.tensor([[[5.0, 5.0, 0.0], [6.0, 5.0, 0.0], [5.0, 6.0, 0.0]]], dtype=F64)])
    emitter = torch.tensor([0, 0, -1])
    pts = torch.tensor([point], dtype=F64)
    normal = UP if point[2] < light_z else [0.0, 0.0, -1.0]
    assert len(_setup(tris, emitter, pts, normal)) == 1
    assert (len(_setup(tris, emitter, pts, normal, _hand_table(*box))) == 0) == hidden


def test_interior_boxes_are_validated():
    tris, closed = _closed(sphere([0, 0, 0], 1.0, 2))
    with pytest.raises(TypeError, match="closed"):
        interior_boxes(tris, closed.float())
    with pytest.raises(ValueError, match="closed"):
        interior_boxes(tris, closed[1:])
    with pytest.raises(ValueError, match="triangles"):
        bad = tris.clone()
        bad[0, 0, 0] = float("nan")
        interior_boxes(bad, closed)
    pts, nrm, own = torch.zeros(1, 3, dtype=F64), torch.tensor([UP], dtype=F64), torch.tensor([-1])
    emitter = torch.tensor([0] * 2 + [-1] * (tris.shape[0] - 2))
    for bad, err in ((torch.zeros(2, 11, dtype=F64), ValueError), (torch.zeros(2, 12), TypeError),
                     (torch.full((1, 12), float("inf"), dtype=F64), ValueError), ([0.0] * 12, TypeError)):
        with pytest.raises(err, match="interior_boxes"):
            visible_light_polygons(tris, emitter, pts, nrm, own, interior_boxes=bad)
    with pytest.raises(ValueError, match="interior_boxes"):
        torch.ops.torchvec.shadow_beam_setup(tris, emitter, pts, nrm, own, MAX_LIGHT_HALF_ANGLE,
                                             torch.zeros(2, 5, dtype=F64))


@pytest.mark.parametrize("split_at,hidden", [(0.1, True), (-0.02, False)])
def test_two_boxes_hide_the_parts_of_a_light(split_at, hidden):
    # Neither box alone holds the light's shadow; together (overlapping) they do, part by
    # part, and with a gap between them they do not.
    light = quad(-0.3, 0.3, -0.3, 0.3, 3.0)
    tris = torch.cat([light, torch.tensor([[[5.0, 5.0, 0.0], [6.0, 5.0, 0.0], [5.0, 6.0, 0.0]]], dtype=F64)])
    emitter, pts = torch.tensor([0, 0, -1]), torch.zeros(1, 3, dtype=F64)
    surface = ((-1, -1, 0.5), (1, 1, 2.5))
    left = _hand_table((-1, -1, 1.2), (split_at, 1, 2), *surface)
    right = _hand_table((-split_at, -1, 1.2), (1, 1, 2), *surface)
    for one in (left, right):
        assert len(_setup(tris, emitter, pts, UP, one)) == 1
    assert (len(_setup(tris, emitter, pts, UP, torch.cat([left, right]))) == 0) == hidden


def test_render_with_and_without_boxes_agrees(monkeypatch):
    # The renderer finds the boxes itself (SurfaceTable.interior): a ball in front of an
    # area light over a ground, its umbra in view. Image and gradients (ball and light
    # vertices) must be those of the render that proves nothing.
    import trimesh

    import torchvec
    from torchvec import direct
    from torchvec.camera import Camera

    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    ground_v = torch.tensor([[-30.0, -30.0, 0.0], [30.0, -30.0, 0.0], [0.0, 30.0, 0.0]], dtype=F64)
    light_v = torch.tensor([[-0.15, -0.15, 1.6], [0.15, -0.15, 1.6], [0.15, 0.15, 1.6], [-0.15, 0.15, 1.6]], dtype=F64)
    # From the side and low, under the ball: its umbra on the ground is in view.
    cam = Camera.look_at(torch.tensor([1.2, 0.05, 0.35], dtype=F64), torch.tensor([0.0, 0.0, 0.05], dtype=F64),
                         torch.tensor([0.0, 0.0, 1.0], dtype=F64), fov=60.0, width=10, height=10)
    w = torch.rand(10, 10, 3, generator=torch.Generator().manual_seed(0), dtype=F64)

    def run():
        ball_v = torch.tensor(ball.vertices + [0.0, 0.0, 0.7], dtype=F64, requires_grad=True)
        lv = light_v.clone().requires_grad_(True)
        scene = torchvec.Scene(
            [torchvec.Mesh(ground_v, torch.tensor([[0, 1, 2]]), torchvec.Diffuse((0.8, 0.8, 0.8)), name="ground"),
             torchvec.Mesh(ball_v, torch.tensor(ball.faces), torchvec.Diffuse((0.5, 0.5, 0.5)), name="ball")],
            [torchvec.AreaLight(lv, torch.tensor([[0, 2, 1], [0, 3, 2]]), radiance=(3.0, 3.0, 3.0), name="light")],
            camera=cam)
        img = torchvec.render(scene, mode="direct")
        (img * w).sum().backward()
        return img.detach(), ball_v.grad, lv.grad

    import torchvec.shadow_beams as sb

    beams = []
    chunks = sb._engine_chunks

    def counting(*args, **kw):
        for t in chunks(*args, **kw):
            beams.append(t["point"].shape[0])
            yield t

    monkeypatch.setattr(sb, "_engine_chunks", counting)
    with_boxes = run()
    made_with = sum(beams)
    beams.clear()
    monkeypatch.setattr(direct, "interior_boxes", lambda tri, closed: torch.zeros(0, 12, dtype=F64))
    without = run()
    assert sum(beams) - made_with >= 5, (made_with, sum(beams))  # the boxes settled beams in the umbra
    assert bool((without[0] > 0.005).any())  # lit ground in view too
    for a, b in zip(with_boxes, without):
        assert torch.allclose(a, b, rtol=0, atol=1e-12), (a - b).abs().max()
