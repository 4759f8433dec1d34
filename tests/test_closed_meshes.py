"""Tests of torchvec.closed_meshes (closed-surface ids) and of their use by shadow beams:
leaving out the far layer of closed occluders must not change any shadow."""

import numpy as np
import pytest
import torch

from test_shadow_beams import UP, box, irradiance, quad
from torchvec import SceneBVH
from torchvec.closed_meshes import closed_surface_ids
from torchvec.shadow_beams import visible_light_polygons

F64 = torch.float64


def _ids(*objects):
    tri = torch.cat(objects)
    sizes = [0] + [o.shape[0] for o in objects]
    return tri, closed_surface_ids(tri, torch.tensor(np.cumsum(sizes)))


def test_closed_open_and_inward_objects():
    cube = box(0, 1, 0, 1, 0, 1)
    _, ids = _ids(cube, quad(-1, 1, -1, 1, 2.0), cube.flip(1))
    assert ids[:12].tolist() == [1] * 12  # outward normals
    assert ids[12:14].tolist() == [0, 0]  # a rectangle is open
    assert ids[14:].tolist() == [-3] * 12  # the same cube wound inwards


def test_not_closed_when_a_face_is_missing_doubled_or_flipped():
    cube = box(0, 1, 0, 1, 0, 1)
    assert closed_surface_ids(cube[1:], torch.tensor([0, 11])).tolist() == [0] * 11
    doubled = torch.cat([cube, cube[:1]])
    assert closed_surface_ids(doubled, torch.tensor([0, 13])).tolist() == [0] * 13
    flipped = cube.clone()
    flipped[0] = flipped[0].flip(0)
    assert closed_surface_ids(flipped, torch.tensor([0, 12])).tolist() == [0] * 12
    flat = torch.cat([quad(0, 1, 0, 1, 0.0, down=True), quad(0, 1, 0, 1, 0.0, down=False)])
    assert closed_surface_ids(flat, torch.tensor([0, 4])).tolist() == [0] * 4  # zero volume


def test_two_components_and_a_mirroring_transform():
    two = torch.cat([box(0, 1, 0, 1, 0, 1), box(3, 4, 0, 1, 0, 1)])
    assert set(closed_surface_ids(two, torch.tensor([0, 24])).tolist()) == {1}
    mirrored = box(0, 1, 0, 1, 0, 1) * torch.tensor([-1.0, 1.0, 1.0], dtype=F64)
    assert set(closed_surface_ids(mirrored, torch.tensor([0, 12])).tolist()) == {-1}


def _both(tris, emitter, pts, closed, normals=UP, own=None):
    pts = torch.as_tensor(pts, dtype=F64).reshape(-1, 3)
    nrm = torch.as_tensor(normals, dtype=F64).reshape(-1, 3).expand_as(pts).contiguous()
    own = torch.full((pts.shape[0],), -1) if own is None else torch.as_tensor(own)
    bvh = SceneBVH(tris)
    with_ids = irradiance(visible_light_polygons(tris, emitter, pts, nrm, own, bvh=bvh, closed=closed), nrm)
    without = irradiance(visible_light_polygons(tris, emitter, pts, nrm, own, bvh=bvh), nrm)
    return with_ids, without


@pytest.mark.parametrize("seed", range(4))
def test_shadows_of_closed_boxes_are_unchanged(seed):
    # Boxes between the ground and a quad light: points outside, inside (dark), just
    # outside a face, under a box resting on the ground, under a box sunk into it.
    rng = np.random.default_rng(40 + seed)
    light = quad(-1, 1, -1, 1, 3.0)
    boxes = [box(-0.5, 0.3, -0.4, 0.2, 0.8, 1.4), box(0.4, 0.9, 0.1, 0.6, 0.0, 0.5),
             box(-0.9, -0.6, 0.3, 0.8, -0.2, 0.3)]
    tris, closed = _ids(light, *boxes)
    emitter = torch.tensor([0, 0] + [-1] * (tris.shape[0] - 2))
    pts = np.c_[rng.uniform(-1.5, 1.5, (30, 2)), np.zeros(30)]
    extra = [[0.0, 0.0, 1.0], [-0.1, -0.1, 0.8 - 1e-7], [0.6, 0.3, 0.0], [-0.7, 0.5, 0.0], [0.4 - 1e-9, 0.2, 0.0]]
    pts = np.r_[pts, extra]
    a, b = _both(tris, emitter, pts, closed)
    assert float(a[30]) == 0.0  # inside the first box
    assert float(b.max()) > 0.0 and float((b == 0).sum()) >= 2
    assert torch.allclose(a, b, rtol=0, atol=1e-12), (a - b).abs().max()


