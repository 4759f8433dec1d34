"""The C++ rebuild of shadow-beam vertex directions from provenance
(``torchvec::shadow_beam_directions`` and its backward, torchvec/shadow_beams.py's
``_ShadowDirections``) against a torch spelling of the same arithmetic (the renderer's
own rebuild before it moved to C++): the same values to rounding for every kind of
provenance row, and gradients that gradcheck."""

import math

import numpy as np
import pytest
import torch

import torchvec.shadow_beams as sb
from test_occluder_outline import _scene
from test_shadow_beams import PENETRATING, UP, quad
from torchvec import SceneBVH
from torchvec.mesh_adjacency import face_neighbors
from torchvec.provenance import CROSSING, PENETRATION, TRIANGLE_EDGE, TRIANGLE_VERTEX, WINDOW_CORNER, WINDOW_EDGE
from torchvec.shadow_directions_reference import piece_directions, rebuild, window_directions

F64 = torch.float64


# The torch reference (torchvec/shadow_directions_reference.py) lives in the package: the
# C++ backward falls back to it for derivatives of the backward.


# --------------------------------------------------------------------------------------


def _tables(tris, emitter, pts, **kw):
    nrm = torch.tensor([UP], dtype=F64).expand(pts.shape[0], 3).contiguous()
    own = torch.full((pts.shape[0],), -1)
    t = sb._run_engine(tris, emitter, pts, nrm, own, SceneBVH(tris), **kw)
    counts = t["offsets"][1:] - t["offsets"][:-1]
    return t, torch.repeat_interleave(t["pbeam"], counts)


def _tables_of(t, vbeam, prov=None):
    return (t["point"], t["frame"], t["window"], t["hull"], t["hull_size"], t["near"], t["pieces"], t["piece_beam"],
            t["prov"] if prov is None else prov, vbeam)


def _op(tris, pts, t, vbeam, prov=None):
    return torch.ops.torchvec.shadow_beam_directions(tris, pts, *_tables_of(t, vbeam, prov))


def _cases():
    tris, emitter, closed = _scene(1)
    rng = np.random.default_rng(4)
    pts = torch.tensor(np.c_[rng.uniform(-1.6, 1.6, (80, 2)), np.zeros(80)], dtype=F64)
    yield "closed occluders, outline", tris, emitter, pts, dict(closed=closed, neighbors=face_neighbors(tris))
    yield "every occluder, full engine", tris, emitter, pts, dict(subtract=False)
    pen = torch.cat([quad(-1, 1, -1, 1, 2.0), torch.tensor(PENETRATING, dtype=F64).reshape(3, 3, 3)])
    yield "penetrating", pen, torch.tensor([0, 0, -1, -1, -1]), torch.tensor([[0.1, 0.05, 0.0], [-0.3, 0.2, 0.0]],
                                                                             dtype=F64), dict(subtract=False)
    wide = torch.cat([quad(-5, 5, -4, 6, 0.5), torch.tensor([[[-0.2, -0.1, 0.3], [0.3, 0.05, 0.25], [0.0, 0.4, 0.35]]],
                                                            dtype=F64)])
    yield "cube-face beams", wide, torch.tensor([0, 0, -1]), torch.tensor([[0.0, 0.0, 0.0], [0.37, 0.0, 0.0]],
                                                                          dtype=F64), {}


