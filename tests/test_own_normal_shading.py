"""Diffuse members shaded with their own normal from their group's light polygons
(torchvec.direct._own_normal_irradiance): ``n . F`` must equal Lambert's formula evaluated
in the member's own frame wherever the light lies above the member's horizon, and fall
back to the group's value where it might not."""

import math

import torch

from test_shadow_beams import quad
from torchvec.direct import _own_normal_irradiance
from torchvec.shading import polygon_irradiance, shading_frame, vector_irradiance
from torchvec.shadow_beams import visible_light_polygons

F64 = torch.float64


def _group_light(points):
    light = quad(-0.6, 0.4, -0.3, 0.5, 1.0)
    emitter = torch.tensor([0, 0])
    up = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64).expand(points.shape[0], 3).contiguous()
    lp = visible_light_polygons(light, emitter, points, up, torch.full((points.shape[0],), -1))
    frame, _ = shading_frame(up, torch.tensor([0.3, 0.1, 1.0], dtype=F64).expand_as(up))
    counts = lp.offsets[1:] - lp.offsets[:-1]
    vpoint = torch.repeat_interleave(lp.point, counts)
    local = torch.einsum("vij,vj->vi", frame[vpoint], lp.directions)
    return lp, frame, local, vpoint


def _tilted(angles_deg, azimuths_deg):
    a, b = torch.deg2rad(torch.tensor(angles_deg, dtype=F64)), torch.deg2rad(torch.tensor(azimuths_deg, dtype=F64))
    return torch.stack([torch.sin(a) * torch.cos(b), torch.sin(a) * torch.sin(b), torch.cos(a)], 1)


def test_member_normal_matches_lambert_in_its_own_frame():
    points = torch.tensor([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]], dtype=F64)
    lp, frame, local, vpoint = _group_light(points)
    emitted = torch.tensor([[1.0, 2.0, 3.0]], dtype=F64).expand(len(lp), 3)
    vector = -vector_irradiance(local, lp.offsets)
    normals = _tilted([0.0, 10.0, 25.0, 5.0], [0.0, 40.0, 200.0, 300.0])
    group = torch.tensor([0, 0, 1, 1])
    fallback = torch.full((4, 3), -1.0, dtype=F64)
    got = _own_normal_irradiance(local[:, 2], lp, vpoint, vector, emitted, frame, normals, group, fallback)
    # Exact: Lambert's formula in each member's own frame, for its group's polygons.
    for m in range(4):
        own = lp.point == group[m]
        f, _ = shading_frame(normals[m:m + 1], torch.tensor([[1.0, 0.0, 0.0]], dtype=F64))
        rows = torch.repeat_interleave(own, lp.offsets[1:] - lp.offsets[:-1])
        offs = torch.cat([torch.zeros(1, dtype=torch.int64), torch.cumsum((lp.offsets[1:] - lp.offsets[:-1])[own], 0)])
        e = -polygon_irradiance(lp.directions[rows] @ f[0].T, offs, clip=False)
        want = (e.unsqueeze(1) * emitted[own]).sum(0)
        torch.testing.assert_close(got[m], want, rtol=1e-12, atol=1e-14)
    assert not torch.allclose(got[1], got[0])  # the tilt matters


def test_member_tilted_past_the_light_keeps_the_group_value():
    points = torch.tensor([[0.0, 0.0, 0.0]], dtype=F64)
    lp, frame, local, vpoint = _group_light(points)
    lowest = float(local[:, 2].min())  # sine of the light's lowest elevation over the horizon
    tilt = math.degrees(math.asin(lowest))
    normals = _tilted([tilt - 1.0, tilt + 1.0, 120.0], [0.0, 0.0, 0.0])
    fallback = torch.full((3, 3), 7.0, dtype=F64)
    got = _own_normal_irradiance(local[:, 2].detach(), lp, vpoint, -vector_irradiance(local, lp.offsets),
                                 torch.ones(len(lp), 3, dtype=F64), frame, normals, torch.zeros(3, dtype=torch.int64),
                                 fallback)
    assert (got[0] != 7.0).all() and (got[1:] == 7.0).all()


def test_gradcheck_through_directions_and_normals():
    points = torch.tensor([[0.05, 0.02, 0.0]], dtype=F64)
    lp, frame, local, vpoint = _group_light(points)
    local = local.detach().requires_grad_(True)
    normals = _tilted([8.0, 15.0], [30.0, 250.0]).requires_grad_(True)
    emitted = torch.tensor([[0.5, 1.0, 2.0]], dtype=F64).expand(len(lp), 3)

    def f(loc, nrm):
        vector = -vector_irradiance(loc, lp.offsets)
        fallback = torch.zeros(2, 3, dtype=F64)
        return _own_normal_irradiance(loc[:, 2].detach(), lp, vpoint, vector, emitted, frame, nrm, torch.zeros(2, dtype=torch.int64), fallback)

    assert torch.autograd.gradcheck(f, (local, normals))


def test_own_normal_needs_the_light_clear_of_the_horizon():
    # A member whose normal is its group's (tilt 0: a coplanar face) while the group's light
    # touches the horizon (lowest vertex ~0, here +1e-17 after rounding): any tilt would put
    # light below the member's horizon, so it takes the group's value (the fallback) and its
    # gradient, whatever the rounding. With the light clear of the horizon it takes its own.
    from types import SimpleNamespace

    frame = torch.eye(3, dtype=torch.float64).unsqueeze(0)  # rows T1, T2, N of the one group
    light = SimpleNamespace(point=torch.tensor([0]))
    vert_point = torch.zeros(3, dtype=torch.int64)
    vector = torch.tensor([[0.1, -0.2, 0.5]], dtype=torch.float64)
    emitted = torch.ones(1, 3, dtype=torch.float64)
    normal = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    fallback = torch.full((1, 3), 7.0, dtype=torch.float64)
    for lowest in (0.0, 1e-17, -1e-17):
        elevation = torch.tensor([lowest, 0.5, 0.3], dtype=torch.float64)
        out = _own_normal_irradiance(elevation, light, vert_point, vector, emitted, frame, normal, torch.tensor([0]),
                                     fallback)
        assert torch.equal(out, fallback), lowest
    elevation = torch.tensor([0.2, 0.5, 0.3], dtype=torch.float64)
    out = _own_normal_irradiance(elevation, light, vert_point, vector, emitted, frame, normal, torch.tensor([0]), fallback)
    torch.testing.assert_close(out, torch.full((1, 3), 0.5, dtype=torch.float64))
