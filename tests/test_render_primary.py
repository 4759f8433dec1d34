"""Primary visibility: exactness, convergence of point sampling to it, and exact gradients.

Oracles: ``pixel_oracle`` (shapely, exact per-pixel areas of the projected triangles) and
``reference_supersample`` (numpy ray casting from the camera, independent of torchvec's
camera and clipping code). Paper §5.1 (Eq. 7) for the image, §5.5 for the gradients.
"""

import sys

import numpy as np
import pytest
import torch
import trimesh

import pixel_oracle
import reference_pixel_polygons
import reference_supersample
from torchvec.camera import Camera
from torchvec.pixel_beams import pixel_polygons
from torchvec.projection import project_scene
from torchvec.provenance import CROSSING, TRIANGLE_EDGE
from torchvec.render import ProvenanceMismatchWarning, Renderer, RenderResult, _rebuild_vertices, render
from torchvec.scene import Diffuse, Mesh, Scene

# An engine vertex whose provenance does not rebuild it is a bug the renderer papers over
# (see torchvec.render._rebuild_vertices); in the tests it must not happen.
pytestmark = pytest.mark.filterwarnings("error::torchvec.render.ProvenanceMismatchWarning")

D = torch.float64


def t(*x):
    return torch.tensor(x, dtype=D)


def camera(width=8, height=8, origin=(0.1, 0.05, 3.0), target=(0.0, 0.0, 0.0), fov=60.0, **kw):
    return Camera.look_at(t(*origin), t(*target), t(0, 1, 0), fov=fov, width=width, height=height, **kw)


def soup_scene(tris, colors, cam, background=(0.1, 0.2, 0.3)):
    """One mesh holding independent triangles ``[F, 3, 3]`` with per-face colours ``[F, 3]``."""
    tris = torch.as_tensor(tris, dtype=D)
    mesh = Mesh(tris.reshape(-1, 3), torch.arange(3 * tris.shape[0]).reshape(-1, 3), Diffuse(torch.as_tensor(colors, dtype=D)))
    return Scene([mesh], camera=cam, background=t(*background))


def mesh_scene(tm, cam, seed=0, background=(0.1, 0.2, 0.3)):
    g = torch.Generator().manual_seed(seed)
    v = torch.as_tensor(np.asarray(tm.vertices), dtype=D)
    f = torch.as_tensor(np.asarray(tm.faces), dtype=torch.int64)
    mesh = Mesh(v, f, Diffuse(torch.rand(f.shape[0], 3, generator=g, dtype=D)), name="shape")
    return Scene([mesh], camera=cam, background=t(*background))


