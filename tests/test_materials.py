"""Materials: Mitsuba defaults, replaceable tensors, per-face parameters, input errors, and what
``render(mode="albedo")`` shows for each material (checked against hand-computed images)."""

import pytest
import torch

import torchvec
from torchvec.camera import Camera
from torchvec.materials import Conductor, Diffuse, Material, RoughConductor, TwoSided
from torchvec.render import render
from torchvec.scene import Diffuse as SceneDiffuse
from torchvec.scene import Mesh, Scene

D = torch.float64
QUAD_V = torch.tensor([[-5.0, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], dtype=D)
QUAD_F = torch.tensor([[0, 1, 2], [0, 2, 3]])


def camera(width=4, height=4):
    return Camera.look_at(torch.tensor([0.0, 0, 3]), torch.zeros(3), torch.tensor([0.0, 1, 0]), fov=60.0, width=width, height=height)


def test_smoke_defaults_follow_mitsuba():
    rc, c, d = RoughConductor(), Conductor(), Diffuse()
    assert float(rc.alpha) == pytest.approx(0.1) and rc.specular_reflectance.tolist() == [1.0, 1.0, 1.0]
    assert c.specular_reflectance.tolist() == [1.0, 1.0, 1.0] and d.albedo.tolist() == [0.5, 0.5, 0.5]
    assert (rc.name, c.name, d.name, TwoSided(d).name) == ("roughconductor", "conductor", "diffuse", "twosided")
    assert not rc.two_sided and TwoSided(rc).two_sided
    assert SceneDiffuse is Diffuse and torchvec.Diffuse is Diffuse  # old import path kept
    for cls in (RoughConductor, Conductor, TwoSided, Material, torchvec.AreaLight, torchvec.PointLight):
        assert getattr(torchvec, cls.__name__) is cls


def test_tensors_kept_and_replaceable():
    a = torch.tensor(0.3, dtype=D, requires_grad=True)
    s = torch.tensor([0.9, 0.5, 0.1], dtype=D, requires_grad=True)
    rc = RoughConductor(a, s, name="metal")
    assert rc.alpha is a and rc.specular_reflectance is s and rc.name == "metal"
    (rc.face_alpha(3).sum() + rc.face_specular(2).sum()).backward()
    assert float(a.grad) == 3.0 and s.grad.tolist() == [2.0, 2.0, 2.0]
    per_face = torch.tensor([0.2, 0.4], dtype=D)
    rc.alpha = per_face
    assert rc.face_alpha(2) is per_face
    c = Conductor([0.2, 0.3, 0.4])
    c.specular_reflectance = torch.rand(2, 3)
    assert c.face_specular(2).shape == (2, 3)
    inner = Diffuse([1.0, 0.0, 0.0])
    two = TwoSided(inner)
    assert two.material is inner and two.tensors() == [inner.albedo]
    two.material = rc
    assert two.material is rc


def test_per_face_broadcast():
    rc = RoughConductor(0.5, [0.1, 0.2, 0.3])
    assert rc.face_alpha(3).tolist() == [0.5] * 3
    expected = torch.tensor([[0.1, 0.2, 0.3]] * 2)
    assert torch.equal(rc.face_specular(2), expected)
    assert torch.equal(TwoSided(rc).face_base_color(2), expected)


@pytest.mark.parametrize(
    "make,exc,match",
    [
        (lambda: RoughConductor(0.0), ValueError, r"alpha must lie in \(0, 1\]"),
        (lambda: RoughConductor(1.5), ValueError, r"alpha must lie in \(0, 1\]"),
        (lambda: RoughConductor(-0.1), ValueError, "alpha"),
        (lambda: RoughConductor(torch.tensor([0.5, 0.0])), ValueError, "alpha must lie"),
        (lambda: RoughConductor(float("nan")), ValueError, "alpha contains NaN"),
        (lambda: RoughConductor(torch.ones(2, 2) * 0.5), ValueError, r"alpha must have shape \[\]"),
        (lambda: RoughConductor(torch.tensor(1)), TypeError, "alpha must be a floating point"),
        (lambda: RoughConductor(0.5, [1.0, 1.0]), ValueError, r"specular_reflectance must have shape \[3\]"),
        (lambda: RoughConductor(0.5, [1.0, float("inf"), 1.0]), ValueError, "specular_reflectance contains NaN"),
        (lambda: RoughConductor(name=""), TypeError, "RoughConductor name"),
        (lambda: Conductor("gold"), TypeError, "specular_reflectance"),
        (lambda: Conductor(torch.ones(2, 4)), ValueError, r"specular_reflectance must have shape \[\*, 3\]"),
        (lambda: TwoSided(TwoSided(Diffuse())), TypeError, "one-sided material"),
        (lambda: TwoSided("diffuse"), TypeError, "material of TwoSided"),
        (lambda: TwoSided(Diffuse(), name=3), TypeError, "TwoSided name"),
        (lambda: Mesh(QUAD_V, QUAD_F, RoughConductor(torch.tensor([0.5] * 3))).validate(), ValueError, "per-face alpha"),
        (lambda: Mesh(QUAD_V, QUAD_F, Conductor(torch.ones(3, 3))).validate(), ValueError, "per-face specular"),
        (lambda: Mesh(QUAD_V, QUAD_F, TwoSided(Diffuse(torch.ones(5, 3)))).validate(), ValueError, "per-face albedo"),
        (lambda: Mesh(QUAD_V, QUAD_F, material=Material), TypeError, "material must be"),
    ],
)
def test_exception(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_material_base_is_abstract():
    with pytest.raises(TypeError):
        Material()


def test_validate_catches_in_place_edits():
    rc = RoughConductor(torch.tensor(0.5), name="edited")
    mesh = Mesh(QUAD_V, QUAD_F, TwoSided(rc))
    mesh.validate()
    rc.alpha.fill_(2.0)
    with pytest.raises(ValueError, match="alpha of material 'edited' must lie"):
        mesh.validate()
    rc.alpha = 0.5
    rc.specular_reflectance[1] = float("nan")
    with pytest.raises(ValueError, match="specular_reflectance of material 'edited' contains NaN"):
        Scene([mesh], camera=camera()).validate()


def test_mesh_accepts_every_material():
    for mat in (Diffuse(), RoughConductor(), Conductor(), TwoSided(RoughConductor())):
        mesh = Mesh(QUAD_V, QUAD_F, mat)
        mesh.validate()
        assert mesh.material is mat


@pytest.mark.parametrize(
    "material,expected",
    [
        (Diffuse([0.2, 0.4, 0.6]), [0.2, 0.4, 0.6]),
        (RoughConductor(0.3, [0.9, 0.5, 0.1]), [0.9, 0.5, 0.1]),
        (Conductor([0.7, 0.8, 0.9]), [0.7, 0.8, 0.9]),
        (TwoSided(RoughConductor(0.3, [0.1, 0.5, 0.3])), [0.1, 0.5, 0.3]),
        (TwoSided(Diffuse([0.3, 0.3, 0.1])), [0.3, 0.3, 0.1]),
    ],
)
def test_albedo_mode_shows_base_color(material, expected):
    # The quad fills the view: every pixel is exactly the material's base colour.
    img = render(Scene([Mesh(QUAD_V, QUAD_F, material)], camera=camera()))
    assert torch.allclose(img.reshape(-1, 3), torch.tensor([expected] * 16, dtype=img.dtype), atol=1e-6)


def test_float64_material_makes_output_float64():
    mesh = Mesh(QUAD_V.float(), QUAD_F, RoughConductor(torch.tensor(0.4, dtype=D)))
    scene = Scene([mesh], camera=camera())
    assert scene.float_dtype() == D and render(scene).dtype == D
    mesh.material = TwoSided(Diffuse(torch.tensor([0.1, 0.2, 0.3])))
    assert scene.float_dtype() == torch.float32


def test_gradcheck_albedo_mode_specular_reflectance():
    # Half the view is the conductor (x < 0.3), the rest background: d(image)/d(reflectance)
    # is the covered fraction of each pixel.
    v = torch.tensor([[-5.0, -5, 0], [0.3, -5, 0], [0.3, 5, 0], [-5, 5, 0]], dtype=D)
    mat = TwoSided(RoughConductor(0.5, torch.tensor([0.1, 0.2, 0.3], dtype=D)))
    scene = Scene([Mesh(v, QUAD_F, mat)], camera=camera(3, 2), background=torch.zeros(3, dtype=D))
    spec = torch.tensor([[0.2, 0.3, 0.4], [0.5, 0.6, 0.7]], dtype=D, requires_grad=True)

    def f(s):
        mat.material.specular_reflectance = s
        return render(scene)

    assert torch.autograd.gradcheck(f, (spec,), eps=1e-6, atol=1e-8)
