"""Shadow beams that query the scene BVH themselves (``SceneBVH``'s ``shadow_beam_polygons``,
the default) against the op fed with candidate lists (``torchvec::shadow_beam_polygons``):
the same light, though the first leaves the far layers of closed occluders out of the
query and finds the closed meshes' windings along the beam's axis."""

import numpy as np
import pytest
import torch

import torchvec.shadow_beams as sb
from test_occluder_outline import _light, _scene, cow_ground_points
from test_shadow_beams import UP
from torchvec import SceneBVH
from torchvec.mesh_adjacency import face_neighbors

F64 = torch.float64


def _points(n, seed, spread=1.6):
    rng = np.random.default_rng(seed)
    return torch.tensor(np.c_[rng.uniform(-spread, spread, (n, 2)), np.zeros(n)], dtype=F64)


@pytest.mark.parametrize("seed", range(3))
def test_traced_beams_see_the_light_of_candidate_lists(seed, monkeypatch):
    tris, emitter, closed = _scene(seed)
    pts = _points(120, 200 + seed)
    nb = face_neighbors(tris)
    for kw in ({}, dict(closed=closed), dict(closed=closed, neighbors=nb)):
        traced, _ = _light(tris, emitter, pts, UP, None, **kw)
        with monkeypatch.context() as m:
            m.setattr(sb, "_BEAMS_QUERY_THE_TREE", False)
            listed, _ = _light(tris, emitter, pts, UP, None, **kw)
        assert torch.allclose(traced, listed, rtol=0, atol=1e-11), (traced - listed).abs().max()
    assert float((listed == 0).sum()) >= 1 and float(((listed > 1e-4) & (listed < listed.max() - 1e-4)).sum()) >= 20


def test_traced_beams_under_the_benchmark_cow(tmp_path, monkeypatch):
    table, pts, own = cow_ground_points(tmp_path, 12)
    kw = dict(closed=table.closed, neighbors=table.neighbors)
    traced, nrm = _light(table.triangles, table.emitter, pts, [0.0, 1.0, 0.0], own, **kw)
    monkeypatch.setattr(sb, "_BEAMS_QUERY_THE_TREE", False)
    listed, _ = _light(table.triangles, table.emitter, pts, nrm, own, **kw)
    assert torch.allclose(traced, listed, rtol=0, atol=1e-11), (traced - listed).abs().max()
    assert float(((listed > 1e-4) & (listed < listed.max() - 1e-4)).sum()) >= 20


def test_traced_beams_check_their_tree():
    tris, emitter, closed = _scene(0)
    pts = _points(4, 0)
    with pytest.raises(ValueError, match="holds"):
        sb.visible_light_polygons(tris, emitter, pts, torch.tensor([UP] * 4, dtype=F64), torch.full((4,), -1),
                                  bvh=SceneBVH(tris[:-1]))


def test_beam_statistics_describe_the_beams_that_made_the_polygons():
    # benchmarks/bench_beam_categories.py's source: one row per beam, counts that match
    # what visible_light_polygons returns, cuts only with neighbours.
    tris, emitter, closed = _scene(1)
    pts = _points(150, 11)
    nrm = torch.tensor([UP], dtype=F64).expand(pts.shape[0], 3).contiguous()
    own = torch.full((pts.shape[0],), -1)
    nb = face_neighbors(tris)
    stats = sb.beam_statistics(tris, emitter, pts, nrm, own, closed=closed, neighbors=nb)
    t = sb._run_engine(tris, emitter, pts, nrm, own, SceneBVH(tris), True, closed, nb)
    assert torch.equal(stats["point"], t["point"]) and torch.equal(stats["light"], t["light"])
    per_beam = torch.bincount(t["pbeam"], minlength=t["point"].shape[0]).to(F64)
    assert torch.equal(stats["polygons"], per_beam)
    assert bool((stats["seconds"] > 0).all()) and bool((stats["candidates"] >= stats["polygons"].clamp(max=1)).all())
    lit, shadowed = stats["polygons"] > 0, stats["polygons"] == 0
    assert int(shadowed.sum()) >= 1 and int((lit & (stats["cuts"] > 0)).sum()) >= 5, "needs penumbrae and umbrae"
    plain = sb.beam_statistics(tris, emitter, pts, nrm, own)
    assert float(plain["cuts"].sum()) == 0.0  # no neighbours: occluders are cut out whole
    with pytest.raises(ValueError, match="neighbors"):
        sb.beam_statistics(tris, emitter, pts, nrm, own, neighbors=torch.full_like(nb, tris.shape[0]))


def test_far_layers_of_closed_boxes_are_left_out_only_from_outside():
    # A closed box between the ground and a square light: from a point below it, the
    # box's faces seen from behind (its top, the far layer) are left out of the query once
    # the count finds the point outside; from a point inside the box, nothing is. The count
    # runs only when the query asks (LazyCount), so this checks that it still runs.
    from test_shadow_beams import box, quad
    from torchvec.closed_meshes import closed_surface_ids

    tris = torch.cat([quad(-1, 1, -1, 1, 3.0), box(-0.5, 0.5, -0.5, 0.5, 1.0, 2.0)])
    emitter = torch.tensor([0, 0] + [-1] * 12)
    closed = closed_surface_ids(tris, torch.tensor([0, 2, 14]))
    assert closed.tolist() == [0, 0] + [2] * 12
    pts = torch.tensor([[0.1, 0.05, 0.0], [0.05, -0.1, 1.5]], dtype=F64)
    nrm = torch.tensor([UP, UP], dtype=F64)
    own = torch.full((2,), -1)
    with_count = sb.beam_statistics(tris, emitter, pts, nrm, own, closed=closed)
    without = sb.beam_statistics(tris, emitter, pts, nrm, own)
    assert int(with_count["candidates"][0]) < int(without["candidates"][0])  # outside: top left out
    assert int(with_count["candidates"][1]) == int(without["candidates"][1])  # inside: all kept
    lp = sb.visible_light_polygons(tris, emitter, pts, nrm, own, closed=closed)
    assert set(lp.point.tolist()) == set()  # both wholly shadowed (the second by the box's top)
