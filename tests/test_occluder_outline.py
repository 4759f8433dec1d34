"""Tests of torchvec.mesh_adjacency (edge neighbours) and of their use by shadow beams:
cutting out only the occluders along the outline of their union, and point-testing what
is left of the light against the others, must give the same light as cutting out all."""

import numpy as np
import pytest
import torch
import trimesh

from test_shadow_beams import UP, box, irradiance, quad
from torchvec import SceneBVH
from torchvec.closed_meshes import closed_surface_ids, interior_boxes
from torchvec.mesh_adjacency import face_neighbors, weld_corners
from torchvec.scene_bvh import FrustumHits
from torchvec import shadow_beams
from torchvec.shadow_beams import visible_light_polygons

F64 = torch.float64


def brute_neighbors(tri: np.ndarray) -> np.ndarray:
    """The neighbour table by exhaustive search over corner tuples (the oracle)."""
    keys = [tuple(map(tuple, t)) for t in tri]
    uses = {}
    for f, k in enumerate(keys):
        if len(set(k)) < 3:
            continue  # degenerate faces are ignored
        for j in range(3):
            uses.setdefault((k[j], k[(j + 1) % 3]), []).append(f)
    out = np.full((len(keys), 3), -1)
    for f, k in enumerate(keys):
        if len(set(k)) < 3:
            continue
        for j in range(3):
            a, b = k[j], k[(j + 1) % 3]
            same, rev = uses.get((a, b), []), uses.get((b, a), [])
            if len(same) == 1 and len(rev) == 1:
                out[f, j] = rev[0]
    return out


def sphere(center, radius, subdivisions=2):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return torch.tensor(m.vertices[m.faces] + np.asarray(center), dtype=F64)


def terrain(x0, x1, y0, y1, z, n, seed, amplitude=0.05):
    """An open, bumpy n x n grid at height ~z, wound to face down (towards the ground)."""
    rng = np.random.default_rng(seed)
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    h = z + amplitude * rng.standard_normal((n + 1, n + 1))
    p = lambda i, j: [xs[i], ys[j], h[i, j]]  # noqa: E731
    faces = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = p(i, j), p(i + 1, j), p(i + 1, j + 1), p(i, j + 1)
            faces += [[a, c, b], [a, d, c]]
    return torch.tensor(faces, dtype=F64)


def test_neighbors_of_a_cube_and_a_sphere_match_brute_force():
    for tri in (box(0, 1, 0, 1, 0, 1), sphere([0, 0, 0], 1.0, 1)):
        nb = face_neighbors(tri)
        assert (nb >= 0).all()  # closed and consistently wound
        np.testing.assert_array_equal(nb.numpy(), brute_neighbors(tri.numpy()))


def test_neighbors_of_boundaries_fins_flips_and_degenerate_faces():
    grid = terrain(0, 1, 0, 1, 0.0, 3, seed=0)
    fin = torch.tensor([[grid[0, 0].tolist(), grid[0, 1].tolist(), [0.3, 0.3, 1.0]]], dtype=F64)  # a third face on an edge
    flipped = grid[5:6].flip(1)  # the same face wound the other way: edges used twice one way
    needle = torch.tensor([[grid[7, 0].tolist(), grid[7, 0].tolist(), grid[7, 1].tolist()]], dtype=F64)
    tri = torch.cat([grid, fin, flipped, needle])
    nb = face_neighbors(tri)
    np.testing.assert_array_equal(nb.numpy(), brute_neighbors(tri.numpy()))
    assert (nb[-1] == -1).all() and (nb[grid.shape[0]] == -1).any()
    assert face_neighbors(torch.zeros(0, 3, 3, dtype=F64)).shape == (0, 3)


def _light(tris, emitter, pts, normals, own, **kw):
    pts = torch.as_tensor(pts, dtype=F64).reshape(-1, 3)
    nrm = torch.as_tensor(normals, dtype=F64).reshape(-1, 3).expand_as(pts).contiguous()
    own = torch.full((pts.shape[0],), -1) if own is None else torch.as_tensor(own)
    return irradiance(visible_light_polygons(tris, emitter, pts, nrm, own, **kw), nrm), nrm


