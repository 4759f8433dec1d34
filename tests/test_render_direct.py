"""Direct lighting (``render(mode="direct")``): closed forms, oracles, invariants, gradients.

Oracles are independent numpy code (``direct_oracle``): the camera rebuilt from Mitsuba's
definition, brute-force ray casting, Lambert's formula and Monte Carlo with shadow rays.
Unshadowed tests replace the shadow beams by ``unshadowed_lights`` (the same contract,
no occlusion) so that they check the pixel integration alone. Paper §3.2, §5.2, App. A.
"""

import math
import sys

import numpy as np
import pytest
import torch

import direct_oracle
import unshadowed_lights
import torchvec
from torchvec import direct, pixel_groups
from torchvec.camera import Camera

pytestmark = pytest.mark.filterwarnings("error::torchvec.render.ProvenanceMismatchWarning")

D = torch.float64


def t(*x):
    return torch.tensor(x, dtype=D)


@pytest.fixture
def unshadowed(monkeypatch):
    """Shadow beams replaced by every front-facing emitter triangle, unoccluded."""

    def fake(table, points, normals, own_face):
        return unshadowed_lights.visible_light_polygons(table.triangles, table.emitter, points, normals, own_face)

    monkeypatch.setattr(direct, "_light_polygons", fake)


def ground(albedo=(0.8, 0.5, 0.2), size=30.0, z=0.0, flip=False, material=None):
    """One big triangle in the plane z (front +z unless ``flip``), so every pixel sees one face."""
    v = t(-size, -size, z, size, -size, z, 0.0, size, z)
    f = torch.tensor([[0, 2, 1]] if flip else [[0, 1, 2]])
    return torchvec.Mesh(v.reshape(3, 3), f, material or torchvec.Diffuse(t(*albedo)), name="ground")


def square_light(cx=0.0, cy=0.0, half=0.5, height=1.0, radiance=(2.0, 2.0, 2.0), down=True, name="light"):
    """Axis-aligned square at z = height, emitting downward (front -z) unless ``down`` is False."""
    v = t(cx - half, cy - half, height, cx + half, cy - half, height, cx + half, cy + half, height, cx - half, cy + half, height)
    f = torch.tensor([[0, 2, 1], [0, 3, 2]] if down else [[0, 1, 2], [0, 2, 3]])
    return torchvec.AreaLight(v.reshape(4, 3), f, radiance=t(*radiance), name=name)


def down_camera(width=8, height=8, origin=(0.1, 0.05, 0.6), fov=90.0):
    """Looking straight down at the ground from below the light (which is then behind it)."""
    o = t(*origin)
    return Camera.look_at(o, o - t(0, 0, 1), t(0, 1, 0), fov=fov, width=width, height=height)


def pixel_centres(width, height):
    c, r = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([-1 + (2 * c.ravel() + 1) / width, 1 - (2 * r.ravel() + 1) / height], 1)


def ground_points(cam, ndc):
    o = cam.origin.detach().numpy()
    d = direct_oracle.camera_rays(o, cam.target.detach().numpy(), cam.up.detach().numpy(), float(cam.fov), cam.width, cam.height, ndc)
    return o + (-o[2] / d[:, 2:3]) * d


# -- closed forms --------------------------------------------------------------------------