@pytest.mark.parametrize("case", list(_cases()), ids=lambda c: c[0])
def test_directions_match_the_torch_rebuild(case):
    _, tris, emitter, pts, kw = case
    t, vbeam = _tables(tris, emitter, pts, **kw)
    piece_dirs, win_dirs, raw, sine = _op(tris, pts, t, vbeam)
    ref_pieces = piece_directions(tris, pts, t)
    ref_win = window_directions(t)
    ref_sines = []
    ref = rebuild(t["prov"], vbeam, ref_pieces, ref_win, tris, pts, t, sines=ref_sines)
    assert torch.allclose(piece_dirs, ref_pieces, rtol=1e-14, atol=1e-15)
    assert torch.allclose(win_dirs, ref_win, rtol=1e-14, atol=1e-15)
    assert torch.allclose(raw, ref, rtol=1e-12, atol=1e-15, equal_nan=True), (raw - ref).abs().max()
    assert torch.allclose(sine, ref_sines[0], rtol=1e-12, atol=1e-15, equal_nan=True)
    # Gradients of a random linear function of the directions: C++ backward against autograd.
    tri_g, pts_g = tris.clone().requires_grad_(), pts.clone().requires_grad_()
    gen = torch.Generator().manual_seed(0)
    w_p, w_v = torch.randn(piece_dirs.shape, generator=gen, dtype=F64), torch.randn(raw.shape, generator=gen, dtype=F64)
    finite = torch.isfinite(ref).all(1, keepdim=True)
    w_v = torch.where(finite, w_v, 0.0)
    p_ref = piece_directions(tri_g, pts_g, t)
    r_ref = rebuild(t["prov"], vbeam, p_ref, ref_win, tri_g, pts_g, t)
    loss_ref = (p_ref * w_p).sum() + (torch.where(finite, r_ref, 0.0) * w_v).sum()
    g_ref = torch.autograd.grad(loss_ref, (tri_g, pts_g))
    p_c, _, r_c, _ = sb._ShadowDirections.apply(tri_g, pts_g, *_tables_of(t, vbeam))
    loss_c = (p_c * w_p).sum() + (torch.where(finite, r_c, 0.0) * w_v).sum()
    g_c = torch.autograd.grad(loss_c, (tri_g, pts_g))
    for a, b in zip(g_c, g_ref):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-10 * float(b.abs().max())), (a - b).abs().max()
    kinds = set(t["prov"][:, 0].tolist())
    lines = set(t["prov"][t["prov"][:, 0] == CROSSING][:, [1, 4]].flatten().tolist())
    assert TRIANGLE_VERTEX in kinds and CROSSING in kinds
    if case[0] == "penetrating":
        assert PENETRATION in lines
    if case[0] == "cube-face beams":
        assert WINDOW_CORNER in kinds or WINDOW_EDGE in lines


def test_gradcheck_directions():
    # float64 gradcheck of the C++ backward: a light, two penetrating occluders (plane
    # crossings) and a point under them; every output that depends on the inputs.
    tris = torch.cat([quad(-1, 1, -1, 1, 2.0), torch.tensor(PENETRATING, dtype=F64).reshape(3, 3, 3)])
    emitter = torch.tensor([0, 0, -1, -1, -1])
    pts = torch.tensor([[0.1, 0.05, 0.0], [-0.2, 0.15, 0.0]], dtype=F64)
    t, vbeam = _tables(tris, emitter, pts, subtract=False)
    tables = _tables_of(t, vbeam)
    lines = t["prov"][t["prov"][:, 0] == CROSSING][:, [1, 4]]
    assert bool((lines == PENETRATION).any()) and bool((lines == 0).any())
    finite = torch.isfinite(_op(tris, pts, t, vbeam)[2]).all()
    assert finite

    def f(tri, p):
        piece_dirs, _, raw, _ = sb._ShadowDirections.apply(tri, p, *tables)
        return piece_dirs, raw

    assert torch.autograd.gradcheck(f, (tris.clone().requires_grad_(), pts.clone().requires_grad_()), eps=1e-6,
                                    atol=1e-7)
    # Second derivatives: the C++ backward is not differentiable, so with create_graph the
    # backward differentiates the torch reference instead.
    assert torch.autograd.gradgradcheck(f, (tris.clone().requires_grad_(), pts.clone().requires_grad_()), eps=1e-6,
                                        atol=1e-6)


def test_directions_without_gradients_match_those_with():
    # visible_light_polygons takes the C++ path under no_grad and the torch path otherwise.
    tris, emitter, closed = _scene(2)
    rng = np.random.default_rng(5)
    pts = torch.tensor(np.c_[rng.uniform(-1.6, 1.6, (60, 2)), np.zeros(60)], dtype=F64)
    nrm = torch.tensor([UP], dtype=F64).expand(60, 3).contiguous()
    own = torch.full((60,), -1)
    kw = dict(closed=closed, neighbors=face_neighbors(tris))
    with torch.no_grad():
        fast = sb.visible_light_polygons(tris, emitter, pts, nrm, own, **kw)
    slow = sb.visible_light_polygons(tris.clone().requires_grad_(), emitter, pts, nrm, own, **kw)
    assert torch.equal(fast.offsets, slow.offsets) and torch.equal(fast.face, slow.face)
    assert torch.allclose(fast.directions, slow.directions.detach(), rtol=0, atol=1e-12)  # measured 2e-14