def test_closed_mesh_straddling_the_light_plane_keeps_all_faces():
    # A box through the light's plane (and one beside the light) hides part of it: the far
    # layer of such a mesh can be nearer than the light, so nothing is left out.
    light = quad(-1, 1, -1, 1, 2.0)
    tris, closed = _ids(light, box(-0.3, 0.3, -0.3, 0.3, 1.5, 2.5), box(0.5, 0.8, -0.2, 0.2, 1.0, 1.3))
    emitter = torch.tensor([0, 0] + [-1] * 24)
    pts = [[0.1, 0.05, 0.0], [-0.6, 0.4, 0.0], [0.9, -0.1, 0.2]]
    a, b = _both(tris, emitter, pts, closed)
    assert (b > 0).all() and (b < b.max() + 1).all()
    assert torch.allclose(a, b, rtol=0, atol=1e-13)


def test_points_on_a_closed_mesh_see_the_same_light():
    # Shading points on the boxes' own faces (own_face set), some near edges and corners.
    light = quad(-1, 1, -1, 1, 3.0)
    tris, closed = _ids(light, box(-0.5, 0.3, -0.4, 0.2, 0.8, 1.4), box(-0.2, 0.6, -0.1, 0.5, 0.0, 0.6))
    emitter = torch.tensor([0, 0] + [-1] * 24)
    rng = np.random.default_rng(5)
    faces = rng.integers(2, tris.shape[0], 40)
    bary = rng.dirichlet([1.0, 1.0, 1.0], 40)
    bary[:8] = [1 - 2e-9, 1e-9, 1e-9]  # at a corner
    t = tris[faces].numpy()
    pts = np.einsum("nk,nkc->nc", bary, t)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a, b = _both(tris, emitter, pts, closed, normals=n, own=torch.tensor(faces))
    assert float(b.max()) > 0.0
    assert torch.allclose(a, b, rtol=0, atol=1e-12), (a - b).abs().max()


def test_closed_argument_is_validated():
    light = quad(-1, 1, -1, 1, 2.0)
    pts, nrm, own = torch.zeros(1, 3, dtype=F64), torch.tensor([UP], dtype=F64), torch.tensor([-1])
    with pytest.raises(TypeError, match="closed"):
        visible_light_polygons(light, torch.tensor([0, 0]), pts, nrm, own, closed=torch.zeros(2))
    with pytest.raises(ValueError, match="closed"):
        visible_light_polygons(light, torch.tensor([0, 0]), pts, nrm, own, closed=torch.zeros(3, dtype=torch.int64))


def test_gradients_through_the_near_layer_match_all_faces():
    # The shadow's outline runs along silhouette edges, which the near and the far layer
    # share: leaving the far layer out must give the same vertex gradients.
    light = quad(-1, 1, -1, 1, 3.0)
    tris0, closed = _ids(light, box(-0.5, 0.3, -0.4, 0.2, 0.8, 1.4), box(0.2, 0.7, 0.1, 0.6, 0.3, 0.6))
    emitter = torch.tensor([0, 0] + [-1] * 24)
    rng = np.random.default_rng(8)
    pts = torch.tensor(np.c_[rng.uniform(-1.0, 1.0, (12, 2)), np.zeros(12)], dtype=F64)
    nrm = torch.tensor([UP], dtype=F64).expand(12, 3).contiguous()
    own = torch.full((12,), -1)
    grads = []
    for c in (closed, None):
        tris = tris0.clone().requires_grad_(True)
        e = irradiance(visible_light_polygons(tris, emitter, pts, nrm, own, closed=c), nrm)
        (e * torch.arange(1, 13, dtype=F64)).sum().backward()
        # Per mesh vertex (the sum over the faces' copies of it): a silhouette edge's
        # gradient lands on the near face's copy in one case and the far face's in the other.
        _, vid = torch.unique(tris0.reshape(-1, 3), dim=0, return_inverse=True)
        grads.append(torch.zeros(int(vid.max()) + 1, 3, dtype=F64).index_add(0, vid, tris.grad.reshape(-1, 3)))
    assert float(grads[1].abs().max()) > 1e-3  # the boxes' vertices do move the shadows
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-9, atol=1e-12)
