"""Lights and the scene's geometry table: AreaLight / PointLight construction and errors,
Scene.lights type checks, Scene.geometry() layout, and area lights as occluders in albedo mode."""

import pytest
import torch

import torchvec
from torchvec.camera import Camera
from torchvec.lights import AreaLight, PointLight
from torchvec.materials import Diffuse, RoughConductor, TwoSided
from torchvec.render import render
from torchvec.scene import Mesh, Scene, SceneGeometry

D = torch.float64
QUAD_V = torch.tensor([[-5.0, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], dtype=D)
QUAD_F = torch.tensor([[0, 1, 2], [0, 2, 3]])  # counter-clockwise seen from +z: front faces +z
# Left half of the view (x <= 0) at z = 1, facing the camera on +z.
LAMP_V = torch.tensor([[-5.0, -5, 1], [0, -5, 1], [0, 5, 1], [-5, 5, 1]], dtype=D)


def camera(width=4, height=4):
    return Camera.look_at(
        torch.tensor([0.0, 0, 3], dtype=D), torch.zeros(3, dtype=D), torch.tensor([0.0, 1, 0], dtype=D), fov=60.0, width=width, height=height
    )


def test_smoke_area_light():
    light = AreaLight(LAMP_V, QUAD_F, radiance=[5.0, 4.0, 3.0], name="lamp")
    assert light.name == "lamp" and light.material is None and light.num_faces == 2
    assert light.face_radiance().tolist() == [[5.0, 4.0, 3.0]] * 2
    assert torch.equal(light.triangles(), LAMP_V[QUAD_F])
    # Front = counter-clockwise = (v1 - v0) x (v2 - v0): these faces emit toward +z.
    n = light.face_normals()
    assert (n[:, 2] > 0).all() and (n[:, :2] == 0).all()
    assert AreaLight(LAMP_V, QUAD_F).name == "area_light" and AreaLight(LAMP_V, QUAD_F).radiance.tolist() == [1.0] * 3


def test_area_light_tensors_kept_and_replaceable():
    rad = torch.tensor([[1.0, 2, 3], [4, 5, 6]], dtype=D, requires_grad=True)
    offset = torch.zeros(3, dtype=D, requires_grad=True)
    light = AreaLight(LAMP_V, QUAD_F, rad, material=TwoSided(Diffuse()))
    assert light.radiance is rad and light.face_radiance() is rad
    light.vertices = LAMP_V + offset
    (light.triangles().sum() + light.face_radiance().sum()).backward()
    assert offset.grad.tolist() == [6.0, 6.0, 6.0] and rad.grad.tolist() == [[1.0] * 3] * 2
    light.material = RoughConductor(0.2)
    light.material = None
    light.radiance = [0.5, 0.5, 0.5]
    light.faces = torch.tensor([[0, 1, 2]])
    light.validate()
    assert light.num_faces == 1


@pytest.mark.parametrize(
    "make,exc,match",
    [
        (lambda: AreaLight(LAMP_V[:, :2], QUAD_F), ValueError, "vertices must have shape"),
        (lambda: AreaLight(LAMP_V, QUAD_F + 3), ValueError, "faces index out of range"),
        (lambda: AreaLight(LAMP_V, torch.zeros(0, 3, dtype=torch.int64)), ValueError, "faces is empty"),
        (lambda: AreaLight(LAMP_V, QUAD_F.float()), TypeError, "faces must be an integer"),
        (lambda: AreaLight(LAMP_V, QUAD_F, [1.0, 2.0]), ValueError, r"radiance must have shape \[3\]"),
        (lambda: AreaLight(LAMP_V, QUAD_F, torch.ones(3, 3)), ValueError, "per-face radiance"),
        (lambda: AreaLight(LAMP_V, QUAD_F, [1.0, float("nan"), 1.0]), ValueError, "radiance contains NaN"),
        (lambda: AreaLight(LAMP_V, QUAD_F, material="white"), TypeError, "material must be"),
        (lambda: AreaLight(LAMP_V, QUAD_F, name=""), TypeError, "AreaLight name"),
        (lambda: PointLight([0.0, 1.0]), ValueError, r"position must have shape \[3\]"),
        (lambda: PointLight([0.0, 1.0, 2.0], [1.0, float("inf"), 1.0]), ValueError, "intensity contains NaN"),
        (lambda: PointLight("here"), TypeError, "position"),
        (lambda: PointLight([0.0, 0, 0], name=None), TypeError, "PointLight name"),
        (lambda: Scene([Mesh(QUAD_V, QUAD_F)], [Diffuse()], camera=camera()), TypeError, r"lights\[0\] must be"),
        (lambda: Scene([Mesh(QUAD_V, QUAD_F)], 3, camera=camera()), TypeError, "lights must be"),
    ],
)
def test_exception(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_validate_catches_in_place_edits():
    light = AreaLight(LAMP_V.clone(), QUAD_F, torch.ones(3), name="lamp")
    point = PointLight(torch.zeros(3), name="bulb")
    scene = Scene([Mesh(QUAD_V, QUAD_F)], [light, point], camera=camera())
    scene.validate()
    light.radiance[0] = float("nan")
    with pytest.raises(ValueError, match="radiance of area light 'lamp' contains NaN"):
        scene.validate()
    light.radiance = torch.ones(2, 3)
    light.faces = torch.tensor([[0, 1, 2]])  # now one face, two radiance rows
    with pytest.raises(ValueError, match="per-face radiance"):
        scene.validate()
    light.radiance = torch.ones(3)
    light.vertices[1, 1] = float("inf")
    with pytest.raises(ValueError, match="vertices of area light 'lamp' contains NaN"):
        scene.validate()
    light.vertices = LAMP_V
    point.position[2] = float("nan")
    with pytest.raises(ValueError, match="position of point light 'bulb'"):
        scene.validate()


def test_point_light_smoke():
    p = PointLight(torch.tensor([0.0, 1, 2], dtype=D, requires_grad=True), [10.0, 10, 10], name="bulb")
    assert p.name == "bulb" and p.position.requires_grad and p.intensity.tolist() == [10.0] * 3
    p.intensity = torch.tensor([1.0, 2, 3])
    p.validate()


def test_scene_lights_and_geometry_layout():
    a = Mesh(QUAD_V, QUAD_F, Diffuse(), name="a")
    b = Mesh(QUAD_V, QUAD_F[:1], RoughConductor(), name="b")
    lamp = AreaLight(LAMP_V, QUAD_F, [1.0, 1, 1], material=Diffuse(), name="lamp")
    bulb = PointLight([0.0, 0, 5], name="bulb")
    strip = AreaLight(LAMP_V, QUAD_F[1:], [2.0, 2, 2], name="strip")
    scene = Scene([a, b], [lamp, bulb, strip], camera=camera())
    assert scene.lights == (lamp, bulb, strip) and scene.area_lights == [lamp, strip]
    assert scene.objects() == [a, b, lamp, bulb, strip]
    assert scene.num_faces == 6
    g = scene.geometry()
    assert isinstance(g, SceneGeometry) and g.num_faces == 6 and g.triangles.dtype == D
    assert g.object_index.tolist() == [0, 0, 1, 2, 2, 4]
    assert g.face_index.tolist() == [0, 1, 0, 0, 1, 0]
    assert g.emitter.tolist() == [-1, -1, -1, 0, 0, 2]
    assert g.face_offsets.tolist() == [0, 2, 3, 5, 5, 6] == scene.face_offsets().tolist()
    assert g.materials == [a.material, b.material, lamp.material, None, None]
    assert g.objects == scene.objects()
    expected = torch.cat([QUAD_V[QUAD_F], QUAD_V[QUAD_F[:1]], LAMP_V[QUAD_F], LAMP_V[QUAD_F[1:]]])
    assert torch.equal(g.triangles, expected)
    # Rows of object o are exactly that object's triangles.
    for o, item in enumerate(g.objects):
        rows = g.triangles[g.face_offsets[o] : g.face_offsets[o + 1]]
        assert rows.shape[0] == (item.num_faces if hasattr(item, "faces") else 0)
    # Without lights the offsets are the meshes' (issue 3 behaviour).
    assert Scene([a, b], camera=camera()).face_offsets().tolist() == [0, 2, 3]
    # A single light is accepted without a list; lights can be replaced.
    scene.lights = lamp
    assert scene.lights == (lamp,)
    scene.lights = ()
    assert scene.geometry().emitter.tolist() == [-1, -1, -1]


def test_geometry_is_differentiable():
    v = LAMP_V.clone().requires_grad_()
    scene = Scene([Mesh(QUAD_V, QUAD_F)], [AreaLight(v, QUAD_F)], camera=camera())
    scene.geometry().triangles[2:].sum().backward()
    assert v.grad.tolist() == [[2.0] * 3, [1.0] * 3, [2.0] * 3, [1.0] * 3]


def test_float_dtype_sees_light_tensors():
    mesh = Mesh(QUAD_V.float(), QUAD_F)
    cam = Camera.look_at(torch.tensor([0.0, 0, 3]), torch.zeros(3), torch.tensor([0.0, 1, 0]), fov=60.0, width=4, height=4)
    scene = Scene([mesh], [AreaLight(LAMP_V.float(), QUAD_F, torch.ones(3, dtype=D))], camera=cam)
    assert scene.float_dtype() == D
    scene.lights = [AreaLight(LAMP_V.float(), QUAD_F), PointLight(torch.zeros(3, dtype=D))]
    assert scene.float_dtype() == D
    scene.lights = [AreaLight(LAMP_V.float(), QUAD_F, material=Diffuse(torch.ones(3, dtype=D)))]
    assert scene.float_dtype() == D
    scene.lights = [AreaLight(LAMP_V.float(), QUAD_F)]
    assert scene.float_dtype() == torch.float32


@pytest.mark.parametrize("material,shown", [(None, [0.0, 0.0, 0.0]), (Diffuse([0.0, 1.0, 0.0]), [0.0, 1.0, 0.0])])
def test_albedo_mode_area_light_occludes_and_shows_its_material(material, shown):
    # The lamp covers exactly columns 0-1 (x <= 0 is the left half of the view); the red
    # ground is seen in columns 2-3. The lamp shows its material's colour (black if none).
    ground = Mesh(QUAD_V, QUAD_F, Diffuse(torch.tensor([1.0, 0, 0], dtype=D)), name="ground")
    lamp = AreaLight(LAMP_V, QUAD_F, [10.0, 10, 10], material=material, name="lamp")
    scene = Scene([ground], [PointLight([0.0, 0, 9]), lamp], camera=camera())
    res = render(scene, aovs=True)
    expected = torch.tensor([shown] * 2 + [[1.0, 0, 0]] * 2, dtype=D).expand(4, 4, 3)
    assert torch.allclose(res.image, expected, atol=1e-12)
    assert res.mesh_id[:, :2].eq(2).all() and res.mesh_id[:, 2:].eq(0).all()  # object 2 = lights[1]
    assert res.triangle_id[:, :2].ge(2).all() and torch.allclose(res.coverage, torch.ones(4, 4, dtype=D), atol=1e-12)


def test_gradcheck_albedo_mode_light_vertices():
    # Moving the lamp's edge changes how much of the red ground it hides in each pixel.
    ground = Mesh(QUAD_V, QUAD_F, Diffuse(torch.tensor([1.0, 0, 0], dtype=D)))
    v0 = torch.tensor([[-5.0, -5, 1], [0.13, -5, 1], [0.21, 5, 1], [-5, 5, 1]], dtype=D)
    lamp = AreaLight(v0, QUAD_F, material=Diffuse(torch.tensor([0.0, 0.5, 1.0], dtype=D)))
    scene = Scene([ground], [lamp], camera=camera(3, 2))
    v = v0.clone().requires_grad_()

    def f(x):
        lamp.vertices = x
        return render(scene)

    assert torch.autograd.gradcheck(f, (v,), eps=1e-6, atol=1e-6)
    assert isinstance(torchvec.render(scene), torch.Tensor)