def layered_soup(n=6, seed=0):
    """Random tilted triangles in disjoint depth slabs (they overlap on screen, never penetrate)."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 3, 2, generator=g, dtype=D) * 2.4 - 1.2
    z = torch.arange(n, dtype=D)[:, None] * 0.3 - 0.8 + torch.rand(n, 3, generator=g, dtype=D) * 0.2
    return torch.cat([xy, z[..., None]], -1), torch.rand(n, 3, generator=g, dtype=D)


def scene_colors(scene, proj):
    return torch.cat([m.material.face_albedo(m.num_faces) for m in scene.meshes]).detach()[proj.global_face].numpy()


def oracle(scene):
    """Exact image, coverage and per-(pixel, global face) fractions from shapely."""
    proj = project_scene(scene)
    cam = scene.camera
    tris = proj.triangles.detach().numpy()
    img, cov, frac = pixel_oracle.exact_image(tris, scene_colors(scene, proj), scene.background.detach().numpy(), cam.width, cam.height)
    per_face = np.zeros((frac.shape[0], scene.num_faces))
    np.add.at(per_face.T, proj.global_face.numpy(), frac.T)
    return img, cov, per_face


def icosphere_scene(width=12, height=12, **kw):
    # A generic pose: the icosphere's symmetric vertices would otherwise project onto the
    # image's centre lines (pixel-grid lines), where the image has a kink.
    tm = trimesh.creation.icosphere(subdivisions=1, radius=0.9)
    tm.apply_transform(trimesh.transformations.euler_matrix(0.3, 0.7, 0.2))
    tm.apply_translation((0.013, -0.021, 0.007))
    return mesh_scene(tm, camera(width, height, **kw))


def scenes():
    """Named small scenes for exactness tests."""
    out = {}
    tris, cols = layered_soup()
    out["layered_soup"] = soup_scene(tris, cols, camera(9, 7))
    out["icosphere"] = icosphere_scene(12, 10)
    # Two triangles passing through each other.
    pen = t(-0.8, -0.6, -0.5, 0.8, -0.5, 0.5, 0.0, 0.7, 0.0, -0.7, 0.5, 0.4, 0.7, 0.6, -0.4, 0.1, -0.8, 0.0).reshape(2, 3, 3)
    out["penetrating"] = soup_scene(pen, t(1, 0, 0, 0, 1, 0).reshape(2, 3), camera(8, 8))
    # Geometry crossing the near plane (clip at d = 2.2 cuts the triangles' near parts); the
    # second triangle lies wholly on the camera's side of the first one's plane.
    near = t(-1.5, -0.6, 1.5, 1.2, -0.7, -1.0, 0.2, 0.9, 1.2, -0.3, 0.4, 2.5, 0.2, -0.9, 0.5, 0.9, 0.3, 0.6).reshape(2, 3, 3)
    out["near_clip"] = soup_scene(near, t(0.9, 0.5, 0.1, 0.2, 0.4, 0.8).reshape(2, 3), camera(10, 8, near_clip=2.2))
    # Camera inside a closed box: every face is partly behind the camera.
    box = trimesh.creation.box(extents=(2.0, 1.6, 2.4))
    out["inside_box"] = mesh_scene(box, camera(8, 6, origin=(0.1, 0.1, 0.2), target=(0.3, -0.2, -1.0), fov=100.0))
    return out


SCENES = scenes()


@pytest.fixture(params=["engine", "reference"])
def backend(request, monkeypatch):
    """Visibility from the C++ engine, or from the pure-Python reference of the same contract
    (which tests the render assembly and its gradients independently of the engine)."""
    if request.param == "reference":
        # the module object itself: once torchvec exports it, ``torchvec.render`` is the function
        monkeypatch.setattr(sys.modules["torchvec.render"], "pixel_polygons", reference_pixel_polygons.pixel_polygons)
    return request.param


# -- exactness --------------------------------------------------------------------------


# The Python reference is quadratic in the triangles: it runs on the small scenes only.
EXACTNESS_CASES = [(name, "engine") for name in sorted(SCENES)] + [
    (name, "reference") for name in sorted(SCENES) if name != "icosphere"
]


def test_split_penetrating_reaches_the_engine():
    """Only with the split is a penetrating pair exact; the paper's centroid rule is not."""
    scene = SCENES["penetrating"]
    img, _, _ = oracle(scene)
    split = render(scene).detach().numpy()
    centroid = render(scene, split_penetrating=False).detach().numpy()
    assert np.abs(split - img).max() <= 1e-5
    assert np.abs(centroid - img).max() > 1e-3


@pytest.mark.parametrize("name,backend", EXACTNESS_CASES, indirect=["backend"])
def test_exact_vs_shapely_oracle(name, backend):
    scene = SCENES[name]
    res = render(scene, aovs=True)
    img, cov, _ = oracle(scene)
    assert res.image.shape == img.shape
    assert np.abs(res.image.detach().numpy() - img).max() <= 1e-5
    assert np.abs(res.coverage.detach().numpy() - cov).max() <= 1e-5


def test_camera_inside_closed_mesh_is_fully_covered():
    res = render(SCENES["inside_box"], aovs=True)
    assert torch.allclose(res.coverage, torch.ones_like(res.coverage), atol=1e-12)
    assert (res.triangle_id >= 0).all()


def test_dominant_face_ids():
    scene = SCENES["icosphere"]
    res = render(scene, aovs=True)
    _, cov, per_face = oracle(scene)
    cand = np.concatenate([1.0 - cov.reshape(-1, 1), per_face], 1)  # column 0: background
    order = np.sort(cand, 1)
    clear = order[:, -1] - order[:, -2] > 1e-6
    want = cand.argmax(1) - 1
    got = res.triangle_id.reshape(-1).numpy()
    assert clear.sum() > 0.9 * clear.size
    assert (got[clear] == want[clear]).all()
    fg = res.triangle_id >= 0
    assert (res.mesh_id[fg] == 0).all() and (res.face_id[fg] == res.triangle_id[fg]).all()
    assert (res.mesh_id[~fg] == -1).all() and (res.face_id[~fg] == -1).all()