def _scene(seed):
    # A quad light over a ground; between them closed spheres (one big enough for an
    # umbra) and a box (many inner faces), an open bumpy sheet through the big sphere, and
    # a small sphere poking through the sheet.
    rng = np.random.default_rng(seed)
    light = quad(-1, 1, -1, 1, 3.0)
    objects = [light, sphere(rng.uniform(-0.1, 0.1, 3) + [0, 0, 1.9], 0.9, 3),
               sphere(rng.uniform(-0.6, 0.6, 3) + [0, 0, 0.6], 0.3, 2), box(0.3, 0.8, -0.7, -0.2, 1.8, 2.2),
               terrain(-0.8, 0.2, -0.2, 0.9, 2.4, 8, seed), sphere([-0.3, 0.35, 2.4], 0.2, 2)]
    tris = torch.cat(objects)
    sizes = np.cumsum([0] + [o.shape[0] for o in objects])
    emitter = torch.tensor([0, 0] + [-1] * (tris.shape[0] - 2))
    return tris, emitter, closed_surface_ids(tris, torch.tensor(sizes))


@pytest.mark.parametrize("seed", range(3))
def test_outline_gives_the_same_light_as_every_occluder(seed):
    tris, emitter, closed = _scene(seed)
    rng = np.random.default_rng(100 + seed)
    pts = np.c_[np.r_[rng.uniform(-1.6, 1.6, (110, 2)), rng.uniform(-0.1, 0.1, (10, 2))], np.zeros(120)]
    bvh, nb = SceneBVH(tris), face_neighbors(tris)
    full, _ = _light(tris, emitter, pts, UP, None, bvh=bvh)
    for kw in (dict(neighbors=nb), dict(neighbors=nb, closed=closed)):
        outline, _ = _light(tris, emitter, pts, UP, None, bvh=bvh, **kw)
        assert torch.allclose(outline, full, rtol=0, atol=1e-11), (outline - full).abs().max()
    # Umbrae, penumbrae and full light all occur.
    assert float((full == 0).sum()) >= 3 and float((full > 0).sum()) >= 60
    assert float(((full > 1e-4) & (full < full.max() - 1e-4)).sum()) >= 20


def test_outline_from_points_on_the_occluders():
    # Points on the spheres' and the sheet's own faces: the own face is left out of the
    # beam, so its neighbours lie along an outline and are cut out. Some points on the
    # small sphere lie inside the big one, close to the light: cube-face beams, whose axes
    # need not meet the light. The closed-mesh count along such an axis used to miss the
    # big sphere's crossings beyond the beam's depth range and let light in (0.022).
    tris, emitter, closed = _scene(7)
    rng = np.random.default_rng(9)
    faces = torch.tensor(rng.integers(2, tris.shape[0], 80))
    t = tris[faces].numpy()
    bary = rng.dirichlet([1.0, 1.0, 1.0], 80)
    pts = np.einsum("nk,nkc->nc", bary, t)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    full, _ = _light(tris, emitter, pts, n, faces)
    assert float(full.max()) > 0.0 and float((full == 0).sum()) >= 2
    for kw in (dict(closed=closed), dict(neighbors=face_neighbors(tris), closed=closed)):
        outline, _ = _light(tris, emitter, pts, n, faces, **kw)
        assert torch.allclose(outline, full, rtol=0, atol=1e-11), (outline - full).abs().max()