@pytest.mark.parametrize("shadows", [False, True])
def test_lambertian_ground_under_square_light_matches_closed_form(request, shadows):
    if not shadows:
        request.getfixturevalue("unshadowed")
    cam = down_camera(8, 6)
    albedo, radiance, h, half = (0.8, 0.5, 0.2), (2.0, 3.0, 1.0), 1.0, 0.5
    scene = torchvec.Scene([ground(albedo)], [square_light(half=half, height=h, radiance=radiance)], camera=cam)
    img = torchvec.render(scene, mode="direct", refine=0).reshape(-1, 3).numpy()
    # Every pixel is wholly inside one face: its shading point is the pixel centre's ray hit.
    pts = ground_points(cam, pixel_centres(8, 6))
    ff = np.array([direct_oracle.rectangle_form_factor(p[0], p[1], h, -half, half, -half, half) for p in pts])
    expect = ff[:, None] * np.array(albedo) * np.array(radiance)
    np.testing.assert_allclose(img, expect, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("shadows,refine,grids", [(False, 1.0, (2, 4, 0.1)), (True, 1.0, (2, 4, 0.1)),
                                                 (True, torchvec.Refinement(1.0, 3, 0.5, 5), (3, 5, 0.5))])
def test_refined_pixels_are_shaded_at_their_sub_cell_centres(request, shadows, refine, grids):
    # refine=1: every pixel (all bend here) is cut into 2x2 cells, the most curved tenth
    # into 4x4 (or the grids of a Refinement), each cell shaded at its centre's ray hit,
    # the pixel their mean: the closed form at those centres, to rounding.
    if not shadows:
        request.getfixturevalue("unshadowed")
    cam = down_camera(8, 6)
    albedo, radiance, h, half = (0.8, 0.5, 0.2), (2.0, 3.0, 1.0), 1.0, 0.5
    scene = torchvec.Scene([ground(albedo)], [square_light(half=half, height=h, radiance=radiance)], camera=cam)
    img = torchvec.render(scene, mode="direct", refine=refine).reshape(-1, 3).numpy()
    centres = pixel_centres(8, 6)
    coarse, fine, fine_share = grids

    def cell_mean(k):
        ff = np.zeros(len(centres))
        for i in range(k):
            for j in range(k):
                o = np.array([(2 * j + 1) / k - 1, 1 - (2 * i + 1) / k]) * np.array([1 / 8, 1 / 6])
                pts = ground_points(cam, centres + o)
                ff += np.array([direct_oracle.rectangle_form_factor(p[0], p[1], h, -half, half, -half, half)
                                for p in pts]) / k ** 2
        return ff[:, None] * np.array(albedo) * np.array(radiance)

    two, four = cell_mean(coarse), cell_mean(fine)
    is_two = np.abs(img - two).max(1) <= 1e-10 * np.abs(two).max(1) + 1e-12
    is_four = np.abs(img - four).max(1) <= 1e-10 * np.abs(four).max(1) + 1e-12
    assert (is_two | is_four).all()
    assert int(is_four.sum()) == int(48 * fine_share) and not (is_two & is_four).any()
    once = torchvec.render(scene, mode="direct", refine=0).reshape(-1, 3).numpy()
    assert np.abs(once - two).max() > 1e-5  # refinement changed the image


def test_refinement_moves_a_penumbra_towards_the_supersampled_image():
    # The soft-shadow scene at 6x6 with refine=1 against the same scene at 24x24 with
    # one point per piece, box-filtered 4x4: refinement must cut the rms error.
    occluder = torchvec.Mesh(
        t(-0.25, -0.6, 0.8, 0.05, -0.6, 0.75, 0.05, 0.4, 0.85, -0.25, 0.4, 0.8).reshape(4, 3),
        torch.tensor([[0, 1, 2], [0, 2, 3]]), torchvec.Diffuse(t(0.5, 0.5, 0.5)), name="occluder")
    light = square_light(half=0.4, height=1.5, radiance=(4.0, 4.0, 4.0))

    def image(size, refine):
        cam = down_camera(size, size, origin=(0.05, 0.02, 0.5), fov=100.0)
        scene = torchvec.Scene([ground((0.9, 0.9, 0.9)), occluder], [light], camera=cam)
        return torchvec.render(scene, mode="direct", refine=refine).numpy()

    fine = image(24, 0).reshape(6, 4, 6, 4, 3).mean((1, 3))
    err_once = np.sqrt(np.mean((image(6, 0) - fine) ** 2))
    err_refined = np.sqrt(np.mean((image(6, 1.0) - fine) ** 2))
    assert err_refined < 0.5 * err_once, (err_refined, err_once)


def test_refine_is_validated():
    scene = torchvec.Scene([ground()], [square_light()], camera=down_camera(2, 2))
    for bad in (-0.1, 1.5, True, "0.1"):
        with pytest.raises(ValueError, match="refine"):
            torchvec.render(scene, mode="direct", refine=bad)
    for kw, name in ((dict(fraction=2.0), "fraction"), (dict(cells=0), "cells"), (dict(fine_fraction=-1), "fine_fraction"),
                     (dict(fine_cells=2.5), "fine_cells"), (dict(cells=4, fine_cells=2), "fine_cells")):
        with pytest.raises(ValueError, match=name):
            torchvec.Refinement(**kw)


def test_refined_share_shrinks_with_the_image_side():
    # Pixels that need sub-pixel points lie along curves: their share falls as 1/side
    # above the reference side, and stays as given below it (or with reference_side=None).
    r = torchvec.Refinement(0.1)
    assert r.share(128, 128) == pytest.approx(0.1) and r.share(32, 8) == pytest.approx(0.1)
    assert r.share(512, 512) == pytest.approx(0.025)
    assert r.share(512, 128) == pytest.approx(0.05)
    assert torchvec.Refinement(0.1, reference_side=None).share(512, 512) == pytest.approx(0.1)
    assert torchvec.Refinement(0.2, reference_side=64).share(256, 256) == pytest.approx(0.05)
    for bad in (0, -3, 2.5, True, "128"):
        with pytest.raises(ValueError, match="reference_side"):
            torchvec.Refinement(reference_side=bad)


def test_render_refines_the_side_scaled_share(monkeypatch):
    seen = []

    def spy(image, width, height, fraction):
        seen.append((width, height, fraction))
        return torch.zeros(0, dtype=torch.int64)

    monkeypatch.setattr(direct, "curved_pixels", spy)
    scene = torchvec.Scene([ground()], [square_light()], camera=down_camera(256, 2))
    torchvec.render(scene, mode="direct")
    assert seen == [(256, 2, pytest.approx(0.1))]  # sqrt(256 * 2) < 128: as given
    scene = torchvec.Scene([ground()], [square_light()], camera=down_camera(200, 100))
    seen.clear()
    torchvec.render(scene, mode="direct", refine=0.2)
    torchvec.render(scene, mode="direct", refine=torchvec.Refinement(0.2, reference_side=None))
    assert seen == [(200, 100, pytest.approx(0.2 * 128 / 20000 ** 0.5)), (200, 100, pytest.approx(0.2))]


def test_renderer_module_passes_refine():
    scene = torchvec.Scene([ground()], [square_light()], camera=down_camera(4, 4))
    want = torchvec.render(scene, mode="direct", refine=torchvec.HIGH_QUALITY)
    torch.testing.assert_close(torchvec.Renderer("direct", refine=torchvec.HIGH_QUALITY)(scene), want)


def test_output_dtype_and_shape():
    cam = down_camera(5, 3)
    scene = torchvec.Scene([ground()], [square_light()], camera=cam)
    img = torchvec.render(scene, mode="direct")
    assert img.shape == (3, 5, 3) and img.dtype == torch.float64
    scene32 = torchvec.Scene(
        [torchvec.Mesh(scene.meshes[0].vertices.float(), scene.meshes[0].faces, torchvec.Diffuse((0.8, 0.5, 0.2)))],
        [torchvec.AreaLight(scene.lights[0].vertices.float(), scene.lights[0].faces, radiance=(2.0, 2.0, 2.0))],
        camera=Camera.look_at(torch.tensor([0.1, 0.05, 0.6]), torch.tensor([0.1, 0.05, -0.4]), torch.tensor([0.0, 1, 0]), fov=90.0, width=5, height=3),
    )
    img32 = torchvec.render(scene32, mode="direct")
    assert img32.dtype == torch.float32
    torch.testing.assert_close(img32.double(), img, rtol=1e-5, atol=1e-6)


# -- grouping ------------------------------------------------------------------------------


def test_group_pixel_pieces_invariants():
    g = torch.Generator().manual_seed(3)
    n = 400
    pixel = torch.randint(0, 40, (n,), generator=g)
    area = torch.rand(n, generator=g, dtype=D)
    face = torch.randint(0, 30, (n,), generator=g)
    normal = torch.nn.functional.normalize(torch.randn(30, 3, generator=g, dtype=D), dim=1)[face]
    obj = face // 10
    groups = pixel_groups.group_pixel_pieces(pixel, area, normal, obj, face)
    seeds = groups.group_seed
    assert torch.equal(groups.entry_group[seeds], torch.arange(seeds.shape[0]))
    joined = 0
    for p in range(40):
        members = (pixel == p).nonzero().squeeze(1)
        if members.numel() == 0:
            continue
        gids = groups.entry_group[members]
        assert (gids >= 0).all()
        assert gids.unique().numel() == min(direct.MAX_GROUPS, members.numel())
        # The founders are the largest pieces of the pixel; each group stays in its pixel.
        founders = seeds[gids.unique()]
        top = members[area[members].argsort(descending=True)[: direct.MAX_GROUPS]]
        assert set(founders.tolist()) == set(top.tolist())
        assert (pixel[founders] == p).all()
        for e in members.tolist():
            if e in founders.tolist():
                continue
            joined += 1
            f = seeds[groups.entry_group[e]]
            same_face = face[founders] == face[e]
            same_obj = obj[founders] == obj[e]
            if same_face.any():
                assert face[f] == face[e]
                continue
            pool = founders[same_obj] if same_obj.any() else founders
            # Joined the same-object founder with the nearest normal (or any, if none).
            assert obj[f] == obj[e] or not same_obj.any()
            assert float(normal[f] @ normal[e]) == pytest.approx(float((normal[pool] @ normal[e]).max()), abs=1e-15)
    assert joined > 50


def _oracle_scene(width=10, height=8):
    """Ground, a tilted two-sided triangle and a one-sided box corner under a high light."""
    tilted = torchvec.Mesh(
        t(-0.3, -0.2, 0.05, 0.25, -0.3, 0.2, 0.0, 0.3, 0.12).reshape(3, 3),
        torch.tensor([[0, 1, 2]]),
        torchvec.TwoSided(torchvec.Diffuse(t(0.2, 0.7, 0.4))),
        name="tilted",
    )
    # Three faces of a small box (outward winding), a pixel corner sees several of them.
    corner = torchvec.Mesh(
        t(0.3, 0.1, 0.0, 0.55, 0.1, 0.0, 0.55, 0.35, 0.0, 0.3, 0.35, 0.0,
          0.3, 0.1, 0.2, 0.55, 0.1, 0.2, 0.55, 0.35, 0.2, 0.3, 0.35, 0.2).reshape(8, 3),
        torch.tensor([[4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [3, 0, 4], [3, 4, 7]]),
        torchvec.Diffuse(t(0.9, 0.9, 0.3)),
        name="box",
    )
    light = square_light(cx=0.1, cy=0.0, half=0.6, height=2.5, radiance=(3.0, 2.0, 1.0))
    cam = Camera.look_at(t(0.9, -1.1, 1.0), t(0.1, 0.05, 0.05), t(0, 0, 1), fov=50.0, width=width, height=height)
    return torchvec.Scene([ground((0.6, 0.6, 0.6)), tilted, corner], [light], camera=cam, background=t(0.1, 0.2, 0.3))


def test_pixels_match_supersampled_oracle(unshadowed):
    """A pixel with at most 4 faces shades each at its visible centroid (a face of one convex
    piece; several pieces, each at its own, are as close): the oracle finds faces and
    centroids by brute-force ray casting and shades with Lambert's formula. In all pixels
    (grouped ones too) the result is close to shading every sample point."""
    scene = _oracle_scene()
    cam = scene.camera
    W, H, n = cam.width, cam.height, 48
    img = torchvec.render(scene, mode="direct").reshape(-1, 3).numpy()
    geo = scene.geometry()
    tris = geo.triangles.detach().numpy()
    o = cam.origin.numpy()
    ndc, pix = direct_oracle.pixel_samples(W, H, n)
    rays = direct_oracle.camera_rays(o, cam.target.numpy(), cam.up.numpy(), float(cam.fov), W, H, ndc)
    face, _ = direct_oracle.nearest_hits(o, rays, tris)
    light_tris = tris[geo.emitter.numpy() >= 0]
    radiance = scene.lights[0].radiance.numpy()
    albedo = {0: (0.6, 0.6, 0.6), 1: (0.2, 0.7, 0.4), 2: (0.9, 0.9, 0.3)}
    expect = np.zeros((W * H, 3))
    per_sample = np.zeros((W * H, 3))
    grouped = np.zeros(W * H, dtype=bool)
    for p in range(W * H):
        sel = pix == p
        faces, counts = np.unique(face[sel], return_counts=True)
        lit = [f for f in faces if f >= 0 and int(geo.object_index[f]) != 3]
        grouped[p] = len(lit) > direct.MAX_GROUPS
        for f, c in zip(faces, counts):
            frac = c / sel.sum()
            if f < 0:
                expect[p] += frac * scene.background.numpy()
                per_sample[p] += frac * scene.background.numpy()
                continue
            obj = int(geo.object_index[f])
            tri = tris[f]
            nrm = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            nrm /= np.linalg.norm(nrm)
            if obj == 3:  # the light: its radiance from the front, black from behind
                if nrm @ (o - tri[0]) > 0:
                    expect[p] += frac * radiance
                    per_sample[p] += frac * radiance
                continue
            if nrm @ (o - tri[0]) < 0:
                if obj != 1:  # one-sided, seen from behind: black
                    continue
                nrm = -nrm
            c_ndc = ndc[sel][face[sel] == f].mean(0)
            d = direct_oracle.camera_rays(o, cam.target.numpy(), cam.up.numpy(), float(cam.fov), W, H, c_ndc[None])[0]
            x = o + ((tri[0] - o) @ nrm) / (d @ nrm) * d
            ff = sum(direct_oracle.form_factor(x, nrm, lt) for lt in light_tris)
            expect[p] += frac * ff * np.array(albedo[obj]) * radiance
            sub = rays[sel][face[sel] == f][::7]  # a subset of the samples keeps the oracle fast
            hits = o + (((tri[0] - o) @ nrm) / (sub @ nrm))[:, None] * sub
            ffs = np.array([sum(direct_oracle.form_factor(y, nrm, lt) for lt in light_tris) for y in hits])
            per_sample[p] += frac * ffs.mean() * np.array(albedo[obj]) * radiance
    # Where a pixel has at most MAX_GROUPS faces, each is shaded at its own centroid, as
    # the oracle does; fractions and centroids from n x n samples are O(1/n) at edges.
    assert 0 < grouped.sum() < 4, "the box corner should need grouping in a few pixels"
    np.testing.assert_allclose(img[~grouped], expect[~grouped], atol=1.5e-3)  # measured 3.7e-4
    assert np.abs(img[~grouped] - expect[~grouped]).mean() < 1e-4  # measured 7.7e-6
    # One point per face against shading every sample: the lighting is smooth at this scale.
    np.testing.assert_allclose(img, per_sample, atol=3e-3)  # measured 7.1e-4 (of 0.17)


def test_grouped_pixel_stays_close_to_per_face_shading(unshadowed):
    """A fan of 8 coplanar faces meeting inside one pixel: 4 groups, close to the exact value."""
    k = 8
    ang = torch.arange(k, dtype=D) * (2 * math.pi / k) + 0.1
    centre = t(0.1013, 0.0517, 0.0)
    rim = torch.stack([3 * torch.cos(ang), 3 * torch.sin(ang), torch.zeros(k, dtype=D)], 1) + centre
    v = torch.cat([centre[None], rim])
    f = torch.tensor([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    fan = torchvec.Mesh(v, f, torchvec.Diffuse(t(0.7, 0.7, 0.7)), name="fan")
    cam = down_camera(5, 5, origin=(0.1, 0.05, 0.6), fov=40.0)
    light = square_light(cx=0.3, half=0.3, height=1.0)
    fan_img = torchvec.render(torchvec.Scene([fan], [light], camera=cam), mode="direct")
    one_img = torchvec.render(torchvec.Scene([ground((0.7, 0.7, 0.7))], [light], camera=cam), mode="direct")
    # Outside the centre pixel every pixel sees at most 4 fan faces and is exact per face;
    # the single plane is exact at the pixel centre, and the plane's shading is smooth.
    torch.testing.assert_close(fan_img, one_img, rtol=2e-3, atol=1e-5)


# -- shadows -------------------------------------------------------------------------------


def test_soft_shadow_matches_monte_carlo():
    cam = down_camera(6, 6, origin=(0.05, 0.02, 0.5), fov=100.0)
    occluder = torchvec.Mesh(
        t(-0.25, -0.6, 0.8, 0.05, -0.6, 0.75, 0.05, 0.4, 0.85, -0.25, 0.4, 0.8).reshape(4, 3),
        torch.tensor([[0, 1, 2], [0, 2, 3]]),
        torchvec.Diffuse(t(0.5, 0.5, 0.5)),
        name="occluder",
    )
    light = square_light(half=0.4, height=1.5, radiance=(4.0, 4.0, 4.0))
    scene = torchvec.Scene([ground((0.9, 0.9, 0.9)), occluder], [light], camera=cam)
    img = torchvec.render(scene, mode="direct", refine=0).reshape(-1, 3).numpy()
    pts = ground_points(cam, pixel_centres(6, 6))
    lt = scene.geometry().triangles.detach().numpy()[-2:]
    occ = occluder.triangles().numpy()
    ff = np.array([direct_oracle.mc_form_factor(p, np.array([0, 0, 1.0]), lt, occ, n=96).sum() for p in pts])
    unocc = np.array([direct_oracle.rectangle_form_factor(p[0], p[1], 1.5, -0.4, 0.4, -0.4, 0.4) for p in pts])
    assert (ff < 0.9 * unocc).sum() >= 6, "the occluder must shadow part of the image"
    np.testing.assert_allclose(img[:, 0], 0.9 * 4.0 * ff, atol=2e-3)


# -- sides, emitters, background -----------------------------------------------------------


def test_one_sided_back_face_is_black_and_two_sided_matches_front(unshadowed):
    cam = down_camera(6, 4)
    light = square_light()
    bg = t(0.3, 0.2, 0.1)
    front = torchvec.render(torchvec.Scene([ground()], [light], camera=cam, background=bg), mode="direct")
    back = torchvec.render(torchvec.Scene([ground(flip=True)], [light], camera=cam, background=bg), mode="direct")
    two = ground(flip=True, material=torchvec.TwoSided(torchvec.Diffuse(t(0.8, 0.5, 0.2))))
    two_img = torchvec.render(torchvec.Scene([two], [light], camera=cam, background=bg), mode="direct")
    assert float(front.min()) > 0.01
    torch.testing.assert_close(back, torch.zeros_like(back), rtol=0, atol=1e-15)  # covered: no background either
    torch.testing.assert_close(two_img, front, rtol=1e-12, atol=1e-14)


def test_emitters_seen_directly_front_side_only():
    cam = Camera.look_at(t(0.1, 0.05, -2.0), t(0.0, 0.0, 1.0), t(0, 1, 0), fov=40.0, width=9, height=7)
    bg = t(0.05, 0.1, 0.2)
    radiance = t(3.0, 2.0, 1.0)
    for down, visible in ((True, True), (False, False)):
        light = square_light(half=0.5, height=1.0, radiance=tuple(radiance.tolist()), down=down)
        # A far black one-sided plane seen from behind, so that the light is all there is to see.
        wall = ground(z=5.0, material=torchvec.Diffuse(t(0, 0, 0)))
        scene = torchvec.Scene([wall], [light], camera=cam, background=bg)
        img = torchvec.render(scene, mode="direct")
        alb = torchvec.render(torchvec.Scene([wall], [light], camera=cam, background=bg), mode="albedo", aovs=True)
        light_only = torchvec.render(
            torchvec.Scene([torchvec.Mesh(light.vertices, light.faces, name="l")], camera=cam), mode="albedo", aovs=True
        ).coverage
        expect = light_only.unsqueeze(-1) * radiance if visible else torch.zeros_like(img)
        torch.testing.assert_close(img, expect, rtol=1e-12, atol=1e-14)
        assert float(light_only.max()) == pytest.approx(1.0) and float(alb.coverage.min()) == pytest.approx(1.0)


def test_background_share():
    cam = Camera.look_at(t(0.0, -3.0, 0.5), t(0.0, 0.0, 0.3), t(0, 0, 1), fov=60.0, width=8, height=8)
    bg = t(0.25, 0.5, 0.75)
    small = torchvec.Mesh(t(-0.2, 0, 0, 0.2, 0, 0, 0, 0, 0.4).reshape(3, 3), torch.tensor([[0, 1, 2]]), torchvec.Diffuse(t(0, 0, 0)))
    light = square_light(cy=-6.0, height=2.0)  # behind the camera: lights nothing in view
    img = torchvec.render(torchvec.Scene([small], [light], camera=cam, background=bg), mode="direct")
    cov = torchvec.render(torchvec.Scene([small], camera=cam), mode="albedo", aovs=True).coverage
    torch.testing.assert_close(img, (1 - cov).unsqueeze(-1) * bg, rtol=1e-12, atol=1e-14)


# -- GGX -----------------------------------------------------------------------------------


def test_rough_conductor_uses_ltc(unshadowed):
    """Pixel = specular x L x LTC GGX integral at the pixel centre's point (an independent
    lookup through torchvec.shading of the same polygons)."""
    cam = down_camera(6, 5, origin=(0.3, 0.1, 0.6))
    alpha = 0.3
    mat = torchvec.RoughConductor(alpha=t(alpha), specular_reflectance=t(0.9, 0.6, 0.3))
    light = square_light(half=0.5, height=1.0, radiance=(2.0, 2.0, 2.0))
    img = torchvec.render(torchvec.Scene([ground(material=mat)], [light], camera=cam), mode="direct",
                          refine=0).reshape(-1, 3)
    pts = torch.as_tensor(ground_points(cam, pixel_centres(6, 5)))
    corners = light.vertices.detach()[[0, 3, 2, 1]]  # counter-clockwise seen from below
    expect = []
    for p in pts:
        frame, cos_v = torchvec.shading.shading_frame(t(0, 0, 1), cam.origin - p)
        local = (corners - p) @ frame.T
        val = -torchvec.shading.ggx_specular_integral(local, None, math.sqrt(alpha), cos_v)
        expect.append(val * 2.0 * t(0.9, 0.6, 0.3))
    torch.testing.assert_close(img, torch.stack(expect), rtol=1e-9, atol=1e-12)
    assert float(img.min()) > 0


# -- gradients -----------------------------------------------------------------------------


def _grad_scene(height_offset, ground_z, albedo, alpha):
    """4x4: a diffuse ground quad, a GGX tilted triangle, an occluder, one light."""
    gv = torch.cat([t(-2.0, -2.0, 2.0, -2.0, 2.0, 2.0, -2.0, 2.0).reshape(4, 2), ground_z.reshape(4, 1)], 1)
    g = torchvec.Mesh(gv, torch.tensor([[0, 1, 2], [0, 2, 3]]), torchvec.Diffuse(albedo), name="ground")
    spec = torchvec.Mesh(
        t(0.1, -0.35, 0.05, 0.45, -0.3, 0.3, 0.2, 0.1, 0.1).reshape(3, 3),
        torch.tensor([[0, 1, 2]]),
        torchvec.RoughConductor(alpha=alpha, specular_reflectance=t(0.9, 0.8, 0.7)),
        name="glossy",
    )
    occ = torchvec.Mesh(
        t(-0.5, -0.2, 0.55, -0.1, -0.25, 0.6, -0.3, 0.25, 0.5).reshape(3, 3), torch.tensor([[0, 1, 2]]), torchvec.Diffuse(t(0.3, 0.3, 0.3)), name="occ"
    )
    lv = t(-0.5, -0.5, 1.2, 0.5, -0.5, 1.2, 0.5, 0.5, 1.2, -0.5, 0.5, 1.2).reshape(4, 3)
    lv = lv + torch.stack([torch.zeros(4, dtype=D), torch.zeros(4, dtype=D), torch.cat([height_offset, torch.zeros(3, dtype=D)])], 1)
    light = torchvec.AreaLight(lv, torch.tensor([[0, 2, 1], [0, 3, 2]]), radiance=t(3.0, 3.0, 3.0))
    cam = Camera.look_at(t(0.05, -1.2, 0.9), t(0.0, 0.0, 0.1), t(0, 0, 1), fov=55.0, width=4, height=4)
    return torchvec.Scene([g, spec, occ], [light], camera=cam, background=t(0.1, 0.1, 0.1))


def test_gradcheck_light_receiver_albedo_alpha():
    def f(h, gz, albedo, alpha):
        return torchvec.render(_grad_scene(h, gz, albedo, alpha), mode="direct")

    inputs = (t(0.03), t(0.01, -0.02, 0.015, 0.0), t(0.6, 0.5, 0.4), t(0.25))
    inputs = tuple(x.reshape(-1).requires_grad_() if x.dim() == 0 else x.requires_grad_() for x in inputs)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-3)


def test_full_renderer_matches_its_finite_differences():
    """Camera, light radiance and occluder height: one backward against central differences."""

    def scene_of(origin, radiance, lift):
        s = _grad_scene(t(0.0), t(0.0, 0.0, 0.0, 0.0), t(0.6, 0.5, 0.4), t(0.25))
        s.camera.origin = origin
        s.camera.width = s.camera.height = 8
        s.lights[0].radiance = radiance
        occ = s.meshes[2]
        occ.vertices = occ.vertices + torch.stack([torch.zeros(3, dtype=D), torch.zeros(3, dtype=D), lift.expand(3)], 1)
        return s

    w = torch.rand(8, 8, 3, generator=torch.Generator().manual_seed(0), dtype=D)
    params = [t(0.05, -1.2, 0.9), t(3.0, 2.0, 1.0), t(0.02)]

    def loss(*p):
        return (torchvec.render(scene_of(*p), mode="direct") * w).sum()

    ps = [p.clone().requires_grad_() for p in params]
    grads = torch.autograd.grad(loss(*ps), ps)
    eps = 1e-5
    for i, p in enumerate(params):
        for j in range(p.numel()):
            hi = [q.clone() for q in params]
            lo = [q.clone() for q in params]
            hi[i].view(-1)[j] += eps
            lo[i].view(-1)[j] -= eps
            fd = (loss(*hi) - loss(*lo)) / (2 * eps)
            assert float(grads[i].view(-1)[j]) == pytest.approx(float(fd), rel=2e-4, abs=1e-7), (i, j)


# -- bad input -----------------------------------------------------------------------------


def test_point_light_is_refused_by_name():
    scene = torchvec.Scene([ground()], [torchvec.PointLight(t(0, 0, 1), t(1, 1, 1), name="bulb")], camera=down_camera())
    with pytest.raises(NotImplementedError, match="PointLight.*|bulb"):
        torchvec.render(scene, mode="direct")


def test_conductor_is_refused_by_name():
    mirror = ground(material=torchvec.Conductor(name="mirror"))
    scene = torchvec.Scene([mirror], [square_light()], camera=down_camera())
    with pytest.raises(NotImplementedError, match="mirror"):
        torchvec.render(scene, mode="direct")


def test_aovs_refused_in_direct_mode():
    scene = torchvec.Scene([ground()], [square_light()], camera=down_camera())
    with pytest.raises(ValueError, match="aovs"):
        torchvec.render(scene, mode="direct", aovs=True)


def test_renderer_module_direct_mode():
    scene = torchvec.Scene([ground()], [square_light()], camera=down_camera(4, 4))
    torch.testing.assert_close(torchvec.Renderer("direct")(scene), torchvec.render(scene, mode="direct"))


def _image_and_occluder_grad(cam, refine):
    """The penumbra scene's image and d(sum of it)/d(occluder vertices)."""
    verts = t(-0.25, -0.6, 0.8, 0.05, -0.6, 0.75, 0.05, 0.4, 0.85, -0.25, 0.4, 0.8).reshape(4, 3).requires_grad_(True)
    occluder = torchvec.Mesh(verts, torch.tensor([[0, 1, 2], [0, 2, 3]]), torchvec.Diffuse(t(0.5, 0.5, 0.5)),
                             name="occluder")
    light = square_light(half=0.4, height=1.5, radiance=(4.0, 4.0, 4.0))
    scene = torchvec.Scene([ground((0.9, 0.9, 0.9)), occluder], [light], camera=cam)
    img = torchvec.render(scene, mode="direct", refine=refine)
    img.sum().backward()
    return img.detach(), verts.grad


@pytest.mark.parametrize("batch_size,refine", [("_CELLS_PER_BATCH", torchvec.Refinement(1.0, 2, 0.5, 3)),
                                               ("_GROUPS_PER_BATCH", 0)])
def test_shading_in_batches_gives_the_same_image(monkeypatch, batch_size, refine):
    # Both shading passes run in batches (memory): the refined pixels in batches of whole
    # pixels (9 cells: one pixel's pieces at a time), the first pass in batches of groups
    # (3 at a time). Any batch size must give the same image and the same gradients.
    cam = down_camera(6, 5, origin=(0.05, 0.02, 0.5), fov=100.0)
    whole, g_whole = _image_and_occluder_grad(cam, refine)
    monkeypatch.setattr(direct, batch_size, 9 if batch_size == "_CELLS_PER_BATCH" else 3)
    batched, g_batched = _image_and_occluder_grad(cam, refine)
    torch.testing.assert_close(batched, whole, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(g_batched, g_whole, rtol=1e-10, atol=1e-13)
    assert float(g_whole.abs().max()) > 0.0


def test_horizon_vertices_are_snapped_onto_the_horizon():
    # Light polygons come clipped to each point's horizon; in the shading frame their
    # horizon vertices land a rounding either side of z = 0. Those just below go to z = 0
    # (so the later clips have nothing to do), and nothing else moves.
    from torchvec.shadow_beams import visible_light_polygons
    from torchvec.shading import clip_polygon_to_horizon, vector_irradiance
    from torchvec.shading.ltc import shading_frame

    light = torch.tensor([[[1.0, -1, -1], [1.0, 1, 1], [1.0, 1, -1]], [[1.0, -1, -1], [1.0, -1, 1], [1.0, 1, 1]]],
                         dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    n = torch.nn.functional.normalize(torch.tensor([0.0, 0.0, 1.0]) + 0.3 * torch.randn(64, 3, generator=g,
                                      dtype=torch.float64), dim=1)
    pts = 0.1 * torch.randn(64, 3, generator=g, dtype=torch.float64)
    lp = visible_light_polygons(light, torch.tensor([0, 0]), pts, n, torch.full((64,), -1))
    frame, _ = shading_frame(n, torch.tensor([0.0, 0.0, 5.0]) - pts)
    counts = lp.offsets[1:] - lp.offsets[:-1]
    vpoint = torch.repeat_interleave(lp.point, counts)
    local = torch.einsum("vij,vj->vi", frame[vpoint], lp.directions)
    assert bool((local[:, 2] < 0).any())  # rounding puts some just below (else the test is void)
    assert float(local[:, 2].min()) > -1e-14
    snapped = direct._snap_to_horizon(local)
    assert float(snapped[:, 2].min()) >= 0.0
    moved = (snapped != local).any(1)
    assert torch.equal(snapped[moved, 2], torch.zeros(int(moved.sum()), dtype=torch.float64))
    assert torch.equal(snapped[~moved], local[~moved])
    clipped, offsets = clip_polygon_to_horizon(local, lp.offsets)
    assert torch.allclose(vector_irradiance(snapped, lp.offsets), vector_irradiance(clipped, offsets), atol=1e-15)
    far_below = local.clone()
    far_below[0, 2] = -1e-6  # a real vertex below is not the snap's business
    assert float(direct._snap_to_horizon(far_below)[0, 2]) == -1e-6