def test_face_ids_across_meshes():
    tris, cols = layered_soup(4, seed=5)
    a = Mesh(tris[:2].reshape(-1, 3), torch.arange(6).reshape(2, 3), Diffuse(cols[0]), name="a")
    b = Mesh(tris[2:].reshape(-1, 3), torch.arange(6).reshape(2, 3), Diffuse(cols[1]), name="b")
    res = render(Scene([a, b], camera=camera(10, 10)), aovs=True)
    fg = res.triangle_id >= 0
    assert set(res.mesh_id[fg].tolist()) == {0, 1}
    assert (res.triangle_id[fg] == res.mesh_id[fg] * 2 + res.face_id[fg]).all()


def test_tiles_do_not_change_the_image():
    scene = SCENES["icosphere"]
    ref = render(scene, tile=16)
    for tile in (1, 2, 4, 8):
        assert (render(scene, tile=tile) - ref).abs().max() < 1e-12


def test_full_cover_and_empty_view():
    cam = camera(4, 4)
    quad = Mesh(t(-5, -5, 0, 5, -5, 0, 5, 5, 0, -5, 5, 0).reshape(4, 3), torch.tensor([[0, 1, 2], [0, 2, 3]]), Diffuse(t(1, 0.5, 0)))
    img = render(Scene([quad], camera=cam))
    assert torch.allclose(img, t(1, 0.5, 0).expand(4, 4, 3), atol=1e-12)
    # behind the camera, off to the side and degenerate: only background remains
    stuff = t(-1, -1, 5, 1, -1, 5, 0, 1, 6, 20, 0, 0, 21, 0, 0, 20, 1, 0, 0, 0, 0, 0.5, 0.5, 0, 1, 1, 0).reshape(3, 3, 3)
    res = render(soup_scene(stuff, torch.rand(3, 3, dtype=D), cam, background=(0.3, 0.6, 0.9)), aovs=True)
    assert torch.equal(res.image, t(0.3, 0.6, 0.9).expand(4, 4, 3))
    assert (res.coverage == 0).all() and (res.triangle_id == -1).all()


def test_hidden_and_degenerate_faces_do_not_change_the_image():
    tris, cols = layered_soup(4, seed=2)
    cam = camera(8, 8)
    base = render(soup_scene(tris, cols, cam))
    extra = t(0, 0, 0, 0.5, 0.5, 0, 1, 1, 0, -1, -1, 5, 1, -1, 5, 0, 1, 6).reshape(2, 3, 3)
    more = render(soup_scene(torch.cat([tris, extra]), torch.cat([cols, torch.rand(2, 3, dtype=D)]), cam))
    assert (more - base).abs().max() < 1e-12


def test_output_dtype():
    tris, cols = layered_soup(3)
    cam32 = Camera.look_at(torch.tensor([0.0, 0, 3]), torch.zeros(3), torch.tensor([0.0, 1, 0]), fov=60.0, width=4, height=4)
    mesh = Mesh(tris.float().reshape(-1, 3), torch.arange(9).reshape(3, 3), Diffuse(cols.float()))
    assert render(Scene([mesh], camera=cam32)).dtype == torch.float32
    mesh.vertices = tris.reshape(-1, 3)
    assert render(Scene([mesh], camera=cam32)).dtype == torch.float64


# -- convergence of the point-sampled reference to the exact image ----------------------


def test_supersampled_reference_converges_to_exact_image():
    for scene in (SCENES["icosphere"], SCENES["near_clip"], SCENES["inside_box"]):
        exact = render(scene).detach().numpy()
        errs = []
        for n in (2, 8, 32):
            img, _ = reference_supersample.supersample(scene, n, seed=n)
            errs.append(np.abs(img - exact).mean())
        assert errs[0] > errs[1] > errs[2], errs
        assert errs[2] < 2e-3, errs


# -- gradients --------------------------------------------------------------------------


def tiny_scene():
    """4x4 image, two triangles overlapping each other and the background; no vertex on a grid line."""
    tris = t(-0.71, -0.63, 0.1, 0.83, -0.52, -0.05, 0.04, 0.77, 0.2, -0.37, 0.12, 0.6, 0.61, 0.34, 0.55, -0.13, 0.93, 0.62).reshape(2, 3, 3)
    cols = t(0.9, 0.2, 0.1, 0.1, 0.5, 0.8).reshape(2, 3)
    return soup_scene(tris, cols, camera(4, 4, origin=(0.13, 0.07, 2.9), target=(0.02, -0.03, 0.0), fov=55.0))