def test_malformed_rows_are_named():
    tris, emitter, closed = _scene(0)
    pts = torch.tensor([[0.1, 0.2, 0.0], [0.5, -0.4, 0.0]], dtype=F64)
    t, vbeam = _tables(tris, emitter, pts)
    prov = t["prov"].clone()
    row = int((prov[:, 0] == TRIANGLE_VERTEX).nonzero()[0])
    prov[row, 1] = t["pieces"].shape[0]
    with pytest.raises(ValueError, match=f"provenance row {row}: bad piece corner"):
        _op(tris, pts, t, vbeam, prov)
    piece_dirs, win_dirs, raw, _ = _op(tris, pts, t, vbeam)
    with pytest.raises(ValueError, match=f"provenance row {row}: bad piece corner"):
        torch.ops.torchvec.shadow_beam_directions_backward(torch.zeros_like(piece_dirs), torch.ones_like(raw),
                                                           piece_dirs, win_dirs, tris, pts, *_tables_of(t, vbeam, prov))
    with pytest.raises(ValueError, match="vertex_beam must have shape"):
        _op(tris, pts, t, vbeam[:-1])
    with pytest.raises(ValueError, match="provenance row 0: beam out of range"):
        _op(tris, pts, t, torch.full_like(vbeam, t["point"].shape[0]))
    torch.library.opcheck(torch.ops.torchvec.shadow_beam_directions.default, (tris, pts, *_tables_of(t, vbeam)))
    torch.library.opcheck(torch.ops.torchvec.shadow_beam_directions_backward.default,
                          (torch.zeros_like(piece_dirs), torch.ones_like(raw), piece_dirs, win_dirs, tris, pts,
                           *_tables_of(t, vbeam)))


def _shared_corner_oracle(tris, pieces, prov):
    """torch spelling of torchvec::shadow_shared_corner_crossings (the renderer's before C++)."""
    out = torch.zeros(prov.shape[0], dtype=torch.bool)
    rows = ((prov[:, 0] == CROSSING) & (prov[:, 1] == TRIANGLE_EDGE) & (prov[:, 4] == TRIANGLE_EDGE)).nonzero().squeeze(1)
    if rows.numel() == 0:
        return out

    def ends(q, e):  # [R, 2, 3]: the edge's end corners, NaN for near-plane crossings (they match nothing)
        pc = pieces[q]
        at = []
        for j in (e, (e + 1) % 3):
            a = pc.gather(1, (1 + 2 * j).unsqueeze(1)).squeeze(1)
            b = pc.gather(1, (2 + 2 * j).unsqueeze(1)).squeeze(1)
            at.append(torch.where((a == b).unsqueeze(1), tris[pc[:, 0], a], math.nan))
        return torch.stack(at, 1)

    ea, eb = ends(prov[rows, 2], prov[rows, 3]), ends(prov[rows, 5], prov[rows, 6])
    out[rows] = (ea[:, :, None, :] == eb[:, None, :, :]).all(-1).flatten(1).any(1)
    return out


def test_shared_corner_crossings_by_hand():
    # Faces 0 and 1 share the corner (1, 0, 0) (as coordinates: separate rows); face 2 shares none.
    tris = torch.tensor([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [2, 0, 0], [1, 1, 0]],
                         [[5, 5, 0], [6, 5, 0], [5, 6, 0]]], dtype=F64).reshape(3, 3, 3)
    whole = [[f, 0, 0, 1, 1, 2, 2] for f in range(3)]
    near_cut = [[1, 0, 1, 1, 1, 2, 2]]  # face 1 with corner 0 replaced by a near-plane crossing
    pieces = torch.tensor(whole + near_cut)
    E, W = TRIANGLE_EDGE, WINDOW_EDGE
    prov = torch.tensor([
        [CROSSING, E, 0, 0, E, 1, 0],   # edge 0-1 of face 0 and 0-1 of face 1: share (1, 0, 0)
        [CROSSING, E, 0, 1, E, 1, 2],   # edge 1-2 of face 0 and 2-0 of face 1: share (1, 0, 0)
        [CROSSING, E, 0, 2, E, 1, 1],   # edge 2-0 of face 0 and 1-2 of face 1: no
        [CROSSING, E, 0, 0, E, 2, 0],   # face 2 shares nothing
        [CROSSING, E, 0, 0, E, 3, 0],   # the near-plane crossing is no corner
        [CROSSING, E, 0, 0, W, 1, -1],  # a window edge
        [TRIANGLE_VERTEX, 0, 1, -1, -1, -1, -1],
    ])
    got = torch.ops.torchvec.shadow_shared_corner_crossings(tris, pieces, prov)
    assert got.tolist() == [True, True, False, False, False, False, False]
    assert torch.equal(got, _shared_corner_oracle(tris, pieces, prov))
    bad = prov.clone()
    bad[2, 5] = 4
    with pytest.raises(ValueError, match="provenance row 2: bad triangle edge"):
        torch.ops.torchvec.shadow_shared_corner_crossings(tris, pieces, bad)
    bad_pieces = pieces.clone()
    bad_pieces[3, 0] = 3
    with pytest.raises(ValueError, match="pieces row 3"):
        torch.ops.torchvec.shadow_shared_corner_crossings(tris, bad_pieces, prov)
    torch.library.opcheck(torch.ops.torchvec.shadow_shared_corner_crossings.default, (tris, pieces, prov))