def test_outline_of_a_crumpled_sheet_and_a_fan():
    # A sheet so rough that its projection folds over itself (faces wound both ways, so
    # outlines run inside the union too), a fan whose faces turn both ways round its
    # centre, a fin on a sheet edge and a face seen edge-on: cut edges of every kind, and
    # regular occluders that cover big parts of the light next to ones that are cut out.
    rng = np.random.default_rng(5)
    light = quad(-1, 1, -1, 1, 3.0)
    sheet = terrain(-1.2, 1.2, -1.2, 1.2, 1.6, 10, seed=5, amplitude=0.35)
    centre = np.array([0.4, -0.3, 2.2])
    ring = [centre + [0.5 * np.cos(a), 0.5 * np.sin(a), rng.uniform(-0.3, 0.3)] for a in np.linspace(0, 2 * np.pi, 9)[:-1]]
    fan = torch.tensor(np.array([[centre, ring[i], ring[(i + 1) % 8]] if i % 3 else [centre, ring[(i + 1) % 8], ring[i]]
                                 for i in range(8)]), dtype=F64)
    fin = torch.tensor([[sheet[0, 0].tolist(), sheet[0, 1].tolist(), [-1.0, -1.0, 2.5]]], dtype=F64)
    edge_on = torch.tensor([[[0.1, 0.1, 2.0], [0.3, 0.1, 2.0], [0.2, 0.1, 2.5]]], dtype=F64)
    tris = torch.cat([light, sheet, fan, fin, edge_on])
    emitter = torch.tensor([0, 0] + [-1] * (tris.shape[0] - 2))
    pts = np.c_[rng.uniform(-1.8, 1.8, (150, 2)), np.zeros(150)]
    bvh, nb = SceneBVH(tris), face_neighbors(tris)
    full, _ = _light(tris, emitter, pts, UP, None, bvh=bvh)
    outline, _ = _light(tris, emitter, pts, UP, None, bvh=bvh, neighbors=nb)
    assert torch.allclose(outline, full, rtol=0, atol=1e-11), (outline - full).abs().max()
    assert float(((full > 1e-4) & (full < full.max() - 1e-4)).sum()) >= 50  # mostly penumbrae


def cow_ground_points(tmp_path, seed, count=200):
    """The benchmark's scene (its surface table) and ``count`` ground points around and
    under the 23k-face cow, each with a ground face as its own face (coplanar with all)."""
    import sys
    from pathlib import Path

    import torchvec
    from torchvec.direct import surface_table

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_direct import write_scene

    xml, _ = write_scene(tmp_path, 64, 1)
    table = surface_table(torchvec.load_mitsuba(str(xml)))
    cow = table.triangles[table.object_index == 0].reshape(-1, 3)
    lo, hi = cow.amin(0), cow.amax(0)
    rng = np.random.default_rng(seed)
    pts = torch.tensor(np.c_[rng.uniform(float(lo[0]) - 0.8, float(hi[0]) + 0.8, count), np.full(count, float(lo[1])),
                             rng.uniform(float(lo[2]) - 0.8, float(hi[2]) + 0.8, count)], dtype=F64)
    own = torch.full((count,), int((table.object_index == 1).nonzero()[0]))
    return table, pts, own


def test_outline_under_the_benchmark_cow(tmp_path):
    # The benchmark's own distribution, where most occluders are regular and the cow's
    # outline crosses the lights.
    table, pts, own = cow_ground_points(tmp_path, 11)
    bvh = SceneBVH(table.triangles)
    full, nrm = _light(table.triangles, table.emitter, pts, [0.0, 1.0, 0.0], own, bvh=bvh, closed=table.closed)
    outline, _ = _light(table.triangles, table.emitter, pts, nrm, own, bvh=bvh, closed=table.closed,
                        neighbors=table.neighbors)
    assert torch.allclose(outline, full, rtol=0, atol=1e-11), (outline - full).abs().max()
    assert float(((full > 1e-4) & (full < full.max() - 1e-4)).sum()) >= 20


def test_outline_gradients_match_every_occluder():
    tris0, emitter, closed = _scene(3)
    rng = np.random.default_rng(4)
    pts = torch.tensor(np.c_[rng.uniform(-1.0, 1.0, (16, 2)), np.zeros(16)], dtype=F64)
    weights = torch.arange(1, 17, dtype=F64)
    _, vid = torch.unique(tris0.reshape(-1, 3), dim=0, return_inverse=True)
    grads = []
    for kw in (dict(neighbors=face_neighbors(tris0)), {}):
        tris = tris0.clone().requires_grad_(True)
        e, _ = _light(tris, emitter, pts, UP, None, **kw)
        (e * weights).sum().backward()
        # Per mesh vertex: an outline edge's gradient may land on either face's copy of it.
        grads.append(torch.zeros(int(vid.max()) + 1, 3, dtype=F64).index_add(0, vid, tris.grad.reshape(-1, 3)))
    assert float(grads[1].abs().max()) > 1e-3
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-8, atol=1e-11)