def test_gradcheck_vertices(backend):
    scene = tiny_scene()
    mesh = scene.meshes[0]
    v = mesh.vertices.detach().clone().requires_grad_()

    def f(x):
        mesh.vertices = x
        return render(scene)

    assert torch.autograd.gradcheck(f, (v,), eps=1e-6, atol=1e-6)


def test_gradcheck_camera_origin_target(backend):
    scene = tiny_scene()
    cam = scene.camera
    o, tg = cam.origin.detach().clone().requires_grad_(), cam.target.detach().clone().requires_grad_()

    def f(a, b):
        cam.origin, cam.target = a, b
        return render(scene)

    assert torch.autograd.gradcheck(f, (o, tg), eps=1e-6, atol=1e-6)


def test_gradcheck_albedo_and_background(backend):
    scene = tiny_scene()
    mat = scene.meshes[0].material
    alb = mat.albedo.detach().clone().requires_grad_()
    bg = scene.background.detach().clone().requires_grad_()

    def f(a, b):
        mat.albedo, scene.background = a, b
        return render(scene)

    assert torch.autograd.gradcheck(f, (alb, bg), eps=1e-6, atol=1e-8)
    uniform = t(0.3, 0.6, 0.2).requires_grad_()
    assert torch.autograd.gradcheck(lambda a: f(a, bg.detach()), (uniform,), eps=1e-6, atol=1e-8)


def test_gradcheck_coverage(backend):
    scene = tiny_scene()
    mesh = scene.meshes[0]
    v = mesh.vertices.detach().clone().requires_grad_()

    def f(x):
        mesh.vertices = x
        return render(scene, aovs=True).coverage

    assert torch.autograd.gradcheck(f, (v,), eps=1e-6, atol=1e-6)


def moved(scene, v0, s, direction):
    scene.meshes[0].vertices = v0 + s * direction
    return render(scene)


def test_derivative_image_matches_central_differences():
    """Paper Fig. 7: d(image)/d(moving the mesh away from the camera), vs finite differences."""
    scene = icosphere_scene(16, 16)
    cam = scene.camera
    v0 = scene.meshes[0].vertices.detach().clone()
    away = (cam.target - cam.origin) / (cam.target - cam.origin).norm()
    s0 = torch.zeros((), dtype=D)
    _, jvp = torch.autograd.functional.jvp(lambda s: moved(scene, v0, s, away), (s0,), (torch.ones((), dtype=D),))
    h = 1e-5
    with torch.no_grad():
        fd = (moved(scene, v0, h, away) - moved(scene, v0, -h, away)) / (2 * h)
    assert jvp.abs().max() > 1e-2  # the silhouette and shared edges move
    assert torch.allclose(jvp, fd, atol=1e-5, rtol=1e-4)


def test_one_backward_gives_all_vertex_gradients():
    scene = icosphere_scene(12, 12)
    mesh = scene.meshes[0]
    v0 = mesh.vertices.detach().clone()
    g = torch.Generator().manual_seed(7)
    w = torch.rand(12, 12, 3, generator=g, dtype=D)
    v = v0.clone().requires_grad_()
    mesh.vertices = v
    (render(scene) * w).sum().backward()
    dirs = torch.randn(3, *v0.shape, generator=g, dtype=D)
    h = 1e-6
    with torch.no_grad():
        for d in dirs:
            fd = ((moved(scene, v0, h, d) - moved(scene, v0, -h, d)) * w).sum() / (2 * h)
            assert abs(float(fd) - float((v.grad * d).sum())) <= 1e-6 + 1e-5 * abs(float(fd))


def test_camera_gradient_matches_central_differences():
    scene = icosphere_scene(12, 12)
    cam = scene.camera
    o0 = cam.origin.detach().clone()
    w = torch.rand(12, 12, 3, generator=torch.Generator().manual_seed(1), dtype=D)
    o = o0.clone().requires_grad_()
    cam.origin = o
    (render(scene) * w).sum().backward()
    h = 1e-6
    with torch.no_grad():
        for k in range(3):
            e = torch.zeros(3, dtype=D)
            e[k] = h
            cam.origin = o0 + e
            plus = (render(scene) * w).sum()
            cam.origin = o0 - e
            minus = (render(scene) * w).sum()
            fd = float(plus - minus) / (2 * h)
            assert abs(fd - float(o.grad[k])) <= 1e-6 + 1e-5 * abs(fd)