def test_shared_corner_crossings_match_torch_along_subdivided_silhouettes():
    # Silhouettes made of the halves of split mesh edges: collinear edges that share a
    # corner, the case the flag exists for (rounding rarely makes them cross: the rows
    # of the test above stand for those), among thousands of edge-edge crossings.
    import trimesh

    from torchvec.closed_meshes import closed_surface_ids

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.4).subdivide()
    occ = torch.tensor(sphere.vertices[sphere.faces] + [0.1, 0.0, 0.7], dtype=F64)
    tris = torch.cat([quad(-0.6, 0.6, -0.6, 0.6, 1.5), occ])
    emitter = torch.cat([torch.zeros(2, dtype=torch.int64), torch.full((occ.shape[0],), -1)])
    closed = closed_surface_ids(tris, torch.tensor([0, 2, tris.shape[0]]))
    rng = np.random.default_rng(7)
    pts = torch.tensor(np.c_[rng.uniform(-1.2, 1.2, (300, 2)), np.zeros(300)], dtype=F64)
    t, _ = _tables(tris, emitter, pts, closed=closed, neighbors=face_neighbors(tris))
    prov = t["prov"]
    edge_pairs = (prov[:, 0] == CROSSING) & (prov[:, 1] == TRIANGLE_EDGE) & (prov[:, 4] == TRIANGLE_EDGE)
    assert int(edge_pairs.sum()) > 1000
    got = torch.ops.torchvec.shadow_shared_corner_crossings(tris, t["pieces"], prov)
    assert torch.equal(got, _shared_corner_oracle(tris, t["pieces"], prov))


def test_render_jvp_matches_its_vjp():
    # torch.autograd.functional.jvp (the double-vjp trick: a derivative of the backward)
    # of a shadowed render in a light's height, against the plain backward. Before the
    # fallback the jvp came out zero (examples/soft_shadows.py's derivative image).
    import torchvec

    light_v = torch.tensor([[-0.4, -0.4, 1.5], [0.4, -0.4, 1.5], [0.4, 0.4, 1.5], [-0.4, 0.4, 1.5]], dtype=F64)
    ground = torchvec.Mesh(torch.tensor([[-30.0, -30.0, 0.0], [30.0, -30.0, 0.0], [0.0, 30.0, 0.0]], dtype=F64),
                           torch.tensor([[0, 1, 2]]), torchvec.Diffuse((0.8, 0.8, 0.8)), name="ground")
    occluder = torchvec.Mesh(torch.tensor([[-0.25, -0.6, 0.8], [0.05, -0.6, 0.75], [0.05, 0.4, 0.85], [-0.25, 0.4, 0.8]],
                                          dtype=F64), torch.tensor([[0, 1, 2], [0, 2, 3]]), torchvec.Diffuse((0.5, 0.5, 0.5)),
                             name="occluder")
    o = torch.tensor([0.05, 0.02, 0.5], dtype=F64)
    cam = torchvec.Camera.look_at(o, o - torch.tensor([0.0, 0.0, 1.0], dtype=F64), torch.tensor([0.0, 1.0, 0.0], dtype=F64),
                                  fov=100.0, width=6, height=6)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    w = torch.rand(6, 6, 3, generator=torch.Generator().manual_seed(1), dtype=F64)

    def image_at(s):
        light = torchvec.AreaLight(light_v + s * up, torch.tensor([[0, 2, 1], [0, 3, 2]]), radiance=(4.0, 4.0, 4.0))
        return torchvec.render(torchvec.Scene([ground, occluder], [light], camera=cam), mode="direct")

    s = torch.zeros((), dtype=F64, requires_grad=True)
    vjp, = torch.autograd.grad((image_at(s) * w).sum(), s)
    _, jvp = torch.autograd.functional.jvp(image_at, (torch.zeros((), dtype=F64),), (torch.ones((), dtype=F64),))
    assert abs(float(vjp)) > 1e-3
    assert torch.allclose((jvp * w).sum(), vjp, rtol=1e-9, atol=1e-12), (float((jvp * w).sum()), float(vjp))
