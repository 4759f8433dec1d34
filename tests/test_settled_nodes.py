"""Settled subtrees (csrc/core/settled_nodes.h): shadow beams that answer for whole
scene-BVH subtrees of a finely tessellated occluder without reading their faces must see
the light that beams reading every face see (the op fed with candidate lists never
settles, and the full depth engine never subtracts)."""

import numpy as np
import pytest
import torch

import torchvec.shadow_beams as sb
from test_occluder_outline import _light, sphere
from test_shadow_beams import UP, quad
from torchvec import SceneBVH
from torchvec.closed_meshes import closed_surface_ids
from torchvec.mesh_adjacency import face_neighbors

F64 = torch.float64


def _bumpy_sphere(center, radius, subdivisions, amplitude, seed):
    """An icosphere with its vertices moved radially by up to `amplitude` of the radius
    (shared vertices move together, so it stays closed): silhouettes inside its outline."""
    ball = sphere(center, radius, subdivisions).numpy()
    if amplitude:
        rng = np.random.default_rng(seed)
        corners = ball.reshape(-1, 3)
        key = np.round(corners, 9)
        _, inverse = np.unique(key, axis=0, return_inverse=True)
        scale = 1.0 + amplitude * rng.uniform(-1.0, 1.0, inverse.max() + 1)
        corners = np.asarray(center) + (corners - np.asarray(center)) * scale[inverse.reshape(-1)][:, None]
        ball = corners.reshape(-1, 3, 3)
    return torch.tensor(ball, dtype=F64)


def _scene(subdivisions, amplitude, seed=0):
    light = quad(-0.6, 0.6, -0.6, 0.6, 3.0)
    ball = _bumpy_sphere([0.05, -0.03, 1.3], 0.9, subdivisions, amplitude, seed)
    tris = torch.cat([light, ball])
    emitter = torch.tensor([0, 0] + [-1] * ball.shape[0])
    closed = closed_surface_ids(tris, torch.tensor([0, 2, tris.shape[0]]))
    assert int(closed[2]) > 0 and int(closed[0]) == 0  # the sphere is closed, the light is not
    return tris, emitter, closed, face_neighbors(tris)


def _ground_points(n, seed, spread=2.2, height=0.0):
    rng = np.random.default_rng(seed)
    return torch.tensor(np.c_[rng.uniform(-spread, spread, (n, 2)), np.full(n, height)], dtype=F64)


def _three_ways(tris, emitter, pts, normals, own, closed, neighbors, monkeypatch, bvh=None):
    kw = dict(closed=closed, neighbors=neighbors, bvh=bvh)
    settled, nrm = _light(tris, emitter, pts, normals, own, **kw)
    with monkeypatch.context() as m:
        m.setattr(sb, "_BEAMS_QUERY_THE_TREE", False)
        listed, _ = _light(tris, emitter, pts, nrm, own, **kw)
    full, _ = _light(tris, emitter, pts, nrm, own, subtract=False, bvh=bvh)
    return settled, listed, full


@pytest.mark.parametrize("subdivisions,amplitude", [(4, 0.0), (5, 0.0), (4, 0.04)])
def test_settled_beams_under_a_fine_sphere(subdivisions, amplitude, monkeypatch):
    # Ground points in the umbra, the penumbra and the light of a sphere of 5k or 20k faces
    # (smooth, or bumpy: then silhouettes cross its outline's inside).
    tris, emitter, closed, nb = _scene(subdivisions, amplitude)
    pts = _ground_points(160, subdivisions)
    settled, listed, full = _three_ways(tris, emitter, pts, UP, None, closed, nb, monkeypatch)
    assert torch.allclose(settled, listed, rtol=0, atol=1e-11), (settled - listed).abs().max()
    assert torch.allclose(settled, full, rtol=0, atol=1e-11), (settled - full).abs().max()
    umbra = int((full == 0).sum())
    penumbra = int(((full > 1e-4) & (full < full.max() - 1e-4)).sum())
    assert umbra >= 10 and penumbra >= 40, (umbra, penumbra)


def test_settled_beams_from_points_on_and_next_to_the_sphere(monkeypatch):
    # Points on the sphere's lower half (their own face and its neighbours reach the near
    # plane: nothing near them may settle) and just below its bottom, a 1e-5 gap away.
    tris, emitter, closed, nb = _scene(4, 0.02, seed=1)
    ball = tris[2:].numpy()
    centre = ball.reshape(-1, 3).mean(axis=0)
    rng = np.random.default_rng(7)
    faces = rng.choice(np.flatnonzero(ball.mean(axis=1)[:, 2] < centre[2] + 0.3), 60)
    on = ball[faces].mean(axis=1)
    n = np.cross(ball[faces, 1] - ball[faces, 0], ball[faces, 2] - ball[faces, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    bottom = ball.reshape(-1, 3)[:, 2].min()
    below = np.c_[rng.uniform(-0.1, 0.1, (20, 2)) + centre[:2], np.full(20, bottom - 1e-5)]
    pts = torch.tensor(np.r_[on, below], dtype=F64)
    nrm = torch.tensor(np.r_[n, np.tile([UP], (20, 1))], dtype=F64)
    own = torch.tensor(np.r_[faces + 2, np.full(20, -1)], dtype=torch.int64)
    settled, listed, full = _three_ways(tris, emitter, pts, nrm, own, closed, nb, monkeypatch)
    assert torch.allclose(settled, listed, rtol=0, atol=1e-11), (settled - listed).abs().max()
    assert torch.allclose(settled, full, rtol=0, atol=1e-11), (settled - full).abs().max()
    assert (full[60:] == 0).all() and (full[:60] > 0).any()


def test_settled_beams_follow_a_refit_tree(monkeypatch):
    # An optimisation loop moves the vertices and refits its tree: the settled bounds are
    # those of the moved surface, not of the one the tree was built over.
    tris, emitter, closed, nb = _scene(4, 0.0)
    bvh = SceneBVH(tris)
    moved = tris.clone()
    moved[2:] = (moved[2:] - torch.tensor([0.05, -0.03, 1.3], dtype=F64)) * 0.9 + torch.tensor([0.4, 0.2, 1.2], dtype=F64)
    bvh.refit(moved)
    pts = _ground_points(120, 5, spread=1.5)
    settled, listed, full = _three_ways(moved, emitter, pts, UP, None, closed, nb, monkeypatch, bvh=bvh)
    assert torch.allclose(settled, listed, rtol=0, atol=1e-11), (settled - listed).abs().max()
    assert torch.allclose(settled, full, rtol=0, atol=1e-11), (settled - full).abs().max()
    assert int((full == 0).sum()) >= 3
