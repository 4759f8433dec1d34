"""The C++ rebuild of shadow-beam vertex directions (``torchvec::shadow_beam_directions``,
used without gradients) against the torch rebuild that autograd records: the same
values to rounding, for every kind of provenance row."""

import numpy as np
import pytest
import torch

import torchvec.shadow_beams as sb
from test_occluder_outline import _scene
from test_shadow_beams import PENETRATING, UP, quad
from torchvec import SceneBVH
from torchvec.mesh_adjacency import face_neighbors
from torchvec.provenance import CROSSING, PENETRATION, TRIANGLE_VERTEX, WINDOW_CORNER, WINDOW_EDGE

F64 = torch.float64


def _tables(tris, emitter, pts, **kw):
    nrm = torch.tensor([UP], dtype=F64).expand(pts.shape[0], 3).contiguous()
    own = torch.full((pts.shape[0],), -1)
    t = sb._run_engine(tris, emitter, pts, nrm, own, SceneBVH(tris), **kw)
    counts = t["offsets"][1:] - t["offsets"][:-1]
    return t, torch.repeat_interleave(t["pbeam"], counts)


def _op(tris, pts, t, vbeam, prov=None):
    return torch.ops.torchvec.shadow_beam_directions(tris, pts, t["point"], t["frame"], t["window"], t["hull"],
                                                     t["hull_size"], t["near"], t["pieces"], t["piece_beam"],
                                                     t["prov"] if prov is None else prov, vbeam)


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
    piece_dirs, win_dirs, raw = _op(tris, pts, t, vbeam)
    ref_pieces = sb._piece_directions(tris, pts, t)
    ref_win = sb._window_directions(t)
    ref = sb._rebuild(t["prov"], vbeam, ref_pieces, ref_win, tris, pts, t)
    assert torch.allclose(piece_dirs, ref_pieces, rtol=1e-14, atol=1e-15)
    assert torch.allclose(win_dirs, ref_win, rtol=1e-14, atol=1e-15)
    assert torch.allclose(raw, ref, rtol=1e-12, atol=1e-15, equal_nan=True), (raw - ref).abs().max()
    kinds = set(t["prov"][:, 0].tolist())
    lines = set(t["prov"][t["prov"][:, 0] == CROSSING][:, [1, 4]].flatten().tolist())
    assert TRIANGLE_VERTEX in kinds and CROSSING in kinds
    if case[0] == "penetrating":
        assert PENETRATION in lines
    if case[0] == "cube-face beams":
        assert WINDOW_CORNER in kinds or WINDOW_EDGE in lines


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
    with pytest.raises(ValueError, match="vertex_beam must have shape"):
        _op(tris, pts, t, vbeam[:-1])
    with pytest.raises(ValueError, match="provenance row 0: beam out of range"):
        _op(tris, pts, t, torch.full_like(vbeam, t["point"].shape[0]))
    torch.library.opcheck(torch.ops.torchvec.shadow_beam_directions.default,
                          (tris, pts, t["point"], t["frame"], t["window"], t["hull"], t["hull_size"], t["near"],
                           t["pieces"], t["piece_beam"], t["prov"], vbeam))