def _shuffled_queries(monkeypatch, seed):
    """Candidate lists in a random order per beam (the op's answer must not depend on it)."""
    query = SceneBVH.query_batch

    def shuffled(self, *args, **kwargs):
        hits = query(self, *args, **kwargs)
        rng = np.random.default_rng(seed)
        idx = hits.indices.clone()
        for b in range(hits.offsets.shape[0] - 1):
            lo, hi = int(hits.offsets[b]), int(hits.offsets[b + 1])
            idx[lo:hi] = idx[lo:hi][torch.as_tensor(rng.permutation(hi - lo))]
        return FrustumHits(hits.offsets, idx)

    monkeypatch.setattr(SceneBVH, "query_batch", shuffled)


@pytest.mark.parametrize("seed", [1, 3])
def test_gradients_do_not_depend_on_the_candidate_order(seed, monkeypatch):
    monkeypatch.setattr(shadow_beams, "_BEAMS_QUERY_THE_TREE", False)  # candidate lists, in a shuffled order
    # In these orders the outline cuts left a vertex where two nearly parallel edges cross,
    # with another polygon's edge through it; it was rebuilt with an across-planes
    # gradient, which let it leave that edge: the gradient was off by 0.25 at four mesh
    # vertices (now such crossings keep their exact float64 rebuild, see _directions).
    tris0, emitter, _ = _scene(3)
    rng = np.random.default_rng(4)
    pts = torch.tensor(np.c_[rng.uniform(-1.0, 1.0, (16, 2)), np.zeros(16)], dtype=F64)
    weights = torch.arange(1, 17, dtype=F64)
    corners = weld_corners(tris0).reshape(-1)
    grads = []
    for shuffle in (False, True):
        with monkeypatch.context() as m:
            if shuffle:
                _shuffled_queries(m, seed)
            tris = tris0.clone().requires_grad_(True)
            e, _ = _light(tris, emitter, pts, UP, None, neighbors=face_neighbors(tris0))
            (e * weights).sum().backward()
        grads.append(torch.zeros(int(corners.max()) + 1, 3, dtype=F64).index_add(0, corners, tris.grad.reshape(-1, 3)))
    assert float(grads[0].abs().max()) > 1e-3
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-8, atol=1e-11)


def test_neighbors_argument_is_validated():
    light = quad(-1, 1, -1, 1, 2.0)
    pts, nrm, own = torch.zeros(1, 3, dtype=F64), torch.tensor([UP], dtype=F64), torch.tensor([-1])
    emitter = torch.tensor([0, 0])
    with pytest.raises(TypeError, match="neighbors"):
        visible_light_polygons(light, emitter, pts, nrm, own, neighbors=torch.zeros(2, 3))
    with pytest.raises(ValueError, match="neighbors"):
        visible_light_polygons(light, emitter, pts, nrm, own, neighbors=torch.zeros(3, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="neighbors"):
        visible_light_polygons(light, emitter, pts, nrm, own, neighbors=torch.full((2, 3), 5, dtype=torch.int64))


def test_no_provenance_mismatch_on_the_benchmark_cow(tmp_path):
    # Regression: a ground point under the 23k-face benchmark cow, where a rounded crossing
    # 28 units from a corner of an outline face was dropped by the convex-hull repair and
    # the merged edge took the short edge's line: the light polygon's next vertex then
    # named a line 2.7% of the window away (a ProvenanceMismatchWarning per render).
    import sys
    import warnings
    from pathlib import Path

    import torchvec
    from torchvec.direct import surface_table
    from torchvec.shadow_beams import ProvenanceMismatchWarning

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_direct import write_scene

    xml, _ = write_scene(tmp_path, 128, 1)
    table = surface_table(torchvec.load_mitsuba(str(xml)))
    point = torch.tensor([[0.07446130569872977, 0.3171136918865294, 0.2328038708950424]], dtype=F64)
    normal = torch.tensor([[0.05552411844280607, 0.9903711727857838, 0.12681487446691933]], dtype=F64)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ProvenanceMismatchWarning)
        lp = visible_light_polygons(table.triangles, table.emitter, point, normal, torch.tensor([14315]),
                                    closed=table.closed, neighbors=table.neighbors)
    assert len(lp) > 0