# -- module and errors -----------------------------------------------------------------


def test_module():
    scene = tiny_scene()
    assert torch.equal(Renderer()(scene), render(scene))
    res = Renderer(aovs=True, tile=4)(scene)
    assert isinstance(res, RenderResult) and res.coverage.shape == (4, 4)
    assert "mode='albedo'" in repr(Renderer())


@pytest.mark.parametrize(
    "kwargs,match",
    [(dict(mode="shaded"), "mode must be one of"), (dict(tile=0), "tile"), (dict(tile=2.0), "tile")],
)
def test_exception(kwargs, match):
    with pytest.raises(ValueError, match=match):
        render(tiny_scene(), **kwargs)
    if "mode" in kwargs:
        with pytest.raises(ValueError, match=match):
            Renderer(**kwargs)


def test_exception_not_a_scene():
    with pytest.raises(TypeError, match="scene must be a torchvec.Scene"):
        render(tiny_scene().meshes[0])


def test_exception_in_place_nan_and_bad_per_face_albedo():
    scene = tiny_scene()
    scene.meshes[0].vertices[1, 2] = float("nan")
    with pytest.raises(ValueError, match="vertices of mesh 'mesh' contains NaN"):
        render(scene)
    scene = tiny_scene()
    scene.meshes[0].material.albedo = torch.rand(5, 3, dtype=D)
    with pytest.raises(ValueError, match="per-face albedo"):
        render(scene)


def test_rebuild_guard_uses_engine_vertex_for_broken_provenance():
    """A provenance row naming two coincident lines must not corrupt the image or the gradient."""
    scene = tiny_scene()
    tris = project_scene(scene).triangles.detach().clone().requires_grad_()
    polys = pixel_polygons(tris.detach(), 4, 4)
    window = t(-1, -1, 1, -1, 1, 1, -1, 1).reshape(4, 2)
    ok = _rebuild_vertices(polys, tris, window, 0.5)
    edge_with_itself = [CROSSING, TRIANGLE_EDGE, 0, 0, TRIANGLE_EDGE, 0, 0]  # non-finite crossing
    wrong_edges = [CROSSING, TRIANGLE_EDGE, 0, 1, TRIANGLE_EDGE, 1, 2]  # a finite, wrong point
    for rows in ([edge_with_itself], [wrong_edges], [edge_with_itself, wrong_edges]):
        broken = polys.provenance.clone()
        broken[: len(rows)] = torch.tensor(rows)
        bad = type(polys)(**{**vars(polys), "provenance": broken})
        with pytest.warns(ProvenanceMismatchWarning, match=f"{len(rows)} of"):
            v = _rebuild_vertices(bad, tris, window, 0.5)
        assert torch.equal(v[: len(rows)].detach(), polys.vertices[: len(rows)])
        assert torch.allclose(v[len(rows) :], ok[len(rows) :])
        (grad,) = torch.autograd.grad(v.sum(), tris)
        assert torch.isfinite(grad).all()


def test_example_writes_image_and_derivative(tmp_path, monkeypatch):
    import importlib.util
    from pathlib import Path

    from skimage.io import imread

    path = Path(__file__).resolve().parents[1] / "examples" / "primary_visibility.py"
    monkeypatch.syspath_prepend(str(path.parent))  # as `python examples/...` would: finds figures.py
    spec = importlib.util.spec_from_file_location("primary_visibility", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    example.main(["--width", "12", "--height", "10", "--out", str(tmp_path)])
    image, deriv = imread(tmp_path / "image.png"), imread(tmp_path / "derivative.png")
    assert image.shape == (10, 12, 3) and deriv.shape == (10, 12, 3)
    assert image.std() > 0 and (deriv != 255).any()  # a cow on a background, a non-zero derivative
    # the diverging map is white at zero and symmetric
    assert np.allclose(example.diverging(np.zeros((1, 1)), 1.0), 1.0)
    assert np.allclose(example.diverging(np.array([[-1.0, 1.0]]), 1.0)[0], [example._BLUE, example._RED])