@pytest.mark.parametrize("outline", [False, True])
def test_gradient_under_a_subdivided_occluder_matches_the_plain_one(outline):
    # A plate split three times by midpoint subdivision casts the same shadow as the plate
    # of two triangles: its boundary runs along 8 collinear edges per side, whose lines
    # cross at grazing angles where rounding puts them apart. Those vertices used to keep
    # the engine's direction without gradient (or a rebuilt one whose derivative grows as
    # 1 / angle): the shadow's gradient was 78% off. Translating the plate must give the
    # same gradient both ways (the plain plate's is checked against finite differences).
    corners = [[-0.6, -0.5, 1.5], [0.4, -0.45, 1.5], [0.45, 0.55, 1.5], [-0.55, 0.5, 1.5]]
    mesh = trimesh.Trimesh(corners, [[0, 2, 1], [0, 3, 2]], process=False)
    plain = torch.tensor(mesh.vertices[mesh.faces], dtype=F64)
    for _ in range(3):
        mesh = mesh.subdivide()
    split = torch.tensor(mesh.vertices[mesh.faces], dtype=F64)
    light = quad(-1, 1, -1, 1, 3.0)
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1.5, 1.5, (300, 2)), np.zeros(300)]
    weights = torch.rand(300, dtype=F64, generator=torch.Generator().manual_seed(1))
    direction = torch.tensor([1.0, 0.3, 0.0], dtype=F64)

    def weighted(plate, s):
        tris = torch.cat([light, plate + s * direction])
        emitter = torch.tensor([0, 0] + [-1] * plate.shape[0])
        kw = dict(neighbors=face_neighbors(tris.detach())) if outline else {}
        e, _ = _light(tris, emitter, pts, UP, None, **kw)
        return (e * weights).sum()

    grads = []
    for plate in (plain, split):
        s = torch.zeros((), dtype=F64, requires_grad=True)
        grads.append(torch.autograd.grad(weighted(plate, s), s)[0])
    h = torch.tensor(1e-6, dtype=F64)
    fd = (weighted(plain, h) - weighted(plain, -h)) / (2 * h)
    torch.testing.assert_close(grads[0], fd, rtol=1e-7, atol=0)
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-8, atol=0)


def test_grazing_crossing_keeps_its_value_and_moves_across_its_planes():
    # _across_planes: a crossing of two planes 1e-7 apart keeps the given value and takes
    # the gradient of that value projected onto the planes' mean (a straight-through
    # gradient, so gradcheck does not apply). Two pieces whose edge 0 planes (through the
    # point, spanned by the piece's first two vertex directions) nearly agree.
    from torchvec.provenance import CROSSING, TRIANGLE_EDGE
    from torchvec.shadow_beams import _across_planes

    base = torch.tensor([[1.0, 0.2, 2.0], [-0.5, 0.3, 2.0], [0.0, 1.0, 2.0]], dtype=F64)
    tilted = base.clone()
    tilted[1, 1] += 1e-7
    dirs = torch.stack([base, tilted]).requires_grad_(True)
    rows = torch.tensor([[CROSSING, TRIANGLE_EDGE, 0, 0, TRIANGLE_EDGE, 1, 0]])
    value = torch.nn.functional.normalize(torch.tensor([[0.25, 0.25, 2.0]], dtype=F64), dim=1)
    out = _across_planes(value, rows, torch.zeros(1, dtype=torch.int64), dirs, None, None, None, {})
    assert torch.equal(out.detach(), value)
    w = torch.tensor([0.3, -0.7, 0.2], dtype=F64)
    (g,) = torch.autograd.grad((out * w).sum(), dirs)
    # The same projection, written out here.
    d = dirs.detach().clone().requires_grad_(True)
    ma = torch.nn.functional.normalize(torch.linalg.cross(d[0, 0], d[0, 1], dim=-1), dim=0)
    mb = torch.nn.functional.normalize(torch.linalg.cross(d[1, 0], d[1, 1], dim=-1), dim=0)
    m = torch.nn.functional.normalize(ma + mb * torch.sign((ma * mb).sum()).detach(), dim=0)
    projected = value[0] - (value[0] * m).sum() * m
    (expected,) = torch.autograd.grad((projected * w).sum(), d)
    torch.testing.assert_close(g, expected, rtol=1e-12, atol=1e-15)
    assert float(g.abs().max()) > 1e-3


def test_outline_of_a_sheet_just_above_the_points():
    # A bumpy sheet 0.12 above the ground under a light 3 up: the sheet's faces in a
    # beam project 2 to 8 times the light's window. The engine's guard box holds them, so
    # they are regular occluders, cut along their outline (with a [-2, 2]^2 guard box
    # every one was cut out whole: no cuts at all), and the light is the same.
    tris = torch.cat([quad(-1, 1, -1, 1, 3.0), terrain(-0.6, 0.6, -0.6, 0.6, 0.12, 8, seed=3, amplitude=0.01)])
    emitter = torch.tensor([0, 0] + [-1] * (tris.shape[0] - 2))
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(-0.9, 0.9, (200, 2)), np.zeros(200)]
    bvh, nb = SceneBVH(tris), face_neighbors(tris)
    full, nrm = _light(tris, emitter, pts, UP, None, bvh=bvh)
    outline, _ = _light(tris, emitter, pts, UP, None, bvh=bvh, neighbors=nb)
    assert torch.allclose(outline, full, rtol=0, atol=1e-11), (outline - full).abs().max()
    assert float((full == 0).sum()) >= 20 and float(((full > 1e-4) & (full < full.max() - 1e-4)).sum()) >= 50
    stats = shadow_beams.beam_statistics(tris, emitter, torch.tensor(pts), nrm, torch.full((200,), -1), neighbors=nb)
    assert float(stats["cuts"].sum()) > 100


def _tilted_points_on(tris, faces, rng, tilt):
    """Points on `faces` with their normals tilted by `tilt` radians from the face normal
    (as smooth shading normals are): rays above the horizon may leave through the face."""
    t = tris[faces].numpy()
    pts = np.einsum("nk,nkc->nc", rng.dirichlet([1.0, 1.0, 1.0], len(faces)), t)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    side = rng.standard_normal(n.shape)
    side -= (side * n).sum(1, keepdims=True) * n
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    return pts, np.cos(tilt) * n + np.sin(tilt) * side


def test_interior_boxes_prove_no_fold_through_the_points_own_face():
    # Points on a closed ball with tilted normals: a ray above the horizon may enter the
    # ball through the point's own face (no occluder of the beam) and be blocked only by
    # the far side, whose edges there are the outline. Interior boxes passed by such rays
    # took those edges for folds and left them uncut: 21 of these 300 beams were lit up to
    # 3e-3 (form factor) too much before.
    tris = torch.cat([quad(-1, 1, -1, 1, 3.0), sphere([0, 0, 1.0], 0.8, 3)])
    emitter = torch.tensor([0, 0] + [-1] * (tris.shape[0] - 2))
    closed = closed_surface_ids(tris, torch.tensor([0, 2, tris.shape[0]]))
    boxes = interior_boxes(tris, closed)
    assert boxes.shape[0] > 0
    rng = np.random.default_rng(1)
    faces = torch.tensor(rng.integers(2, tris.shape[0], 300))
    pts, nrm = _tilted_points_on(tris, faces, rng, 0.4)
    bvh = SceneBVH(tris)
    full, _ = _light(tris, emitter, pts, nrm, faces, bvh=bvh)
    outline, _ = _light(tris, emitter, pts, nrm, faces, bvh=bvh, closed=closed, neighbors=face_neighbors(tris),
                        interior_boxes=boxes)
    assert torch.allclose(outline, full, rtol=0, atol=1e-11), (outline - full).abs().max()
    assert float((full == 0).sum()) >= 50 and float((full > 0).sum()) >= 50


def test_outline_from_tilted_points_on_the_benchmark_cow(tmp_path):
    # The same on the cow, where the settled subtrees take part: a subtree is settled only
    # where its faces and their neighbours lie above the point's horizon (a neighbour below
    # it is no candidate, so the outline along its far edges would go uncut).
    table, _, _ = cow_ground_points(tmp_path, 0, count=1)
    rng = np.random.default_rng(3)
    cow_faces = (table.object_index == 0).nonzero().flatten()
    faces = cow_faces[torch.tensor(rng.integers(0, cow_faces.numel(), 400))]
    pts, nrm = _tilted_points_on(table.triangles, faces, rng, 0.3)
    bvh = SceneBVH(table.triangles)
    full, _ = _light(table.triangles, table.emitter, pts, nrm, faces, bvh=bvh, subtract=False)
    outline, _ = _light(table.triangles, table.emitter, pts, nrm, faces, bvh=bvh, closed=table.closed,
                        neighbors=table.neighbors, interior_boxes=table.interior)
    assert torch.allclose(outline, full, rtol=0, atol=1e-9), (outline - full).abs().max()
